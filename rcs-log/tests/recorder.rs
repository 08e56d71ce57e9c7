//! Recorder behaviour: drop counting under a slow writer, decimation by rate, crash
//! safety under SIGKILL, diff.

mod common;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use rcs_log::recorder::{DROPS_METADATA, PAUSES_METADATA, STATS_TOPIC};
use rcs_log::{
    ChannelKind, ChannelSpec, CheckStatus, Compression, Decimation, DiffOutcome, Payload,
    PushOutcome, ReadLimits, Recorder, RecorderConfig, check, diff, read_messages, recover,
};

#[test]
fn a_slow_writer_drops_and_counts_per_channel() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("slow.mcap");
    let mut cfg = RecorderConfig {
        queue_capacity: 8,
        writer_delay_per_message: Some(Duration::from_millis(2)),
        ..RecorderConfig::default()
    };
    let a = cfg.add_channel(ChannelSpec::new("/a", ChannelKind::json("n")));
    let b = cfg.add_channel(ChannelSpec::new("/b", ChannelKind::json("n")));
    let rec = Recorder::start(&path, cfg)?;
    let (mut queued, mut dropped) = ([0u64; 2], [0u64; 2]);
    let t0 = Instant::now();
    for i in 0..300u64 {
        for (k, ch) in [a, b].into_iter().enumerate() {
            match rec.push(ch, i * 1000, Payload::Json(Arc::new(i))) {
                PushOutcome::Queued => queued[k] += 1,
                PushOutcome::Dropped => dropped[k] += 1,
                other => panic!("unexpected {other:?}"),
            }
        }
    }
    // Pushing never waited for the writer (600 messages at 2 ms each would take 1.2 s).
    assert!(
        t0.elapsed() < Duration::from_millis(300),
        "{:?}",
        t0.elapsed()
    );
    let report = rec.finish()?;
    assert!(dropped[0] > 0 && dropped[1] > 0, "{dropped:?}");
    for (k, c) in report.channels.iter().enumerate() {
        assert_eq!(c.dropped, dropped[k]);
        assert_eq!(c.written, queued[k]);
        assert_eq!(c.offered, 300);
    }
    let log = read_messages(&path, ReadLimits::default())?;
    assert_eq!(log.messages_on("/a").count() as u64, queued[0]);
    let stats: serde_json::Value =
        serde_json::from_slice(&log.messages_on(STATS_TOPIC).next().unwrap().data)?;
    assert_eq!(stats["total_dropped"], dropped[0] + dropped[1]);
    let drops = log.metadata(DROPS_METADATA).unwrap();
    assert!(drops["/b"].starts_with(&format!("dropped={} ", dropped[1])));
    Ok(())
}

#[test]
fn max_hz_decimation_keeps_the_rate() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("hz.mcap");
    let mut cfg = RecorderConfig::default();
    let c = cfg.add_channel(
        ChannelSpec::new("/servo", ChannelKind::json("n")).decimated(Decimation::MaxHz(100.0)),
    );
    let rec = Recorder::start(&path, cfg)?;
    // 1 kHz for one second of log time.
    for i in 0..1000u64 {
        rec.push(c, i * 1_000_000, Payload::Json(Arc::new(i)));
    }
    let rep = rec.finish()?;
    assert_eq!(rep.channels[0].written, 100);
    assert_eq!(rep.channels[0].decimated, 900);
    Ok(())
}

#[test]
fn a_paused_recording_has_a_gap_not_drops() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("paused.mcap");
    let mut cfg = RecorderConfig::default();
    let c = cfg.add_channel(ChannelSpec::new("/x", ChannelKind::json("n")));
    let rec = Recorder::start(&path, cfg)?;
    let switch = rec.pause_switch();
    let mut outcomes = Vec::new();
    for i in 0..30u64 {
        // paused for messages 10..20, and paused twice in a row (one pause counted)
        if i == 10 {
            switch.pause();
            switch.pause();
        }
        if i == 20 {
            switch.resume();
        }
        assert_eq!(switch.is_paused(), (10..20).contains(&i));
        outcomes.push(rec.push(c, i * 1000, Payload::Json(Arc::new(i))));
    }
    for (i, o) in outcomes.iter().enumerate() {
        let want = if (10..20).contains(&i) {
            PushOutcome::Paused
        } else {
            PushOutcome::Queued
        };
        assert_eq!(*o, want, "message {i}");
    }
    let rep = rec.finish()?;
    assert_eq!(rep.pauses, 1);
    let ch = &rep.channels[0];
    assert_eq!((ch.offered, ch.written, ch.dropped), (20, 20, 0));
    let log = read_messages(&path, ReadLimits::default())?;
    let times: Vec<u64> = log.messages_on("/x").map(|m| m.log_time).collect();
    let want: Vec<u64> = (0..10).chain(20..30).map(|i| i * 1000).collect();
    assert_eq!(times, want);
    assert_eq!(log.metadata(PAUSES_METADATA).unwrap()["pauses"], "1");
    Ok(())
}

#[test]
fn config_errors_name_the_problem() {
    let mut cfg = RecorderConfig::default();
    cfg.add_channel(ChannelSpec::new("/x", ChannelKind::Log));
    cfg.add_channel(ChannelSpec::new("/x", ChannelKind::Log));
    assert!(
        cfg.validate()
            .unwrap_err()
            .to_string()
            .contains("duplicate topic /x")
    );
    let mut cfg = RecorderConfig::default();
    cfg.add_channel(ChannelSpec::new("/y", ChannelKind::Log).decimated(Decimation::EveryNth(0)));
    assert!(cfg.validate().unwrap_err().to_string().contains("/y"));
    let cfg = RecorderConfig {
        queue_capacity: 0,
        ..RecorderConfig::default()
    };
    assert!(cfg.validate().is_err());
}

#[test]
fn wrong_payload_is_rejected_not_written() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let mut cfg = RecorderConfig::default();
    let c = cfg.add_channel(ChannelSpec::new("/img", ChannelKind::RawImage));
    let rec = Recorder::start(dir.path().join("w.mcap"), cfg)?;
    assert_eq!(
        rec.push(c, 0, Payload::Json(Arc::new(1))),
        PushOutcome::Rejected
    );
    assert_eq!(
        rec.push(rcs_log::ChannelId(99), 0, Payload::Json(Arc::new(1))),
        PushOutcome::Rejected
    );
    rec.finish()?;
    Ok(())
}

const CHILD_ENV: &str = "RCS_LOG_SIGKILL_CHILD";

/// Child side of the SIGKILL test: records at ~1 kHz until killed, printing the log
/// time of the last message pushed every 10 ms. Does nothing unless the env var is set.
#[test]
fn sigkill_child_entry() -> anyhow::Result<()> {
    let Ok(path) = std::env::var(CHILD_ENV) else {
        return Ok(());
    };
    let mut cfg = RecorderConfig {
        compression: Compression::Lz4,
        flush_interval: Duration::from_millis(200),
        ..RecorderConfig::default()
    };
    let c = cfg.add_channel(ChannelSpec::new("/tick", ChannelKind::json("n")));
    let rec = Recorder::start(&path, cfg)?;
    let t0 = Instant::now();
    let mut i = 0u64;
    loop {
        let t = t0.elapsed().as_nanos() as u64;
        rec.push(c, t, Payload::Json(Arc::new(i)));
        i += 1;
        if i.is_multiple_of(10) {
            println!("{t}");
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[test]
fn a_sigkilled_recording_recovers_up_to_the_last_second() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("killed.mcap");
    let mut child = Command::new(std::env::current_exe()?)
        .args([
            "sigkill_child_entry",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .spawn()?;
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let start = Instant::now();
    let mut last_pushed = 0u64;
    while start.elapsed() < Duration::from_millis(1800) {
        match lines.next() {
            Some(Ok(l)) => {
                if let Ok(t) = l.trim().parse::<u64>() {
                    last_pushed = t;
                }
            }
            _ => break,
        }
    }
    child.kill()?; // SIGKILL on Unix
    child.wait()?;
    assert!(last_pushed > 1_000_000_000, "child ran {last_pushed} ns");
    let c = check(&path, ReadLimits::default());
    assert_eq!(
        c.status,
        CheckStatus::Damaged,
        "a killed log has no summary"
    );
    let out = dir.path().join("recovered.mcap");
    let rep = recover(&path, &out, ReadLimits::default())?;
    let last = rep.last_log_time_ns.unwrap_or(0);
    println!(
        "pushed up to {last_pushed} ns, recovered {} messages up to {last} ns",
        rep.messages
    );
    assert!(
        last + 1_000_000_000 >= last_pushed,
        "recovered up to {last} ns, pushed up to {last_pushed} ns"
    );
    assert_eq!(
        check(&out, ReadLimits::default()).status,
        CheckStatus::Clean
    );
    // Nothing recovered is out of order or duplicated.
    let log = read_messages(&out, ReadLimits::default())?;
    let ticks: Vec<u64> = log
        .messages_on("/tick")
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect();
    assert!(ticks.windows(2).all(|w| w[1] == w[0] + 1));
    assert_eq!(ticks.len() as u64, rep.messages);
    Ok(())
}

#[test]
fn diff_finds_the_first_difference() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let (a, b, c) = (
        dir.path().join("a.mcap"),
        dir.path().join("b.mcap"),
        dir.path().join("c.mcap"),
    );
    common::record_sample(&a, 20, Compression::Zstd)?;
    common::record_sample(&b, 20, Compression::Lz4)?;
    common::record_sample(&c, 19, Compression::Zstd)?;
    // Same content, different compression: identical.
    assert!(matches!(
        diff(&a, &b, &[], ReadLimits::default())?,
        DiffOutcome::Identical { .. }
    ));
    // `/status/prim` carries progress i/n, which differs from the second message on.
    match diff(&a, &c, &[STATS_TOPIC], ReadLimits::default())? {
        DiffOutcome::Different {
            topic, log_time_ns, ..
        } => {
            assert_eq!(
                (topic.as_str(), log_time_ns),
                ("/status/prim", Some(10_000_000))
            );
        }
        other => panic!("{other:?}"),
    }
    // Otherwise one cycle fewer: the difference is at the 20th cycle's time.
    match diff(
        &a,
        &c,
        &[STATS_TOPIC, "/status/prim"],
        ReadLimits::default(),
    )? {
        DiffOutcome::Different {
            log_time_ns, what, ..
        } => {
            assert_eq!(log_time_ns, Some(19 * 10_000_000), "{what}");
        }
        other => panic!("{other:?}"),
    }
    Ok(())
}

#[test]
fn wait_mode_loses_nothing_under_a_slow_writer() -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let path = dir.path().join("wait.mcap");
    let mut cfg = RecorderConfig {
        queue_capacity: 4,
        writer_delay_per_message: Some(Duration::from_micros(200)),
        when_full: rcs_log::WhenFull::Wait,
        ..RecorderConfig::default()
    };
    let a = cfg.add_channel(ChannelSpec::new("/a", ChannelKind::json("n")));
    let rec = Recorder::start(&path, cfg)?;
    for i in 0..200u64 {
        assert_eq!(
            rec.push(a, i, Payload::Json(Arc::new(i))),
            PushOutcome::Queued
        );
    }
    let rep = rec.finish()?;
    assert_eq!((rep.channels[0].written, rep.total_dropped()), (200, 0));
    Ok(())
}

#[test]
fn log_time_flushing_gives_the_same_chunks_and_bytes_whatever_the_writer_pace() -> anyhow::Result<()>
{
    let dir = tempfile::tempdir()?;
    let mut files = Vec::new();
    // The second run is slowed down so the writer drains the rest at finish: chunk
    // boundaries must not depend on that.
    for (i, delay) in [None, Some(Duration::from_micros(200))]
        .into_iter()
        .enumerate()
    {
        let path = dir.path().join(format!("{i}.mcap"));
        let mut cfg = RecorderConfig {
            flush_clock: rcs_log::FlushClock::LogTime,
            flush_interval: Duration::from_millis(10),
            when_full: rcs_log::WhenFull::Wait,
            writer_delay_per_message: delay,
            ..RecorderConfig::default()
        };
        let a = cfg.add_channel(ChannelSpec::new("/a", ChannelKind::json("n")));
        let rec = Recorder::start(&path, cfg)?;
        for k in 0..500u64 {
            rec.push(a, k * 1_000_000, Payload::Json(Arc::new(k)));
        }
        rec.finish()?;
        files.push(std::fs::read(&path)?);
    }
    assert_eq!(files[0], files[1]);
    let log = read_messages(dir.path().join("0.mcap"), ReadLimits::default())?;
    // 500 ms of log time in chunks of 10 ms (11 messages each: 0..=10 ms, ...).
    assert!(log.scan.chunks >= 40, "{}", log.scan.chunks);
    Ok(())
}
