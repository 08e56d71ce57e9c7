//! Stabilization time per frame at 256x256 and 640x352 (single thread), and on the
//! handheld clip under `RCS_DATA` when present.
//!
//! `cargo bench -p rcs-vision --bench stabilize`

use criterion::{Criterion, criterion_group, criterion_main};
use rcs_vision::image::Image;
use rcs_vision::stabilize::{
    MotionEstimator, Similarity, StabilizeParams, Stabilizer, warp_similarity_into,
};
use rcs_vision::synthetic::{SplitMix64, Texture};
use std::hint::black_box;

fn shaken(w: usize, h: usize, n: usize) -> Vec<Image<u8>> {
    let tex = Texture::standard(4);
    let mut rng = SplitMix64::new(9);
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    (0..n)
        .map(|_| {
            let m = Similarity::about(
                1.0,
                rng.uniform(-1.5, 1.5).to_radians(),
                rng.uniform(-8.0, 8.0),
                rng.uniform(-8.0, 8.0),
                cx,
                cy,
            );
            Image::from_fn(w, h, |x, y| {
                let (u, v) = m.apply(x as f64, y as f64);
                tex.sample(u, v).clamp(0.0, 255.0) as u8
            })
        })
        .collect()
}

/// Time this thread has spent on a CPU, nanoseconds (Linux `schedstat`); `None`
/// elsewhere. The machines these run on are shared, so CPU time is reported beside
/// criterion's wall-clock time.
fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

/// Median over 15 rounds of the thread CPU time per frame of `f` over `frames`,
/// milliseconds; `None` without a thread clock. The clock advances in scheduler ticks
/// (4 ms here), so a round repeats the sequence for at least 80 ms of wall time.
fn cpu_ms_per_frame(frames: &[Image<u8>], mut f: impl FnMut(&Image<u8>)) -> Option<f64> {
    thread_cpu_ns()?;
    let t = std::time::Instant::now();
    frames.iter().for_each(&mut f);
    let once = t.elapsed().as_secs_f64().max(1e-6);
    let repeats = (0.08 / once).ceil().max(1.0) as usize;
    let mut per_frame: Vec<f64> = (0..15)
        .map(|_| {
            let t0 = thread_cpu_ns().unwrap_or(0);
            for _ in 0..repeats {
                frames.iter().for_each(&mut f);
            }
            (thread_cpu_ns().unwrap_or(0) - t0) as f64 / (repeats * frames.len()) as f64
        })
        .collect();
    per_frame.sort_by(|a, b| a.partial_cmp(b).unwrap());
    Some(per_frame[7] / 1e6)
}

/// Whether the command line's filter (the first argument not starting with `-`, as
/// criterion reads it) selects `name`; no filter selects everything. The CPU-time
/// figures are printed only for selected benchmarks, so
/// `cargo bench -p rcs-vision --bench stabilize -- 256x256` runs that size alone.
fn selected(name: &str) -> bool {
    std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .is_none_or(|f| name.contains(&f))
}

fn run(c: &mut Criterion, name: &str, frames: &[Image<u8>], params: StabilizeParams) {
    let (w, h) = frames[0].size();
    let mut stab = Stabilizer::new(params.clone()).unwrap();
    let mut out = Image::new(w, h);
    let mut k = 0usize;
    for f in frames {
        stab.process(&f.view(), &mut out.view_mut()).unwrap();
    }
    // CPU time per frame: median of 15 rounds over the whole sequence; then the two
    // halves alone (registration, and the warp by a typical correction).
    if let Some(ms) = cpu_ms_per_frame(frames, |f| {
        black_box(stab.process(&f.view(), &mut out.view_mut()).unwrap());
    }) {
        println!(
            "{name}: cpu {ms:.4} ms/frame = {:.0} frames/s (median of 15 rounds)",
            1e3 / ms
        );
        let mut est = MotionEstimator::new(params).unwrap();
        let reg = cpu_ms_per_frame(frames, |f| {
            black_box(est.estimate(&f.view()).unwrap());
        })
        .unwrap_or(0.0);
        let m = Similarity::about(
            1.002,
            0.4f64.to_radians(),
            3.3,
            -2.7,
            w as f64 / 2.0,
            h as f64 / 2.0,
        );
        let warp = cpu_ms_per_frame(frames, |f| {
            warp_similarity_into(&f.view(), &m, &mut out.view_mut(), 0);
            black_box(&out);
        })
        .unwrap_or(0.0);
        println!("{name}: cpu registration {reg:.4} ms, warp {warp:.4} ms");
    }
    c.bench_function(name, |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            black_box(
                stab.process(&frames[k].view(), &mut out.view_mut())
                    .unwrap(),
            );
        })
    });
}

fn load_clip() -> Option<Vec<Image<u8>>> {
    let root = std::env::var("RCS_DATA").unwrap_or_else(|_| "../shared/data".into());
    let dir = std::path::Path::new(&root).join("video/handheld_shaky/frames_gray");
    let mut paths: Vec<_> = std::fs::read_dir(&dir)
        .ok()?
        .flatten()
        .map(|e| e.path())
        .collect();
    paths.sort();
    let frames: Vec<_> = paths
        .iter()
        .filter_map(|p| image::open(p).ok())
        .map(|i| {
            let g = i.to_luma8();
            Image::from_vec(g.width() as usize, g.height() as usize, g.into_raw()).unwrap()
        })
        .collect();
    (frames.len() >= 2).then_some(frames)
}

fn benches(c: &mut Criterion) {
    if selected("stabilize_256x256") {
        run(
            c,
            "stabilize_256x256",
            &shaken(256, 256, 16),
            Default::default(),
        );
    }
    if selected("stabilize_640x352") {
        run(
            c,
            "stabilize_640x352",
            &shaken(640, 352, 16),
            Default::default(),
        );
    }
    let clip = load_clip();
    if clip.is_none() {
        eprintln!("RCS_DATA handheld clip not found: skipping its benchmarks");
    }
    if let Some(frames) = &clip
        && selected("stabilize_handheld_640x352")
    {
        run(c, "stabilize_handheld_640x352", frames, Default::default());
    }
    // The configuration of the ITF comparison with OpenCV (`StabilizeParams::itf`):
    // lock, black borders blended as OpenCV's warpAffine does, 8 features per strip.
    if let Some(frames) = &clip
        && selected("stabilize_handheld_itf_640x352")
    {
        run(
            c,
            "stabilize_handheld_itf_640x352",
            frames,
            StabilizeParams::itf(),
        );
    }
}

criterion_group!(benches_group, benches);
criterion_main!(benches_group);
