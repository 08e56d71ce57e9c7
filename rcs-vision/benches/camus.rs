//! Camus flow speed at the sizes of the issue: 64x64 (the paper's), 316x252 (Yosemite),
//! 640x480. Single thread. `..._push` cases feed one new frame per field through
//! `Camus::push` (as the SP node does); the others hand all frames to `Camus::compute`. Run with `cargo bench -p rcs-vision --bench camus`.
//!
//! On a loaded machine set `RCS_BENCH_CPU=1` to time this thread's CPU time (Linux
//! `/proc/thread-self/schedstat`, scheduler-tick resolution: use long samples, e.g.
//! `-- --sample-size 10 --measurement-time 20`) instead of the wall clock.

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use rcs_vision::Flow;
use rcs_vision::camus::{Camus, CamusParams};
use rcs_vision::image::Image;
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture, add_noise};
use std::hint::black_box;
use std::time::{Duration, Instant};

/// This thread's CPU time in nanoseconds, when the system tells it.
fn thread_cpu_ns() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    text.split_whitespace().next()?.parse().ok()
}

/// Times `iters` runs of `f` by the wall clock, or by CPU time with `RCS_BENCH_CPU` set.
fn timed(iters: u64, mut f: impl FnMut()) -> Duration {
    let cpu = std::env::var_os("RCS_BENCH_CPU").is_some();
    let (t0, c0) = (Instant::now(), thread_cpu_ns().filter(|_| cpu));
    for _ in 0..iters {
        f();
    }
    match (c0, thread_cpu_ns()) {
        (Some(a), Some(b)) => Duration::from_nanos(b.saturating_sub(a)),
        _ => t0.elapsed(),
    }
}

fn frames(w: usize, h: usize, n: usize) -> Vec<Image<u8>> {
    let seq = SyntheticSequence::new(Texture::standard(7), Affine2::translation(0.4, 0.2), w, h);
    (0..n as i64).map(|k| seq.frame_u8(k)).collect()
}

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("camus");
    for &(w, h, depth) in &[(64, 64, 10), (316, 252, 10), (316, 252, 1), (640, 480, 10)] {
        let fr = frames(w, h, depth + 1);
        let params = CamusParams {
            temporal_depth: depth,
            ..CamusParams::default()
        };
        let mut camus = Camus::new(params).expect("valid parameters");
        let mut out = Flow::new(w, h);
        let past: Vec<_> = fr[..depth].iter().rev().map(|f| f.view()).collect();
        let current = fr[depth].view();
        group.throughput(Throughput::Elements(1));
        group.bench_function(format!("{w}x{h}_S{depth}_7x7_3x3"), |b| {
            b.iter_custom(|iters| {
                timed(iters, || {
                    camus
                        .compute(black_box(&current), black_box(&past), &mut out)
                        .expect("same-size frames");
                    black_box(&out);
                })
            })
        });
        if depth > 1 {
            // Streaming, as the SP node and `rcs flow` run it: one new frame per field.
            let stream = frames(w, h, 2 * (depth + 1));
            let mut camus = Camus::new(camus.params().clone()).expect("valid parameters");
            let mut next = 0;
            group.bench_function(format!("{w}x{h}_S{depth}_7x7_3x3_push"), |b| {
                b.iter_custom(|iters| {
                    timed(iters, || {
                        let f = &stream[next % stream.len()];
                        next += 1;
                        camus
                            .push(black_box(&f.view()), &mut out)
                            .expect("same-size frames");
                        black_box(&out);
                    })
                })
            });
        }
    }
    // Held-out data for the data-dependent branches: another texture and motion, with
    // sensor noise (grey-level sigma 6), so the winners change often along a row.
    let seq = SyntheticSequence::new(
        Texture::standard(3),
        Affine2::translation(-0.7, 0.45),
        316,
        252,
    );
    let noisy: Vec<Image<u8>> = (0..22)
        .map(|k| {
            let mut f = seq.frame(k);
            add_noise(&mut f, 6.0, k as u64);
            f.to_u8()
        })
        .collect();
    let mut camus = Camus::new(CamusParams::default()).expect("valid parameters");
    let mut out = Flow::new(0, 0);
    let mut next = 0;
    group.bench_function("316x252_S10_7x7_3x3_noisy_push", |b| {
        b.iter_custom(|iters| {
            timed(iters, || {
                let f = &noisy[next % noisy.len()];
                next += 1;
                camus
                    .push(black_box(&f.view()), &mut out)
                    .expect("same-size frames");
                black_box(&out);
            })
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
