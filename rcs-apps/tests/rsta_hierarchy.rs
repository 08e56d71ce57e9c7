//! The RSTA hierarchy (`examples/rsta_on_the_move.ron`) on the simulated executor, on a
//! short seeded scenario with small frames: it acquires its target, its summary is
//! deterministic, and the head never leaves its limits.

use rcs_apps::rsta::output::{RstaEntries, RstaRecorder, RstaSummary};
use rcs_core::{Registry, SimExecutor, load_str};
use rcs_motion::nodes::HeadState;

const FILE: &str = include_str!("../../examples/rsta_on_the_move.ron");

/// The example (160x120 frames, seed 1) with one vehicle. (At 128x96 the detector,
/// which works at half resolution, finds too few pixels on the vehicle to confirm it.)
fn small() -> String {
    let text = FILE.replace("vehicles: 2,", "vehicles: 1,");
    assert_ne!(text, FILE);
    text
}

fn registry() -> Registry {
    let mut r = Registry::with_builtins();
    rcs_motion::nodes::register(&mut r).unwrap();
    rcs_apps::rsta::nodes::register_with(
        &mut r,
        rcs_apps::rsta::nodes::RstaOverrides { seed: Some(1) },
    )
    .unwrap();
    r
}

/// Runs `seconds`, checking the head against the file's limits at every servo cycle.
fn run(seconds: u64) -> (RstaSummary, f64) {
    let r = registry();
    let h = load_str(&small(), Some("rsta_on_the_move.ron"), &r).unwrap();
    let mut sim = SimExecutor::new(h);
    let mut rec = RstaRecorder::detect(sim.blackboard(), RstaEntries::default()).unwrap();
    let mut head = sim.blackboard().reader::<HeadState>("head_state").unwrap();
    // The limits written in the file: pan +-30 deg, tilt +-20 deg (to 4 decimals); one encoder
    // count of slack (positions are quantized).
    let count = std::f64::consts::PI / (180.0 * 60.0);
    let (pan_max, tilt_max) = (30f64.to_radians() + 1e-5, 20f64.to_radians() + 1e-5);
    let mut max_pan: f64 = 0.0;
    let steps = seconds * 2000;
    for k in 0..steps {
        sim.step();
        if let Some(s) = head.read_changed() {
            let [pan, tilt, ..] = s.value.position_rad;
            assert!(pan.abs() <= pan_max + count, "pan {pan} at step {k}");
            assert!(tilt.abs() <= tilt_max + count, "tilt {tilt} at step {k}");
            max_pan = max_pan.max(pan.abs());
        }
        if k % 500 == 499 {
            rec.sample(sim.blackboard());
        }
    }
    (
        rec.summary(sim.blackboard(), sim.now().as_secs_f64()),
        max_pan,
    )
}

#[test]
fn a_short_scenario_acquires_its_target_within_limits_deterministically() {
    let t = std::time::Instant::now();
    let (a, max_pan) = run(5);
    eprintln!("{a:?} in {:?}, max |pan| {max_pan}", t.elapsed());
    assert!((a.sim_time_s - 5.0).abs() < 1e-6, "{a:?}");
    assert_eq!(a.figures.targets, 1, "{a:?}");
    assert_eq!(a.figures.acquired, 1, "{a:?}");
    assert!(a.figures.time_to_acquire_s[0] < 2.0, "{a:?}");
    // Pursuit started (with the new independent-motion detector the track is lost and
    // given up after about 0.75 s here; holding it is the open part of issue 9).
    assert!(a.figures.tracking_s > 0.5, "{a:?}");
    assert_eq!(a.figures.false_tracks, 0, "{a:?}");
    assert_eq!(a.frames, 100, "{a:?}");
    // The head moved (scanned and pursued).
    assert!(max_pan > 0.2, "{max_pan}");
    let (b, _) = run(5);
    assert_eq!(a, b);
}
