//! `rcs replay` behaviour: replay of a simulated indoor run (camera -> flow) through the
//! log's own hierarchy and through a flow-only hierarchy, determinism, a ROS 2 bag as
//! the camera, errors.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn rcs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap_or(serde_json::Value::Null)
}

fn file(rel: &str) -> String {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join(rel)
        .display()
        .to_string()
}

fn flow_only() -> String {
    file("../examples/indoor_divergence_replay.ron")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn record_indoor(dir: &Path, secs: &str) -> PathBuf {
    let log = dir.join("indoor.mcap");
    let duration = format!("{secs}s");
    ok(&rcs(&[
        "run",
        &file("../examples/indoor_avoidance.ron"),
        "--sim",
        "--duration",
        &duration,
        "--record",
        s(&log),
        "--json",
    ]));
    log
}

#[test]
fn replaying_the_camera_through_a_flow_hierarchy_recomputes_the_flow_identically() {
    let dir = tempfile::tempdir().unwrap();
    let log = record_indoor(dir.path(), "3");
    let (b, c) = (dir.path().join("b.mcap"), dir.path().join("c.mcap"));
    for out in [&b, &c] {
        let v = ok(&rcs(&[
            "replay",
            s(&log),
            "--hierarchy",
            &flow_only(),
            "--record",
            s(out),
            "--max",
            "--json",
        ]));
        assert_eq!(v["messages_read"], 30, "{v}");
        assert_eq!(v["messages_fed"], 30);
        assert!(v["messages_produced"].as_u64().unwrap() > 10, "{v}");
        assert_eq!(v["fed"][0][0], "/camera_frame");
        assert!(v["sim_time_s"].as_f64().unwrap() >= 2.9);
        assert!(v["wall_time_s"].as_f64().unwrap() > 0.0);
    }
    assert_eq!(
        std::fs::read(&b).unwrap(),
        std::fs::read(&c).unwrap(),
        "two replays give byte-identical logs"
    );
    // The recomputed channels equal the recorded ones.
    let d = rcs(&[
        "log",
        "diff",
        s(&log),
        s(&b),
        "--only",
        "/flow",
        "--only",
        "/flow/picture",
        "--only",
        "/divergence",
    ]);
    assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stdout));
    // The replayed log describes the replay.
    let out = rcs_log::read_messages(&b, rcs_log::ReadLimits::default()).unwrap();
    assert_eq!(out.metadata("rcs.run").unwrap()["clock_mode"], "replay");
}

#[test]
fn replaying_with_the_stored_hierarchy_reproduces_the_log() {
    let dir = tempfile::tempdir().unwrap();
    let log = record_indoor(dir.path(), "2");
    let b = dir.path().join("b.mcap");
    let v = ok(&rcs(&["replay", s(&log), "--record", s(&b), "--json"]));
    assert_eq!(v["hierarchy"], "indoor_avoidance");
    assert_eq!(v["messages_fed"], 0);
    let d = rcs(&["log", "diff", s(&log), s(&b)]);
    assert!(d.status.success(), "{}", String::from_utf8_lossy(&d.stdout));
}

/// 64x64 frames of a texture sliding right by one pixel per frame.
fn frames(n: u64) -> Vec<(u64, u32, u32, Vec<u8>)> {
    let t0 = 1_700_000_000_000_000_000u64; // a ROS bag's Unix-time stamps
    (0..n)
        .map(|k| {
            let px = (0..64 * 64)
                .map(|i| {
                    let (x, y) = ((i % 64) as f64 - k as f64, (i / 64) as f64);
                    (128.0 + 60.0 * (0.5 * x).sin() * (0.3 * y + 0.2 * x).cos()) as u8
                })
                .collect();
            (t0 + k * 100_000_000, 64, 64, px)
        })
        .collect()
}

#[test]
fn a_ros2_bag_drives_the_flow_hierarchy_through_map() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag.mcap");
    let f = frames(30);
    let refs: Vec<_> = f
        .iter()
        .map(|(t, w, h, p)| (*t, *w, *h, p.as_slice()))
        .collect();
    rcs_log::ros::write_ros2_image_bag(&bag, "/camera/image", &refs).unwrap();
    let out = dir.path().join("out.mcap");
    let v = ok(&rcs(&[
        "replay",
        s(&bag),
        "--hierarchy",
        &flow_only(),
        "--map",
        "/camera/image=camera_frame",
        "--record",
        s(&out),
        "--json",
    ]));
    assert_eq!(v["messages_fed"], 30, "{v}");
    // Hierarchy time starts at the bag's first frame.
    assert!(v["sim_time_s"].as_f64().unwrap() < 4.0, "{v}");
    let log = rcs_log::read_messages(&out, rcs_log::ReadLimits::default()).unwrap();
    let flows: Vec<_> = log.messages_on("/flow").collect();
    assert!(flows.len() >= 5, "{}", flows.len());
    let last: serde_json::Value = serde_json::from_slice(&flows.last().unwrap().data).unwrap();
    let u: Vec<f64> = last["u"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    let mean = u.iter().sum::<f64>() / u.len() as f64;
    assert!(mean > 0.5, "rightward flow, mean u {mean}");
}

#[test]
fn replay_errors_name_what_is_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag.mcap");
    let f = frames(2);
    let refs: Vec<_> = f
        .iter()
        .map(|(t, w, h, p)| (*t, *w, *h, p.as_slice()))
        .collect();
    rcs_log::ros::write_ros2_image_bag(&bag, "/camera/image", &refs).unwrap();
    // A ROS bag stores no hierarchy.
    let out = rcs(&["replay", s(&bag)]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--hierarchy"));
    // An absent topic.
    let out = rcs(&[
        "replay",
        s(&bag),
        "--hierarchy",
        &flow_only(),
        "--map",
        "/nope=camera_frame",
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nope"));
    // A malformed map.
    let out = rcs(&["replay", s(&bag), "--map", "camera_frame"]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("TOPIC=ENTRY"));
}
