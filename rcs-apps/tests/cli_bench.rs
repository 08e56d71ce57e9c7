//! `rcs bench core --json` prints the keys the issue names.

use std::process::Command;

#[test]
fn bench_core_json_has_the_named_keys() {
    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(["bench", "core", "--json", "--quick"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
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
    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(["bench", "record", "--json", "--quick"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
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
}
