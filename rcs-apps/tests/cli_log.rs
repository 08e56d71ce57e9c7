//! `rcs log info|check|recover|diff` behaviour.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Arc;

use rcs_log::{ChannelKind, ChannelSpec, Payload, Recorder, RecorderConfig, RunMetadata};

fn rcs(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(args)
        .output()
        .expect("run rcs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned() + &String::from_utf8_lossy(&out.stderr),
    )
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rcs_cli_log_{}_{name}", std::process::id()));
    std::fs::create_dir_all(&d).expect("tmp dir");
    d
}

fn record(path: &Path, n: u64, chunk: u64) {
    let mut cfg = RecorderConfig {
        chunk_size_bytes: chunk,
        run: RunMetadata {
            hierarchy: "(levels: [servo, prim])".into(),
            seed: Some(7),
            clock_mode: "simulated".into(),
            ..RunMetadata::default()
        },
        ..RecorderConfig::default()
    };
    let a = cfg.add_channel(
        ChannelSpec::new("/servo/pos", ChannelKind::json("rcs.Pos")).produced_by("servo", "pan"),
    );
    let rec = Recorder::start(path, cfg).expect("start");
    for i in 0..n {
        rec.push(
            a,
            i * 1_000_000,
            Payload::Json(Arc::new([i as f64, 0.5, -1.0])),
        );
    }
    rec.finish().expect("finish");
}

#[test]
fn info_check_recover_diff() {
    let d = tmpdir("all");
    let log = d.join("a.mcap");
    record(&log, 2000, 4096);
    let l = log.to_str().unwrap();

    let (code, out) = rcs(&["log", "info", l]);
    assert_eq!(code, 0, "{out}");
    assert!(
        out.contains("/servo/pos") && out.contains("2000 msgs"),
        "{out}"
    );
    assert!(out.contains("level=servo node=pan"), "{out}");
    assert!(out.contains("seed = 7"), "{out}");

    let (code, out) = rcs(&["log", "info", l, "--json"]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    assert_eq!(v["messages"], 2001); // + the recorder's stats message

    let (code, out) = rcs(&["log", "check", l]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("clean"), "{out}");

    // Damage: cut the file in the middle.
    let bytes = std::fs::read(&log).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let (code, out) = rcs(&["log", "check", cut.to_str().unwrap()]);
    assert_eq!(code, 1, "{out}");
    assert!(out.contains("damaged") && out.contains("at byte"), "{out}");

    let rec = d.join("rec.mcap");
    let (code, out) = rcs(&[
        "log",
        "recover",
        cut.to_str().unwrap(),
        rec.to_str().unwrap(),
        "--json",
    ]);
    assert_eq!(code, 0, "{out}");
    let v: serde_json::Value = serde_json::from_str(&out).expect("json");
    let n = v["messages"].as_u64().unwrap();
    assert!(n > 500 && n < 2000, "{n}");
    assert_eq!(rcs(&["log", "check", rec.to_str().unwrap()]).0, 0);

    // Unreadable.
    let junk = d.join("junk.mcap");
    std::fs::write(&junk, b"hello").unwrap();
    assert_eq!(rcs(&["log", "check", junk.to_str().unwrap()]).0, 2);
    assert_eq!(
        rcs(&["log", "check", d.join("missing.mcap").to_str().unwrap()]).0,
        2
    );

    // Diff: identical to a re-recording, different from the recovered prefix.
    let b = d.join("b.mcap");
    record(&b, 2000, 1 << 20);
    let (code, out) = rcs(&["log", "diff", l, b.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}");
    assert!(out.contains("identical"), "{out}");
    let (code, out) = rcs(&["log", "diff", l, rec.to_str().unwrap()]);
    assert_eq!(code, 1, "{out}");
    assert!(
        out.contains("/servo/pos") && out.contains("more messages"),
        "{out}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// A ROS 2 bag of 64x64 frames of a texture sliding right by one pixel per frame.
fn sliding_bag(path: &Path, n: u64) {
    let frames: Vec<(u64, u32, u32, Vec<u8>)> = (0..n)
        .map(|k| {
            let px = (0..64 * 64)
                .map(|i| {
                    let (x, y) = ((i % 64) as f64 - k as f64, (i / 64) as f64);
                    (128.0 + 60.0 * (0.5 * x).sin() * (0.3 * y + 0.2 * x).cos()) as u8
                })
                .collect();
            (1_000_000_000 + k * 33_000_000, 64, 64, px)
        })
        .collect();
    let refs: Vec<_> = frames
        .iter()
        .map(|(t, w, h, p)| (*t, *w, *h, p.as_slice()))
        .collect();
    rcs_log::ros::write_ros2_image_bag(path, "/camera/image", &refs).expect("bag");
}

#[test]
fn vision_commands_read_frames_from_an_mcap_topic() {
    let d = tmpdir("mcap_input");
    let bag = d.join("bag.mcap");
    sliding_bag(&bag, 12);
    let bag_s = bag.to_str().unwrap();
    let (code, out) = rcs(&[
        "flow",
        "--method",
        "camus",
        "--mcap",
        bag_s,
        "--topic",
        "/camera/image",
        "--json",
    ]);
    assert_eq!(code, 0, "{out}");
    let v: serde_json::Value = serde_json::from_str(out.trim()).expect("json");
    assert_eq!(
        (v["width"].as_u64(), v["height"].as_u64()),
        (Some(64), Some(64))
    );
    // Stabilized frames are written under frame_NNNNN.png names.
    let out_dir = d.join("stab");
    let (code, out) = rcs(&[
        "stabilize",
        "--mcap",
        bag_s,
        "--topic",
        "/camera/image",
        "--out",
        out_dir.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}");
    assert!(out_dir.join("frame_00000.png").exists());
    assert!(out_dir.join("frame_00011.png").exists());
    let (code, out) = rcs(&["imo", "--mcap", bag_s, "--topic", "/camera/image", "--json"]);
    assert_eq!(code, 0, "{out}");
    std::fs::remove_dir_all(&d).ok();
}

#[test]
fn mcap_input_errors_name_the_topic() {
    let d = tmpdir("mcap_errors");
    let bag = d.join("bag.mcap");
    sliding_bag(&bag, 3);
    let json = d.join("json.mcap");
    record(&json, 5, 1 << 20);
    // Absent topic: named, with the topics the log has.
    let (code, out) = rcs(&["flow", "--mcap", bag.to_str().unwrap(), "--topic", "/nope"]);
    assert_ne!(code, 0);
    assert!(
        out.contains("/nope") && out.contains("/camera/image"),
        "{out}"
    );
    // Not an image.
    let (code, out) = rcs(&[
        "flow",
        "--mcap",
        json.to_str().unwrap(),
        "--topic",
        "/servo/pos",
    ]);
    assert_ne!(code, 0);
    assert!(
        out.contains("/servo/pos") && out.contains("not a supported image"),
        "{out}"
    );
    // --mcap needs --topic; frames and --mcap exclude each other.
    let (code, _) = rcs(&["flow", "--mcap", bag.to_str().unwrap()]);
    assert_ne!(code, 0);
    let (code, _) = rcs(&[
        "flow",
        "a.png",
        "--mcap",
        bag.to_str().unwrap(),
        "--topic",
        "/t",
    ]);
    assert_ne!(code, 0);
    std::fs::remove_dir_all(&d).ok();
}
