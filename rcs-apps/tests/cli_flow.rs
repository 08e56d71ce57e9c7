//! Behaviour of `rcs flow`: a good run, and bad inputs that must fail cleanly.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use rcs_vision::flo::write_flo;
use rcs_vision::io::save_gray;
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rcs-cli-flow-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn rcs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_rcs"))
        .args(args)
        .output()
        .unwrap()
}

/// Writes `n` frames of a 0.5 px/frame translation and the true flow; returns their paths.
fn sequence(d: &Path, n: usize, w: usize, h: usize) -> (Vec<String>, String) {
    let seq = SyntheticSequence::new(Texture::standard(4), Affine2::translation(0.5, 0.0), w, h);
    let frames = (0..n)
        .map(|k| {
            let p = d.join(format!("frame{k:02}.png"));
            save_gray(&p, &seq.frame_u8(k as i64).view()).unwrap();
            p.display().to_string()
        })
        .collect();
    let gt = d.join("truth.flo");
    write_flo(&gt, &seq.flow()).unwrap();
    (frames, gt.display().to_string())
}

/// Runs `rcs ARGS`, checks it succeeded and parses its JSON output.
fn rcs_json(args: &[&str]) -> serde_json::Value {
    let out = rcs(args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

fn assert_clean_failure(out: &Output, needle: &str) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "should fail: {err}");
    assert!(!err.contains("panicked"), "panic: {err}");
    assert!(err.contains(needle), "stderr should name {needle:?}: {err}");
}

#[test]
fn camus_json_with_ground_truth_out_and_picture() {
    let d = dir("ok");
    let (frames, gt) = sequence(&d, 5, 48, 40);
    let outdir = dir("ok-out");
    let flo = outdir.join("est.flo").display().to_string();
    let png = outdir.join("est.png").display().to_string();
    let mut args = vec![
        "flow",
        "--method",
        "camus",
        "--set",
        "temporal_depth=4",
        "--gt",
        &gt,
        "--out",
        &flo,
        "--picture",
        &png,
        "--repeat",
        "3",
        "--json",
    ];
    args.extend(frames.iter().map(String::as_str));
    let v = rcs_json(&args);
    assert_eq!(v["method"], "camus");
    assert_eq!(v["width"], 48);
    assert_eq!(v["height"], 40);
    assert!(v["ms_per_frame"].as_f64().unwrap() >= 0.0);
    for key in ["aae_deg", "aae_std_deg", "epe", "density"] {
        assert!(v[key].is_number(), "missing {key}");
    }
    assert!(v["aae_deg"].as_f64().unwrap() < 10.0, "{v}");
    assert!(v["density"].as_f64().unwrap() > 0.8, "{v}");
    let est = rcs_vision::flo::read_flo(&flo).unwrap();
    assert_eq!(est.size(), (48, 40));
    assert!(std::fs::metadata(&png).unwrap().len() > 0);
    // A folder is a sequence too; without --json a human line is printed.
    let out = rcs(&["flow", "--set", "temporal_depth=4", d.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("camus flow of frame 3"));
}

#[test]
fn help_states_the_time_convention() {
    let out = rcs(&["flow", "--help"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("N+1-S ..= N+1") && text.contains("same sign"),
        "{text}"
    );
}

#[test]
fn mismatched_sizes_name_the_file() {
    let d = dir("size");
    let (mut frames, _) = sequence(&d, 3, 32, 32);
    let odd = d.join("odd.png");
    save_gray(&odd, &rcs_vision::Image::<u8>::new(31, 32).view()).unwrap();
    frames.push(odd.display().to_string());
    let mut args = vec!["flow", "--set", "temporal_depth=2"];
    args.extend(frames.iter().map(String::as_str));
    assert_clean_failure(&rcs(&args), "odd.png");
}

#[test]
fn unreadable_files_are_named() {
    let d = dir("read");
    let (frames, _) = sequence(&d, 2, 16, 16);
    let junk = d.join("junk.png");
    std::fs::write(&junk, b"not a png").unwrap();
    let out = rcs(&[
        "flow",
        "--set",
        "temporal_depth=1",
        &frames[0],
        junk.to_str().unwrap(),
    ]);
    assert_clean_failure(&out, "junk.png");
    let out = rcs(&["flow", &frames[0], "/nonexistent/missing.png"]);
    assert_clean_failure(&out, "missing.png");
}

#[test]
fn too_few_frames_for_the_depth() {
    let d = dir("few");
    let (frames, _) = sequence(&d, 3, 16, 16);
    let mut args = vec!["flow", "--method", "camus"];
    args.extend(frames.iter().map(String::as_str));
    assert_clean_failure(&rcs(&args), "temporal_depth");
    let out = rcs(&["flow", &frames[0]]);
    assert_clean_failure(&out, "at least 2 frames");
    let mut args = vec!["flow", "--set", "temporal_depth=1", "--reference", "2"];
    args.extend(frames.iter().map(String::as_str));
    assert_clean_failure(&rcs(&args), "--reference 2");
}

#[test]
fn ground_truth_of_the_wrong_size_or_format_is_named() {
    let d = dir("gt");
    let (frames, _) = sequence(&d, 2, 16, 16);
    let wrong = d.join("wrong.flo");
    write_flo(&wrong, &rcs_vision::Flow::new(8, 8)).unwrap();
    let mut args = vec![
        "flow",
        "--set",
        "temporal_depth=1",
        "--gt",
        wrong.to_str().unwrap(),
    ];
    args.extend(frames.iter().map(String::as_str));
    assert_clean_failure(&rcs(&args), "wrong.flo");
    let trunc = d.join("trunc.flo");
    std::fs::write(&trunc, &std::fs::read(&wrong).unwrap()[..40]).unwrap();
    let mut args = vec![
        "flow",
        "--set",
        "temporal_depth=1",
        "--gt",
        trunc.to_str().unwrap(),
    ];
    args.extend(frames.iter().map(String::as_str));
    assert_clean_failure(&rcs(&args), "trunc.flo");
}

#[test]
fn bad_parameters_are_named() {
    let d = dir("param");
    let (frames, _) = sequence(&d, 2, 16, 16);
    let out = rcs(&["flow", "--set", "bogus_key=3", &frames[0], &frames[1]]);
    assert_clean_failure(&out, "bogus_key");
    let out = rcs(&["flow", "--set", "patch_size=4", &frames[0], &frames[1]]);
    assert_clean_failure(&out, "patch_size");
    let out = rcs(&["flow", "--set", "novalue", &frames[0], &frames[1]]);
    assert_clean_failure(&out, "KEY=VALUE");
    let out = rcs(&["flow", "--method", "nosuch", &frames[0], &frames[1]]);
    assert_clean_failure(&out, "nosuch");
}

#[test]
fn liu_starts_from_a_named_preset() {
    let d = dir("preset");
    let (frames, gt) = sequence(&d, 5, 32, 32);
    let mut args = vec![
        "flow", "--method", "liu", "--preset", "fast", "--gt", &gt, "--json",
    ];
    args.extend(frames.iter().map(String::as_str));
    args.extend(["--reference", "2"]);
    let v = rcs_json(&args);
    assert_eq!(v["preset"], "fast");
    assert!(v["aae_deg"].as_f64().unwrap() < 5.0, "{v}");
    let out = rcs(&[
        "flow", "--method", "liu", "--preset", "shiny", &frames[0], &frames[1],
    ]);
    assert_clean_failure(&out, "shiny");
    let out = rcs(&["flow", "--preset", "fast", &frames[0], &frames[1]]);
    assert_clean_failure(&out, "no presets");
}
