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

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::Context as _;
use rcs_apps::indoor::avoid::{AvoidMode, SteeringCommand};
use rcs_apps::indoor::nodes::{
    BehaviorStats, CameraFrame, DivergenceField, Gaze, HazardSnapshot, IndoorEntries,
    IndoorRecorder, IndoorSummary, Overrides, PlantStats,
};
use rcs_apps::rsta::eval::RstaFigures;
use rcs_apps::rsta::output::{RstaEntries, RstaRecorder, RstaSummary};
use rcs_apps::sim::{Pose2, Twist, WorldKind};
use rcs_core::{
    Diagnostics, Hierarchy, RealTimeExecutor, Registry, SimExecutor, SimOutcome, parse_config,
    parse_duration,
};
use rcs_log::observe::{Encoders, HierarchyRecorder, RecordOptions};
use rcs_log::replay::{ChannelMeta, Decoders};
use rcs_log::schema::encode_image_parts;
use rcs_log::{
    ChannelKind, Compression, Decimation, FlushClock, ImageEncoding, PixelFormat, RecordReport,
    RecorderConfig, WhenFull,
};
use rcs_vision::Flow;
use rcs_vision::image::Image;
use rcs_vision::stabilize::StabilizedFrame;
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
    /// Record the whole hierarchy into this MCAP file: every blackboard entry with a
    /// known type, every command and status link; log time is hierarchy time.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,
    /// Chunk compression of --record.
    #[arg(long, default_value = "zstd", value_parser = parse_compression_arg)]
    pub compression: Compression,
    /// Decimate a recorded channel: TOPIC=every:N (every Nth message) or TOPIC=hz:F (at
    /// most F per second of hierarchy time); TOPIC is an entry name, `/entry`,
    /// `/command/NODE` or `/status/NODE` (repeatable). Overrides the hierarchy file's
    /// per-entry `record_every` / `record_max_hz`.
    #[arg(long, value_name = "TOPIC=every:N|hz:F")]
    pub decimate: Vec<String>,
}

/// Parses `--compression`.
pub fn parse_compression_arg(s: &str) -> Result<Compression, String> {
    s.parse().map_err(|e: rcs_log::LogError| e.to_string())
}

/// Parses `--decimate` values into the recorder's decimation table.
///
/// # Errors
/// A value that is not `TOPIC=every:N` or `TOPIC=hz:F` (with N >= 1, F > 0).
pub fn parse_decimations(list: &[String]) -> anyhow::Result<BTreeMap<String, Decimation>> {
    let mut out = BTreeMap::new();
    for s in list {
        let bad = || anyhow::anyhow!("--decimate {s:?}: expected TOPIC=every:N or TOPIC=hz:F");
        let (topic, rule) = s.split_once('=').ok_or_else(bad)?;
        let d = match rule.split_once(':').ok_or_else(bad)? {
            ("every", n) => match n.trim().parse::<u32>() {
                Ok(n) if n >= 1 => Decimation::EveryNth(n),
                _ => return Err(bad()),
            },
            ("hz", f) => match f.trim().parse::<f64>() {
                Ok(f) if f.is_finite() && f > 0.0 => Decimation::MaxHz(f),
                _ => return Err(bad()),
            },
            _ => return Err(bad()),
        };
        if topic.trim().is_empty() {
            return Err(bad());
        }
        out.insert(topic.trim().to_string(), d);
    }
    Ok(out)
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
    if let Err(e) = rcs_vision::nodes::register(&mut r)
        .and_then(|()| rcs_motion::nodes::register(&mut r))
        .and_then(|()| rcs_apps::rsta::nodes::register_with(&mut r, rsta))
    {
        eprintln!("internal error: {e}");
    }
    r
}

// ---- Recording and replay: how the entry types of the known kinds go into a log and
// ---- come back out of one.

/// Encodes a camera frame as a mono8 `foxglove.RawImage`; its gaze goes into the
/// `frame_id` (`camera;epoch=E;pan_rad=P`), so replay restores the frame exactly.
fn encode_camera_frame(
    f: &CameraFrame,
    t: u64,
    images: ImageEncoding,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    let (w, h) = f.image.size();
    let frame_id = format!("camera;epoch={};pan_rad={}", f.epoch, f.pan_rad);
    encode_image_parts(
        w as u32,
        h as u32,
        PixelFormat::Mono8,
        &frame_id,
        f.image.as_slice(),
        t,
        images,
        out,
    )
}

fn encode_gray(
    img: &Image<u8>,
    t: u64,
    images: ImageEncoding,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    let (w, h) = img.size();
    encode_image_parts(
        w as u32,
        h as u32,
        PixelFormat::Mono8,
        "camera",
        img.as_slice(),
        t,
        images,
        out,
    )
}

/// A flow field as JSON: `width`, `height`, row-major `u`, `v` (pixels per frame) and
/// `valid` (0/1).
fn encode_flow(f: &Flow, _t: u64, _i: ImageEncoding, out: &mut Vec<u8>) -> Result<(), String> {
    let (w, h) = f.u.size();
    serde_json::to_writer(
        out,
        &serde_json::json!({"width": w, "height": h, "u": f.u.as_slice(),
            "v": f.v.as_slice(), "valid": f.valid.as_slice()}),
    )
    .map_err(|e| e.to_string())
}

/// A flow field as a colour-wheel rgb8 picture.
fn encode_flow_picture(
    f: &Flow,
    t: u64,
    images: ImageEncoding,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    let pic = rcs_vision::picture::flow_to_rgb(f, None);
    let (w, h) = pic.size();
    encode_image_parts(
        w as u32,
        h as u32,
        PixelFormat::Rgb8,
        "camera",
        pic.as_bytes(),
        t,
        images,
        out,
    )
}

fn encode_field(
    img: &Image<f32>,
    out: &mut Vec<u8>,
    extra: serde_json::Value,
) -> Result<(), String> {
    let (w, h) = img.size();
    let mut v = serde_json::json!({"width": w, "height": h, "data": img.as_slice()});
    if let (Some(m), serde_json::Value::Object(x)) = (v.as_object_mut(), extra) {
        m.extend(x);
    }
    serde_json::to_writer(out, &v).map_err(|e| e.to_string())
}

/// Encoders for every entry and command type of the kinds [`registry`] knows.
pub fn encoders() -> Encoders {
    let mut e = Encoders::with_builtins();
    e.json::<Pose2>("rcs.Pose2")
        .json::<Twist>("rcs.Twist")
        .json::<Gaze>("rcs.Gaze")
        .json::<AvoidMode>("rcs.AvoidMode")
        .json::<SteeringCommand>("rcs.SteeringCommand")
        .json::<PlantStats>("rcs.PlantStats")
        .json::<BehaviorStats>("rcs.BehaviorStats")
        .json::<StabilizedFrame>("rcs.StabilizedFrame")
        .custom::<CameraFrame>(ChannelKind::RawImage, encode_camera_frame)
        .custom::<Image<u8>>(ChannelKind::RawImage, encode_gray)
        .custom::<Arc<Image<u8>>>(ChannelKind::RawImage, |i, t, e, o| encode_gray(i, t, e, o))
        .custom::<HazardSnapshot>(ChannelKind::json("rcs.Hazard"), |h, _, _, o| {
            serde_json::to_writer(
                o,
                &serde_json::json!({"composite": h.composite, "best": h.best}),
            )
            .map_err(|e| e.to_string())
        })
        .custom::<DivergenceField>(ChannelKind::json("rcs.DivergenceField"), |d, _, _, o| {
            encode_field(
                &d.field,
                o,
                serde_json::json!({"pan_rad": d.pan_rad, "epoch": d.epoch}),
            )
        })
        .custom::<Image<f32>>(ChannelKind::json("rcs.ImageF32"), |i, _, _, o| {
            encode_field(i, o, serde_json::json!({}))
        })
        .custom::<Arc<Image<f32>>>(ChannelKind::json("rcs.ImageF32"), |i, _, _, o| {
            encode_field(i, o, serde_json::json!({}))
        })
        .custom::<Flow>(ChannelKind::json("rcs.Flow"), encode_flow)
        .also::<Flow>("picture", ChannelKind::RawImage, encode_flow_picture)
        .custom::<Arc<Flow>>(ChannelKind::json("rcs.Flow"), |f, t, i, o| {
            encode_flow(f, t, i, o)
        })
        .also::<Arc<Flow>>("picture", ChannelKind::RawImage, |f, t, i, o| {
            encode_flow_picture(f, t, i, o)
        });
    e
}

/// A logged image (ROS 2 `sensor_msgs/msg/Image`, Foxglove raw image in CDR or JSON) as
/// an 8-bit gray image, with its `frame_id`.
fn decode_gray(m: &ChannelMeta<'_>, bytes: &[u8]) -> Result<(Image<u8>, String), String> {
    let dec = rcs_log::ros::ImageDecoder::for_channel(m.schema_name, m.message_encoding)
        .ok_or_else(|| {
            format!(
                "topic {} has schema {:?} ({}), not an image",
                m.topic, m.schema_name, m.message_encoding
            )
        })?;
    let mut g = rcs_log::ros::GrayFrame::default();
    dec.decode_into(bytes, &mut g).map_err(|e| e.to_string())?;
    let img =
        Image::from_vec(g.width as usize, g.height as usize, g.data).map_err(|e| e.to_string())?;
    Ok((img, g.frame_id))
}

/// A camera frame from a logged image: the gaze from a `frame_id` written by
/// [`encoders`], else pan 0 and epoch 0 (a foreign camera).
fn decode_camera_frame(m: &ChannelMeta<'_>, bytes: &[u8]) -> Result<CameraFrame, String> {
    let (image, frame_id) = decode_gray(m, bytes)?;
    let mut f = CameraFrame {
        image,
        pan_rad: 0.0,
        epoch: 0,
    };
    for part in frame_id.split(';') {
        if let Some(v) = part.strip_prefix("epoch=") {
            f.epoch = v
                .parse()
                .map_err(|_| format!("frame_id {frame_id:?}: bad epoch"))?;
        } else if let Some(v) = part.strip_prefix("pan_rad=") {
            f.pan_rad = v
                .parse()
                .map_err(|_| format!("frame_id {frame_id:?}: bad pan_rad"))?;
        }
    }
    Ok(f)
}

/// Decoders for the entry types replay can feed (sensor inputs of the known kinds).
pub fn decoders() -> Decoders {
    let mut d = Decoders::with_builtins();
    d.json::<Pose2>()
        .json::<Twist>()
        .json::<AvoidMode>()
        .json::<SteeringCommand>()
        .with_channel::<CameraFrame>(decode_camera_frame)
        .with_channel::<Image<u8>>(|m, b| decode_gray(m, b).map(|(i, _)| i))
        .with_channel::<Arc<Image<u8>>>(|m, b| decode_gray(m, b).map(|(i, _)| Arc::new(i)));
    d
}

/// Starts recording `h` into `path` (simulated runs: wait for the writer rather than
/// drop, chunks bounded in log time so equal runs give equal bytes; real time: drop
/// when full and count, chunks flushed every 250 ms of wall time, zstd compressing on a
/// worker thread of its own so the writer thread only serializes).
pub fn start_recording(
    h: &Hierarchy,
    path: &Path,
    compression: Compression,
    decimation: BTreeMap<String, Decimation>,
    clock_mode: &str,
) -> anyhow::Result<HierarchyRecorder> {
    let simulated = clock_mode != "real_time";
    let config = RecorderConfig {
        compression,
        compression_threads: u32::from(!simulated && compression == Compression::Zstd),
        when_full: if simulated {
            WhenFull::Wait
        } else {
            WhenFull::Drop
        },
        flush_clock: if simulated {
            FlushClock::LogTime
        } else {
            FlushClock::Wall
        },
        ..RecorderConfig::default()
    };
    let options = RecordOptions {
        decimation,
        clock_mode: clock_mode.to_string(),
        skip_links: false,
    };
    HierarchyRecorder::start(h, path, config, &encoders(), &options)
        .with_context(|| format!("recording into {}", path.display()))
}

/// What `--json` says about a recording.
#[derive(Serialize)]
pub struct RecordSummary {
    /// The log written.
    pub path: PathBuf,
    /// Messages written.
    pub written: u64,
    /// Messages dropped because the queue was full (per channel in the log).
    pub dropped: u64,
    /// Size of the log, bytes.
    pub file_bytes: u64,
    /// Entries not recorded (no encoder for their type): `entry: type`.
    pub unrecorded: Vec<String>,
}

impl RecordSummary {
    /// From the recorder's report and its unrecorded entries.
    pub fn new(r: &RecordReport, unrecorded: &[(String, &'static str)]) -> Self {
        RecordSummary {
            path: r.path.clone(),
            written: r.total_written(),
            dropped: r.total_dropped(),
            file_bytes: r.file_bytes,
            unrecorded: unrecorded
                .iter()
                .map(|(e, t)| format!("{e}: {t}"))
                .collect(),
        }
    }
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
    /// The recording, with --record.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub record: Option<RecordSummary>,
    /// Per-level stats, per-node state, links, entries.
    #[serde(flatten)]
    pub diagnostics: Diagnostics,
}

/// The indoor figures in `--json` (sim time is the summary's).
#[derive(Serialize)]
pub struct IndoorFigures {
    /// Collision events.
    pub collisions: usize,
    /// Distance driven, m (forward plus backward).
    pub distance_m: f64,
    /// Distance driven forward, m (the progress the 50% rule counts).
    pub forward_distance_m: f64,
    /// Distance driven backing up, m.
    pub backward_distance_m: f64,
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
            forward_distance_m: s.forward_distance_m,
            backward_distance_m: s.backward_distance_m,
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
    let recorder = match &args.record {
        Some(path) => Some(start_recording(
            &h,
            path,
            args.compression,
            parse_decimations(&args.decimate)?,
            if args.sim { "simulated" } else { "real_time" },
        )?),
        None => None,
    };
    let (mut summary, outputs) =
        execute_with(h, args.sim, args.duration, progress, args.out.as_deref())?;
    if let Some(rec) = recorder {
        let unrecorded = rec.unrecorded.clone();
        let report = rec.finish().context("finishing the recording")?;
        let r = RecordSummary::new(&report, &unrecorded);
        if !args.json {
            eprintln!(
                "recorded {} messages into {} ({} bytes), {} dropped{}",
                r.written,
                r.path.display(),
                r.file_bytes,
                r.dropped,
                if r.unrecorded.is_empty() {
                    String::new()
                } else {
                    format!("; not recorded: {}", r.unrecorded.join(", "))
                }
            );
        }
        summary.record = Some(r);
    }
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
                record: None,
                diagnostics: ex.diagnostics(),
            },
            Outputs { indoor, rsta },
        ))
    } else {
        let mut ex = RealTimeExecutor::new(h);
        let report = ex.run_for(duration).context("real-time run")?;
        // a refused real-time request does not stop the run, but the user asked for it
        let refused = report
            .memory_lock
            .iter()
            .map(|o| ("hierarchy".to_string(), o));
        let refused = refused.chain(report.diagnostics.levels.iter().flat_map(|l| {
            l.realtime
                .iter()
                .map(move |o| (format!("level {}", l.level), o))
        }));
        for (who, o) in refused.filter(|(_, o)| !o.granted) {
            eprintln!("warning: {who}: {o}");
        }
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
                record: None,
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
