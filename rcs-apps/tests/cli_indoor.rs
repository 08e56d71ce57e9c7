//! `rcs run examples/indoor_avoidance.ron --sim`: `--json` keys, `--out` files,
//! `--world`, and identical `summary.json` for the same seed.

use std::process::Command;

fn rcs() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_rcs"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

fn run(out: &std::path::Path, duration: &str, extra: &[&str]) -> serde_json::Value {
    let o = rcs()
        .args(["run", "examples/indoor_avoidance.ron", "--sim", "--json"])
        .args(["--duration", duration, "--out"])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let stdout = String::from_utf8(o.stdout).unwrap();
    assert_eq!(stdout.lines().count(), 1, "one JSON object only: {stdout}");
    serde_json::from_str(&stdout).unwrap()
}

#[test]
fn json_keys_out_files_and_determinism() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let j = run(&a, "20s", &["--seed", "3"]);
    for k in [
        "sim_time_s",
        "wall_time_s",
        "collisions",
        "distance_m",
        "forward_distance_m",
        "backward_distance_m",
        "min_clearance_m",
        "mean_speed_m_s",
        "levels",
    ] {
        assert!(j.get(k).is_some(), "missing {k} in {j}");
    }
    assert!((j["sim_time_s"].as_f64().unwrap() - 20.0).abs() < 1e-6);
    assert!(j["distance_m"].as_f64().unwrap() > 0.5, "{j}");
    assert_eq!(j["levels"].as_array().unwrap().len(), 3);
    for f in ["path.png", "hazard.png", "summary.json"] {
        let m = std::fs::metadata(a.join(f)).unwrap();
        assert!(m.len() > 100, "{f}");
    }
    run(&b, "20s", &["--seed", "3"]);
    let sa = std::fs::read_to_string(a.join("summary.json")).unwrap();
    let sb = std::fs::read_to_string(b.join("summary.json")).unwrap();
    assert_eq!(sa, sb);
    // summary.json tells forward from backward distance; together they are the total.
    let s: serde_json::Value = serde_json::from_str(&sa).unwrap();
    let (f, b, d) = (
        s["forward_distance_m"].as_f64().unwrap(),
        s["backward_distance_m"].as_f64().unwrap(),
        s["distance_m"].as_f64().unwrap(),
    );
    assert!(f > 0.0 && b >= 0.0 && (f + b - d).abs() < 1e-9, "{s}");
}

#[test]
fn world_override_and_bad_world() {
    let dir = tempfile::tempdir().unwrap();
    let g = run(&dir.path().join("g"), "3s", &[]);
    let r = run(&dir.path().join("r"), "3s", &["--world", "random"]);
    assert!(g["distance_m"].is_f64() && r["distance_m"].is_f64());
    let pg = std::fs::read(dir.path().join("g/path.png")).unwrap();
    let pr = std::fs::read(dir.path().join("r/path.png")).unwrap();
    assert_ne!(pg, pr, "a random room is drawn, not the gauntlet");
    let o = rcs()
        .args([
            "run",
            "examples/indoor_avoidance.ron",
            "--sim",
            "--world",
            "maze",
        ])
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("maze"));
}

#[test]
fn no_progress_output_when_not_a_terminal() {
    let o = rcs()
        .args([
            "run",
            "examples/indoor_avoidance.ron",
            "--sim",
            "--duration",
            "2s",
        ])
        .output()
        .unwrap();
    assert!(o.status.success());
    let out = String::from_utf8(o.stdout).unwrap();
    assert!(out.starts_with("indoor_avoidance (sim)"), "{out}");
    assert!(
        o.stderr.is_empty(),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
}
