//! `rcs stabilize` behaviour.

use rcs_vision::stabilize::Similarity;
use rcs_vision::synthetic::{SplitMix64, Texture};
use std::path::{Path, PathBuf};
use std::process::Command;

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("rcs-cli-stab-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn write_frame(path: &Path, w: u32, h: u32, m: &Similarity, tex: &Texture) {
    let img = image::GrayImage::from_fn(w, h, |x, y| {
        let (u, v) = m.apply(x as f64, y as f64);
        image::Luma([tex.sample(u, v).clamp(0.0, 255.0) as u8])
    });
    img.save(path).unwrap();
}

fn shaken_folder(name: &str, n: usize) -> PathBuf {
    let dir = tmp(name);
    let tex = Texture::standard(5);
    let mut rng = SplitMix64::new(2);
    for k in 0..n {
        let m = Similarity::about(
            1.0,
            rng.uniform(-1.0, 1.0).to_radians(),
            rng.uniform(-5.0, 5.0),
            rng.uniform(-5.0, 5.0),
            64.0,
            48.0,
        );
        write_frame(&dir.join(format!("f{k:02}.png")), 128, 96, &m, &tex);
    }
    dir
}

fn rcs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rcs"))
}

#[test]
fn stabilizes_a_folder_and_reports_json() {
    let input = shaken_folder("ok", 6);
    let out = tmp("ok-out");
    let j = stabilize_json(&input, &out, &["--set", "smoothing=lock"]);
    assert_eq!(j["frames"], 6);
    assert_eq!(j["transforms"].as_array().unwrap().len(), 6);
    let (i, f) = (
        j["itf_psnr_in"].as_f64().unwrap(),
        j["itf_psnr_out"].as_f64().unwrap(),
    );
    assert!(f > i + 5.0, "itf {i} -> {f}");
    assert!(j["ms_per_frame"].as_f64().unwrap() > 0.0);
    assert!(out.join("f00.png").exists() && out.join("f05.png").exists());
    for d in [input, out] {
        let _ = std::fs::remove_dir_all(d);
    }
}

#[test]
fn the_itf_preset_locks_and_set_applies_on_top() {
    let input = shaken_folder("preset", 6);
    let out = tmp("preset-out");
    let run = |extra: &[&str]| stabilize_json(&input, &out, extra);
    let itf = |j: &serde_json::Value| j["itf_psnr_out"].as_f64().unwrap();
    let locked = run(&["--preset", "itf"]);
    assert_eq!(locked["preset"], "itf");
    let paper = run(&[]);
    assert_eq!(paper["preset"], "paper");
    // Pure shake: locking removes it, the low-pass only damps it.
    assert!(itf(&locked) > itf(&paper) + 3.0, "{locked} {paper}");
    let overridden = run(&["--preset", "itf", "--set", "smoothing=low_pass"]);
    assert!(
        itf(&overridden) < itf(&locked) - 3.0,
        "{overridden} {locked}"
    );
    fails_with(
        &[
            "stabilize",
            input.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--preset",
            "shiny",
        ],
        "preset",
    );
    for d in [input, out] {
        let _ = std::fs::remove_dir_all(d);
    }
}

/// `rcs stabilize INPUT --out OUT --json EXTRA...`, which must succeed: its JSON.
fn stabilize_json(input: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "stabilize",
        input.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--json",
    ];
    args.extend_from_slice(extra);
    let o = rcs().args(&args).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap()
}

fn fails_with(args: &[&str], needle: &str) {
    let o = rcs().args(args).output().unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains(needle), "expected {needle:?} in {err}");
}

#[test]
fn bad_input_is_a_clear_error() {
    let one = shaken_folder("one", 1);
    let out = tmp("bad-out");
    let o = out.to_str().unwrap();
    fails_with(
        &[
            "stabilize",
            one.join("f00.png").to_str().unwrap(),
            "--out",
            o,
        ],
        "at least 2 frames",
    );
    let empty = tmp("empty");
    fails_with(
        &["stabilize", empty.to_str().unwrap(), "--out", o],
        "no frames",
    );
    let mixed = shaken_folder("mixed", 2);
    write_frame(
        &mixed.join("f09.png"),
        100,
        96,
        &Similarity::IDENTITY,
        &Texture::standard(1),
    );
    fails_with(
        &["stabilize", mixed.to_str().unwrap(), "--out", o],
        "same size",
    );
    fails_with(
        &[
            "stabilize",
            mixed.to_str().unwrap(),
            "--out",
            o,
            "--set",
            "bogus=1",
        ],
        "bogus",
    );
    fails_with(
        &[
            "stabilize",
            mixed.to_str().unwrap(),
            "--out",
            o,
            "--set",
            "patch_radius=0",
        ],
        "patch_radius",
    );
    for d in [one, out, empty, mixed] {
        let _ = std::fs::remove_dir_all(d);
    }
}
