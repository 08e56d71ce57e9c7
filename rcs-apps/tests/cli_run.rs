//! `rcs run` behaviour.

use std::path::Path;
use std::process::Command;

fn rcs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rcs"))
}

fn demo() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/demo.ron")
        .display()
        .to_string()
}

#[test]
fn sim_run_prints_one_json_object_with_level_stats() {
    let out = rcs()
        .args([
            "run",
            &demo(),
            "--sim",
            "--duration",
            "2s",
            "--seed",
            "3",
            "--json",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["sim_time_s"].as_f64(), Some(2.0));
    assert!(v["wall_time_s"].as_f64().unwrap() > 0.0);
    let levels = v["levels"].as_array().unwrap();
    assert_eq!(levels.len(), 4);
    assert_eq!(levels[0]["cycles"].as_u64(), Some(2000));
    assert_eq!(levels[3]["cycles"].as_u64(), Some(2));
    assert!(levels[0]["late_start_us"]["p99"].is_number());
}

#[test]
fn sim_runs_are_identical() {
    let run = || {
        let out = rcs()
            .args(["run", &demo(), "--sim", "--duration", "3s", "--json"])
            .output()
            .unwrap();
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        (v["entries"].clone(), v["nodes"].clone())
    };
    assert_eq!(run(), run());
}

#[test]
fn real_time_run_reports_wall_time() {
    let out = rcs()
        .args(["run", &demo(), "--duration", "300ms", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["mode"], "real_time");
    assert!(v["wall_time_s"].as_f64().unwrap() >= 0.29);
}

#[test]
fn broken_file_exits_non_zero_with_located_errors() {
    let bad = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../rcs-core/tests/bad_hierarchies/unknown_kind.ron");
    let out = rcs()
        .args(["run", bad.to_str().unwrap(), "--sim"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("unknown_kind.ron:8:30: error[unknown-kind]"),
        "{err}"
    );
}

#[test]
fn bad_duration_is_rejected() {
    let out = rcs()
        .args(["run", &demo(), "--duration", "10 parsecs"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("bad duration"));
}

fn indoor() -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples/indoor_avoidance.ron")
        .display()
        .to_string()
}

#[test]
fn record_writes_the_whole_indoor_hierarchy_and_is_byte_identical_in_simulation() {
    use rcs_log::{CheckStatus, ReadLimits, check, read_messages};
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    for (p, c) in [(&a, "zstd"), (&b, "zstd")] {
        let out = rcs()
            .args(["run", &indoor(), "--sim", "--duration", "2s", "--json"])
            .args(["--record", p.to_str().unwrap(), "--compression", c])
            .args(["--decimate", "plant_stats=every:10"])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        assert_eq!(v["record"]["dropped"], 0);
        assert!(v["record"]["written"].as_u64().unwrap() > 500);
    }
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&b).unwrap());
    assert_eq!(check(&a, ReadLimits::default()).status, CheckStatus::Clean);
    let log = read_messages(&a, ReadLimits::default()).unwrap();
    // The camera as a Foxglove raw image (10 Hz for 2 s), flow also as a colour picture.
    let cam = log.channel("/camera_frame").unwrap();
    assert_eq!(
        log.schema_of(cam.id).unwrap().name,
        "foxglove_msgs/msg/RawImage"
    );
    assert_eq!(log.messages_on("/camera_frame").count(), 20);
    assert!(log.channel("/flow/picture").is_some());
    assert!(log.messages_on("/command/base").count() > 10);
    assert!(log.messages_on("/status/plant").count() > 0);
    // Decimated: every 10th of the plant's 201 writes (one at start, one per cycle).
    assert_eq!(log.messages_on("/plant_stats").count(), 21);
    let run = log.metadata("rcs.run").unwrap();
    assert!(run["hierarchy"].contains("indoor_divergence"));
    assert_eq!(run["clock_mode"], "simulated");
    assert_eq!(run["seed"], "1");
    assert!(!run["library_version"].is_empty());
    let writers = log.metadata("rcs.entry_writers").unwrap();
    assert!(writers["/camera_frame"].contains(r#""node":"camera""#));
    assert!(writers["/flow"].contains(r#""level":"EMove""#));
    assert!(log.metadata("rcs.recorder.drops").is_some());
}

#[test]
fn record_works_with_the_real_time_executor() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("rt.mcap");
    let out = rcs()
        .args(["run", &demo(), "--duration", "300ms", "--json"])
        .args(["--record", p.to_str().unwrap(), "--compression", "lz4"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["mode"], "real_time");
    assert!(v["record"]["written"].as_u64().unwrap() > 0);
    let log = rcs_log::read_messages(&p, rcs_log::ReadLimits::default()).unwrap();
    assert_eq!(log.metadata("rcs.run").unwrap()["clock_mode"], "real_time");
    assert!(log.scan.is_clean());
}

#[test]
fn bad_record_options_are_named() {
    for (flag, value) in [("--decimate", "x=every:0"), ("--compression", "brotli")] {
        let out = rcs()
            .args(["run", &demo(), "--sim", "--duration", "10ms", "--record"])
            .arg(std::env::temp_dir().join("rcs_never.mcap"))
            .args([flag, value])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(flag.trim_start_matches('-')) || err.contains(value),
            "{err}"
        );
    }
}
