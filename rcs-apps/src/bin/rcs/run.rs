//! `rcs run FILE.ron`: run a hierarchy, simulated or in real time.
//!
//! Extending it: node kinds from other crates go into [`registry`] (the single place
//! where kinds are registered, also used by `rcs check`); observers, recorders and
//! worlds are attached to the built hierarchy in [`prepare`] before it runs, driven by
//! extra fields in [`Args`].

use std::io::IsTerminal as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use rcs_apps::indoor::nodes::{IndoorEntries, IndoorRecorder, IndoorSummary, Overrides};
use rcs_apps::rsta::eval::RstaFigures;
use rcs_apps::rsta::output::{RstaEntries, RstaRecorder, RstaSummary};
use rcs_apps::sim::WorldKind;
use rcs_core::{
    Diagnostics, Hierarchy, RealTimeExecutor, Registry, SimExecutor, SimOutcome, parse_config,
    parse_duration,
};
use serde::Serialize;

/// Run a hierarchy file.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The hierarchy file (RON).
    pub file: PathBuf,
    /// Run on the deterministic simulated executor (as fast as possible) instead of in
    /// real time.
    #[arg(long)]
    pub sim: bool,
    /// How long to run, in hierarchy time: 500ms, 10s, 26min, 2h.
    #[arg(long, default_value = "10s", value_parser = parse_duration_arg)]
    pub duration: Duration,
    /// Override the file's seed.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Print one JSON object at the end instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Override the world kind of the file's simulated world (`gauntlet` or `random`).
    #[arg(long, value_parser = parse_world_arg)]
    pub world: Option<WorldKind>,
    /// Write the run's outputs into this directory: `summary.json`, and for a simulated
    /// indoor hierarchy `path.png` and `hazard.png`, for an RSTA one `frame.png` and
    /// `head.png`.
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Parses `--world`.
pub fn parse_world_arg(s: &str) -> Result<WorldKind, String> {
    match s {
        "gauntlet" => Ok(WorldKind::Gauntlet),
        "random" => Ok(WorldKind::Random),
        _ => Err(format!("unknown world `{s}` (gauntlet or random)")),
    }
}

/// Parses a command-line duration (`500ms`, `10s`, `26min`, `2h`).
pub fn parse_duration_arg(s: &str) -> Result<Duration, String> {
    parse_duration(s).map_err(|e| e.to_string())
}

/// Every node kind `rcs run` and `rcs check` know. Add other crates' kinds here.
pub fn registry() -> Registry {
    registry_with(Overrides::default())
}

/// [`registry`] with the simulated world's overrides (`--world`, `--seed`).
pub fn registry_with(overrides: Overrides) -> Registry {
    let mut r = Registry::with_builtins();
    // Kinds are registered once into a fresh registry: a clash is a programming error
    // caught by every test that runs the binary.
    if let Err(e) = rcs_apps::indoor::nodes::register_with(&mut r, overrides) {
        eprintln!("internal error: {e}");
    }
    let rsta = rcs_apps::rsta::nodes::RstaOverrides {
        seed: overrides.seed,
    };
    if let Err(e) = rcs_motion::nodes::register(&mut r)
        .and_then(|()| rcs_apps::rsta::nodes::register_with(&mut r, rsta))
    {
        eprintln!("internal error: {e}");
    }
    r
}

/// Loads and validates `path` with `registry`, overriding the seed if given. Prints
/// every located error to stderr and returns `Err(exit code 2)` for a broken file.
pub fn load(path: &Path, seed: Option<u64>, registry: &Registry) -> Result<Hierarchy, ExitCode> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("error: cannot read {}: {e}", path.display());
            return Err(ExitCode::from(2));
        }
    };
    let name = path.display().to_string();
    let built = parse_config(&text, Some(&name)).and_then(|mut cfg| {
        if let Some(s) = seed {
            cfg.seed = s;
        }
        cfg.build(registry)
    });
    built.map_err(|errs| {
        eprintln!("{errs}");
        eprintln!("{}: {} error(s)", name, errs.0.len());
        ExitCode::from(2)
    })
}

/// Attaches observers, recorders, worlds... to `hierarchy` before it runs (nothing yet).
pub fn prepare(hierarchy: &mut Hierarchy, args: &Args) -> anyhow::Result<()> {
    let _ = (hierarchy, args);
    Ok(())
}

/// What `--json` prints.
#[derive(Serialize)]
pub struct Summary {
    /// Hierarchy name.
    pub hierarchy: String,
    /// `sim` or `real_time`.
    pub mode: &'static str,
    /// Hierarchy time reached, s.
    pub sim_time_s: f64,
    /// Wall time, s.
    pub wall_time_s: f64,
    /// Node cycles run.
    pub node_cycles: u64,
    /// `true` when a node's fault policy stopped the run.
    pub safe_stopped: bool,
    /// The simulated indoor run's figures, when the hierarchy is one.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub indoor: Option<IndoorFigures>,
    /// The simulated RSTA run's figures, when the hierarchy is one.
    #[serde(flatten, skip_serializing_if = "Option::is_none")]
    pub rsta: Option<RstaFigures>,
    /// Per-level stats, per-node state, links, entries.
    #[serde(flatten)]
    pub diagnostics: Diagnostics,
}

/// The indoor figures in `--json` (sim time is the summary's).
#[derive(Serialize)]
pub struct IndoorFigures {
    /// Collision events.
    pub collisions: usize,
    /// Distance driven, m.
    pub distance_m: f64,
    /// Smallest footprint clearance, m.
    pub min_clearance_m: f64,
    /// Distance over time, m/s.
    pub mean_speed_m_s: f64,
    /// Imminent-collision stops.
    pub stops: usize,
    /// Boxed-in recoveries.
    pub recoveries: usize,
    /// Gaze saccades.
    pub saccades: usize,
    /// Fresh divergence fields used.
    pub divergence_updates: usize,
}

impl From<&IndoorSummary> for IndoorFigures {
    fn from(s: &IndoorSummary) -> Self {
        Self {
            collisions: s.collisions,
            distance_m: s.distance_m,
            min_clearance_m: s.min_clearance_m,
            mean_speed_m_s: s.mean_speed_m_s,
            stops: s.stops,
            recoveries: s.recoveries,
            saccades: s.saccades,
            divergence_updates: s.divergence_updates,
        }
    }
}

/// What a run leaves for `--out`: the indoor summary and the pictures' error, if any.
struct Outputs {
    indoor: Option<(Option<String>, IndoorSummary)>,
    rsta: Option<(Option<String>, RstaSummary)>,
}

/// Runs `args`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let registry = registry_with(Overrides {
        world: args.world,
        seed: args.seed,
    });
    let mut h = match load(&args.file, args.seed, &registry) {
        Ok(h) => h,
        Err(code) => return Ok(code),
    };
    prepare(&mut h, &args)?;
    let progress = !args.json && std::io::stdout().is_terminal();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    let (summary, outputs) =
        execute_with(h, args.sim, args.duration, progress, args.out.as_deref())?;
    if let Some(dir) = &args.out {
        write_outputs(dir, &summary, &outputs)?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&summary)?);
    } else {
        print_table(&summary);
    }
    Ok(if summary.safe_stopped {
        ExitCode::from(3)
    } else {
        ExitCode::SUCCESS
    })
}

/// Hierarchy time between samples of a simulated indoor run (path points, progress).
const SAMPLE: Duration = Duration::from_millis(250);

/// Writes `summary.json` (the deterministic part: no wall times) and, for an indoor run,
/// `path.png` and `hazard.png` into `dir`.
fn write_outputs(dir: &Path, summary: &Summary, outputs: &Outputs) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let json = match (&outputs.indoor, &outputs.rsta) {
        (Some((rec, s)), _) => {
            if let Some(e) = rec {
                anyhow::bail!("writing the pictures into {}: {e}", dir.display());
            }
            serde_json::to_string_pretty(s)?
        }
        (None, Some((rec, s))) => {
            if let Some(e) = rec {
                anyhow::bail!("writing the pictures into {}: {e}", dir.display());
            }
            serde_json::to_string_pretty(s)?
        }
        (None, None) => serde_json::to_string_pretty(&serde_json::json!({
            "hierarchy": summary.hierarchy,
            "sim_time_s": summary.sim_time_s,
            "node_cycles": summary.node_cycles,
            "safe_stopped": summary.safe_stopped,
        }))?,
    };
    let path = dir.join("summary.json");
    std::fs::write(&path, json + "\n").with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Runs a built hierarchy for `duration` and summarizes it; a progress bar when
/// `progress`; an indoor run's pictures into `out`.
fn execute_with(
    h: Hierarchy,
    sim: bool,
    duration: Duration,
    progress: bool,
    out: Option<&Path>,
) -> anyhow::Result<(Summary, Outputs)> {
    let name = h.name().to_string();
    if sim {
        let mut ex = SimExecutor::new(h);
        let mut recorder = IndoorRecorder::detect(ex.blackboard(), IndoorEntries::default());
        let mut rsta = RstaRecorder::detect(ex.blackboard(), RstaEntries::default());
        let bar = progress.then(|| {
            let b = indicatif::ProgressBar::new(duration.as_millis() as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} ms hierarchy time, {elapsed} wall",
                )
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            b
        });
        let wall = Instant::now();
        let end = ex.now().as_nanos() + duration.as_nanos() as u64;
        let mut outcome = SimOutcome::Completed;
        while ex.now().as_nanos() < end && outcome == SimOutcome::Completed {
            let left = Duration::from_nanos(end - ex.now().as_nanos());
            outcome = ex.run_for(left.min(SAMPLE));
            if let Some(r) = &mut recorder {
                r.sample(ex.blackboard());
            }
            if let Some(r) = &mut rsta {
                r.sample(ex.blackboard());
            }
            if let Some(b) = &bar {
                b.set_position(ex.now().as_nanos() / 1_000_000);
            }
        }
        ex.stop();
        let wall_time_s = wall.elapsed().as_secs_f64();
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        let indoor = recorder.map(|r| {
            let bb = ex.blackboard();
            let pictures = out.and_then(|dir| r.write_pictures(bb, dir).err());
            (pictures, r.summary(bb))
        });
        let rsta = rsta.map(|r| {
            let bb = ex.blackboard();
            let pictures = out.and_then(|dir| r.write_pictures(bb, dir).err());
            (pictures, r.summary(bb, ex.now().as_secs_f64()))
        });
        Ok((
            Summary {
                hierarchy: name,
                mode: "sim",
                sim_time_s: ex.now().as_secs_f64(),
                wall_time_s,
                node_cycles: ex.node_cycles(),
                safe_stopped: outcome == SimOutcome::SafeStopped,
                indoor: indoor.as_ref().map(|(_, s)| IndoorFigures::from(s)),
                rsta: rsta.as_ref().map(|(_, s)| s.figures.clone()),
                diagnostics: ex.diagnostics(),
            },
            Outputs { indoor, rsta },
        ))
    } else {
        let mut ex = RealTimeExecutor::new(h);
        let report = ex.run_for(duration).context("real-time run")?;
        let node_cycles = report.diagnostics.nodes.iter().map(|n| n.cycles).sum();
        Ok((
            Summary {
                hierarchy: name,
                mode: "real_time",
                sim_time_s: report.sim_time_s,
                wall_time_s: report.wall_time_s,
                node_cycles,
                safe_stopped: report.safe_stopped,
                indoor: None,
                rsta: None,
                diagnostics: report.diagnostics,
            },
            Outputs {
                indoor: None,
                rsta: None,
            },
        ))
    }
}

fn print_table(s: &Summary) {
    println!(
        "{} ({}): {:.3} s hierarchy time in {:.3} s wall time, {} node cycles{}",
        s.hierarchy,
        s.mode,
        s.sim_time_s,
        s.wall_time_s,
        s.node_cycles,
        if s.safe_stopped { ", SAFE STOP" } else { "" }
    );
    println!(
        "{:<6} {:>10} {:>9} {:>9} {:>9} {:>10} {:>10} {:>10} {:>10}",
        "level",
        "period_ms",
        "cycles",
        "overruns",
        "skipped",
        "late_p99",
        "late_max",
        "exec_p99",
        "exec_max"
    );
    for l in &s.diagnostics.levels {
        println!(
            "{:<6} {:>10.3} {:>9} {:>9} {:>9} {:>8.1}us {:>8.1}us {:>8.1}us {:>8.1}us{}",
            l.level.name(),
            l.period_ms,
            l.cycles,
            l.overruns,
            l.skipped,
            l.late_start_us.p99,
            l.late_start_us.max,
            l.exec_us.p99,
            l.exec_us.max,
            if l.halted { " HALTED" } else { "" }
        );
    }
    if let Some(i) = &s.indoor {
        println!(
            "indoor: {} collision(s), {:.2} m driven ({:.3} m/s), min clearance {:.3} m, {} stop(s), {} recovery(ies), {} saccade(s)",
            i.collisions,
            i.distance_m,
            i.mean_speed_m_s,
            i.min_clearance_m,
            i.stops,
            i.recoveries,
            i.saccades
        );
    }
    if let Some(r) = &s.rsta {
        println!(
            "rsta: {} target(s), {} acquired (s: {:?}), centred {:.3} of {:.1} s tracking, {} false track(s)",
            r.targets,
            r.acquired,
            r.time_to_acquire_s,
            r.centered_fraction,
            r.tracking_s,
            r.false_tracks
        );
    }
    for n in &s.diagnostics.nodes {
        if n.faults > 0 {
            println!(
                "node {}: {} fault(s), {} restart(s), last error: {}",
                n.name,
                n.faults,
                n.restarts,
                n.last_error.as_deref().unwrap_or("-")
            );
        }
    }
}
