//! Behaviour tests of the motion BG nodes in small hierarchies on the simulated executor.

use std::time::Duration;

use rcs_core::*;
use rcs_motion::nodes::{BaseCommand, BaseState, GazeCommand, HeadMove, HeadState};

fn registry() -> Registry {
    let mut r = Registry::with_builtins();
    rcs_motion::nodes::register(&mut r).unwrap();
    r
}

fn levels() -> HierarchyConfig {
    HierarchyConfig::new("motion")
        .level(Level::Servo, PeriodSpec::Hz(2000.0))
        .level(Level::Prim, PeriodSpec::Hz(20.0))
}

fn base_hierarchy(params: &str) -> Hierarchy {
    levels()
        .node(
            NodeConfig::kind("base", "base", Level::Prim)
                .params(Params::ron(params))
                .wire("state", "base_state"),
        )
        .build(&registry())
        .unwrap()
}

fn base_state(sim: &SimExecutor) -> BaseState {
    sim.blackboard()
        .latest::<BaseState>("base_state")
        .unwrap()
        .unwrap()
        .value
}

#[test]
fn base_reaches_the_commanded_speed_and_reports_done_with_the_serial() {
    let h = base_hierarchy("(command_period_s: 0.0, watchdog_s: 10.0)");
    let mut cmd = h.command_sender::<BaseCommand>("base").unwrap();
    let mut sim = SimExecutor::new(h);
    assert_eq!(
        cmd.send(
            sim.now(),
            BaseCommand {
                v_m_s: 0.2,
                omega_rad_s: 0.0
            }
        ),
        1
    );
    // 0.2 m/s at 0.5 m/s^2 takes 0.4 s: executing after 0.2 s, done after 0.6 s.
    sim.run_for(Duration::from_millis(200));
    let st = cmd.status().unwrap().value.clone();
    assert_eq!((st.serial, st.state), (1, StatusState::Executing));
    sim.run_for(Duration::from_millis(400));
    let st = cmd.status().unwrap().value.clone();
    assert_eq!((st.serial, st.state), (1, StatusState::Done));
    let s = base_state(&sim);
    assert_eq!(s.v_m_s, 0.2);
    sim.run_for(Duration::from_secs(1));
    let s2 = base_state(&sim);
    assert!((s2.x_m - s.x_m - 0.2).abs() < 1e-9, "{s:?} {s2:?}");
    assert!(s2.y_m.abs() < 1e-12);
    // A second command: its serial is echoed.
    assert_eq!(
        cmd.send(
            sim.now(),
            BaseCommand {
                v_m_s: 0.2,
                omega_rad_s: 0.5
            }
        ),
        2
    );
    sim.run_for(Duration::from_millis(50));
    assert_eq!(cmd.status().unwrap().value.serial, 2);
}

#[test]
fn base_stops_on_watchdog_when_commands_stop() {
    let h = base_hierarchy("(watchdog_s: 1.0)");
    let mut cmd = h.command_sender::<BaseCommand>("base").unwrap();
    let mut sim = SimExecutor::new(h);
    let go = BaseCommand {
        v_m_s: 0.3,
        omega_rad_s: 0.1,
    };
    // Commands keep coming for 2 s: the base runs.
    for _ in 0..10 {
        cmd.send(sim.now(), go);
        sim.run_for(Duration::from_millis(200));
    }
    let s = base_state(&sim);
    assert!(!s.watchdog && (s.v_m_s - 0.3).abs() < 1e-12, "{s:?}");
    // They stop: after the watchdog and the braking, the base stands still.
    sim.run_for(Duration::from_millis(2500));
    let s = base_state(&sim);
    assert!(s.watchdog, "{s:?}");
    assert_eq!((s.v_m_s, s.omega_rad_s), (0.0, 0.0));
    let st = cmd.status().unwrap().value.clone();
    assert_eq!(st.serial, 10);
    assert!(matches!(st.state, StatusState::Error(ref e) if e.contains("watchdog")));
    // A new command clears it.
    cmd.send(sim.now(), go);
    sim.run_for(Duration::from_millis(500));
    let s = base_state(&sim);
    assert!(!s.watchdog && s.v_m_s > 0.0, "{s:?}");
}

#[test]
fn base_reads_only_the_newest_command_at_its_own_rate() {
    let h = base_hierarchy("(command_period_s: 0.5, watchdog_s: 10.0)");
    let mut cmd = h.command_sender::<BaseCommand>("base").unwrap();
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_millis(100));
    // Three commands before the next read at 0.5 s: only the last is seen.
    for v in [0.1, 0.2, 0.3] {
        cmd.send(
            sim.now(),
            BaseCommand {
                v_m_s: v,
                omega_rad_s: 0.0,
            },
        );
        sim.run_for(Duration::from_millis(50));
    }
    assert_eq!(cmd.overwritten(), 2);
    assert!(cmd.status().is_none(), "not read before 0.5 s");
    sim.run_for(Duration::from_secs(2));
    assert_eq!(cmd.status().unwrap().value.serial, 3);
    assert!((base_state(&sim).v_m_s - 0.3).abs() < 1e-12);
}

fn gaze_hierarchy() -> Hierarchy {
    levels()
        .node(NodeConfig::kind("gaze", "gaze", Level::Prim).wire("head_state", "head"))
        .node(NodeConfig::kind("head", "head_servo", Level::Servo).wire("state", "head"))
        .link("gaze", "head", "head")
        .build(&registry())
        .unwrap()
}

fn head(sim: &SimExecutor) -> HeadState {
    sim.blackboard()
        .latest::<HeadState>("head")
        .unwrap()
        .unwrap()
        .value
}

#[test]
fn gaze_saccade_completes() {
    let h = gaze_hierarchy();
    let mut cmd = h.command_sender::<GazeCommand>("gaze").unwrap();
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_millis(100));
    cmd.send(
        sim.now(),
        GazeCommand::Saccade {
            pan_rad: 0.5,
            tilt_rad: -0.2,
        },
    );
    sim.run_for(Duration::from_millis(100));
    let st = cmd.status().unwrap().value.clone();
    assert_eq!((st.serial, st.state), (1, StatusState::Executing));
    assert!(head(&sim).moving);
    sim.run_for(Duration::from_secs(2));
    let st = cmd.status().unwrap().value.clone();
    assert_eq!((st.serial, st.state), (1, StatusState::Done));
    let hs = head(&sim);
    assert!(!hs.moving);
    assert!((hs.position_rad[0] - 0.5).abs() < 5e-4, "{hs:?}");
    assert!((hs.position_rad[1] + 0.2).abs() < 5e-4, "{hs:?}");
    // The controller's velocity estimate from a 1 arc-minute encoder dithers by a
    // fraction of a rad/s at rest; the position is what is settled.
    assert!(hs.velocity_rad_s[0].abs() < 1.0, "{hs:?}");
}

#[test]
fn gaze_pursuit_moves_at_the_rate() {
    let h = gaze_hierarchy();
    let mut cmd = h.command_sender::<GazeCommand>("gaze").unwrap();
    let mut sim = SimExecutor::new(h);
    cmd.send(
        sim.now(),
        GazeCommand::Pursuit {
            pan_rate_rad_s: 0.2,
            tilt_rate_rad_s: 0.0,
        },
    );
    sim.run_for(Duration::from_secs(2));
    let a = head(&sim).position_rad[0];
    sim.run_for(Duration::from_secs(1));
    let b = head(&sim).position_rad[0];
    assert!(((b - a) - 0.2).abs() < 0.02, "{a} {b}");
    assert_eq!(cmd.status().unwrap().value.state, StatusState::Executing);
}

#[test]
fn gaze_stabilize_counters_the_base_rotation() {
    let h = levels()
        .node(
            NodeConfig::kind("gaze", "gaze", Level::Prim)
                .params(Params::ron("(use_base: true)"))
                .wire("head_state", "head")
                .wire("base", "base_state"),
        )
        .node(NodeConfig::kind("head", "head_servo", Level::Servo).wire("state", "head"))
        .node(
            NodeConfig::kind("base", "base", Level::Prim)
                .params(Params::ron("(watchdog_s: 100.0)"))
                .wire("state", "base_state"),
        )
        .link("gaze", "head", "head")
        .build(&registry())
        .unwrap();
    let mut gaze = h.command_sender::<GazeCommand>("gaze").unwrap();
    let mut base = h.command_sender::<BaseCommand>("base").unwrap();
    let mut sim = SimExecutor::new(h);
    gaze.send(sim.now(), GazeCommand::Stabilize { heading_rad: 0.0 });
    base.send(
        sim.now(),
        BaseCommand {
            v_m_s: 0.0,
            omega_rad_s: 0.3,
        },
    );
    sim.run_for(Duration::from_secs(3));
    let yaw = sim
        .blackboard()
        .latest::<BaseState>("base_state")
        .unwrap()
        .unwrap()
        .value
        .theta_rad;
    let pan = head(&sim).position_rad[0];
    assert!(yaw > 0.5, "{yaw}");
    // The pan lags the base by a prim cycle and the head's move time.
    assert!((pan + yaw).abs() < 0.05, "pan {pan} yaw {yaw}");
}

#[test]
fn head_servo_refuses_a_target_beyond_the_limits() {
    let h = levels()
        .node(NodeConfig::kind("head", "head_servo", Level::Servo).wire("state", "head"))
        .build(&registry())
        .unwrap();
    let mut cmd = h.command_sender::<HeadMove>("head").unwrap();
    let mut sim = SimExecutor::new(h);
    cmd.send(
        sim.now(),
        HeadMove {
            target_rad: [10.0, 0.0, 0.0, 0.0],
        },
    );
    sim.run_for(Duration::from_millis(10));
    let st = cmd.status().unwrap().value.clone();
    assert_eq!(st.serial, 1);
    assert!(matches!(st.state, StatusState::Error(_)), "{st:?}");
    assert_eq!(head(&sim).position_rad, [0.0; 4]);
}

fn trace() -> Vec<(u64, [f64; 4], f64, f64)> {
    let h = gaze_hierarchy();
    let mut cmd = h.command_sender::<GazeCommand>("gaze").unwrap();
    let mut sim = SimExecutor::new(h);
    let mut out = Vec::new();
    for k in 0..6 {
        cmd.send(
            sim.now(),
            GazeCommand::Saccade {
                pan_rad: 0.3 * f64::from(k % 3) - 0.3,
                tilt_rad: 0.1 * f64::from(k),
            },
        );
        sim.run_for(Duration::from_millis(170));
        let s = sim
            .blackboard()
            .latest::<HeadState>("head")
            .unwrap()
            .unwrap();
        out.push((
            s.seq,
            s.value.position_rad,
            s.value.velocity_rad_s[0],
            s.value.velocity_rad_s[1],
        ));
    }
    out
}

#[test]
fn runs_are_deterministic() {
    assert_eq!(trace(), trace());
}

#[test]
fn bad_params_are_reported() {
    let err = levels()
        .node(
            NodeConfig::kind("base", "base", Level::Prim).params(Params::ron("(watchdog_s: -1.0)")),
        )
        .build(&registry())
        .err()
        .expect("a negative watchdog is an error");
    assert!(err.to_string().contains("watchdog_s"), "{err}");
}

#[test]
fn a_hierarchy_file_builds_from_these_kinds() {
    let text = r#"
Hierarchy(
    name: "head_and_base",
    levels: [(level: Servo, rate_hz: 2000), (level: Prim, rate_hz: 20)],
    nodes: [
        (name: "gaze", kind: "gaze", level: Prim, role: BG,
         params: (use_base: true), wires: {"head_state": "head", "base": "odometry"}),
        (name: "head", kind: "head_servo", level: Servo, role: BG,
         params: (profile: Trapezoidal), wires: {"state": "head"}),
        (name: "base", kind: "base", level: Prim, role: BG,
         params: (max_speed_m_s: 0.2, command_period_s: 0.333), wires: {"state": "odometry"}),
    ],
    links: [(from: "gaze.head", to: "head")],
)"#;
    let h = rcs_core::load_str(text, None, &registry()).unwrap();
    let mut gaze = h.command_sender::<GazeCommand>("gaze").unwrap();
    let mut sim = SimExecutor::new(h);
    gaze.send(
        sim.now(),
        GazeCommand::Saccade {
            pan_rad: -0.3,
            tilt_rad: 0.0,
        },
    );
    sim.run_for(Duration::from_secs(2));
    assert!(gaze.is_done());
    assert!((head(&sim).position_rad[0] + 0.3).abs() < 5e-4);
}
