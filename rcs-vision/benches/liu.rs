//! Liu flow speed, single thread: fields per second at 64x64 with a 5-frame window (the
//! paper's real-time setting: one scale, no pyramid) and ms per field at 316x252 (the
//! default, coarse-to-fine setting), plus Horn-Schunck and Lucas-Kanade at 316x252.
//!
//! `cargo bench -p rcs-vision --bench liu`

use criterion::{Criterion, criterion_group, criterion_main};
use rcs_vision::Flow;
use rcs_vision::horn_schunck::{HornSchunck, HornSchunckParams};
use rcs_vision::image::Image;
use rcs_vision::liu::{Liu, LiuParams};
use rcs_vision::lucas_kanade::{LucasKanade, LucasKanadeParams};
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture};

fn frames(w: usize, h: usize) -> Vec<Image<f32>> {
    let seq = SyntheticSequence::new(
        Texture::standard(4),
        Affine2::similarity_about(1.01, 0.01, 0.7, -0.4, w as f64 / 2.0, h as f64 / 2.0),
        w,
        h,
    );
    (0..5).map(|k| seq.frame(k - 2)).collect()
}

fn bench(c: &mut Criterion) {
    let small = frames(64, 64);
    let sv: Vec<_> = small.iter().map(|f| f.view()).collect();
    let mut flow = Flow::new(64, 64);
    let paper = LiuParams {
        levels: 1,
        warps: 1,
        ..LiuParams::default()
    };
    let mut liu = Liu::new(paper.clone()).unwrap();
    c.bench_function("liu 64x64 5 frames, one scale", |b| {
        b.iter(|| liu.compute_into(&sv, 2, &mut flow).unwrap())
    });
    let mut liu = Liu::new(LiuParams::default()).unwrap();
    c.bench_function("liu 64x64 5 frames, default", |b| {
        b.iter(|| liu.compute_into(&sv, 2, &mut flow).unwrap())
    });
    let big = frames(316, 252);
    let bv: Vec<_> = big.iter().map(|f| f.view()).collect();
    let mut flow = Flow::new(316, 252);
    let mut liu = Liu::new(LiuParams::default()).unwrap();
    c.bench_function("liu 316x252 5 frames, default", |b| {
        b.iter(|| liu.compute_into(&bv, 2, &mut flow).unwrap())
    });
    let mut liu = Liu::new(paper).unwrap();
    c.bench_function("liu 316x252 5 frames, one scale", |b| {
        b.iter(|| liu.compute_into(&bv, 2, &mut flow).unwrap())
    });
    let mut lk = LucasKanade::new(LucasKanadeParams::default()).unwrap();
    c.bench_function("lucas_kanade 316x252", |b| {
        b.iter(|| lk.compute_into(&bv, &mut flow).unwrap())
    });
    let mut hs = HornSchunck::new(HornSchunckParams::default()).unwrap();
    c.bench_function("horn_schunck 316x252 100 iterations", |b| {
        b.iter(|| hs.compute_into(&bv, &mut flow).unwrap())
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = bench
}
criterion_main!(benches);
