//! Recording throughput: 256x256 gray images plus 20 small JSON channels per cycle.
//!
//! `cargo run --release -p rcs-log --example record_bench -- [--seconds 3] [--compression zstd|lz4|none] [--rate-mb 350] [--threads 0] [--queue 16384]`
//!
//! Three runs, each printing one JSON line:
//! 1. `paced_1khz`: one image and 20 small messages every 1 ms;
//! 2. `paced_rate`: the same mix at the cycle rate that makes `--rate-mb` MB/s of input;
//! 3. `capacity`: the producer re-pushes what the full queue refused, so the figure is
//!    what the writer sustains.
//!
//! Input bytes are the image pixels plus the small messages' JSON; `encoded_mb_s` counts
//! the JSON the writer produced (base64 images), `file_mb_s` the compressed file.
//! `input_mb_per_writer_cpu_s` divides the input by the writer thread's CPU time: the
//! rate one free core sustains, the figure to trust on a shared, loaded machine.
//! `input_mb_per_recorder_cpu_s` divides it by the CPU time of every thread but the
//! producer (the writer plus zstd's workers with `--threads N`): the honest figure when
//! compression runs on worker threads. In `paced_rate` with drops, input counts the
//! dropped messages too.

use std::sync::Arc;
use std::time::{Duration, Instant};

use rcs_log::{
    ChannelId, ChannelKind, ChannelSpec, Compression, Payload, PixelFormat, PushOutcome, RawImage,
    Recorder, RecorderConfig,
};

const W: u32 = 256;
const H: u32 = 256;
const SMALL: usize = 20;

fn frames() -> Vec<Arc<[u8]>> {
    // A camera-like texture: smooth gradients plus sensor noise, moving each frame.
    let mut s = 0x1234_5678_9abc_def0u64;
    (0..16)
        .map(|i| {
            (0..W * H)
                .map(|k| {
                    s = s
                        .wrapping_mul(6364136223846793005)
                        .wrapping_add(1442695040888963407);
                    let (x, y) = (k % W, k / W);
                    let base = ((x + 2 * i) ^ (y / 2)) as u64 & 0xff;
                    (base / 2 + ((s >> 60) & 7) + 60) as u8
                })
                .collect::<Vec<u8>>()
                .into()
        })
        .collect()
}

struct Setup {
    img: ChannelId,
    small: Vec<ChannelId>,
}

fn config(comp: Compression, threads: u32, queue: usize) -> (RecorderConfig, Setup) {
    let mut cfg = RecorderConfig {
        compression: comp,
        compression_threads: threads,
        queue_capacity: queue,
        ..RecorderConfig::default()
    };
    let img = cfg.add_channel(
        ChannelSpec::new("/camera/image", ChannelKind::RawImage).produced_by("e-move", "camera"),
    );
    let small = (0..SMALL)
        .map(|k| {
            cfg.add_channel(
                ChannelSpec::new(
                    format!("/servo/axis{k}"),
                    ChannelKind::json("rcs.AxisState"),
                )
                .produced_by("servo", format!("axis{k}")),
            )
        })
        .collect();
    (cfg, Setup { img, small })
}

#[derive(serde::Serialize)]
struct Axis {
    pos_rad: f64,
    vel_rad_per_s: f64,
    cycle: u64,
}

/// CPU seconds (user + system) of the process or, with `thread`, of the calling thread
/// (Linux `/proc`; `None` elsewhere).
fn cpu_seconds(thread: bool) -> Option<f64> {
    let p = if thread {
        "/proc/thread-self/stat"
    } else {
        "/proc/self/stat"
    };
    let s = std::fs::read_to_string(p).ok()?;
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ticks: f64 = f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?;
    Some(ticks / 100.0)
}

/// Run for `secs` at `period` per cycle (None: capacity mode). Prints a JSON line.
fn run(
    name: &str,
    comp: Compression,
    threads: u32,
    queue: usize,
    period: Option<Duration>,
    secs: f64,
) {
    let frames = frames();
    let dir = std::env::temp_dir().join(format!("rcs_record_bench_{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let path = dir.join(format!("{name}.mcap"));
    let (cfg, s) = config(comp, threads, queue);
    let rec = Recorder::start(&path, cfg).expect("start");
    let p = rec.producer();
    let small_json = serde_json::to_vec(&Axis {
        pos_rad: 0.123456789,
        vel_rad_per_s: -1.5,
        cycle: 123456,
    })
    .expect("json")
    .len() as u64;
    let (proc0, main0) = (cpu_seconds(false), cpu_seconds(true));
    let t0 = Instant::now();
    let mut cycles = 0u64;
    let mut input = 0u64;
    let mut retries = 0u64;
    let dur = Duration::from_secs_f64(secs);
    while t0.elapsed() < dur {
        if let Some(per) = period {
            let due = per * cycles as u32;
            // Sleep or yield, never spin: the writer needs the core on a busy machine.
            loop {
                let now = t0.elapsed();
                if now >= due {
                    break;
                }
                if due - now > Duration::from_micros(300) {
                    std::thread::sleep(due - now - Duration::from_micros(200));
                } else {
                    std::thread::yield_now();
                }
            }
        }
        let t = t0.elapsed().as_nanos() as u64;
        let img = Payload::Image(RawImage {
            width: W,
            height: H,
            format: PixelFormat::Mono8,
            frame_id: "camera".into(),
            data: Arc::clone(&frames[cycles as usize % frames.len()]),
        });
        loop {
            let o = p.push(s.img, t, img.clone());
            if period.is_some() || o != PushOutcome::Dropped {
                break;
            }
            retries += 1;
            std::thread::yield_now();
        }
        for (k, &c) in s.small.iter().enumerate() {
            let v = Payload::Json(Arc::new(Axis {
                pos_rad: k as f64 * 0.1,
                vel_rad_per_s: -1.5,
                cycle: cycles,
            }));
            loop {
                let o = p.push(c, t, v.clone());
                if period.is_some() || o != PushOutcome::Dropped {
                    break;
                }
                retries += 1;
                std::thread::yield_now();
            }
        }
        input += u64::from(W * H) + SMALL as u64 * small_json;
        cycles += 1;
    }
    let pushed_s = t0.elapsed().as_secs_f64();
    let report = rec.finish().expect("finish");
    let total_s = t0.elapsed().as_secs_f64();
    // Everything but the producing (main) thread: the writer and zstd's workers.
    let recorder_cpu = match (proc0, main0, cpu_seconds(false), cpu_seconds(true)) {
        (Some(p0), Some(m0), Some(p1), Some(m1)) => Some((p1 - p0) - (m1 - m0)),
        _ => None,
    };
    // In capacity mode the refused pushes were retried, so count only paced drops.
    let drops = report.total_dropped() - if period.is_none() { retries } else { 0 };
    let mb = |b: u64, s: f64| b as f64 / 1e6 / s;
    println!(
        "{}",
        serde_json::json!({
            "run": name,
            "compression": format!("{comp:?}"),
            "zstd_threads": threads,
            "cycles": cycles,
            "cycle_hz": cycles as f64 / pushed_s,
            "input_mb_s": mb(input, total_s),
            "encoded_mb_s": mb(report.message_bytes, total_s),
            "file_mb_s": mb(report.file_bytes, total_s),
            "drops": drops,
            "finish_lag_s": total_s - pushed_s,
            "written": report.total_written(),
            "writer_cpu_s": report.writer_cpu_seconds,
            "input_mb_per_writer_cpu_s": report.writer_cpu_seconds.map(|c| mb(input, c)),
            "recorder_cpu_s": recorder_cpu,
            "input_mb_per_recorder_cpu_s": recorder_cpu.map(|c| mb(input, c)),
        })
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let get = |k: &str, d: &str| {
        args.iter()
            .position(|a| a == k)
            .and_then(|i| args.get(i + 1).cloned())
            .unwrap_or_else(|| d.to_string())
    };
    let secs: f64 = get("--seconds", "3").parse().expect("--seconds");
    let comp: Compression = get("--compression", "lz4").parse().expect("--compression");
    let rate_mb: f64 = get("--rate-mb", "350").parse().expect("--rate-mb");
    let threads: u32 = get("--threads", "0").parse().expect("--threads");
    let queue: usize = get("--queue", "16384").parse().expect("--queue");
    let per_cycle = f64::from(W * H) + SMALL as f64 * 55.0;
    let rate_period = Duration::from_secs_f64(per_cycle / (rate_mb * 1e6));
    run(
        "paced_1khz",
        comp,
        threads,
        queue,
        Some(Duration::from_millis(1)),
        secs,
    );
    run("paced_rate", comp, threads, queue, Some(rate_period), secs);
    run("capacity", comp, threads, queue, None, secs);
}
