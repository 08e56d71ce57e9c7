//! Independent-motion detection time per frame at 256x256 on a generated outdoor
//! sequence (single thread).
//!
//! `cargo bench -p rcs-vision --bench imo`

use criterion::{Criterion, criterion_group, criterion_main};
use rcs_vision::imo::{ImoDetections, ImoDetector, ImoParams};
use rcs_vision::outdoor::{OutdoorParams, OutdoorScene};
use std::hint::black_box;

fn thread_cpu_ns() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    s.split_whitespace().next()?.parse().ok()
}

fn bench_one(c: &mut Criterion, name: &str, params: ImoParams) {
    let scene = OutdoorScene::new(OutdoorParams {
        seed: 11,
        vehicles: 2,
        ..Default::default()
    })
    .unwrap();
    let frames: Vec<_> = (0..16).map(|k| scene.render(k).0).collect();
    let mut det = ImoDetector::new(params).unwrap();
    let mut out = ImoDetections::new();
    for f in &frames {
        det.process(&f.view(), &mut out).unwrap();
    }
    if thread_cpu_ns().is_some() {
        // The thread's CPU time may advance by scheduler ticks (4 ms here): rounds of
        // 4 passes over the frames, and the mean as well as the median.
        const PASSES: usize = 4;
        let mut per: Vec<f64> = (0..15)
            .map(|_| {
                let t0 = thread_cpu_ns().unwrap_or(0);
                for _ in 0..PASSES {
                    for f in &frames {
                        det.process(&f.view(), &mut out).unwrap();
                    }
                }
                (thread_cpu_ns().unwrap_or(0) - t0) as f64 / (PASSES * frames.len()) as f64
            })
            .collect();
        per.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let ms = per[7] / 1e6;
        let mean = per.iter().sum::<f64>() / per.len() as f64 / 1e6;
        println!(
            "{name}: cpu {ms:.4} ms/frame = {:.0} frames/s (median of 15 rounds of {} frames; mean {mean:.4} ms)",
            1e3 / ms,
            PASSES * frames.len()
        );
    }
    let mut k = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            k = (k + 1) % frames.len();
            det.process(&frames[k].view(), &mut out).unwrap();
            black_box(out.objects.len());
        })
    });
}

fn benches(c: &mut Criterion) {
    bench_one(
        c,
        "imo_256x256_with_rotation_estimate",
        ImoParams::default(),
    );
    bench_one(
        c,
        "imo_256x256_warm_fits_1_iteration",
        ImoParams {
            warm_iterations: 1,
            ..Default::default()
        },
    );
    bench_one(
        c,
        "imo_256x256_stabilized_input",
        ImoParams {
            compensate_rotation: false,
            ..Default::default()
        },
    );
}

criterion_group!(benches_group, benches);
criterion_main!(benches_group);
