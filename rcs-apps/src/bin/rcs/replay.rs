//! `rcs replay LOG.mcap`: feed a log's sensor channels back into a hierarchy on the
//! simulated executor and recompute everything downstream.
//!
//! What is fed: every entry of the replayed hierarchy that is declared external (no node
//! of it writes the entry: the sensor it does not run) and has a channel `/<entry>` in
//! the log, plus each `--map TOPIC=ENTRY` (a foreign log's camera, say). Messages are
//! written at their log time, just before the hierarchy step at that time; the run lasts
//! until the log's last message. The hierarchy is the `--hierarchy` file, or by default
//! the text stored in the log's `rcs.run` metadata (then nothing is external and the
//! replay re-runs the recorded simulation, which reproduces it).

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use anyhow::{Context as _, bail};
use rcs_apps::indoor::nodes::Overrides;
use rcs_core::{
    CommandEvent, Hierarchy, HierarchyTime, Observer, SimExecutor, SimOutcome, StatusEvent,
    WriteEvent, parse_config,
};
use rcs_log::recorder::RUN_METADATA;
use rcs_log::replay::replay_paced;
use rcs_log::{Compression, ReadLimits, read_messages};
use serde::Serialize;

use crate::run::{RecordSummary, decoders, load, parse_compression_arg, registry_with};

const LONG_ABOUT: &str = "\
What is fed: every entry of the replayed hierarchy declared external (no node of it writes
the entry: the sensor it does not run) that has a channel /ENTRY in the log, plus each
--map TOPIC=ENTRY (a ROS 2 bag's or Foxglove camera, say). Each message is written at its
log time (a foreign log's clock is shifted to start at 0), before the step at that time,
or after it when the log says a node of a lower level than all of the replayed
hierarchy's wrote it (so the replayed nodes see it in the cycle they saw it when
recorded). The run lasts until the log's last message. Without --hierarchy the text
stored in the log is replayed: nothing is external then, and the recorded simulation is
re-run, which reproduces it (`rcs log diff LOG OUT` exits 0).

Example, the indoor demo's camera through its flow node alone:
  rcs run examples/indoor_avoidance.ron --sim --duration 60s --record indoor.mcap
  rcs replay indoor.mcap --hierarchy examples/indoor_divergence_replay.ron --record out.mcap --json
  rcs log diff indoor.mcap out.mcap --only /flow --only /divergence";

/// Replay a log through a hierarchy.
#[derive(clap::Args, Debug)]
#[command(after_long_help = LONG_ABOUT)]
pub struct Args {
    /// The log to replay.
    pub log: PathBuf,
    /// The hierarchy to replay into (default: the one stored in the log).
    #[arg(long, value_name = "FILE.ron")]
    pub hierarchy: Option<PathBuf>,
    /// Record the replayed hierarchy into this MCAP file (byte-identical for equal
    /// replays).
    #[arg(long, value_name = "OUT.mcap")]
    pub record: Option<PathBuf>,
    /// Chunk compression of --record.
    #[arg(long, default_value = "zstd", value_parser = parse_compression_arg)]
    pub compression: Compression,
    /// Keep hierarchy time at X times wall time (1 = real time).
    #[arg(long, value_name = "X", conflicts_with = "max")]
    pub speed: Option<f64>,
    /// As fast as possible (the default).
    #[arg(long)]
    pub max: bool,
    /// Feed the log's TOPIC into the hierarchy's external entry ENTRY (repeatable),
    /// e.g. --map /camera/image=camera_frame.
    #[arg(long = "map", value_name = "TOPIC=ENTRY")]
    pub map: Vec<String>,
    /// Override the hierarchy's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print one JSON object at the end.
    #[arg(long)]
    pub json: bool,
}

/// What `--json` prints.
#[derive(Serialize)]
struct Summary {
    hierarchy: String,
    /// Messages of the fed channels read from the log.
    messages_read: u64,
    /// Messages written into the hierarchy.
    messages_fed: u64,
    /// Messages the hierarchy produced (node writes, commands, status); with --record,
    /// those recorded.
    messages_produced: u64,
    /// `(topic, entry)` pairs fed.
    fed: Vec<(String, String)>,
    sim_time_s: f64,
    wall_time_s: f64,
    /// Hierarchy time over wall time.
    speedup: f64,
    safe_stopped: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    record: Option<RecordSummary>,
}

/// Counts what the hierarchy's nodes produce (without --record).
#[derive(Default)]
struct Counter(AtomicU64);

impl Observer for Counter {
    fn on_write(&self, e: &WriteEvent<'_>) {
        if e.writer_name != "<external>" {
            self.0.fetch_add(1, Ordering::Relaxed);
        }
    }
    fn on_command(&self, _e: &CommandEvent<'_>) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
    fn on_status(&self, _e: &StatusEvent<'_>) {
        self.0.fetch_add(1, Ordering::Relaxed);
    }
}

fn parse_map(list: &[String]) -> anyhow::Result<Vec<(String, String)>> {
    list.iter()
        .map(|s| match s.split_once('=') {
            Some((t, e)) if !t.trim().is_empty() && !e.trim().is_empty() => {
                Ok((t.trim().to_string(), e.trim().to_string()))
            }
            _ => bail!("--map {s:?}: expected TOPIC=ENTRY"),
        })
        .collect()
}

/// Runs `args`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let map = parse_map(&args.map)?;
    let log = read_messages(&args.log, ReadLimits::default())
        .with_context(|| format!("reading {}", args.log.display()))?;
    if !log.scan.is_clean() {
        eprintln!(
            "warning: {} is damaged ({} damage record(s)); replaying what is readable",
            args.log.display(),
            log.scan.damage_count
        );
    }
    for (topic, _) in &map {
        if log.channel(topic).is_none() {
            let topics: Vec<&str> = log.channels.values().map(|c| c.topic.as_str()).collect();
            bail!(
                "--map: {} has no topic {topic}; its topics: {topics:?}",
                args.log.display()
            );
        }
    }
    let registry = registry_with(Overrides {
        world: None,
        seed: args.seed,
    });
    let h: Hierarchy = match &args.hierarchy {
        Some(path) => match load(path, args.seed, &registry) {
            Ok(h) => h,
            Err(code) => return Ok(code),
        },
        None => {
            let text = log
                .metadata(RUN_METADATA)
                .and_then(|m| m.get("hierarchy"))
                .filter(|t| !t.trim().is_empty())
                .with_context(|| {
                    format!(
                        "{} stores no hierarchy (not recorded by rcs?): give --hierarchy FILE.ron",
                        args.log.display()
                    )
                })?;
            let name = format!("<hierarchy stored in {}>", args.log.display());
            let built = parse_config(text, Some(&name)).and_then(|mut cfg| {
                if let Some(s) = args.seed {
                    cfg.seed = s;
                }
                cfg.build(&registry)
            });
            match built {
                Ok(h) => h,
                Err(errs) => {
                    eprintln!("{errs}");
                    eprintln!("{name}: {} error(s)", errs.0.len());
                    return Ok(ExitCode::from(2));
                }
            }
        }
    };
    let dec = decoders();
    let counter = Arc::new(Counter::default());
    let recorder = match &args.record {
        Some(path) => Some(crate::run::start_recording(
            &h,
            path,
            args.compression,
            Default::default(),
            "replay",
        )?),
        None => {
            h.set_observer(Arc::clone(&counter) as Arc<dyn Observer>)
                .context("installing the counter")?;
            None
        }
    };
    let name = h.name().to_string();
    let wall = Instant::now();
    let mut sim = SimExecutor::new(h);
    let speed = if args.max { None } else { args.speed };
    if let Some(x) = speed
        && !(x.is_finite() && x > 0.0)
    {
        bail!("--speed {x}: must be positive");
    }
    let report = replay_paced(&log, &mut sim, &map, &dec, speed)?;
    // Then to the log's end (a hierarchy fed nothing re-runs the recorded time).
    let end = log
        .messages
        .iter()
        .map(|m| m.log_time.saturating_sub(report.time_offset_ns))
        .max()
        .unwrap_or(0);
    let mut safe_stopped = report.safe_stopped;
    if !safe_stopped && sim.now().as_nanos() <= end {
        if let Some(x) = speed {
            let due = end as f64 / 1e9 / x;
            let now = wall.elapsed().as_secs_f64();
            if due > now {
                std::thread::sleep(std::time::Duration::from_secs_f64(due - now));
            }
        }
        safe_stopped = sim.run_until(HierarchyTime(end).plus_nanos(1)) == SimOutcome::SafeStopped;
    }
    sim.stop();
    let wall_time_s = wall.elapsed().as_secs_f64();
    if report.messages_fed == 0 && !args.json {
        eprintln!(
            "note: no logged channel feeds this hierarchy (no external entry with a channel /ENTRY, no --map): it was re-run for the log's time"
        );
    }
    let (produced, record) = match recorder {
        Some(rec) => {
            let unrecorded = rec.unrecorded.clone();
            let r = rec.finish().context("finishing the recording")?;
            let produced = r
                .channels
                .iter()
                .filter(|c| !report.fed.iter().any(|(_, e)| c.topic == format!("/{e}")))
                .map(|c| c.written)
                .sum();
            (produced, Some(RecordSummary::new(&r, &unrecorded)))
        }
        None => (counter.0.load(Ordering::Relaxed), None),
    };
    let sim_time_s = sim.now().as_secs_f64();
    let s = Summary {
        hierarchy: name,
        messages_read: report.messages_read,
        messages_fed: report.messages_fed,
        messages_produced: produced,
        fed: report.fed.clone(),
        sim_time_s,
        wall_time_s,
        speedup: sim_time_s / wall_time_s.max(1e-9),
        safe_stopped,
        record,
    };
    if args.json {
        println!("{}", serde_json::to_string(&s)?);
    } else {
        println!(
            "{}: replayed {} message(s) of {} channel(s), {} produced; {:.3} s hierarchy time in {:.3} s wall ({:.0}x){}",
            s.hierarchy,
            s.messages_fed,
            s.fed.len(),
            s.messages_produced,
            s.sim_time_s,
            s.wall_time_s,
            s.speedup,
            if s.safe_stopped { ", SAFE STOP" } else { "" }
        );
        for (t, e) in &s.fed {
            println!("  {t} -> {e}");
        }
        if let Some(r) = &s.record {
            println!(
                "recorded {} messages into {} ({} bytes), {} dropped",
                r.written,
                r.path.display(),
                r.file_bytes,
                r.dropped
            );
        }
    }
    Ok(if s.safe_stopped {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}
