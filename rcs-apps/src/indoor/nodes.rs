//! The indoor-avoidance hierarchy's node kinds (the paper's Figure 12), composed as
//! [`ClosedLoop`](super::ClosedLoop) composes them, but as RCS nodes on their levels:
//!
//! | kind | role, level | does |
//! |---|---|---|
//! | `indoor_plant` | BG, servo | the [`World`], the robot ([`Robot`]: rcs-motion's base controller with its limits and watchdog, the footprint, stalls at contact), the gaze (pan stabilisation, saccades); accepts [`Twist`] set points; writes `pose` (true, for the camera), `odometry` (for the behaviour), `gaze`, `stats`, and the world once |
//! | `indoor_camera` | SP, servo (every k) | renders a [`CameraFrame`] from `pose` and `gaze` (`write_reusing`) |
//! | `indoor_divergence` | SP, e-move | every new frame into [`CamusDivergence`]; writes a [`DivergenceField`] and the flow when fresh |
//! | `indoor_behavior` | BG, prim | the [`Avoider`] on any fresh divergence and the odometry (stall check); sends [`SteeringCommand`]s; writes `mode`, `hazard` |
//! | `indoor_base` | BG, prim (every k) | reads its single-buffered command (only the newest is seen) and hands the set point to the plant |
//!
//! Default port names (wire them to entries in the file): plant `world`, `pose`,
//! `odometry`, `gaze`, `stats`, reads `mode`; camera `world`, `pose`, `gaze`, `frame`;
//! divergence `frame`, `divergence`, `flow`; behaviour `divergence`, `odometry`, `gaze`,
//! `mode`, `hazard`, command port `base`; base command port `plant`.
//!
//! The behaviour sees only the divergence, the gaze and the odometry (no true pose, no
//! range): the camera alone reads the true `pose`, to render.
//!
//! Resets: a saccade or the end of a turn in place bumps the gaze `epoch`; the divergence
//! node restarts its flow when a frame's epoch differs from the previous frame's, and the
//! behaviour ignores divergence from an older epoch (as the harness's `reset`).
//!
//! [`IndoorRecorder`] samples a running hierarchy's entries for the run's summary and
//! pictures (`rcs run --sim --out DIR`).

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use rcs_core::{
    BehaviorGeneration, Blackboard, CommandInput, CommandOutput, Context, NodeDecl, NodeError,
    Params, Ports, Reader, Registry, SensoryProcessing, Stamped, StatusState, Writer,
};
use rcs_vision::Flow;
use rcs_vision::image::Image;

use super::avoid::{
    AvoidMode, AvoidParams, Avoider, DivergenceObservation, OdometryReading, SteeringCommand,
};
use super::harness::{DivergenceSource, SACCADE_LEAD_S};
use super::vision::{CamusDivergence, VisionParams};
use crate::sim::geom::{Vec2, wrap_angle};
use crate::sim::{
    Camera, CameraParams, CollisionEvent, Pose2, Robot, SimError, Twist, World, WorldKind,
    WorldParams, check, default_base_params,
};
use rcs_motion::base::BaseParams;

/// Overrides applied by the node factories (the command line's `--world` and `--seed`).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Overrides {
    /// Replaces the world kind of every `indoor_plant`.
    pub world: Option<WorldKind>,
    /// Replaces the world seed of every `indoor_plant`.
    pub seed: Option<u64>,
}

/// The gaze: camera pan relative to the base, and the epoch (bumped at each saccade or
/// end of a turn in place: frames of different epochs must not be mixed in one flow).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Gaze {
    /// Pan, radians, positive left.
    pub pan_rad: f64,
    /// Epoch.
    pub epoch: u64,
}

/// A rendered camera frame with the gaze it was taken at.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    /// The grayscale image.
    pub image: Image<u8>,
    /// Pan when taken, radians.
    pub pan_rad: f64,
    /// Gaze epoch when taken.
    pub epoch: u64,
}

/// A fresh divergence field (1/s) with the gaze of its newest frame.
#[derive(Clone, Debug, PartialEq)]
pub struct DivergenceField {
    /// Median-filtered divergence, 1/s.
    pub field: Image<f32>,
    /// Pan of the newest frame, radians.
    pub pan_rad: f64,
    /// Gaze epoch of the newest frame.
    pub epoch: u64,
}

/// The behaviour's hazard state after a fresh divergence field.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct HazardSnapshot {
    /// Composite hazard over the candidate headings.
    pub composite: Vec<f32>,
    /// Index of the chosen candidate.
    pub best: usize,
}

/// What the plant measured so far.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct PlantStats {
    /// Simulated time, s.
    pub time_s: f64,
    /// Distance driven, m (forward and backward alike).
    pub distance_m: f64,
    /// Distance driven forwards, m.
    pub forward_distance_m: f64,
    /// Collision events.
    pub collisions: usize,
    /// When and where each collision began.
    pub collision_events: Vec<CollisionEvent>,
    /// Smallest footprint clearance, m.
    pub min_clearance_m: f64,
    /// Saccades of the gaze.
    pub saccades: usize,
    /// Footprint radius, m.
    pub robot_radius_m: f64,
}

/// The behaviour's counters.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct BehaviorStats {
    /// Imminent-collision stops.
    pub stops: usize,
    /// Boxed-in recoveries.
    pub recoveries: usize,
    /// Stalls told by odometry.
    pub stalls: usize,
    /// Fresh divergence fields used.
    pub divergence_updates: usize,
}

fn node_err(e: SimError) -> NodeError {
    NodeError::new(e.to_string())
}

fn missing(what: &'static str) -> NodeError {
    NodeError::new(format!("{what} not configured"))
}

/// Parameters of `indoor_plant`.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantParams {
    /// The world.
    pub world: WorldParams,
    /// The base (rcs-motion's `BaseParams`: limits, acceleration limits, watchdog; by
    /// default [`default_base_params`]).
    pub base: BaseParams,
    /// Footprint radius, m.
    pub robot_radius_m: f64,
    /// Largest gaze offset from the heading before a saccade, degrees.
    pub max_gaze_deg: f64,
    /// Stabilise the camera against the base's rotation while wandering.
    pub stabilize_gaze: bool,
}

impl Default for PlantParams {
    fn default() -> Self {
        Self {
            world: WorldParams::default(),
            base: default_base_params(),
            robot_radius_m: 0.2,
            max_gaze_deg: 20.0,
            stabilize_gaze: true,
        }
    }
}

impl PlantParams {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SimError> {
        self.world.validate()?;
        self.base
            .validate()
            .map_err(|e| SimError::Motion(e.to_string()))?;
        check(
            self.robot_radius_m > 0.0,
            "robot_radius_m",
            self.robot_radius_m,
            "must be positive",
        )?;
        check(
            self.max_gaze_deg > 0.0,
            "max_gaze_deg",
            self.max_gaze_deg,
            "must be positive",
        )
    }
}

/// The servo-level plant: world, base, footprint, gaze.
pub struct Plant {
    params: PlantParams,
    world: Arc<World>,
    robot: Robot,
    pan_rad: f64,
    epoch: u64,
    saccades: usize,
    last_mode: AvoidMode,
    input: Option<CommandInput<Twist>>,
    mode: Option<Reader<AvoidMode>>,
    world_out: Option<Writer<Arc<World>>>,
    pose_out: Option<Writer<Pose2>>,
    odometry_out: Option<Writer<OdometryReading>>,
    gaze_out: Option<Writer<Gaze>>,
    stats_out: Option<Writer<PlantStats>>,
}

impl Plant {
    /// A plant with `params`.
    ///
    /// # Errors
    /// Bad parameters or a world that cannot be generated.
    pub fn new(params: PlantParams) -> Result<Self, SimError> {
        params.validate()?;
        let world = World::from_params(&params.world)?;
        let robot = Robot::new(params.base.clone(), world.start, params.robot_radius_m)?;
        Ok(Self {
            world: Arc::new(world),
            robot,
            params,
            pan_rad: 0.0,
            epoch: 0,
            saccades: 0,
            last_mode: AvoidMode::Wander,
            input: None,
            mode: None,
            world_out: None,
            pose_out: None,
            odometry_out: None,
            gaze_out: None,
            stats_out: None,
        })
    }

    fn publish(&mut self, ctx: &Context<'_>) {
        let now = ctx.now();
        if let Some(w) = &mut self.pose_out {
            w.write(now, self.robot.pose);
        }
        if let Some(w) = &mut self.odometry_out {
            // Exact odometry in simulation; zero forward speed while stalled.
            w.write(
                now,
                OdometryReading::new(self.robot.pose.yaw, self.robot.twist().v_m_s),
            );
        }
        if let Some(w) = &mut self.gaze_out {
            w.write(
                now,
                Gaze {
                    pan_rad: self.pan_rad,
                    epoch: self.epoch,
                },
            );
        }
        let robot = &self.robot;
        let saccades = self.saccades;
        if let Some(w) = &mut self.stats_out {
            let fill = |s: &mut PlantStats| {
                s.time_s = robot.time_s();
                s.distance_m = robot.distance_m();
                s.forward_distance_m = robot.forward_distance_m();
                s.collisions = robot.collisions.count();
                s.collision_events.clear();
                s.collision_events
                    .extend_from_slice(robot.collisions.events());
                s.min_clearance_m = robot.collisions.min_clearance();
                s.saccades = saccades;
                s.robot_radius_m = robot.collisions.radius();
            };
            w.write_reusing(now, PlantStats::default, fill);
        }
    }
}

impl BehaviorGeneration for Plant {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.mode = Some(ports.reader("mode")?);
        self.world_out = Some(ports.writer("world")?);
        self.pose_out = Some(ports.writer("pose")?);
        self.odometry_out = Some(ports.writer("odometry")?);
        self.gaze_out = Some(ports.writer("gaze")?);
        self.stats_out = Some(ports.writer("stats")?);
        Ok(())
    }

    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if let Some(w) = &mut self.world_out {
            w.write(ctx.now(), Arc::clone(&self.world));
        }
        self.publish(ctx);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(|| missing("plant input"))?;
        if let Some(s) = input.read_new() {
            let set_point = s.value;
            drop(s);
            match self.robot.command(set_point) {
                Ok(()) => input.report(ctx.now(), StatusState::Executing, 0.0),
                Err(e) => {
                    input.report(ctx.now(), StatusState::Error(Arc::from(e.to_string())), 0.0)
                }
            }
        }
        let mode = self
            .mode
            .as_mut()
            .and_then(|r| r.read().map(|s| s.value))
            .unwrap_or(AvoidMode::Wander);
        let yaw_before = self.robot.pose.yaw;
        self.robot.step(&self.world, ctx.dt_s());
        let turned = wrap_angle(self.robot.pose.yaw - yaw_before);
        let wandering = matches!(mode, AvoidMode::Wander | AvoidMode::Settle);
        if wandering && self.params.stabilize_gaze {
            self.pan_rad -= turned;
            let max = self.params.max_gaze_deg.to_radians();
            if self.pan_rad.abs() > max {
                let ahead = self.robot.twist().omega_rad_s * SACCADE_LEAD_S;
                self.pan_rad = ahead.clamp(-0.5 * max, 0.5 * max);
                self.saccades += 1;
                self.epoch += 1;
            }
        } else {
            self.pan_rad = 0.0;
        }
        if matches!(self.last_mode, AvoidMode::TurnAway | AvoidMode::Recover)
            && mode == AvoidMode::Settle
        {
            self.epoch += 1;
        }
        self.last_mode = mode;
        self.publish(ctx);
        Ok(())
    }
}

/// The camera SP node.
pub struct CameraNode {
    camera: Camera,
    world: Option<Reader<Arc<World>>>,
    world_now: Option<Arc<Stamped<Arc<World>>>>,
    pose: Option<Reader<Pose2>>,
    gaze: Option<Reader<Gaze>>,
    out: Option<Writer<CameraFrame>>,
}

impl SensoryProcessing for CameraNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.world = Some(ports.reader("world")?);
        self.pose = Some(ports.reader("pose")?);
        self.gaze = Some(ports.reader("gaze")?);
        self.out = Some(ports.writer("frame")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if self.world_now.is_none() {
            self.world_now = self.world.as_mut().and_then(Reader::latest_arc);
        }
        let Some(world) = &self.world_now else {
            return Ok(());
        };
        let Some(pose) = self.pose.as_mut().and_then(|r| r.read().map(|s| s.value)) else {
            return Ok(());
        };
        let gaze = self
            .gaze
            .as_mut()
            .and_then(|r| r.read().map(|s| s.value))
            .unwrap_or_default();
        let (w, h) = (self.camera.params().width, self.camera.params().height);
        let out = self.out.as_mut().ok_or_else(|| missing("camera output"))?;
        let camera = &mut self.camera;
        let mut result = Ok(());
        out.write_reusing(
            ctx.now(),
            || CameraFrame {
                image: Image::new(w, h),
                pan_rad: 0.0,
                epoch: 0,
            },
            |f| {
                f.pan_rad = gaze.pan_rad;
                f.epoch = gaze.epoch;
                result = camera.render_into(&world.value, pose, gaze.pan_rad, &mut f.image);
            },
        );
        result.map_err(node_err)
    }
}

/// Frames the divergence node keeps in its entry's history (more than the frames per
/// e-move cycle).
pub const FRAME_HISTORY: usize = 8;

/// The divergence SP node: every new frame since its last cycle into [`CamusDivergence`].
pub struct DivergenceNode {
    source: CamusDivergence,
    last_seq: u64,
    last_epoch: Option<u64>,
    frames: Vec<Arc<Stamped<CameraFrame>>>,
    updates: usize,
    input: Option<Reader<CameraFrame>>,
    out: Option<Writer<DivergenceField>>,
    flow_out: Option<Writer<Flow>>,
}

impl SensoryProcessing for DivergenceNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.reader("frame")?);
        self.out = Some(ports.writer("divergence")?);
        self.flow_out = Some(ports.writer("flow")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_ref().ok_or_else(|| missing("frame input"))?;
        input.history(FRAME_HISTORY, &mut self.frames);
        let mut fresh: Option<(f64, u64)> = None;
        // Oldest first.
        for f in self.frames.iter().rev() {
            if f.seq <= self.last_seq {
                continue;
            }
            self.last_seq = f.seq;
            if self.last_epoch.is_some_and(|e| e != f.value.epoch) {
                self.source.reset();
                fresh = None;
            }
            self.last_epoch = Some(f.value.epoch);
            if self
                .source
                .push_frame(&f.value.image, f.time.as_secs_f64())
                .map_err(node_err)?
            {
                fresh = Some((f.value.pan_rad, f.value.epoch));
            }
        }
        self.frames.clear();
        let Some((pan_rad, epoch)) = fresh else {
            return Ok(());
        };
        self.updates += 1;
        let now = ctx.now();
        let source = &self.source;
        if let Some(w) = &mut self.out {
            w.write_reusing(
                now,
                || DivergenceField {
                    field: Image::new(0, 0),
                    pan_rad: 0.0,
                    epoch: 0,
                },
                |d| {
                    d.field.clone_from(source.divergence());
                    d.pan_rad = pan_rad;
                    d.epoch = epoch;
                },
            );
        }
        if let Some(w) = &mut self.flow_out {
            w.write_reusing(now, || Flow::new(0, 0), |f| f.clone_from(source.flow()));
        }
        Ok(())
    }
}

/// The behaviour BG node: wraps the [`Avoider`].
pub struct BehaviorNode {
    params: AvoidParams,
    avoider: Option<Avoider>,
    /// The gaze epoch of the previous cycle: a change means the flow source restarted.
    last_epoch: u64,
    stats: BehaviorStats,
    divergence: Option<Reader<DivergenceField>>,
    odometry: Option<Reader<OdometryReading>>,
    gaze: Option<Reader<Gaze>>,
    mode_out: Option<Writer<AvoidMode>>,
    hazard_out: Option<Writer<HazardSnapshot>>,
    stats_out: Option<Writer<BehaviorStats>>,
    command: Option<CommandOutput<SteeringCommand>>,
}

impl BehaviorGeneration for BehaviorNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.divergence = Some(ports.reader("divergence")?);
        self.odometry = Some(ports.reader("odometry")?);
        self.gaze = Some(ports.reader("gaze")?);
        self.mode_out = Some(ports.writer("mode")?);
        self.hazard_out = Some(ports.writer("hazard")?);
        self.stats_out = Some(ports.writer("behavior_stats")?);
        self.command = Some(ports.command_output("base")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let Some(odometry) = self
            .odometry
            .as_mut()
            .and_then(|r| r.read().map(|s| s.value))
        else {
            return Ok(());
        };
        if self.avoider.is_none() {
            // The goal direction is the heading at the start.
            self.avoider =
                Some(Avoider::new(self.params.clone(), odometry.yaw_rad).map_err(node_err)?);
        }
        let epoch = self
            .gaze
            .as_mut()
            .and_then(|r| r.read().map(|s| s.value.epoch))
            .unwrap_or(0);
        let avoider = self.avoider.as_mut().ok_or_else(|| missing("avoider"))?;
        if epoch != self.last_epoch {
            // A saccade or the end of a turn restarted the flow: what the avoider holds is
            // stale (as `ClosedLoop` does at its resets).
            self.last_epoch = epoch;
            avoider.note_source_reset();
        }
        let now = ctx.now();
        let reader = self
            .divergence
            .as_mut()
            .ok_or_else(|| missing("divergence input"))?;
        let guard = reader.read_changed();
        let fresh = guard.as_ref().filter(|g| g.value.epoch == epoch);
        let obs = fresh.map(|g| DivergenceObservation {
            field: g.value.field.view(),
            pan_rad: g.value.pan_rad,
        });
        let cmd = avoider
            .update(now.as_secs_f64(), odometry, obs.as_ref())
            .map_err(node_err)?;
        let was_fresh = obs.is_some();
        drop(guard);
        if was_fresh {
            self.stats.divergence_updates += 1;
            let maps = avoider.maps();
            let best = avoider.best_candidate();
            if let Some(w) = &mut self.hazard_out {
                w.write_reusing(now, HazardSnapshot::default, |h| {
                    h.composite.clone_from(&maps.composite);
                    h.best = best;
                });
            }
        }
        self.stats.stops = avoider.stops();
        self.stats.recoveries = avoider.recoveries();
        self.stats.stalls = avoider.stalls();
        if let Some(w) = &mut self.mode_out {
            w.write(now, avoider.mode());
        }
        if let Some(w) = &mut self.stats_out {
            w.write(now, self.stats);
        }
        if let Some(c) = &mut self.command {
            c.send(now, cmd);
        }
        Ok(())
    }
}

/// The base BG node: reads its single-buffered steering command (only the newest is
/// seen) and hands the set point to the plant.
pub struct BaseNode {
    input: Option<CommandInput<SteeringCommand>>,
    out: Option<CommandOutput<Twist>>,
}

impl BehaviorGeneration for BaseNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.out = Some(ports.command_output("plant")?);
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let input = self.input.as_mut().ok_or_else(|| missing("base input"))?;
        if let Some(c) = input.read_new() {
            let cmd = c.value;
            input.report(ctx.now(), StatusState::Executing, 0.0);
            if let Some(o) = &mut self.out {
                o.send(ctx.now(), Twist::new(cmd.speed_m_s, cmd.turn_rate_rad_s));
            }
        }
        Ok(())
    }
}

/// Registers the indoor kinds (`indoor_plant`, `indoor_camera`, `indoor_divergence`,
/// `indoor_behavior`, `indoor_base`).
///
/// # Errors
/// A kind of the same name is already registered.
pub fn register(registry: &mut Registry) -> Result<(), rcs_core::Error> {
    register_with(registry, Overrides::default())
}

/// [`register`] with overrides of the plant's world.
///
/// # Errors
/// A kind of the same name is already registered.
pub fn register_with(registry: &mut Registry, overrides: Overrides) -> Result<(), rcs_core::Error> {
    registry.register("indoor_plant", move |p: &Params| {
        let mut q: PlantParams = p.parse()?;
        if let Some(k) = overrides.world {
            q.world.kind = k;
        }
        if let Some(s) = overrides.seed {
            q.world.seed = s;
        }
        let plant = Plant::new(q).map_err(node_err)?;
        Ok(NodeDecl::bg(plant)
            .accepts::<Twist>()
            .reads::<AvoidMode>("mode")
            .writes::<Arc<World>>("world")
            .writes::<Pose2>("pose")
            .writes::<OdometryReading>("odometry")
            .writes::<Gaze>("gaze")
            .writes::<PlantStats>("stats"))
    })?;
    registry.register("indoor_camera", |p: &Params| {
        let q: CameraParams = p.parse()?;
        let camera = Camera::new(q).map_err(node_err)?;
        Ok(NodeDecl::sp(CameraNode {
            camera,
            world: None,
            world_now: None,
            pose: None,
            gaze: None,
            out: None,
        })
        .reads::<Arc<World>>("world")
        .reads::<Pose2>("pose")
        .reads::<Gaze>("gaze")
        .writes_with_history::<CameraFrame>("frame", FRAME_HISTORY))
    })?;
    registry.register("indoor_divergence", |p: &Params| {
        let q: VisionParams = p.parse()?;
        let source = CamusDivergence::new(q).map_err(node_err)?;
        Ok(NodeDecl::sp(DivergenceNode {
            source,
            last_seq: 0,
            last_epoch: None,
            frames: Vec::with_capacity(FRAME_HISTORY),
            updates: 0,
            input: None,
            out: None,
            flow_out: None,
        })
        .reads_with_history::<CameraFrame>("frame", FRAME_HISTORY)
        .writes::<DivergenceField>("divergence")
        .writes::<Flow>("flow"))
    })?;
    registry.register("indoor_behavior", |p: &Params| {
        let q: AvoidParams = p.parse()?;
        // Validates the parameters now (the goal heading is set at the first cycle).
        Avoider::new(q.clone(), 0.0).map_err(node_err)?;
        Ok(NodeDecl::bg(BehaviorNode {
            params: q,
            avoider: None,
            last_epoch: 0,
            stats: BehaviorStats::default(),
            divergence: None,
            odometry: None,
            gaze: None,
            mode_out: None,
            hazard_out: None,
            stats_out: None,
            command: None,
        })
        .reads::<DivergenceField>("divergence")
        .reads::<OdometryReading>("odometry")
        .reads::<Gaze>("gaze")
        .writes::<AvoidMode>("mode")
        .writes::<HazardSnapshot>("hazard")
        .writes::<BehaviorStats>("behavior_stats")
        .commands::<SteeringCommand>("base"))
    })?;
    registry.register("indoor_base", |p: &Params| {
        let _: EmptyParams = p.parse()?;
        Ok(NodeDecl::bg(BaseNode {
            input: None,
            out: None,
        })
        .accepts::<SteeringCommand>()
        .commands::<Twist>("plant"))
    })?;
    Ok(())
}

/// `indoor_base` takes no parameters.
#[derive(Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
struct EmptyParams {}

/// Distance over time (0 before any time has passed), m/s.
pub(crate) fn mean_speed(distance_m: f64, time_s: f64) -> f64 {
    if time_s > 0.0 {
        distance_m / time_s
    } else {
        0.0
    }
}

/// What an indoor run measured (the deterministic part: `summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct IndoorSummary {
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Collision events.
    pub collisions: usize,
    /// When and where each collision began.
    pub collision_events: Vec<CollisionEvent>,
    /// Distance driven, m: forward and backward alike (backing up counts here).
    pub distance_m: f64,
    /// Distance driven forwards, m (the figure the "50% of nominal" rule is
    /// judged on: backing up away from an obstacle is not progress).
    pub forward_distance_m: f64,
    /// Distance driven backwards, m.
    pub backward_distance_m: f64,
    /// Smallest footprint clearance, m.
    pub min_clearance_m: f64,
    /// Distance over time, m/s.
    pub mean_speed_m_s: f64,
    /// Imminent-collision stops.
    pub stops: usize,
    /// Boxed-in recoveries.
    pub recoveries: usize,
    /// Stalls told by odometry (pushing against something unseen).
    pub stalls: usize,
    /// Saccades of the gaze.
    pub saccades: usize,
    /// Fresh divergence fields the behaviour used.
    pub divergence_updates: usize,
}

/// Entry names an [`IndoorRecorder`] reads (as wired in `examples/indoor_avoidance.ron`).
#[derive(Clone, Debug)]
pub struct IndoorEntries {
    /// The plant's pose entry.
    pub pose: String,
    /// The plant's stats entry.
    pub stats: String,
    /// The behaviour's stats entry.
    pub behavior_stats: String,
    /// The behaviour's hazard entry.
    pub hazard: String,
    /// The camera's frame entry.
    pub frame: String,
    /// The divergence entry.
    pub divergence: String,
    /// The flow entry.
    pub flow: String,
    /// The world entry.
    pub world: String,
}

impl Default for IndoorEntries {
    fn default() -> Self {
        Self {
            pose: "robot_pose".into(),
            stats: "plant_stats".into(),
            behavior_stats: "behavior_stats".into(),
            hazard: "hazard".into(),
            frame: "camera_frame".into(),
            divergence: "divergence".into(),
            flow: "flow".into(),
            world: "world".into(),
        }
    }
}

/// Samples a running indoor hierarchy's blackboard: the path, the hazard history, the
/// summary and the pictures.
#[derive(Debug)]
pub struct IndoorRecorder {
    entries: IndoorEntries,
    /// Robot centre positions, in order.
    pub path: Vec<Vec2>,
    /// Composite hazard vectors and chosen candidates.
    pub hazard_history: Vec<(Vec<f32>, usize)>,
    last_hazard_seq: u64,
    last_hazard_s: f64,
    hazard_every_s: f64,
}

impl IndoorRecorder {
    /// A recorder when `bb` holds the indoor entries (a [`PlantStats`] entry named
    /// `entries.stats`), else `None`.
    pub fn detect(bb: &Blackboard, entries: IndoorEntries) -> Option<Self> {
        bb.reader::<PlantStats>(&entries.stats).ok()?;
        bb.reader::<Pose2>(&entries.pose).ok()?;
        Some(Self {
            entries,
            path: Vec::new(),
            hazard_history: Vec::new(),
            last_hazard_seq: 0,
            last_hazard_s: f64::NEG_INFINITY,
            hazard_every_s: 1.0,
        })
    }

    /// Takes one sample (call it every path interval, e.g. 0.25 s of hierarchy time).
    pub fn sample(&mut self, bb: &Blackboard) {
        if let Ok(Some(p)) = bb.latest::<Pose2>(&self.entries.pose) {
            let q = p.value.position();
            if self.path.last() != Some(&q) {
                self.path.push(q);
            }
        }
        if let Ok(Some(h)) = bb.latest::<HazardSnapshot>(&self.entries.hazard) {
            let t = h.time.as_secs_f64();
            if h.seq != self.last_hazard_seq && t - self.last_hazard_s >= self.hazard_every_s {
                self.last_hazard_seq = h.seq;
                self.last_hazard_s = t;
                self.hazard_history
                    .push((h.value.composite.clone(), h.value.best));
            }
        }
    }

    /// The summary now.
    pub fn summary(&self, bb: &Blackboard) -> IndoorSummary {
        let stats = bb
            .latest::<PlantStats>(&self.entries.stats)
            .ok()
            .flatten()
            .map(|s| s.value.clone())
            .unwrap_or_default();
        let b = bb
            .latest::<BehaviorStats>(&self.entries.behavior_stats)
            .ok()
            .flatten()
            .map(|s| s.value)
            .unwrap_or_default();
        IndoorSummary {
            sim_time_s: stats.time_s,
            collisions: stats.collisions,
            collision_events: stats.collision_events,
            distance_m: stats.distance_m,
            forward_distance_m: stats.forward_distance_m,
            backward_distance_m: stats.distance_m - stats.forward_distance_m,
            min_clearance_m: stats.min_clearance_m,
            mean_speed_m_s: mean_speed(stats.distance_m, stats.time_s),
            stops: b.stops,
            recoveries: b.recoveries,
            stalls: b.stalls,
            saccades: stats.saccades,
            divergence_updates: b.divergence_updates,
        }
    }

    /// Writes `path.png` and `hazard.png` into `dir`.
    ///
    /// # Errors
    /// Missing entries or I/O errors, as text.
    pub fn write_pictures(&self, bb: &Blackboard, dir: &std::path::Path) -> Result<(), String> {
        let world = bb
            .latest::<Arc<World>>(&self.entries.world)
            .map_err(|e| e.to_string())?
            .ok_or("no world written")?;
        let stats = bb
            .latest::<PlantStats>(&self.entries.stats)
            .map_err(|e| e.to_string())?
            .ok_or("no plant stats written")?;
        let (events, radius_m) = (&stats.value.collision_events, stats.value.robot_radius_m);
        let (plan, _) = crate::sim::draw_plan(&world.value, &self.path, events, radius_m, 50.0);
        crate::sim::png::write_png(&plan, &dir.join("path.png")).map_err(|e| e.to_string())?;
        let frame = bb
            .latest::<CameraFrame>(&self.entries.frame)
            .map_err(|e| e.to_string())?
            .ok_or("no camera frame written")?;
        let div = bb
            .latest::<DivergenceField>(&self.entries.divergence)
            .ok()
            .flatten();
        let empty = Image::new(1, 1);
        let field = div.as_ref().map_or(&empty, |d| &d.value.field);
        let colours = bb
            .latest::<Flow>(&self.entries.flow)
            .ok()
            .flatten()
            .and_then(|f| {
                let rgb = rcs_vision::picture::flow_to_rgb(&f.value, None);
                crate::sim::RgbCanvas::from_rgb_bytes(rgb.width(), rgb.height(), rgb.as_bytes())
            });
        let hazard = crate::sim::hazard_picture(
            &frame.value.image,
            colours.as_ref(),
            field,
            0.5,
            &self.hazard_history,
            4,
            200,
        );
        crate::sim::png::write_png(&hazard, &dir.join("hazard.png")).map_err(|e| e.to_string())
    }
}
