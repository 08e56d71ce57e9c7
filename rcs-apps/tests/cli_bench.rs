//! `rcs bench core --json` and `rcs bench record --json` print the keys the issues name.

use std::process::Command;

/// Runs `rcs bench WHAT --json --quick EXTRA...`, checks it succeeded, and parses its
/// output.
fn bench_json_with(what: &str, extra: &[&str]) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(["bench", what, "--json", "--quick"])
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn bench_json(what: &str) -> serde_json::Value {
    bench_json_with(what, &[])
}

#[test]
fn bench_core_json_has_the_named_keys() {
    let v = bench_json("core");
    for k in [
        "blackboard_write_read_ns",
        "watch_baseline_ns",
        "sim_node_cycles_per_s",
    ] {
        assert!(v[k].as_f64().unwrap() > 0.0, "{k}");
    }
    for k in ["p50", "p99", "max"] {
        assert!(v["servo_1khz_jitter_us"][k].is_number(), "{k}");
    }
}

#[test]
fn bench_record_json_has_both_runs_and_the_ratio() {
    let v = bench_json("record");
    for run in [&v["alone"][0], &v["recording"][0]["servo"]] {
        for k in ["p50", "p99", "max"] {
            assert!(run["late_us"][k].is_number(), "{k}: {run}");
        }
        assert!(run["cycles"].as_u64().unwrap() > 0, "{run}");
    }
    let rec = &v["recording"][0];
    assert!(rec["written"].as_u64().unwrap() > 0, "{rec}");
    assert!(rec["dropped"].is_u64(), "{rec}");
    assert!(rec["image_mb_s"].as_f64().unwrap() > 0.0, "{rec}");
    assert!(v.get("late_p99_ratio_median").is_some());
    // both conditions' rounds pooled into one p99 each
    let pooled = &v["pooled"];
    assert!(pooled["alone_late_us"]["p99"].is_number(), "{pooled}");
    assert!(pooled["late_p99_ratio"].as_f64().unwrap() > 0.0, "{pooled}");
    // default phase: deadlines halfway between whole milliseconds
    assert_eq!(v["alone"][0]["deadline_phase_us"].as_f64(), Some(500.0));
}

#[test]
fn bench_cycle_phase_is_checked_and_applied() {
    let v = bench_json_with("core", &["--cycle-phase", "250"]);
    assert_eq!(v["servo_deadline_phase_us"].as_f64(), Some(250.0));
    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(["bench", "core", "--quick", "--cycle-phase", "2000"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--cycle-phase") && err.contains("2000"),
        "{err}"
    );
}

#[test]
fn bench_record_paired_splits_one_run_by_window() {
    let v = bench_json_with(
        "record",
        &["--paired", "--window-ms", "40", "--guard-ms", "10"],
    );
    let round = &v["per_round"][0];
    for k in ["recording_late_us", "paused_late_us"] {
        assert!(round[k]["cycles"].as_u64().unwrap() > 50, "{k}: {round}");
        assert!(round[k]["p99"].is_number(), "{k}: {round}");
    }
    // 0.3 s in 40 ms windows: the guards and the start-up are left out, not counted twice
    let total = round["servo"]["cycles"].as_u64().unwrap();
    let split = round["recording_late_us"]["cycles"].as_u64().unwrap()
        + round["paused_late_us"]["cycles"].as_u64().unwrap()
        + round["excluded_cycles"].as_u64().unwrap();
    assert_eq!(split, total, "{round}");
    assert!(round["pauses"].as_u64().unwrap() >= 2, "{round}");
    assert!(round["written"].as_u64().unwrap() > 0, "{round}");
    assert!(v["pooled"]["late_p99_ratio"].as_f64().unwrap() > 0.0, "{v}");

    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args([
            "bench",
            "record",
            "--quick",
            "--paired",
            "--window-ms",
            "50",
        ])
        .args(["--guard-ms", "50"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--guard-ms 50"), "{err}");
}
