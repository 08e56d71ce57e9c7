//! Recording a running hierarchy through the runtime's observation hook.

use std::time::Duration;

use rcs_core::*;
use rcs_log::observe::{Encoders, HierarchyRecorder, RecordOptions};
use rcs_log::recorder::CHANNELS_METADATA;
use rcs_log::{CheckStatus, Decimation, ReadLimits, RecorderConfig, check, diff, read_messages};

fn hierarchy() -> Hierarchy {
    let r = Registry::with_builtins();
    HierarchyConfig::new("t")
        .level(Level::Servo, PeriodSpec::Millis(1.0))
        .level(Level::Prim, PeriodSpec::Millis(50.0))
        .level(Level::Task, PeriodSpec::Hz(1.0))
        .node(NodeConfig::kind("s", "counter", Level::Servo).wire("out", "s"))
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
        .unwrap()
}

fn record(path: &std::path::Path, decimate: bool) -> anyhow::Result<rcs_log::RecordReport> {
    let h = hierarchy();
    let mut opts = RecordOptions {
        clock_mode: "simulated".into(),
        ..RecordOptions::default()
    };
    if decimate {
        opts.decimation.insert("s".into(), Decimation::EveryNth(10));
    }
    let rec = HierarchyRecorder::start(
        &h,
        path,
        RecorderConfig::default(),
        &Encoders::with_builtins(),
        &opts,
    )?;
    assert!(rec.unrecorded.is_empty(), "{:?}", rec.unrecorded);
    let mut sim = SimExecutor::new(h);
    assert_eq!(sim.run_for(Duration::from_secs(2)), SimOutcome::Completed);
    let report = rec.finish()?;
    Ok(report)
}

#[test]
fn a_simulated_run_records_entries_commands_and_status() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("h.mcap");
    let report = record(&path, false)?;
    assert_eq!(report.total_dropped(), 0);
    assert_eq!(
        check(&path, ReadLimits::default()).status,
        CheckStatus::Clean
    );
    let log = read_messages(&path, ReadLimits::default())?;
    // The servo counter writes 2000 times in 2 s at 1 kHz, stamped with hierarchy time.
    let s: Vec<_> = log.messages_on("/s").collect();
    assert_eq!(s.len(), 2000);
    assert_eq!(serde_json::from_slice::<u64>(&s[9].data)?, 10);
    assert_eq!(s[1].log_time - s[0].log_time, 1_000_000);
    let x = log.messages_on("/x").last().unwrap();
    assert!((serde_json::from_slice::<f64>(&x.data)? - 0.5).abs() < 1e-9);
    // Commands down, status up.
    let cmd: serde_json::Value =
        serde_json::from_slice(&log.messages_on("/command/mid").next().unwrap().data)?;
    assert_eq!(cmd["serial"], 1);
    assert_eq!(cmd["value"], 0.5);
    let st = log.messages_on("/status/mid").count();
    assert!(st > 0);
    let run = log.metadata(rcs_log::recorder::RUN_METADATA).unwrap();
    assert_eq!(run["clock_mode"], "simulated");
    let chans = log.metadata(CHANNELS_METADATA).unwrap();
    assert!(
        chans["/status/axis"].contains("\"level\":\"Servo\""),
        "{chans:?}"
    );
    Ok(())
}

#[test]
fn recording_a_simulated_run_twice_gives_identical_contents() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (a, b, c) = (
        dir.path().join("a.mcap"),
        dir.path().join("b.mcap"),
        dir.path().join("c.mcap"),
    );
    record(&a, false)?;
    record(&b, false)?;
    assert!(matches!(
        diff(&a, &b, &[], ReadLimits::default())?,
        rcs_log::DiffOutcome::Identical { .. }
    ));
    // Decimation from the options: every 10th servo write.
    let rep = record(&c, true)?;
    let s = rep.channels.iter().find(|r| r.topic == "/s").unwrap();
    assert_eq!((s.written, s.decimated), (200, 1800));
    Ok(())
}

fn sensor_hierarchy() -> Hierarchy {
    HierarchyConfig::new("replay")
        .level(Level::Servo, PeriodSpec::Millis(1.0))
        .level(Level::Prim, PeriodSpec::Millis(50.0))
        .node(
            NodeConfig::kind("relay", "relay_f64", Level::Prim)
                .wire("in", "sensor")
                .wire("out", "est"),
        )
        .external("sensor")
        .build(&Registry::with_builtins())
        .unwrap()
}

fn start(h: &Hierarchy, path: &std::path::Path) -> anyhow::Result<HierarchyRecorder> {
    // Chunk by size only (no wall-clock flush), so equal contents give equal bytes.
    Ok(HierarchyRecorder::start(
        h,
        path,
        RecorderConfig {
            flush_interval: Duration::from_secs(3600),
            ..RecorderConfig::default()
        },
        &Encoders::with_builtins(),
        &RecordOptions::default(),
    )?)
}

#[test]
fn replaying_a_recorded_run_reproduces_its_outputs() -> anyhow::Result<()> {
    use rcs_log::replay::{Decoders, replay};
    let dir = tempfile::tempdir()?;
    let (a, b, c) = (
        dir.path().join("a.mcap"),
        dir.path().join("b.mcap"),
        dir.path().join("c.mcap"),
    );
    // The recorded run: a sensor written from outside every 30 ms.
    let h = sensor_hierarchy();
    let rec = start(&h, &a)?;
    let mut w = h.external_writer::<f64>("sensor")?;
    let mut sim = SimExecutor::new(h);
    let mut last = 0;
    for k in 1..=40u64 {
        last = k * 30_000_000;
        sim.run_until(HierarchyTime(last));
        w.write(HierarchyTime(last), (k as f64).sin());
    }
    sim.run_until(HierarchyTime(last).plus_nanos(1));
    rec.finish()?;
    let log_a = read_messages(&a, ReadLimits::default())?;
    assert_eq!(log_a.messages_on("/sensor").count(), 40);
    assert!(log_a.messages_on("/est").count() > 10);

    // Replay twice into fresh hierarchies, recording each.
    for out in [&b, &c] {
        let h = sensor_hierarchy();
        let rec = start(&h, out)?;
        let mut sim = SimExecutor::new(h);
        let r = replay(&log_a, &mut sim, &[], &Decoders::with_builtins())?;
        assert_eq!((r.messages_read, r.messages_fed), (40, 40));
        rec.finish()?;
    }
    let ignore = [rcs_log::recorder::STATS_TOPIC];
    assert_eq!(
        diff(&a, &b, &ignore, ReadLimits::default())?,
        rcs_log::DiffOutcome::Identical {
            messages: 80 + log_a.messages_on("/est").count() as u64 - 40
        }
    );
    assert!(matches!(
        diff(&b, &c, &[], ReadLimits::default())?,
        rcs_log::DiffOutcome::Identical { .. }
    ));
    assert_eq!(
        std::fs::read(&b)?,
        std::fs::read(&c)?,
        "replays are byte-identical"
    );
    Ok(())
}

#[test]
fn a_channel_a_lower_level_wrote_is_fed_after_its_step() -> anyhow::Result<()> {
    use rcs_log::replay::{Decoders, replay};
    // Recorded: a servo counter (1 kHz) relayed at 50 ms by the prim level, which runs
    // before servo in each step and so sees the count of the step before.
    let full = || {
        HierarchyConfig::new("full")
            .level(Level::Servo, PeriodSpec::Millis(1.0))
            .level(Level::Prim, PeriodSpec::Millis(50.0))
            .node(NodeConfig::kind("s", "counter", Level::Servo).wire("out", "s"))
            .node(
                NodeConfig::kind("relay", "relay_u64", Level::Prim)
                    .wire("in", "s")
                    .wire("out", "est"),
            )
            .build(&Registry::with_builtins())
            .unwrap()
    };
    let prim_only = || {
        HierarchyConfig::new("prim")
            .level(Level::Prim, PeriodSpec::Millis(50.0))
            .node(
                NodeConfig::kind("relay", "relay_u64", Level::Prim)
                    .wire("in", "s")
                    .wire("out", "est"),
            )
            .external("s")
            .build(&Registry::with_builtins())
            .unwrap()
    };
    let dir = tempfile::tempdir()?;
    let (a, b) = (dir.path().join("a.mcap"), dir.path().join("b.mcap"));
    let h = full();
    let rec = start(&h, &a)?;
    let mut sim = SimExecutor::new(h);
    sim.run_for(Duration::from_secs(1));
    rec.finish()?;
    let log_a = read_messages(&a, ReadLimits::default())?;
    let h = prim_only();
    let rec = start(&h, &b)?;
    let mut sim = SimExecutor::new(h);
    let r = replay(&log_a, &mut sim, &[], &Decoders::with_builtins())?;
    assert_eq!(r.fed, vec![("/s".to_string(), "s".to_string())]);
    rec.finish()?;
    let first: u64 = serde_json::from_slice(&log_a.messages_on("/est").next().unwrap().data)?;
    assert_eq!(first, 50, "prim at 50 ms saw the count of the 49 ms step");
    assert_eq!(
        rcs_log::diff_topics(&a, &b, &[], &["/est"], ReadLimits::default())?,
        rcs_log::DiffOutcome::Identical {
            messages: log_a.messages_on("/est").count() as u64
        }
    );
    Ok(())
}

#[test]
fn the_hierarchy_file_decimates_an_entry_unless_the_options_say_otherwise() -> anyhow::Result<()> {
    let text = r#"Hierarchy(
        name: "t",
        levels: [(level: Servo, period_ms: 1), (level: Prim, period_ms: 50)],
        entries: [(name: "s", record_every: 10), (name: "p", record_max_hz: 5.0)],
        nodes: [
            (name: "s", kind: "counter", level: Servo, wires: {"out": "s"}),
            (name: "p", kind: "counter", level: Prim, wires: {"out": "p"}),
        ],
    )"#;
    let dir = tempfile::tempdir()?;
    let run = |name: &str, opts: &RecordOptions| -> anyhow::Result<rcs_log::RecordReport> {
        let h = load_str(text, Some("t.ron"), &Registry::with_builtins())
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        assert_eq!(h.record_rate("s"), Some(RecordRate::EveryNth(10)));
        let rec = HierarchyRecorder::start(
            &h,
            dir.path().join(name),
            RecorderConfig::default(),
            &Encoders::with_builtins(),
            opts,
        )?;
        let mut sim = SimExecutor::new(h);
        assert_eq!(sim.run_for(Duration::from_secs(2)), SimOutcome::Completed);
        Ok(rec.finish()?)
    };
    let counts = |rep: &rcs_log::RecordReport, topic: &str| {
        let c = rep.channels.iter().find(|r| r.topic == topic).unwrap();
        (c.written, c.decimated)
    };
    let mut opts = RecordOptions {
        clock_mode: "simulated".into(),
        ..RecordOptions::default()
    };
    let rep = run("file.mcap", &opts)?;
    // 2000 servo writes, every 10th; 40 prim writes (every 50 ms) at most 5 per second.
    assert_eq!(counts(&rep, "/s"), (200, 1800));
    assert_eq!(counts(&rep, "/p").0, 10);
    // The command line's table wins over the file.
    opts.decimation.insert("s".into(), Decimation::All);
    let rep = run("cli.mcap", &opts)?;
    assert_eq!(counts(&rep, "/s"), (2000, 0));
    Ok(())
}

#[test]
fn pausing_a_hierarchy_recording_leaves_out_what_was_written_meanwhile() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("p.mcap");
    let h = hierarchy();
    let rec = HierarchyRecorder::start(
        &h,
        &path,
        RecorderConfig::default(),
        &Encoders::with_builtins(),
        &RecordOptions {
            clock_mode: "simulated".into(),
            ..RecordOptions::default()
        },
    )?;
    let switch = rec.pause_switch();
    let mut sim = SimExecutor::new(h);
    // record [0, 0.5 s), pause over [0.5, 1.5 s), record [1.5, 2 s)
    assert_eq!(
        sim.run_for(Duration::from_millis(500)),
        SimOutcome::Completed
    );
    switch.pause();
    assert_eq!(sim.run_for(Duration::from_secs(1)), SimOutcome::Completed);
    switch.resume();
    assert_eq!(
        sim.run_for(Duration::from_millis(500)),
        SimOutcome::Completed
    );
    let report = rec.finish()?;
    assert_eq!(report.pauses, 1);
    assert_eq!(report.total_dropped(), 0);
    let log = read_messages(&path, ReadLimits::default())?;
    let servo: Vec<u64> = log.messages_on("/s").map(|m| m.log_time).collect();
    assert!(!servo.is_empty());
    assert!(
        servo
            .iter()
            .all(|&t| !(500_000_000..1_500_000_000).contains(&t)),
        "a message from the paused second was recorded"
    );
    // 1 kHz: 500 cycles before the pause and 500 after
    assert_eq!(servo.len(), 1000, "{}", servo.len());
    // commands and status are paused too
    for m in &log.messages {
        assert!(
            !(500_000_000..1_500_000_000).contains(&m.log_time),
            "channel {} at {}",
            m.channel_id,
            m.log_time
        );
    }
    Ok(())
}
