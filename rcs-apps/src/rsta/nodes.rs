//! The RSTA hierarchy's node kinds (with rcs-motion's `head_servo` and `base`):
//!
//! | kind | role, level | does |
//! |---|---|---|
//! | `rsta_camera` | SP, servo (every k) | the simulated world ([`Scenario`]): renders an [`RstaFrame`] from the head's and the base's state (none while the head turns faster than the scenario's `render_skip_rate_deg_s`: the frame is written with `rendered: false`); writes the frame's ground truth ([`RstaTruth`], read only by the evaluator) |
//! | `rsta_imo` | SP, prim | every new frame into rcs-vision's [`ImoDetector`] (frames taken during a saccade, or not rendered, are skipped and the detector restarted; optionally another detector while scanning), fragments of one vehicle merged ([`FragmentMerge`], opt-in), and the engaged target's template ([`PatchTracker`]) searched around its predicted position; writes a [`DetectionSet`] |
//! | `rsta_tracks` | WM, prim | the [`Tracker`] on every new detection set; writes the [`TrackSet`] |
//! | `rsta_gaze` | BG, prim | [`GazeControl`]: accepts [`GazeGoal`]s, sends [`HeadMove`]s to the head servo every cycle (stabilized against the base's yaw, predicted over the latency) |
//! | `rsta_engage` | BG, e-move | the [`Engager`]: accepts [`EngageCommand`]s, sends [`GazeGoal`]s; writes the [`Engagement`] |
//! | `rsta_mission` | BG, task | the [`Mission`]: drives the base ([`BaseCommand`]s), sends [`EngageCommand`]s, writes the [`ReportLog`] |
//! | `rsta_evaluator` | SP, prim | not part of the controller: scores each frame's truth against the engagement ([`Evaluator`]); writes [`RstaFigures`] and [`EvalSample`]s (history [`SAMPLE_HISTORY`]) |
//!
//! Ports (wire them to entries in the file): camera `head_state`, `base_state` (read),
//! `frame`, `truth`; imo `frame`, `tracks`, `engagement`, `detections`; tracks `detections`, `tracks`; gaze
//! `base_state`, command port `head`; engage `tracks`, `head_state`, `base_state`,
//! `engagement`, command port `gaze`; mission `engagement`, `reports`, command ports
//! `base` and `engage`; evaluator `truth`, `engagement`, `figures`, `eval_sample`.

use serde::{Deserialize, Serialize};

use rcs_core::{
    BehaviorGeneration, CommandInput, CommandOutput, Context, NodeDecl, NodeError, Params, Ports,
    Reader, Registry, SensoryProcessing, StatusState, WorldModel, Writer,
};
use rcs_motion::nodes::{BaseCommand, BaseState, HeadMove, HeadState};
use rcs_vision::image::Image;
use rcs_vision::imo::{ImoDetections, ImoDetector, ImoParams};

use super::engage::{EngageCommand, EngageMode, EngageParams, Engagement, Engager, Pointing};
use super::eval::{EvalParams, EvalSample, Evaluator, RstaFigures};
use super::gaze::{BaseYaw, GazeControl, GazeControlParams, GazeGoal};
use super::mission::{Mission, MissionParams, Report};
use super::patch::{PatchParams, PatchTracker};
use super::track::{DetectionSet, FragmentMerge, TrackSet, Tracker, TrackerParams};
use super::world::{FrameTruth, Scenario, ScenarioParams};
use crate::sim::SimError;

/// Kind names.
pub const CAMERA: &str = "rsta_camera";
/// Kind name of the IMO SP node.
pub const IMO: &str = "rsta_imo";
/// Kind name of the tracks WM node.
pub const TRACKS: &str = "rsta_tracks";
/// Kind name of the gaze BG node.
pub const GAZE: &str = "rsta_gaze";
/// Kind name of the engagement BG node.
pub const ENGAGE: &str = "rsta_engage";
/// Kind name of the mission BG node.
pub const MISSION: &str = "rsta_mission";
/// Kind name of the evaluator.
pub const EVALUATOR: &str = "rsta_evaluator";
/// Evaluation samples kept in the `eval_sample` entry's history.
pub const SAMPLE_HISTORY: usize = 64;

/// Overrides applied by the node factories (the command line's `--seed`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RstaOverrides {
    /// Replaces the scenario seed of every `rsta_camera`.
    pub seed: Option<u64>,
}

/// A camera frame with the head's and the base's state when it was taken.
#[derive(Clone, Debug, PartialEq)]
pub struct RstaFrame {
    /// The grayscale image.
    pub image: Image<u8>,
    /// Capture time, s.
    pub time_s: f64,
    /// Frame number.
    pub frame_index: u64,
    /// Head pan and tilt (encoders), rad.
    pub head_rad: (f64, f64),
    /// Head pan and tilt rates, rad/s.
    pub head_rate_rad_s: (f64, f64),
    /// Base odometry `[x, y, theta]`.
    pub odom: [f64; 3],
    /// Focal length, pixels (the camera's calibration).
    pub focal_px: f64,
    /// `false` when the image was not rendered (the head turned faster than the
    /// scenario's `render_skip_rate_deg_s`): its pixels are stale and not to be used.
    pub rendered: bool,
}

/// A frame's ground truth (only the evaluator reads it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct RstaTruth {
    /// The truth.
    pub truth: FrameTruth,
    /// Head pan and tilt when taken, rad.
    pub head_rad: (f64, f64),
    /// Frame size.
    pub size: (usize, usize),
}

/// The reports made (the `reports` entry).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ReportLog {
    /// In order.
    pub reports: Vec<Report>,
}

fn err(kind: &str, e: SimError) -> NodeError {
    NodeError::new(format!("{kind}: {e}"))
}

fn missing(what: &'static str) -> NodeError {
    NodeError::new(format!("{what} not configured"))
}

fn secs(ctx: &Context<'_>) -> f64 {
    ctx.now().as_secs_f64()
}

fn latest<T: Copy + Send + Sync + 'static>(r: &mut Option<Reader<T>>) -> Option<T> {
    r.as_mut().and_then(|r| r.read().map(|s| s.value))
}

/// The camera SP node: the world and its rendering.
pub struct CameraNode {
    scenario: Scenario,
    labels: Image<u8>,
    frame_index: u64,
    head: Option<Reader<HeadState>>,
    base: Option<Reader<BaseState>>,
    frame: Option<Writer<RstaFrame>>,
    truth: Option<Writer<RstaTruth>>,
}

impl SensoryProcessing for CameraNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.head = Some(ports.reader("head_state")?);
        self.base = Some(ports.reader("base_state")?);
        self.frame = Some(ports.writer("frame")?);
        self.truth = Some(ports.writer("truth")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let t = secs(ctx);
        let head = latest(&mut self.head).unwrap_or_default();
        let base = latest(&mut self.base).unwrap_or_default();
        let odom = [base.x_m, base.y_m, base.theta_rad];
        let (pan, tilt) = (head.position_rad[0], head.position_rad[1]);
        let render = self
            .scenario
            .params()
            .render_skip_rate_deg_s
            .is_none_or(|r| {
                let r = r.to_radians();
                head.velocity_rad_s[0].abs() <= r && head.velocity_rad_s[1].abs() <= r
            });
        let cam = self.scenario.camera(t, odom, pan, tilt);
        let (w, h) = self.scenario.size();
        let index = self.frame_index;
        self.frame_index += 1;
        let scenario = &self.scenario;
        let labels = &mut self.labels;
        let mut result = Ok(());
        let out = self.frame.as_mut().ok_or_else(|| missing("camera frame"))?;
        out.write_reusing(
            ctx.now(),
            || RstaFrame {
                image: Image::new(w, h),
                time_s: 0.0,
                frame_index: 0,
                head_rad: (0.0, 0.0),
                head_rate_rad_s: (0.0, 0.0),
                odom: [0.0; 3],
                focal_px: 1.0,
                rendered: false,
            },
            |f| {
                f.time_s = t;
                f.frame_index = index;
                f.head_rad = (pan, tilt);
                f.head_rate_rad_s = (head.velocity_rad_s[0], head.velocity_rad_s[1]);
                f.odom = odom;
                f.focal_px = cam.intrinsics.focal_px;
                f.rendered = render;
                if render {
                    result = scenario.render_into(
                        t,
                        &cam,
                        &mut f.image.view_mut(),
                        &mut labels.view_mut(),
                    );
                }
            },
        );
        result.map_err(|e| err(CAMERA, e))?;
        let truth = if render {
            self.scenario.truth(t, odom, &cam, &self.labels.view())
        } else {
            self.scenario.truth_projected(t, odom, &cam)
        };
        if let Some(wr) = &mut self.truth {
            wr.write(
                ctx.now(),
                RstaTruth {
                    truth,
                    head_rad: (pan, tilt),
                    size: (w, h),
                },
            );
        }
        Ok(())
    }
}

/// Parameters of `rsta_imo`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImoNodeParams {
    /// The detector's parameters.
    pub imo: ImoParams,
    /// Frames taken while the head turns faster than this are skipped (and the detector
    /// restarted), degrees per second.
    pub skip_rate_deg_s: f64,
    /// Detections larger than this fraction of the frame are dropped.
    pub max_area_fraction: f64,
    /// The engaged target's template tracker.
    pub patch: PatchParams,
    /// Merging of a vehicle's fragments into one detection.
    pub merge: FragmentMerge,
    /// The detector's parameters while the engagement scans or stands (`None`: `imo`
    /// always), e.g. a coarser `working_level` to save time while no target is engaged.
    /// The detector in use restarts when the engagement switches between the two.
    pub scan_imo: Option<ImoParams>,
}

impl Default for ImoNodeParams {
    fn default() -> Self {
        Self {
            imo: ImoParams::default(),
            skip_rate_deg_s: 30.0,
            max_area_fraction: 0.2,
            patch: PatchParams::default(),
            merge: FragmentMerge::default(),
            scan_imo: None,
        }
    }
}

/// The independent-motion SP node: rcs-vision's detector on every frame, and the
/// engaged target's template tracker ([`PatchTracker`]) around its predicted position.
pub struct ImoNode {
    params: ImoNodeParams,
    detector: ImoDetector,
    /// The detector while scanning ([`ImoNodeParams::scan_imo`]).
    scan_detector: Option<ImoDetector>,
    /// Whether the last frame went to `scan_detector`.
    scan_last: bool,
    imo: ImoDetections,
    patch: PatchTracker,
    dets: DetectionSet,
    input: Option<Reader<RstaFrame>>,
    tracks: Option<Reader<TrackSet>>,
    engagement: Option<Reader<Engagement>>,
    out: Option<Writer<DetectionSet>>,
}

impl ImoNode {
    /// The template tracker's part of a frame: seed, search and confirm the engaged
    /// target's template, putting its match first in `self.dets`.
    fn track_patch(&mut self, img: &rcs_vision::image::ImageView<'_, u8>, eng: Option<Engagement>) {
        if !self.params.patch.enabled {
            return;
        }
        let t = self.dets.time_s;
        let engaged = eng.filter(|e| {
            matches!(
                e.mode,
                EngageMode::Acquiring
                    | EngageMode::Tracking
                    | EngageMode::Predicting
                    | EngageMode::Searching
            )
        });
        let track = engaged.and_then(|e| {
            let id = e.target_id?;
            let r = self.tracks.as_mut()?;
            let g = r.read()?;
            g.value.get(id).copied()
        });
        let Some(track) = track else {
            self.patch.clear();
            return;
        };
        let (az, tilt) = track.predict(t);
        let Some(predicted) = self.dets.project(az, tilt) else {
            return;
        };
        // The detector's objects near the prediction (the nearest seeds, any confirms).
        let gate = self.params.patch.seed_gate_px;
        let (cx, cy) = (
            (self.dets.size.0 as f64 - 1.0) / 2.0,
            (self.dets.size.1 as f64 - 1.0) / 2.0,
        );
        let nearest = |d: &DetectionSet, at: (f64, f64)| {
            d.objects
                .iter()
                .enumerate()
                .filter(|(_, o)| !o.patch)
                .map(|(j, o)| {
                    let (x, y) = (o.offset_px.0 + cx, o.offset_px.1 + cy);
                    (j, (x - at.0).hypot(y - at.1))
                })
                .filter(|x| x.1 <= gate)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|x| x.0)
        };
        let seed = |p: &mut PatchTracker, d: &DetectionSet, j: usize| {
            let o = &d.objects[j];
            let b = o.bbox;
            p.cut(
                img,
                track.id,
                (o.offset_px.0 + cx, o.offset_px.1 + cy),
                (b.x1 - b.x0 + 1, b.y1 - b.y0 + 1),
                t,
            )
        };
        if self.patch.id() != Some(track.id) {
            self.patch.clear();
            if let Some(j) = nearest(&self.dets, predicted) {
                seed(&mut self.patch, &self.dets, j);
            }
            return;
        }
        let Some(m) = self.patch.search(img, track.id, predicted) else {
            // Lost by the template: a detection near the prediction re-seeds it.
            if let Some(j) = nearest(&self.dets, predicted) {
                seed(&mut self.patch, &self.dets, j);
            }
            return;
        };
        // The detector's objects on the match confirm it (and are the same object).
        let (hw, hh) = (m.size.0 as f64 / 2.0 + 2.0, m.size.1 as f64 / 2.0 + 2.0);
        let before = self.dets.objects.len();
        self.dets.objects.retain(|o| {
            let (x, y) = (o.offset_px.0 + cx, o.offset_px.1 + cy);
            o.patch || (x - m.x).abs() > hw || (y - m.y).abs() > hh
        });
        if self.dets.objects.len() < before {
            self.patch.confirm(t);
        }
        if !self.patch.fresh(t) {
            self.patch.clear();
            return;
        }
        self.dets.push_front_at(m.x, m.y, m.size, m.ncc);
        if m.ncc < self.patch.params().refresh_ncc {
            self.patch.recut(img, (m.x, m.y));
        }
    }
}

impl SensoryProcessing for ImoNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.reader("frame")?);
        self.out = Some(ports.writer("detections")?);
        self.tracks = Some(ports.reader("tracks")?);
        self.engagement = Some(ports.reader("engagement")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let eng = latest(&mut self.engagement);
        let input = self.input.as_mut().ok_or_else(|| missing("imo input"))?;
        let Some(g) = input.read_changed() else {
            return Ok(());
        };
        let f = &g.value;
        let skip = self.params.skip_rate_deg_s.to_radians();
        let skipped =
            !f.rendered || f.head_rate_rad_s.0.abs() > skip || f.head_rate_rad_s.1.abs() > skip;
        let scan = self.scan_detector.is_some()
            && eng.is_none_or(|e| matches!(e.mode, EngageMode::Scanning | EngageMode::Standing));
        let switched = scan != self.scan_last;
        self.scan_last = scan;
        let detector = match &mut self.scan_detector {
            Some(d) if scan => d,
            _ => &mut self.detector,
        };
        if skipped || switched {
            detector.reset();
        }
        if skipped {
            self.imo.objects.clear();
        } else {
            detector
                .process(&f.image.view(), &mut self.imo)
                .map_err(|e| NodeError::new(format!("{IMO}: {e}")))?;
        }
        self.dets.fill_from(
            &self.imo,
            f.frame_index,
            f.time_s,
            f.head_rad,
            f.odom[2],
            f.focal_px,
            f.image.size(),
            self.params.max_area_fraction,
        );
        if skipped {
            self.dets.skipped = true;
            self.dets.objects.clear();
        }
        self.dets.merge_fragments(&self.params.merge);
        if f.rendered {
            let image = f.image.view();
            self.track_patch(&image, eng);
        }
        drop(g);
        let dets = &self.dets;
        let out = self.out.as_mut().ok_or_else(|| missing("imo output"))?;
        out.write_reusing(ctx.now(), DetectionSet::new, |d| d.clone_from(dets));
        Ok(())
    }
}

/// The tracks WM node.
pub struct TracksNode {
    tracker: Tracker,
    input: Option<Reader<DetectionSet>>,
    out: Option<Writer<TrackSet>>,
}

impl WorldModel for TracksNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.reader("detections")?);
        self.out = Some(ports.writer("tracks")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(|| missing("tracks input"))?;
        let Some(g) = input.read_changed() else {
            return Ok(());
        };
        self.tracker.update(&g.value);
        let t = g.value.time_s;
        drop(g);
        let tracker = &self.tracker;
        if let Some(w) = &mut self.out {
            w.write_reusing(
                ctx.now(),
                || TrackSet {
                    time_s: 0.0,
                    tracks: Vec::with_capacity(super::track::MAX_TRACKS),
                },
                |s| tracker.write_into(t, s),
            );
        }
        Ok(())
    }
}

/// The gaze BG node.
pub struct GazeNode {
    control: GazeControl,
    goal: GazeGoal,
    input: Option<CommandInput<GazeGoal>>,
    head: Option<CommandOutput<HeadMove>>,
    base: Option<Reader<BaseState>>,
}

impl BehaviorGeneration for GazeNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.head = Some(ports.command_output("head")?);
        self.base = Some(ports.reader("base_state")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(|| missing("gaze input"))?;
        if let Some(c) = input.read_new() {
            self.goal = c.value;
            drop(c);
            input.report(ctx.now(), StatusState::Executing, 0.0);
        }
        let base = latest(&mut self.base).unwrap_or_default();
        let yaw = BaseYaw {
            yaw_rad: base.theta_rad,
            yaw_rate_rad_s: base.omega_rad_s,
        };
        if let Some((pan, tilt)) = self.control.update(&self.goal, secs(ctx), &yaw)
            && let Some(h) = &mut self.head
        {
            h.send(
                ctx.now(),
                HeadMove {
                    target_rad: [pan, tilt, 0.0, 0.0],
                },
            );
        }
        Ok(())
    }
}

/// The engagement BG node.
pub struct EngageNode {
    engager: Engager,
    empty: TrackSet,
    last_goal: Option<GazeGoal>,
    given_up: u32,
    input: Option<CommandInput<EngageCommand>>,
    gaze: Option<CommandOutput<GazeGoal>>,
    tracks: Option<Reader<TrackSet>>,
    head: Option<Reader<HeadState>>,
    base: Option<Reader<BaseState>>,
    out: Option<Writer<Engagement>>,
}

impl BehaviorGeneration for EngageNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.gaze = Some(ports.command_output("gaze")?);
        self.tracks = Some(ports.reader("tracks")?);
        self.head = Some(ports.reader("head_state")?);
        self.base = Some(ports.reader("base_state")?);
        self.out = Some(ports.writer("engagement")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let now = secs(ctx);
        let head = latest(&mut self.head).unwrap_or_default();
        let base = latest(&mut self.base).unwrap_or_default();
        let at = Pointing {
            head_rad: (head.position_rad[0], head.position_rad[1]),
            yaw_rad: base.theta_rad,
        };
        let input = self.input.as_mut().ok_or_else(|| missing("engage input"))?;
        if let Some(c) = input.read_new() {
            let cmd = c.value;
            drop(c);
            self.engager.command(cmd, now, &at);
            input.report(ctx.now(), StatusState::Executing, 0.0);
        }
        let reader = self.tracks.as_mut().ok_or_else(|| missing("tracks"))?;
        let guard = reader.read();
        let tracks = guard.as_ref().map_or(&self.empty, |g| &g.value);
        let goal = self.engager.update(now, tracks, &at);
        drop(guard);
        if self.last_goal != Some(goal)
            && let Some(g) = &mut self.gaze
        {
            g.send(ctx.now(), goal);
            self.last_goal = Some(goal);
        }
        let state = *self.engager.state();
        if state.given_up != self.given_up {
            self.given_up = state.given_up;
            input.report(
                ctx.now(),
                StatusState::Error(std::sync::Arc::from("target lost: searched, gave up")),
                0.0,
            );
        }
        if let Some(w) = &mut self.out {
            w.write(ctx.now(), state);
        }
        Ok(())
    }
}

/// The mission BG node.
pub struct MissionNode {
    mission: Mission,
    engagement: Option<Reader<Engagement>>,
    reports: Option<Writer<ReportLog>>,
    log: ReportLog,
    base: Option<CommandOutput<BaseCommand>>,
    engage: Option<CommandOutput<EngageCommand>>,
}

impl BehaviorGeneration for MissionNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.engagement = Some(ports.reader("engagement")?);
        self.reports = Some(ports.writer("reports")?);
        self.base = Some(ports.command_output("base")?);
        self.engage = Some(ports.command_output("engage")?);
        Ok(())
    }

    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if let Some(w) = &mut self.reports {
            w.write(ctx.now(), self.log.clone());
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let now = secs(ctx);
        let (v, w) = self.mission.drive(now);
        if let Some(b) = &mut self.base {
            b.send(
                ctx.now(),
                BaseCommand {
                    v_m_s: v,
                    omega_rad_s: w,
                },
            );
        }
        let eng = latest(&mut self.engagement);
        let (report, cmd) = self.mission.update(now, eng.as_ref());
        if let (Some(c), Some(e)) = (cmd, &mut self.engage) {
            e.send(ctx.now(), c);
        }
        if let Some(r) = report {
            // A report is rare (seconds apart): the log grows then, not every cycle.
            self.log.reports.push(r);
            if let Some(w) = &mut self.reports {
                let log = &self.log;
                w.write_reusing(ctx.now(), ReportLog::default, |l| {
                    l.reports.clone_from(&log.reports)
                });
            }
        }
        Ok(())
    }
}

/// The evaluator node (not part of the controller).
pub struct EvaluatorNode {
    evaluator: Evaluator,
    truth: Option<Reader<RstaTruth>>,
    engagement: Option<Reader<Engagement>>,
    figures: Option<Writer<RstaFigures>>,
    sample: Option<Writer<EvalSample>>,
}

impl SensoryProcessing for EvaluatorNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.truth = Some(ports.reader("truth")?);
        self.engagement = Some(ports.reader("engagement")?);
        self.figures = Some(ports.writer("figures")?);
        self.sample = Some(ports.writer("eval_sample")?);
        Ok(())
    }

    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if let Some(w) = &mut self.figures {
            w.write(ctx.now(), self.evaluator.figures());
        }
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let truth = self.truth.as_mut().ok_or_else(|| missing("truth"))?;
        let Some(t) = truth.read_changed().map(|g| g.value) else {
            return Ok(());
        };
        let eng = latest(&mut self.engagement);
        let sample = self
            .evaluator
            .frame(&t.truth, t.size.0, t.size.1, t.head_rad, eng.as_ref());
        if let Some(w) = &mut self.sample {
            w.write(ctx.now(), sample);
        }
        let ev = &self.evaluator;
        if let Some(w) = &mut self.figures {
            w.write_reusing(ctx.now(), RstaFigures::default, |f| ev.figures_into(f));
        }
        Ok(())
    }
}

/// Registers the RSTA kinds (module docs).
///
/// # Errors
/// A kind of the same name is already registered.
pub fn register(registry: &mut Registry) -> Result<(), rcs_core::Error> {
    register_with(registry, RstaOverrides::default())
}

/// [`register`] with overrides of the scenario (`--seed`).
///
/// # Errors
/// A kind of the same name is already registered.
pub fn register_with(
    registry: &mut Registry,
    overrides: RstaOverrides,
) -> Result<(), rcs_core::Error> {
    registry.register(CAMERA, move |p: &Params| {
        let mut q: ScenarioParams = p.parse()?;
        if let Some(s) = overrides.seed {
            q.seed = s;
        }
        let scenario = Scenario::new(q).map_err(|e| err(CAMERA, e))?;
        let (w, h) = scenario.size();
        Ok(NodeDecl::sp(CameraNode {
            scenario,
            labels: Image::new(w, h),
            frame_index: 0,
            head: None,
            base: None,
            frame: None,
            truth: None,
        })
        .reads::<HeadState>("head_state")
        .reads::<BaseState>("base_state")
        .writes::<RstaFrame>("frame")
        .writes::<RstaTruth>("truth"))
    })?;
    registry.register(IMO, |p: &Params| {
        let q: ImoNodeParams = p.parse()?;
        q.merge.validate().map_err(|e| err(IMO, e))?;
        let detector =
            ImoDetector::new(q.imo.clone()).map_err(|e| NodeError::new(format!("{IMO}: {e}")))?;
        let scan_detector = q
            .scan_imo
            .clone()
            .map(ImoDetector::new)
            .transpose()
            .map_err(|e| NodeError::new(format!("{IMO}: scan_imo: {e}")))?;
        let patch = PatchTracker::new(q.patch.clone()).map_err(|e| err(IMO, e))?;
        Ok(NodeDecl::sp(ImoNode {
            params: q,
            detector,
            scan_detector,
            scan_last: false,
            imo: ImoDetections::new(),
            patch,
            dets: DetectionSet::new(),
            input: None,
            tracks: None,
            engagement: None,
            out: None,
        })
        .reads::<RstaFrame>("frame")
        .reads::<TrackSet>("tracks")
        .reads::<Engagement>("engagement")
        .writes::<DetectionSet>("detections"))
    })?;
    registry.register(TRACKS, |p: &Params| {
        let q: TrackerParams = p.parse()?;
        Ok(NodeDecl::wm(TracksNode {
            tracker: Tracker::new(q).map_err(|e| err(TRACKS, e))?,
            input: None,
            out: None,
        })
        .reads::<DetectionSet>("detections")
        .writes::<TrackSet>("tracks"))
    })?;
    registry.register(GAZE, |p: &Params| {
        let q: GazeControlParams = p.parse()?;
        Ok(NodeDecl::bg(GazeNode {
            control: GazeControl::new(q).map_err(|e| err(GAZE, e))?,
            goal: GazeGoal::Hold,
            input: None,
            head: None,
            base: None,
        })
        .accepts::<GazeGoal>()
        .commands::<HeadMove>("head")
        .reads::<BaseState>("base_state"))
    })?;
    registry.register(ENGAGE, |p: &Params| {
        let q: EngageParams = p.parse()?;
        Ok(NodeDecl::bg(EngageNode {
            engager: Engager::new(q).map_err(|e| err(ENGAGE, e))?,
            empty: TrackSet::default(),
            last_goal: None,
            given_up: 0,
            input: None,
            gaze: None,
            tracks: None,
            head: None,
            base: None,
            out: None,
        })
        .accepts::<EngageCommand>()
        .commands::<GazeGoal>("gaze")
        .reads::<TrackSet>("tracks")
        .reads::<HeadState>("head_state")
        .reads::<BaseState>("base_state")
        .writes::<Engagement>("engagement"))
    })?;
    registry.register(MISSION, |p: &Params| {
        let q: MissionParams = p.parse()?;
        Ok(NodeDecl::bg(MissionNode {
            mission: Mission::new(q).map_err(|e| err(MISSION, e))?,
            engagement: None,
            reports: None,
            log: ReportLog {
                reports: Vec::with_capacity(256),
            },
            base: None,
            engage: None,
        })
        .reads::<Engagement>("engagement")
        .writes::<ReportLog>("reports")
        .commands::<BaseCommand>("base")
        .commands::<EngageCommand>("engage"))
    })?;
    registry.register(EVALUATOR, |p: &Params| {
        let q: EvalParams = p.parse()?;
        Ok(NodeDecl::sp(EvaluatorNode {
            evaluator: Evaluator::new(q).map_err(|e| err(EVALUATOR, e))?,
            truth: None,
            engagement: None,
            figures: None,
            sample: None,
        })
        .reads::<RstaTruth>("truth")
        .reads::<Engagement>("engagement")
        .writes::<RstaFigures>("figures")
        .writes_with_history::<EvalSample>("eval_sample", SAMPLE_HISTORY))
    })?;
    Ok(())
}
