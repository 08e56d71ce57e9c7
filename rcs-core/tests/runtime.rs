//! Behaviour tests of the runtime on the simulated executor.

use proptest::prelude::*;
use rcs_core::*;
use std::time::Duration;

fn four_levels() -> HierarchyConfig {
    HierarchyConfig::new("t")
        .level(Level::Servo, PeriodSpec::Millis(1.0))
        .level(Level::Prim, PeriodSpec::Millis(50.0))
        .level(Level::EMove, PeriodSpec::Millis(250.0))
        .level(Level::Task, PeriodSpec::Hz(1.0))
}

#[test]
fn each_level_cycles_duration_over_period_times() {
    let r = Registry::with_builtins();
    let h = four_levels()
        .node(NodeConfig::kind("s", "counter", Level::Servo).wire("out", "s"))
        .node(NodeConfig::kind("p", "counter", Level::Prim).wire("out", "p"))
        .node(
            NodeConfig::kind("p3", "counter", Level::Prim)
                .wire("out", "p3")
                .every(3),
        )
        .node(NodeConfig::kind("e", "counter", Level::EMove).wire("out", "e"))
        .node(NodeConfig::kind("t", "counter", Level::Task).wire("out", "t"))
        .build(&r)
        .unwrap();
    let mut sim = SimExecutor::new(h);
    assert_eq!(sim.run_for(Duration::from_secs(3)), SimOutcome::Completed);
    let bb = sim.blackboard();
    let get = |n: &str| bb.latest::<u64>(n).unwrap().unwrap().value;
    assert_eq!(get("s"), 3000);
    assert_eq!(get("p"), 60);
    assert_eq!(get("p3"), 20);
    assert_eq!(get("e"), 12);
    assert_eq!(get("t"), 3);
    let t = bb.latest::<u64>("t").unwrap().unwrap();
    assert_eq!(t.time, HierarchyTime(2_000_000_000));
    let d = sim.diagnostics();
    assert_eq!(d.levels[0].cycles, 3000);
    assert_eq!(d.levels[3].cycles, 3);
}

#[test]
fn commands_flow_down_and_status_up() {
    let r = Registry::with_builtins();
    let h = four_levels()
        .node(
            NodeConfig::kind("goal", "command_source_f64", Level::Task)
                .params(Params::ron("(value: 0.5)")),
        )
        .node(NodeConfig::kind("mid", "passthrough_f64", Level::Prim))
        .node(
            NodeConfig::kind("axis", "actuator_f64", Level::Servo)
                .params(Params::ron("(rate_per_s: 1.0)"))
                .wire("state", "x"),
        )
        .link("goal", "out", "mid")
        .link("mid", "out", "axis")
        .build(&r)
        .unwrap();
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_secs(2));
    let x = sim.blackboard().latest::<f64>("x").unwrap().unwrap().value;
    assert!((x - 0.5).abs() < 1e-9, "{x}");
    let d = sim.diagnostics();
    let mid = d.nodes.iter().find(|n| n.name == "mid").unwrap();
    let st = mid.last_status.clone().unwrap();
    assert_eq!(st.state, StatusState::Done);
    assert_eq!(st.serial, 1);
    assert_eq!(d.links.len(), 2);
    assert!(d.links.iter().all(|l| l.sent == 1 && l.overwritten == 0));
}

#[test]
fn external_commands_reach_a_top_bg() {
    let r = Registry::with_builtins();
    let h = four_levels()
        .node(NodeConfig::kind("axis", "actuator_f64", Level::Servo).wire("state", "x"))
        .build(&r)
        .unwrap();
    let mut cmd = h.command_sender::<f64>("axis").unwrap();
    assert!(h.command_sender::<u8>("axis").is_err());
    let mut sim = SimExecutor::new(h);
    cmd.send(sim.now(), 0.01);
    sim.run_for(Duration::from_millis(20));
    assert!(cmd.is_done());
    assert_eq!(
        sim.blackboard().latest::<f64>("x").unwrap().unwrap().value,
        0.01
    );
}

#[test]
fn faults_restart_halt_or_safe_stop() {
    let r = Registry::with_builtins();
    let build = |p: FaultPolicy| {
        four_levels()
            .fault_policy(p)
            .node(NodeConfig::kind("c", "counter", Level::Servo).wire("out", "c"))
            .node(
                NodeConfig::kind("bad", "fault_injector", Level::Servo)
                    .params(Params::ron("(at_cycle: 5, panic: true)")),
            )
            .build(&r)
            .unwrap()
    };
    let mut sim = SimExecutor::new(build(FaultPolicy::HaltLevel));
    assert_eq!(
        sim.run_for(Duration::from_millis(100)),
        SimOutcome::Completed
    );
    let c = sim.blackboard().latest::<u64>("c").unwrap().unwrap().value;
    assert_eq!(c, 6, "level halted after the fault in cycle 5");
    let d = sim.diagnostics();
    assert!(d.levels[0].halted);
    let bad = d.nodes.iter().find(|n| n.name == "bad").unwrap();
    assert_eq!(bad.state, NodeState::Faulted);
    assert!(
        bad.last_error
            .as_deref()
            .unwrap()
            .contains("injected panic")
    );

    let mut sim = SimExecutor::new(build(FaultPolicy::RestartNode));
    sim.run_for(Duration::from_millis(100));
    let d = sim.diagnostics();
    let bad = d.nodes.iter().find(|n| n.name == "bad").unwrap();
    assert_eq!(bad.restarts, 1);
    assert_eq!(bad.state, NodeState::Running);
    assert_eq!(
        sim.blackboard().latest::<u64>("c").unwrap().unwrap().value,
        100
    );
    let ev = sim.hierarchy().events().drain();
    assert!(matches!(ev[0].kind, SystemEventKind::Fault { .. }));
    assert_eq!(ev[1].kind, SystemEventKind::Restarted);

    let mut sim = SimExecutor::new(build(FaultPolicy::SafeStop));
    assert_eq!(
        sim.run_for(Duration::from_millis(100)),
        SimOutcome::SafeStopped
    );
    let d = sim.diagnostics();
    assert!(d.safe_stopped);
    assert!(d.nodes.iter().all(|n| n.state == NodeState::Stopped));
}

struct Failing {
    input: Option<CommandInput<f64>>,
}
impl BehaviorGeneration for Failing {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        Ok(())
    }
    fn cycle(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if let Some(i) = &mut self.input
            && i.read_new().is_some()
        {
            return Err(NodeError::new("cannot do that"));
        }
        Ok(())
    }
}

#[test]
fn a_faulted_subordinate_reports_error_to_its_superior() {
    let r = Registry::with_builtins();
    let h = four_levels()
        .fault_policy(FaultPolicy::HaltLevel)
        .node(NodeConfig::kind("goal", "command_source_f64", Level::Prim))
        .node(NodeConfig::decl(
            "sub",
            NodeDecl::bg(Failing { input: None }).accepts::<f64>(),
            Level::Servo,
        ))
        .link("goal", "out", "sub")
        .build(&r)
        .unwrap();
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_millis(10));
    let d = sim.diagnostics();
    let sub = d.nodes.iter().find(|n| n.name == "sub").unwrap();
    let st = sub.last_status.clone().unwrap();
    assert_eq!(st.serial, 1);
    assert_eq!(st.state, StatusState::Error("cannot do that".into()));
}

/// A node whose output depends on its seed and inputs: for determinism checks.
struct Mixer {
    input: Option<Reader<u64>>,
    out: Option<Writer<u64>>,
    state: u64,
}
impl SensoryProcessing for Mixer {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.reader("in")?);
        self.out = Some(ports.writer("out")?);
        Ok(())
    }
    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.state = ctx.seed();
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let v = self
            .input
            .as_mut()
            .and_then(|r| r.read().map(|s| s.value))
            .unwrap_or(0);
        self.state = (self.state ^ v ^ ctx.now().as_nanos()).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        if let Some(o) = &mut self.out {
            o.write(ctx.now(), self.state);
        }
        Ok(())
    }
}

fn random_hierarchy(seed: u64, shape: &[(u8, u8)]) -> Hierarchy {
    let mut cfg = four_levels().seed(seed);
    for (i, &(level, every)) in shape.iter().enumerate() {
        let level = Level::ALL[level as usize % 4];
        let input = if i == 0 {
            "ext".to_string()
        } else {
            format!("e{}", i - 1)
        };
        cfg = cfg.node(
            NodeConfig::decl(
                &format!("m{i}"),
                NodeDecl::sp(Mixer {
                    input: None,
                    out: None,
                    state: 0,
                })
                .reads::<u64>("in")
                .writes::<u64>("out"),
                level,
            )
            .wire("in", &input)
            .wire("out", &format!("e{i}"))
            .every(u64::from(every % 4 + 1)),
        );
    }
    cfg.external("ext").build(&Registry::new()).unwrap()
}

fn trace(seed: u64, shape: &[(u8, u8)]) -> Vec<(u64, u64, u64)> {
    let h = random_hierarchy(seed, shape);
    let n = h.node_count();
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_millis(1500));
    (0..n)
        .map(|i| {
            let s = sim.blackboard().latest::<u64>(&format!("e{i}")).unwrap();
            s.map_or((0, 0, 0), |s| (s.value, s.seq, s.time.as_nanos()))
        })
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn random_hierarchies_are_deterministic(seed in any::<u64>(), shape in prop::collection::vec((0u8..4, 0u8..4), 1..8)) {
        prop_assert_eq!(trace(seed, &shape), trace(seed, &shape));
    }

    #[test]
    fn readers_never_go_back_and_overwrites_add_up(ops in prop::collection::vec(0u8..3, 1..200)) {
        let cell = rcs_core::blackboard::standalone_entry::<u64>("x", 0);
        let (mut w, mut r) = cell;
        let mut last = 0;
        let mut written = 0u64;
        for op in ops {
            if op == 0 {
                written += 1;
                w.write(HierarchyTime(written), written);
            } else if let Some(v) = r.read() {
                prop_assert!(v.seq >= last);
                prop_assert_eq!(v.value, written);
                last = v.seq;
            }
        }
        let h = four_levels()
            .node(NodeConfig::kind("a", "actuator_f64", Level::Servo).wire("state", "x"))
            .build(&Registry::with_builtins()).unwrap();
        let mut out = h.command_sender::<f64>("a").unwrap();
        let mut sim = SimExecutor::new(h);
        for _ in 0..written.min(20) { out.send(sim.now(), 1.0); }
        sim.step();
        prop_assert_eq!(out.overwritten(), written.min(20).saturating_sub(1));
    }
}

#[test]
fn real_time_runs_the_same_nodes() {
    let r = Registry::with_builtins();
    let h = HierarchyConfig::new("rt")
        .level(Level::Servo, PeriodSpec::Millis(1.0))
        .level(Level::Prim, PeriodSpec::Millis(10.0))
        .node(NodeConfig::kind("s", "counter", Level::Servo).wire("out", "s"))
        .node(
            NodeConfig::kind("p", "relay_u64", Level::Prim)
                .wire("in", "s")
                .wire("out", "p"),
        )
        .build(&r)
        .unwrap();
    let bb = h.blackboard().clone();
    let mut rt = RealTimeExecutor::new(h);
    let report = rt.run_for(Duration::from_millis(100)).unwrap();
    let d = &report.diagnostics;
    // allow a few skipped cycles on a loaded machine
    assert!(d.levels[0].cycles + d.levels[0].skipped == 100, "{d:?}");
    assert_eq!(d.levels[1].cycles + d.levels[1].skipped, 10);
    let s = bb.latest::<u64>("s").unwrap().unwrap();
    assert_eq!(s.value, d.levels[0].cycles);
    assert!(report.wall_time_s >= 0.099);
    assert!((report.sim_time_s - 0.1).abs() < 1e-9);
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    /// Each level cycles exactly ceil(duration / period) times from time zero (that is
    /// duration / period when the duration is a whole number of periods), and a node
    /// with `every: n` cycles ceil(level cycles / n) times.
    #[test]
    fn levels_cycle_duration_over_period_times(
        base_us in 100u64..3000,
        mults in prop::collection::vec(1u64..6, 1..4),
        every in 1u64..5,
        steps in 1u64..3000,
    ) {
        let mut cfg = HierarchyConfig::new("p");
        let mut period = base_us * 1000;
        let mut periods = vec![];
        for (i, m) in std::iter::once(1).chain(mults).enumerate().take(4) {
            period *= m;
            periods.push(period);
            let level = Level::ALL[i];
            cfg = cfg
                .level(level, PeriodSpec::Nanos(period))
                .node(NodeConfig::kind(&format!("c{i}"), "counter", level).wire("out", &format!("c{i}")).every(every));
        }
        let mut sim = SimExecutor::new(cfg.build(&Registry::with_builtins()).unwrap());
        let duration = steps * base_us * 1000;
        sim.run_for(Duration::from_nanos(duration));
        let d = sim.diagnostics();
        for (i, p) in periods.iter().enumerate() {
            let level_cycles = duration.div_ceil(*p);
            prop_assert_eq!(d.levels[i].cycles, level_cycles);
            let node = d.nodes.iter().find(|n| n.name == format!("c{i}")).unwrap();
            prop_assert_eq!(node.cycles, level_cycles.div_ceil(every));
        }
        prop_assert_eq!(sim.now().as_nanos(), duration);
    }
}

#[test]
fn real_time_setup_from_the_file_is_tried_and_reported() {
    let text = r#"Hierarchy(
    name: "rt_setup",
    lock_memory: false,
    levels: [(level: Servo, period_ms: 1.0, rt_priority: 10, cpu: 0), (level: Prim, period_ms: 10.0)],
    nodes: [(name: "s", kind: "counter", level: Servo, wires: {"out": "s"})],
)"#;
    let h = load_str(text, None, &Registry::with_builtins()).unwrap();
    let mut rt = RealTimeExecutor::new(h);
    let report = rt.run_for(Duration::from_millis(20)).unwrap();
    assert!(report.memory_lock.is_none(), "not asked for");
    let servo = &report.diagnostics.levels[0];
    let asked: Vec<&str> = servo.realtime.iter().map(|o| o.request.as_str()).collect();
    assert_eq!(asked, ["cpu 0", "SCHED_FIFO 10"]);
    // Granted or refused with a reason, and the run went on either way.
    for o in &servo.realtime {
        assert_eq!(o.granted, o.reason.is_empty(), "{o}");
    }
    assert!(servo.cycles > 0);
    assert!(report.diagnostics.levels[1].realtime.is_empty());
}

#[test]
fn deadlines_fall_on_the_cycle_phase() {
    let file = |phase: &str| {
        format!(
            r#"Hierarchy(
    name: "phase",
    {phase}
    levels: [(level: Servo, period_ms: 1.0), (level: Prim, period_ms: 10.0)],
    nodes: [(name: "s", kind: "counter", level: Servo, wires: {{"out": "s"}})],
)"#
        )
    };
    let r = Registry::with_builtins();
    for (phase, want_us) in [
        ("", 500.0),
        ("cycle_phase: avoid_tick,", 500.0),
        ("cycle_phase: 250,", 250.0),
    ] {
        let mut rt = RealTimeExecutor::new(load_str(&file(phase), None, &r).unwrap());
        let report = rt.run_for(Duration::from_millis(5)).unwrap();
        assert!(
            (report.deadline_phase_us - want_us).abs() < 1e-6,
            "{phase}: {}",
            report.deadline_phase_us
        );
        assert!(report.diagnostics.levels[0].cycles + report.diagnostics.levels[0].skipped == 5);
    }
    // free: wherever the start falls, still reported
    let mut rt = RealTimeExecutor::new(load_str(&file("cycle_phase: free,"), None, &r).unwrap());
    rt.cycle_phase(CyclePhase::Offset(Duration::from_micros(100)));
    let report = rt.run_for(Duration::from_millis(2)).unwrap();
    assert!(
        (report.deadline_phase_us - 100.0).abs() < 1e-6,
        "the builder overrides the file"
    );
}

#[test]
fn spin_us_auto_sizes_the_spin_at_the_start_of_the_run() {
    let text = r#"Hierarchy(
    name: "auto_spin",
    levels: [(level: Servo, period_ms: 1.0, spin_us: auto), (level: Prim, period_ms: 10.0)],
    nodes: [(name: "s", kind: "counter", level: Servo, wires: {"out": "s"})],
)"#;
    let h = load_str(text, None, &Registry::with_builtins()).unwrap();
    let mut rt = RealTimeExecutor::new(h);
    let report = rt.run_for(Duration::from_millis(20)).unwrap();
    let servo = &report.diagnostics.levels[0];
    let auto: Vec<_> = servo
        .realtime
        .iter()
        .filter(|o| o.request.starts_with("auto spin:"))
        .collect();
    assert_eq!(auto.len(), 1, "{:?}", servo.realtime);
    assert!(
        auto[0].granted && auto[0].request.contains("wake-ups"),
        "{}",
        auto[0]
    );
    assert!(servo.cycles > 0);
    assert!(
        report.diagnostics.levels[1].realtime.is_empty(),
        "only where asked"
    );
}
