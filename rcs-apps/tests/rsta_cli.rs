//! `rcs run examples/rsta_on_the_move.ron --sim`: the RSTA figures in `--json`, the
//! files of `--out`, and the same summary twice.

use std::process::Command;

fn run(dir: &std::path::Path) -> serde_json::Value {
    let out = Command::new(env!("CARGO_BIN_EXE_rcs"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .args([
            "run",
            "examples/rsta_on_the_move.ron",
            "--sim",
            "--seed",
            "2",
            "--duration",
            "3s",
            "--json",
            "--out",
        ])
        .arg(dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn json_keys_out_files_and_determinism() {
    let a = tempfile::tempdir().unwrap();
    let b = tempfile::tempdir().unwrap();
    let j = run(a.path());
    for key in [
        "targets",
        "acquired",
        "time_to_acquire_s",
        "centered_fraction",
        "false_tracks",
        "sim_time_s",
        "wall_time_s",
    ] {
        assert!(j.get(key).is_some(), "no `{key}` in {j}");
    }
    assert!((j["sim_time_s"].as_f64().unwrap() - 3.0).abs() < 1e-6);
    assert!(j["targets"].as_u64().unwrap() >= 1, "{j}");
    for f in ["summary.json", "frame.png", "head.png"] {
        let p = a.path().join(f);
        assert!(
            std::fs::metadata(&p).is_ok_and(|m| m.len() > 100),
            "{}",
            p.display()
        );
    }
    run(b.path());
    let sa = std::fs::read_to_string(a.path().join("summary.json")).unwrap();
    let sb = std::fs::read_to_string(b.path().join("summary.json")).unwrap();
    assert_eq!(sa, sb);
    assert!(!sa.contains("wall_time"));
}
