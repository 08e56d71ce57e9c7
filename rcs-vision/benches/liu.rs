//! Liu flow speed, single thread: fields per second at 64x64 with a 5-frame window (the
//! paper's real-time setting: one scale, no pyramid, and the defaults) and ms per field
//! at 316x252 (the default, coarse-to-fine setting, and one scale), plus Horn-Schunck and
//! Lucas-Kanade at 316x252.
//!
//! `cargo bench -p rcs-vision --bench liu`
//!
//! On a loaded machine wall-clock times swing with the load: `LIU_BENCH_CPU=1 cargo bench
//! -p rcs-vision --bench liu` first prints the thread's CPU time per field for each Liu
//! setting (from `/proc/thread-self/stat`, Linux), which counts only the time this thread
//! ran; compare it with a peer measured the same way (Python's `time.thread_time()`).
//! `LIU_SET=k=v,k=v` changes the parameters of those CPU-time figures, and
//! `LIU_BENCH_ONLY=TEXT` keeps the settings whose label contains TEXT, and
//! `LIU_BENCH_CALLS=N` times N calls per setting (e.g. 2, to count instructions under
//! `valgrind --tool=callgrind`, which does not depend on the load).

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

/// The paper's real-time setting: one scale, one pass.
fn paper() -> LiuParams {
    LiuParams {
        levels: 1,
        warps: 1,
        ..LiuParams::default()
    }
}

/// This thread's user + system CPU time, seconds (Linux; `None` elsewhere).
fn thread_cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the command name (which is in parentheses): utime is the 12th, stime
    // the 13th; both in clock ticks (100 per second on Linux).
    let rest = &stat[stat.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

fn cpu_report() {
    for (label, params, (w, h), calls) in [
        ("liu 64x64 5 frames, one scale", paper(), (64, 64), 4000),
        (
            "liu 64x64 5 frames, default",
            LiuParams::default(),
            (64, 64),
            1000,
        ),
        ("liu 316x252 5 frames, one scale", paper(), (316, 252), 100),
        (
            "liu 316x252 5 frames, default",
            LiuParams::default(),
            (316, 252),
            40,
        ),
        (
            "liu 64x64 5 frames, fast",
            LiuParams::fast(),
            (64, 64),
            1000,
        ),
        (
            "liu 316x252 5 frames, fast",
            LiuParams::fast(),
            (316, 252),
            40,
        ),
    ] {
        // LIU_BENCH_ONLY=text: only the settings whose label contains it.
        if !label.contains(std::env::var("LIU_BENCH_ONLY").unwrap_or_default().as_str()) {
            continue;
        }
        let calls = std::env::var("LIU_BENCH_CALLS")
            .ok()
            .and_then(|s| s.parse().ok())
            .unwrap_or(calls);
        let mut params = params;
        // LIU_SET=k=v,k=v changes every setting (to see what a stage costs).
        for kv in std::env::var("LIU_SET").unwrap_or_default().split(',') {
            if let Some((k, v)) = kv.split_once('=') {
                params.set(k, v).unwrap();
            }
        }
        let f = frames(w, h);
        let views: Vec<_> = f.iter().map(|f| f.view()).collect();
        let mut flow = Flow::new(w, h);
        let Ok(mut liu) = Liu::new(params) else {
            continue;
        };
        let _ = liu.compute_into(&views, 2, &mut flow);
        liu.reset_stage_times();
        let (Some(t0), w0) = (thread_cpu_seconds(), std::time::Instant::now()) else {
            return;
        };
        for _ in 0..calls {
            let _ = liu.compute_into(&views, 2, &mut flow);
        }
        let Some(t1) = thread_cpu_seconds() else {
            return;
        };
        let cpu = (t1 - t0) / calls as f64;
        let wall = w0.elapsed().as_secs_f64() / calls as f64;
        println!(
            "{label}: {:.1} us CPU per field ({:.0} fields/s), {:.1} us wall",
            cpu * 1e6,
            1.0 / cpu,
            wall * 1e6
        );
        // Each stage's share of the wall time (the load inflates all of them alike).
        let s = liu.stage_times();
        let total = s.pyramid + s.warp + s.hermite + s.fit + s.fill + s.other;
        let pct = |x: f64| 100.0 * x / total;
        println!(
            "  stages (% of wall): pyramid {:.1}, warp {:.1}, hermite {:.1}, fit {:.1} \
             (products {:.1}, moments {:.1}, solve {:.1}), fill {:.1}, other {:.1}",
            pct(s.pyramid),
            pct(s.warp),
            pct(s.hermite),
            pct(s.fit),
            pct(s.products),
            pct(s.moments),
            pct(s.fit - s.products - s.moments),
            pct(s.fill),
            pct(s.other)
        );
    }
}

fn bench(c: &mut Criterion) {
    if std::env::var_os("LIU_BENCH_CPU").is_some() {
        cpu_report();
    }
    let small = frames(64, 64);
    let sv: Vec<_> = small.iter().map(|f| f.view()).collect();
    let mut flow = Flow::new(64, 64);
    let mut liu = Liu::new(paper()).unwrap();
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
    let mut liu = Liu::new(paper()).unwrap();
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
