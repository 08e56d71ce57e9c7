//! Replay speed: record a simulated run (an external sensor at 100 Hz into a relay at
//! 20 Hz, a 1 kHz servo counter), then replay its sensor channel into a fresh hierarchy
//! while recording the outputs. Prints the simulated time over the wall time.
//!
//! `cargo run --release -p rcs-log --example replay_bench -- [--seconds 60]`

use std::time::Instant;

use rcs_core::*;
use rcs_log::observe::{Encoders, HierarchyRecorder, RecordOptions};
use rcs_log::replay::{Decoders, replay};
use rcs_log::{ReadLimits, RecorderConfig, WhenFull, read_messages};

fn hierarchy() -> Hierarchy {
    HierarchyConfig::new("replay-bench")
        .level(Level::Servo, PeriodSpec::Millis(1.0))
        .level(Level::Prim, PeriodSpec::Millis(50.0))
        .node(NodeConfig::kind("tick", "counter", Level::Servo).wire("out", "tick"))
        .node(
            NodeConfig::kind("relay", "relay_f64", Level::Prim)
                .wire("in", "sensor")
                .wire("out", "est"),
        )
        .external("sensor")
        .build(&Registry::with_builtins())
        .expect("hierarchy")
}

/// Starts recording `h` into `path`, waiting for room rather than dropping (the runs
/// are simulated).
fn record(h: &Hierarchy, path: &std::path::Path, enc: &Encoders) -> HierarchyRecorder {
    let config = RecorderConfig {
        when_full: WhenFull::Wait,
        ..RecorderConfig::default()
    };
    HierarchyRecorder::start(h, path, config, enc, &RecordOptions::default()).expect("record")
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let secs: u64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(60);
    let dir = std::env::temp_dir().join(format!("rcs_replay_bench_{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("tmp");
    let (a, b) = (dir.join("a.mcap"), dir.join("b.mcap"));
    let enc = Encoders::with_builtins();
    let h = hierarchy();
    let rec = record(&h, &a, &enc);
    let mut w = h.external_writer::<f64>("sensor").expect("writer");
    let mut sim = SimExecutor::new(h);
    let t_rec = Instant::now();
    for k in 1..=secs * 100 {
        let t = HierarchyTime(k * 10_000_000);
        sim.run_until(t);
        w.write(t, (k as f64 * 0.01).sin());
    }
    let rec_wall = t_rec.elapsed().as_secs_f64();
    rec.finish().expect("finish");
    let log = read_messages(&a, ReadLimits::default()).expect("read");

    let h = hierarchy();
    let rec = record(&h, &b, &enc);
    let mut sim = SimExecutor::new(h);
    let r = replay(&log, &mut sim, &[], &Decoders::with_builtins()).expect("replay");
    let out = rec.finish().expect("finish");
    println!(
        "{}",
        serde_json::json!({
            "sim_s": r.sim_time_ns as f64 * 1e-9,
            "replay_wall_s": r.wall_s,
            "replay_x_real_time": r.sim_time_ns as f64 * 1e-9 / r.wall_s,
            "messages_read": r.messages_read,
            "messages_produced": out.total_written(),
            "drops": out.total_dropped(),
            "recorded_run_x_real_time": secs as f64 / rec_wall,
        })
    );
    let _ = std::fs::remove_dir_all(&dir);
}
