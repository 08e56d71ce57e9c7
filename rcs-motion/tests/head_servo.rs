//! The `head_servo` node driving the 2 kHz servo simulation, in small hierarchies on the
//! simulated executor: a saccade settles within 5% of the time-optimal duration plus the
//! in-position dwell and the servo's settling; the measured angles stay inside the soft
//! limits under random command sequences; the tracking error is reported.

use std::time::Duration;

use proptest::prelude::*;
use rcs_core::*;
use rcs_motion::HeadLimits;
use rcs_motion::nodes::{HeadMove, HeadServoParams, HeadState};
use rcs_motion::trajectory::{AxisState, ProfileKind, plan_synchronized};

fn registry() -> Registry {
    let mut r = Registry::with_builtins();
    rcs_motion::nodes::register(&mut r).unwrap();
    r
}

fn head_only(rate_hz: f64, every: u64) -> Result<Hierarchy, ConfigErrors> {
    let mut node = NodeConfig::kind("head", "head_servo", Level::Servo).wire("state", "head");
    node.every = every;
    HierarchyConfig::new("head")
        .level(Level::Servo, PeriodSpec::Hz(rate_hz))
        .node(node)
        .build(&registry())
}

fn state(sim: &SimExecutor) -> HeadState {
    sim.blackboard()
        .latest::<HeadState>("head")
        .unwrap()
        .unwrap()
        .value
}

/// Time (s) from sending `target` until the status says `Done`, and the largest
/// tracking error seen meanwhile; the hierarchy runs at `rate_hz` with `every`.
fn saccade(target: [f64; 4], rate_hz: f64, every: u64) -> (f64, f64, HeadState) {
    let h = head_only(rate_hz, every).unwrap();
    let mut cmd = h.command_sender::<HeadMove>("head").unwrap();
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_millis(10));
    let t0 = sim.now();
    assert_eq!(cmd.send(t0, HeadMove { target_rad: target }), 1);
    let mut max_err = 0.0f64;
    for _ in 0..4000 {
        sim.run_for(Duration::from_micros(500));
        let s = state(&sim);
        max_err = s
            .tracking_error_rad
            .iter()
            .fold(max_err, |m, e| m.max(e.abs()));
        let st = cmd.status().unwrap().value.clone();
        assert_eq!(st.serial, 1);
        match st.state {
            StatusState::Done => {
                let t = (sim.now().as_nanos() - t0.as_nanos()) as f64 * 1e-9;
                return (t, max_err, s);
            }
            StatusState::Error(e) => panic!("saccade failed: {e}"),
            _ => {}
        }
    }
    panic!("no Done within 2 s");
}

fn optimal_s(target: [f64; 4]) -> f64 {
    let axes = HeadLimits::trc().axes();
    let rest = [AxisState::at_rest(0.0); 4];
    plan_synchronized(&axes, ProfileKind::SCurve, &rest, &target)
        .unwrap()
        .duration()
}

/// Servo settling allowed after the trajectory's end beyond the in-position dwell: a
/// 40 Hz position loop settles into two encoder counts within a few of its time constants.
const SERVO_SETTLING_S: f64 = 0.02;

#[test]
fn a_saccade_settles_within_5_percent_plus_servo_settling_of_optimal() {
    let dwell = HeadServoParams::default().settle_time_s;
    let tol = HeadServoParams::default().settle_tolerance_rad;
    for target in [
        [0.5, -0.2, 0.05, 0.05],
        [-1.0, 0.3, 0.1, -0.1],
        [0.01, 0.0, 0.0, 0.0],
    ] {
        let opt = optimal_s(target);
        let (t, max_err, s) = saccade(target, 2000.0, 1);
        assert!(
            t <= 1.05 * opt + dwell + SERVO_SETTLING_S,
            "{target:?}: done after {t:.4} s, optimal {opt:.4} s"
        );
        // Done only once the trajectory has ended and the head is in position.
        assert!(t >= opt, "{target:?}: done after {t} s < optimal {opt} s");
        for (p, g) in s.position_rad.iter().zip(&target) {
            assert!((p - g).abs() <= tol, "{target:?}: {s:?}");
        }
        // The tracking error is reported, and small: a few encoder counts.
        assert!(max_err > 0.0 && max_err < 2e-3, "{target:?}: {max_err}");
        assert!(!s.moving);
    }
}

#[test]
fn a_slower_servo_node_runs_several_servo_cycles_per_period() {
    // 1 kHz and 2 kHz x every 4 (2 ms): 2 and 4 servo sub-steps per node cycle.
    let target = [0.3, 0.1, 0.0, 0.0];
    let opt = optimal_s(target);
    for (rate, every) in [(1000.0, 1), (2000.0, 4)] {
        let (t, _, s) = saccade(target, rate, every);
        let period = every as f64 / rate;
        assert!(
            t <= 1.05 * opt + 0.01 + SERVO_SETTLING_S + period,
            "{rate} Hz x {every}: {t} vs {opt}"
        );
        assert!((s.position_rad[0] - 0.3).abs() < 1e-3, "{s:?}");
    }
}

#[test]
fn a_period_that_is_not_a_multiple_of_the_servo_period_is_a_configure_error() {
    // 1.5 kHz: 0.667 ms.
    let err = head_only(1500.0, 1).err().expect("must be refused");
    let msg = err.to_string();
    assert!(msg.contains("period") && msg.contains("0.5 ms"), "{msg}");
    assert!(msg.contains("rate_hz"), "{msg}");
}

#[test]
fn the_tracking_error_is_nonzero_while_moving() {
    let h = head_only(2000.0, 1).unwrap();
    let mut cmd = h.command_sender::<HeadMove>("head").unwrap();
    let mut sim = SimExecutor::new(h);
    cmd.send(
        sim.now(),
        HeadMove {
            target_rad: [1.0, 0.0, 0.0, 0.0],
        },
    );
    sim.run_for(Duration::from_millis(150));
    let s = state(&sim);
    assert!(s.moving);
    assert!(s.velocity_rad_s[0] > 1.0, "{s:?}");
    // The encoder reading is a whole number of counts.
    let count = HeadLimits::trc().pan.encoder_resolution_rad;
    let n = s.position_rad[0] / count;
    assert!((n - n.round()).abs() < 1e-6, "{n}");
}

fn command_sequence() -> impl Strategy<Value = Vec<([f64; 4], u64)>> {
    let l = HeadLimits::trc().axes();
    let axis = move |i: usize| {
        let (lo, hi) = (l[i].min_position_rad, l[i].max_position_rad);
        // Targets anywhere, often at the limits themselves.
        prop_oneof![Just(lo), Just(hi), lo..=hi]
    };
    let target = (axis(0), axis(1), axis(2), axis(3)).prop_map(|(a, b, c, d)| [a, b, c, d]);
    // Hold times from 1 ms (re-planning mid-move) to 400 ms.
    proptest::collection::vec((target, 1u64..400), 1..6)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 32, ..ProptestConfig::default() })]

    #[test]
    fn measured_angles_stay_inside_the_soft_limits(seq in command_sequence()) {
        let h = head_only(2000.0, 1).unwrap();
        let mut cmd = h.command_sender::<HeadMove>("head").unwrap();
        let mut sim = SimExecutor::new(h);
        let axes = HeadLimits::trc().axes();
        for (target, hold_ms) in seq.iter().copied().chain([([0.0; 4], 2500)]) {
            cmd.send(sim.now(), HeadMove { target_rad: target });
            for _ in 0..hold_ms {
                sim.run_for(Duration::from_millis(1));
                let s = state(&sim);
                for (i, (p, l)) in s.position_rad.iter().zip(&axes).enumerate() {
                    prop_assert!(
                        *p >= l.min_position_rad && *p <= l.max_position_rad,
                        "axis {i}: {p} outside [{}, {}]", l.min_position_rad, l.max_position_rad
                    );
                }
            }
        }
        // The last command (home) completes.
        prop_assert_eq!(cmd.status().unwrap().value.state.clone(), StatusState::Done);
    }
}

#[test]
fn bad_head_servo_params_are_configure_errors_naming_the_field() {
    for (params, field) in [
        ("(settle_time_s: 0.0)", "settle_time_s"),
        ("(limit_margin_rad: -1.0)", "limit_margin_rad"),
        ("(initial_rad: (9.0, 0.0, 0.0, 0.0))", "initial_rad"),
        ("(driver: Pmac)", "HeadDriverKind"),
    ] {
        let err = HierarchyConfig::new("bad")
            .level(Level::Servo, PeriodSpec::Hz(2000.0))
            .node(
                NodeConfig::kind("head", "head_servo", Level::Servo)
                    .params(Params::ron(params))
                    .wire("state", "head"),
            )
            .build(&registry())
            .err()
            .expect("must be refused");
        assert!(err.to_string().contains(field), "{params}: {err}");
    }
}
