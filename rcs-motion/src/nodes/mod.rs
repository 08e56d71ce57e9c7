//! Behavior generation (BG) node kinds for the rcs-core runtime (cargo feature `nodes`).
//!
//! Register them all with [`register`]:
//!
//! ```
//! let mut registry = rcs_core::Registry::with_builtins();
//! rcs_motion::nodes::register(&mut registry).unwrap();
//! assert!(registry.contains("base"));
//! ```
//!
//! # Kinds
//!
//! | kind | level | command in | ports (entry types) | params |
//! |---|---|---|---|---|
//! | `head_servo` | servo (a whole multiple of 0.5 ms) | [`HeadMove`] | writes `state` ([`HeadState`]: measured angles, velocity estimates, tracking error) | [`HeadServoParams`]: `limits = trc()`, `profile = SCurve`, `initial_rad = 0`, `driver = Sim`, in-position `settle_tolerance_rad` (2 counts) and `settle_time_s` (10 ms), `settle_timeout_s = 1`, `limit_margin_rad` (0.1 deg) |
//! | `gaze` | prim | [`GazeCommand`] | command out `head` ([`HeadMove`]), reads `head_state` ([`HeadState`]); with `use_base: true` also reads `base` ([`BaseState`]) | `limits: HeadLimits = trc()`, `use_base: bool = false`, `tolerance_rad: f64 = 1e-3` |
//! | `base` | prim (any) | [`BaseCommand`] | writes `state` ([`BaseState`]) | [`BaseParams`]: speed and acceleration limits, `command_period_s = 1/3`, `watchdog_s = 1.0`, initial pose |
//!
//! # Behaviour
//! - **`head_servo`**: drives a head controller through the [`HeadDriver`] trait; the
//!   built-in `driver: Sim` is [`SimHeadDriver`], the 2 kHz servo simulation
//!   ([`crate::servo::SimHead`]: motor model, quantized encoder, PID with velocity and
//!   acceleration feedforward). Each new [`HeadMove`] is planned as a synchronized
//!   time-optimal move of the four axes (pan, tilt, left and right vergence) from the
//!   controller's reference state (moving or not) with [`plan_synchronized_into`], kept
//!   `limit_margin_rad` inside the soft limits, and sent to the driver. Every node cycle
//!   the driver runs as many servo cycles as the node's period spans (the period must be
//!   a whole multiple of the servo period, else building the hierarchy fails), sampling
//!   the trajectory at each; `state` is written from the *measured* encoder angles, the
//!   controller's velocity estimates and the tracking error. Status echoes the serial:
//!   `Received`, `Executing` (progress by time, 0.99 while settling), `Done` once the
//!   trajectory has ended and every axis has been within `settle_tolerance_rad` of its
//!   target for `settle_time_s` (the PMAC's in-position bit), `Error` for a target
//!   outside the soft limits (the controller keeps its previous command) or a head not in
//!   position `settle_timeout_s` after the trajectory's end.
//!
//!   **Your own head**: implement [`HeadDriver`] (see [`crate::driver`]) and register a
//!   kind built by [`head_servo_with`], whose closure makes the driver from the node's
//!   [`HeadServoParams`]; or build a [`HeadServoNode`] with [`HeadServoNode::new`].
//! - **`gaze`**: `Saccade` sends one [`HeadMove`] and is `Done` when the head reports
//!   `Done` for it; `Pursuit` moves the gaze at a rate (a new head target each cycle,
//!   `Executing`); `Stabilize` keeps the pan at a world heading against the base's
//!   rotation (needs `use_base: true`; `Executing`); `Hold` stops where the head is
//!   (`Done`). Commands are latest-value: a new one replaces the current one.
//! - **`base`**: a differential-drive base. It reads its command buffer only every
//!   `command_period_s` (the paper's base: about 3 Hz), seeing only the newest command;
//!   each cycle it ramps (v, omega) toward the clamped command within the acceleration
//!   limits and integrates the pose (odometry). Status: `Executing` while ramping,
//!   `Done` once at the commanded speed. With no new command for `watchdog_s` it
//!   brakes to a stop and reports `Error("watchdog ...")` for the last serial; a new
//!   command clears the watchdog.
//!

use std::sync::Arc;

use rcs_core::{
    BehaviorGeneration, CommandInput, CommandOutput, Context, HierarchyTime, NodeDecl, NodeError,
    Params, Ports, Reader, Registry, StatusState, Writer,
};
use serde::{Deserialize, Serialize};

use crate::axis::{AxisLimits, HEAD_AXES, HeadLimits};
use crate::base;
use crate::driver::{HeadDriver, SimHeadDriver};
use crate::gaze::HeadCommand;
use crate::kinematics::HeadAngles;
use crate::trajectory::{
    AxisState, ProfileKind, SyncMove, plan_synchronized, plan_synchronized_into,
};

/// Kind name of the head servo node.
pub const HEAD_SERVO: &str = "head_servo";
/// Kind name of the gaze node.
pub const GAZE: &str = "gaze";
/// Kind name of the base node.
pub const BASE: &str = "base";

/// Registers every kind of this module (`head_servo`, `gaze`, `base`).
///
/// # Errors
/// [`rcs_core::Error::DuplicateKind`] when one of the names is registered already.
pub fn register(registry: &mut Registry) -> Result<(), rcs_core::Error> {
    registry.register(HEAD_SERVO, head_servo)?;
    registry.register(GAZE, gaze)?;
    registry.register(BASE, base)?;
    Ok(())
}

fn missing() -> NodeError {
    NodeError::new("port not configured")
}

fn secs(t: HierarchyTime) -> f64 {
    t.as_nanos() as f64 * 1e-9
}

// ---------------------------------------------------------------------------------
// head_servo

/// Command of `head_servo`: move the four head axes to rest at these positions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadMove {
    /// Targets (rad): pan, tilt, left vergence, right vergence.
    pub target_rad: [f64; HEAD_AXES],
}

/// The head's state as its controller measures it, written by `head_servo` every cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct HeadState {
    /// Encoder positions (rad, whole counts): pan, tilt, left vergence, right vergence.
    pub position_rad: [f64; HEAD_AXES],
    /// The controller's velocity estimates from the encoder (rad/s).
    pub velocity_rad_s: [f64; HEAD_AXES],
    /// Tracking (following) error: trajectory reference minus encoder reading (rad).
    pub tracking_error_rad: [f64; HEAD_AXES],
    /// `true` while the trajectory runs or the head has not yet settled at its target.
    pub moving: bool,
}

/// Which built-in head driver the `head_servo` kind drives. Real hardware comes in
/// through [`head_servo_with`] instead.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[non_exhaustive]
pub enum HeadDriverKind {
    /// [`SimHeadDriver`]: the 2 kHz servo simulation ([`crate::servo::SimHead`]).
    #[default]
    Sim,
}

/// Parameters of the `head_servo` kind.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HeadServoParams {
    /// Limits of the axes (default: the TRC BiSight head).
    pub limits: HeadLimits,
    /// Velocity profile of the moves.
    pub profile: ProfileKind,
    /// Positions at start (rad).
    pub initial_rad: [f64; HEAD_AXES],
    /// The driver (default: the servo simulation).
    pub driver: HeadDriverKind,
    /// In position: every axis's encoder within this of its target (rad; default two
    /// counts of the TRC's 1 arc-minute encoder).
    pub settle_tolerance_rad: f64,
    /// In position: within `settle_tolerance_rad` for this long after the trajectory's
    /// end (s; the PMAC's in-position dwell). Checked at the node's cycles.
    pub settle_time_s: f64,
    /// A head not in position this long after its trajectory ended reports `Error` (s).
    pub settle_timeout_s: f64,
    /// The trajectory stays this far inside the soft limits (rad; default 0.1 deg, six
    /// encoder counts), so that the servo's following error cannot carry the head past
    /// them when the reference turns at a limit. A target inside the soft limits but
    /// within the margin is planned to the margin's edge; one outside them is an error.
    pub limit_margin_rad: f64,
}

impl Default for HeadServoParams {
    fn default() -> Self {
        HeadServoParams {
            limits: HeadLimits::trc(),
            profile: ProfileKind::default(),
            initial_rad: [0.0; HEAD_AXES],
            driver: HeadDriverKind::Sim,
            settle_tolerance_rad: 2.0 * crate::axis::deg(1.0 / 60.0),
            settle_time_s: 0.01,
            settle_timeout_s: 1.0,
            limit_margin_rad: crate::axis::deg(0.1),
        }
    }
}

impl HeadServoParams {
    /// Checks every field.
    ///
    /// # Errors
    /// A message naming the first bad field.
    pub fn validate(&self) -> Result<(), NodeError> {
        self.limits
            .validate()
            .map_err(|e| NodeError::new(format!("{HEAD_SERVO}: {e}")))?;
        for (name, v) in [
            ("settle_tolerance_rad", self.settle_tolerance_rad),
            ("settle_time_s", self.settle_time_s),
            ("settle_timeout_s", self.settle_timeout_s),
        ] {
            if !(v > 0.0 && v.is_finite()) {
                return Err(NodeError::new(format!(
                    "{HEAD_SERVO}: {name} = {v} must be positive and finite"
                )));
            }
        }
        let m = self.limit_margin_rad;
        let narrowest = self
            .limits
            .axes()
            .iter()
            .map(|l| l.max_position_rad - l.min_position_rad)
            .fold(f64::INFINITY, f64::min);
        if !(m >= 0.0 && 4.0 * m < narrowest) {
            return Err(NodeError::new(format!(
                "{HEAD_SERVO}: limit_margin_rad = {m} must be >= 0 and below a quarter of \
                 the narrowest axis range ({narrowest} rad)"
            )));
        }
        Ok(())
    }
}

/// A head driver the `head_servo` node can own.
pub type BoxedHeadDriver = Box<dyn HeadDriver + Send>;

/// The `head_servo` node: drives a head controller ([`HeadDriver`]) from latest-value
/// [`HeadMove`] commands and writes the measured state.
pub struct HeadServoNode {
    params: HeadServoParams,
    axes: [AxisLimits; HEAD_AXES],
    /// `axes` narrowed by `limit_margin_rad`: the trajectory's range.
    band: [AxisLimits; HEAD_AXES],
    driver: BoxedHeadDriver,
    plan: SyncMove<HEAD_AXES>,
    target: [f64; HEAD_AXES],
    /// Controller time at which the current move started and its duration (s).
    move_start_s: f64,
    move_duration_s: f64,
    /// Servo cycles per node cycle, and servo cycles run since `start` at `t0`.
    cycles_per_period: u32,
    servo_period_ns: u64,
    cycles_run: u64,
    t0: HierarchyTime,
    /// A command is being executed and not yet `Done` (or `Error`).
    active: bool,
    /// Controller time since which the head has been in the position band (s).
    in_band_since: Option<f64>,
    reported: f32,
    input: Option<CommandInput<HeadMove>>,
    state: Option<Writer<HeadState>>,
}

fn head_servo(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: HeadServoParams = params.parse()?;
    p.validate()?;
    let driver: BoxedHeadDriver = match p.driver {
        HeadDriverKind::Sim => Box::new(
            SimHeadDriver::new(p.limits.clone(), HeadAngles::from_array(p.initial_rad))
                .map_err(|e| NodeError::new(format!("{HEAD_SERVO}: initial_rad: {e}")))?,
        ),
    };
    head_servo_decl(p, driver)
}

fn head_servo_decl(p: HeadServoParams, driver: BoxedHeadDriver) -> Result<NodeDecl, NodeError> {
    Ok(NodeDecl::bg(HeadServoNode::new(p, driver)?)
        .accepts::<HeadMove>()
        .writes::<HeadState>("state"))
}

/// A node-kind constructor like `head_servo`'s, with the head driver made by
/// `make_driver` from the node's parameters (the `driver` field is then not used):
/// how a user drives a real head.
///
/// ```
/// use rcs_motion::driver::SimHeadDriver;
/// use rcs_motion::kinematics::HeadAngles;
/// use rcs_motion::nodes::{BoxedHeadDriver, head_servo_with};
///
/// let mut registry = rcs_core::Registry::with_builtins();
/// // A real controller would connect here; the simulated one stands in.
/// registry
///     .register(
///         "my_head",
///         head_servo_with(|p| {
///             let d = SimHeadDriver::new(p.limits.clone(), HeadAngles::from_array(p.initial_rad))
///                 .map_err(|e| rcs_core::NodeError::new(e.to_string()))?;
///             Ok(Box::new(d) as BoxedHeadDriver)
///         }),
///     )
///     .unwrap();
/// assert!(registry.contains("my_head"));
/// ```
pub fn head_servo_with<F>(
    make_driver: F,
) -> impl Fn(&Params) -> Result<NodeDecl, NodeError> + Send + Sync + 'static
where
    F: Fn(&HeadServoParams) -> Result<BoxedHeadDriver, NodeError> + Send + Sync + 'static,
{
    move |params: &Params| {
        let p: HeadServoParams = params.parse()?;
        let driver = make_driver(&p)?;
        head_servo_decl(p, driver)
    }
}

fn max_abs_diff(a: &[f64; HEAD_AXES], b: &[f64; HEAD_AXES]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

impl HeadServoNode {
    /// A node driving `driver`, with validated parameters.
    ///
    /// # Errors
    /// When the parameters are invalid or the initial positions outside the limits.
    pub fn new(params: HeadServoParams, driver: BoxedHeadDriver) -> Result<Self, NodeError> {
        params.validate()?;
        let axes = params.limits.axes();
        for (l, &p) in axes.iter().zip(&params.initial_rad) {
            l.check_target(p)
                .map_err(|e| NodeError::new(format!("{HEAD_SERVO}: initial_rad: {e}")))?;
        }
        let start = params.initial_rad.map(AxisState::at_rest);
        let plan = plan_synchronized(&axes, ProfileKind::Trapezoidal, &start, &params.initial_rad)
            .map_err(|e| NodeError::new(format!("{HEAD_SERVO}: {e}")))?;
        let m = params.limit_margin_rad;
        let band = axes.clone().map(|mut l| {
            l.min_position_rad += m;
            l.max_position_rad -= m;
            l
        });
        Ok(HeadServoNode {
            axes,
            band,
            driver,
            plan,
            target: params.initial_rad,
            move_start_s: 0.0,
            move_duration_s: 0.0,
            cycles_per_period: 1,
            servo_period_ns: 500_000,
            cycles_run: 0,
            t0: HierarchyTime(0),
            active: false,
            in_band_since: None,
            reported: -1.0,
            input: None,
            state: None,
            params,
        })
    }

    /// The driver (for a simulation's true angles or statistics).
    pub fn driver(&self) -> &(dyn HeadDriver + Send) {
        self.driver.as_ref()
    }

    fn driver_error(e: crate::MotionError) -> NodeError {
        NodeError::new(format!("{HEAD_SERVO}: driver: {e}"))
    }

    /// A new command: plan from the controller's reference state and send the move.
    fn accept(&mut self, now: HierarchyTime, target: [f64; HEAD_AXES], time_s: f64) {
        let start = self.driver.reference_state();
        // Outside the soft limits: refused. Inside: into the band. A start outside the
        // band (a head parked at a limit) is planned with the soft limits themselves.
        let checked = self
            .axes
            .iter()
            .zip(&target)
            .try_for_each(|(l, &t)| l.check_target(t));
        let target: [f64; HEAD_AXES] = std::array::from_fn(|i| {
            let b = &self.band[i];
            target[i].clamp(b.min_position_rad, b.max_position_rad)
        });
        let limits: [&AxisLimits; HEAD_AXES] = std::array::from_fn(|i| {
            let b = &self.band[i];
            if b.contains(start[i].position) {
                b
            } else {
                &self.axes[i]
            }
        });
        let planned = checked
            .and_then(|()| {
                plan_synchronized_into(
                    &limits,
                    self.params.profile,
                    &start,
                    &target,
                    &mut self.plan,
                )
            })
            .and_then(|()| {
                self.driver.command(&HeadCommand::Move {
                    start_time_s: time_s,
                    motion: self.plan,
                })
            });
        let Some(input) = self.input.as_mut() else {
            return;
        };
        match planned {
            Ok(()) => {
                self.target = target;
                self.move_start_s = time_s;
                self.move_duration_s = self.plan.duration();
                self.active = true;
                self.in_band_since = None;
                self.reported = -1.0;
                input.report(now, StatusState::Received, 0.0);
            }
            Err(e) => {
                // Refused: the controller keeps its previous command (at rest: it holds).
                self.active = false;
                input.report(now, StatusState::Error(Arc::from(e.to_string())), 0.0);
            }
        }
    }
}

impl BehaviorGeneration for HeadServoNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        let period_ns = ports.period().as_nanos();
        let servo_s = self.driver.servo_period_s();
        let servo_ns = (servo_s * 1e9).round();
        let n = (period_ns as f64 / servo_ns).round();
        if servo_ns.is_nan()
            || servo_ns < 1.0
            || n < 1.0
            || n * servo_ns != period_ns as f64
            || n > 1e6
        {
            return Err(NodeError::new(format!(
                "{HEAD_SERVO}: the node's period ({} ms: the Servo level's `period_ms` or \
                 `rate_hz` times the node's `every`) must be a whole multiple of the \
                 controller's servo period ({} ms)",
                period_ns as f64 * 1e-6,
                servo_ns * 1e-6
            )));
        }
        self.cycles_per_period = n as u32;
        self.servo_period_ns = servo_ns as u64;
        self.input = Some(ports.command_input()?);
        self.state = Some(ports.writer("state")?);
        Ok(())
    }

    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        // The head stays where it physically is (a restart does not move it).
        self.t0 = ctx.now();
        self.cycles_run = 0;
        self.active = false;
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let now = ctx.now();
        // Catch the controller up over cycles the executor skipped (none normally).
        let due = now.as_nanos().saturating_sub(self.t0.as_nanos()) / self.servo_period_ns;
        if due > self.cycles_run {
            // At most this many per cycle, so that a long stall is caught up over several
            // cycles instead of one very long one.
            const MAX_CATCH_UP: u64 = 2000;
            let lag = (due - self.cycles_run).min(MAX_CATCH_UP) as u32;
            self.driver
                .advance_cycles(lag)
                .map_err(Self::driver_error)?;
            self.cycles_run += u64::from(lag);
        }
        let reading = self.driver.read().map_err(Self::driver_error)?;
        let new = self
            .input
            .as_mut()
            .ok_or_else(missing)?
            .read_new()
            .map(|c| c.value.target_rad);
        if let Some(target) = new {
            self.accept(now, target, reading.time_s);
        }
        let position = reading.angles.to_array();
        let in_band = !reading.moving
            && max_abs_diff(&position, &self.target) <= self.params.settle_tolerance_rad;
        self.in_band_since = match (in_band, self.in_band_since) {
            (false, _) => None,
            (true, None) => Some(reading.time_s),
            (true, since) => since,
        };
        let settled = self
            .in_band_since
            .is_some_and(|t| reading.time_s - t >= self.params.settle_time_s - 1e-9);
        if self.active && new.is_none() {
            let input = self.input.as_mut().ok_or_else(missing)?;
            let elapsed = reading.time_s - self.move_start_s;
            if settled {
                self.active = false;
                input.report(now, StatusState::Done, 1.0);
            } else if elapsed > self.move_duration_s + self.params.settle_timeout_s {
                self.active = false;
                input.report(
                    now,
                    StatusState::Error(Arc::from(
                        "head_servo: not in position within settle_timeout_s",
                    )),
                    0.99,
                );
            } else {
                // Reported in steps of 1% (a status report allocates a small record);
                // 0.99 while settling after the trajectory's end.
                let d = self.move_duration_s;
                let progress = if d > 0.0 {
                    (elapsed / d).min(0.99)
                } else {
                    0.99
                } as f32;
                if progress - self.reported >= 0.01 || self.reported < 0.0 {
                    self.reported = progress;
                    input.report(now, StatusState::Executing, progress);
                }
            }
        }
        let state = HeadState {
            position_rad: position,
            velocity_rad_s: reading.velocity_rad_per_s,
            tracking_error_rad: reading.following_error,
            moving: reading.moving || self.active,
        };
        self.state.as_mut().ok_or_else(missing)?.write(now, state);
        // The controller runs the node's period: the command takes effect from `now`.
        self.driver
            .advance_cycles(self.cycles_per_period)
            .map_err(Self::driver_error)?;
        self.cycles_run += u64::from(self.cycles_per_period);
        Ok(())
    }
}
// ---------------------------------------------------------------------------------
// gaze

/// Command of `gaze`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum GazeCommand {
    /// Move the gaze to (pan, tilt) as fast as the head can, then hold.
    Saccade {
        /// Pan (rad).
        pan_rad: f64,
        /// Tilt (rad).
        tilt_rad: f64,
    },
    /// Move the gaze at these rates (a target moving across the view).
    Pursuit {
        /// Pan rate (rad/s).
        pan_rate_rad_s: f64,
        /// Tilt rate (rad/s).
        tilt_rate_rad_s: f64,
    },
    /// Keep the pan pointed at a world heading while the base turns (needs the base
    /// port), tilt held.
    Stabilize {
        /// World heading to look at (rad, the base's odometry frame).
        heading_rad: f64,
    },
    /// Stop where the head is.
    Hold,
}

/// Parameters of the `gaze` kind.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GazeParams {
    /// Head limits (targets are clamped into them).
    pub limits: HeadLimits,
    /// Read the base's state (port `base`) for `Stabilize`.
    pub use_base: bool,
    /// A new head target closer than this to the last one sent is not sent (rad).
    pub tolerance_rad: f64,
}

impl Default for GazeParams {
    fn default() -> Self {
        GazeParams {
            limits: HeadLimits::trc(),
            use_base: false,
            tolerance_rad: 1e-3,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum GazeMode {
    Idle,
    Saccade { sub_serial: u64 },
    Pursuit { pan_rate: f64, tilt_rate: f64 },
    Stabilize { heading: f64 },
}

/// The `gaze` node: saccades, pursuit and stabilization of the head.
pub struct GazeNode {
    params: GazeParams,
    axes: [AxisLimits; HEAD_AXES],
    mode: GazeMode,
    target: [f64; HEAD_AXES],
    sent: Option<[f64; HEAD_AXES]>,
    /// Sequence number of the last head status mirrored, and whether `Executing` was
    /// reported for the current command (reports are made on change only).
    mirrored: u64,
    executing_reported: bool,
    input: Option<CommandInput<GazeCommand>>,
    head: Option<CommandOutput<HeadMove>>,
    head_state: Option<Reader<HeadState>>,
    base: Option<Reader<BaseState>>,
}

fn gaze(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: GazeParams = params.parse()?;
    let use_base = p.use_base;
    let decl = NodeDecl::bg(GazeNode::new(p)?)
        .accepts::<GazeCommand>()
        .commands::<HeadMove>("head")
        .reads::<HeadState>("head_state");
    Ok(if use_base {
        decl.reads::<BaseState>("base")
    } else {
        decl
    })
}

impl GazeNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// When the limits are invalid or the tolerance negative.
    pub fn new(params: GazeParams) -> Result<Self, NodeError> {
        params
            .limits
            .validate()
            .map_err(|e| NodeError::new(format!("{GAZE}: {e}")))?;
        if !(params.tolerance_rad >= 0.0 && params.tolerance_rad.is_finite()) {
            return Err(NodeError::new(format!(
                "{GAZE}: tolerance_rad = {} must be finite and >= 0",
                params.tolerance_rad
            )));
        }
        Ok(GazeNode {
            axes: params.limits.axes(),
            params,
            mode: GazeMode::Idle,
            target: [0.0; HEAD_AXES],
            sent: None,
            mirrored: 0,
            executing_reported: false,
            input: None,
            head: None,
            head_state: None,
            base: None,
        })
    }

    fn clamp(&self, axis: usize, x: f64) -> f64 {
        let l = &self.axes[axis];
        x.clamp(l.min_position_rad, l.max_position_rad)
    }

    /// Reports `Executing` once per command (continuous modes).
    fn report_executing(&mut self, now: HierarchyTime) -> Result<(), NodeError> {
        if !self.executing_reported {
            self.executing_reported = true;
            self.input
                .as_mut()
                .ok_or_else(missing)?
                .report(now, StatusState::Executing, 0.0);
        }
        Ok(())
    }

    /// Sends the current target unless it is within tolerance of the last one sent.
    fn send(&mut self, now: HierarchyTime, force: bool) -> Result<u64, NodeError> {
        let tol = self.params.tolerance_rad;
        let same = self.sent.is_some_and(|s| {
            s.iter()
                .zip(&self.target)
                .all(|(a, b)| (a - b).abs() <= tol)
        });
        let head = self.head.as_mut().ok_or_else(missing)?;
        if same && !force {
            return Ok(head.last_serial());
        }
        self.sent = Some(self.target);
        Ok(head.send(
            now,
            HeadMove {
                target_rad: self.target,
            },
        ))
    }
}

impl BehaviorGeneration for GazeNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.head = Some(ports.command_output("head")?);
        self.head_state = Some(ports.reader("head_state")?);
        if self.params.use_base {
            self.base = Some(ports.reader("base")?);
        }
        Ok(())
    }

    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.mode = GazeMode::Idle;
        self.sent = None;
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let now = ctx.now();
        let here = self
            .head_state
            .as_mut()
            .ok_or_else(missing)?
            .read()
            .map(|s| s.value);
        let input = self.input.as_mut().ok_or_else(missing)?;
        let new = input.read_new().map(|c| c.value);
        if let Some(cmd) = new {
            self.executing_reported = false;
            if let Some(h) = &here {
                self.target = h.position_rad;
            }
            match cmd {
                GazeCommand::Saccade { pan_rad, tilt_rad } => {
                    self.target[0] = self.clamp(0, pan_rad);
                    self.target[1] = self.clamp(1, tilt_rad);
                    let sub_serial = self.send(now, true)?;
                    self.mode = GazeMode::Saccade { sub_serial };
                    self.input.as_mut().ok_or_else(missing)?.report(
                        now,
                        StatusState::Executing,
                        0.0,
                    );
                }
                GazeCommand::Pursuit {
                    pan_rate_rad_s,
                    tilt_rate_rad_s,
                } => {
                    self.mode = GazeMode::Pursuit {
                        pan_rate: pan_rate_rad_s,
                        tilt_rate: tilt_rate_rad_s,
                    };
                }
                GazeCommand::Stabilize { heading_rad } => {
                    if self.base.is_none() {
                        self.mode = GazeMode::Idle;
                        self.input.as_mut().ok_or_else(missing)?.report(
                            now,
                            StatusState::Error(Arc::from(
                                "gaze: Stabilize needs the base port (params use_base: true)",
                            )),
                            0.0,
                        );
                        return Ok(());
                    }
                    self.mode = GazeMode::Stabilize {
                        heading: heading_rad,
                    };
                }
                GazeCommand::Hold => {
                    self.mode = GazeMode::Idle;
                    self.send(now, true)?;
                    self.input
                        .as_mut()
                        .ok_or_else(missing)?
                        .report(now, StatusState::Done, 1.0);
                }
            }
        }
        match self.mode {
            GazeMode::Idle => {}
            GazeMode::Saccade { sub_serial } => {
                let head = self.head.as_ref().ok_or_else(missing)?;
                let status = head
                    .status()
                    .filter(|s| s.seq != self.mirrored)
                    .map(|s| (s.seq, s.value.clone()));
                if let Some((seq, st)) = status.filter(|(_, s)| s.serial == sub_serial) {
                    self.mirrored = seq;
                    let input = self.input.as_mut().ok_or_else(missing)?;
                    match st.state {
                        StatusState::Done => {
                            self.mode = GazeMode::Idle;
                            input.report(now, StatusState::Done, 1.0);
                        }
                        StatusState::Error(e) => {
                            self.mode = GazeMode::Idle;
                            input.report(now, StatusState::Error(e), st.progress);
                        }
                        _ => input.report(now, StatusState::Executing, st.progress),
                    }
                }
            }
            GazeMode::Pursuit {
                pan_rate,
                tilt_rate,
            } => {
                let dt = ctx.dt_s();
                self.target[0] = self.clamp(0, self.target[0] + pan_rate * dt);
                self.target[1] = self.clamp(1, self.target[1] + tilt_rate * dt);
                self.send(now, false)?;
                self.report_executing(now)?;
            }
            GazeMode::Stabilize { heading } => {
                let yaw = self
                    .base
                    .as_mut()
                    .and_then(|b| b.read().map(|s| s.value.theta_rad));
                if let Some(yaw) = yaw {
                    let rel = wrap_angle(heading - yaw);
                    self.target[0] = self.clamp(0, rel);
                    self.send(now, false)?;
                }
                self.report_executing(now)?;
            }
        }
        Ok(())
    }
}

/// `a` wrapped into `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let w = a.rem_euclid(TAU);
    if w > PI { w - TAU } else { w }
}

// ---------------------------------------------------------------------------------
// base

/// Command of `base`: forward speed and turn rate, held until the next command.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BaseCommand {
    /// Forward speed (m/s).
    pub v_m_s: f64,
    /// Turn rate (rad/s, counter-clockwise positive).
    pub omega_rad_s: f64,
}

/// The base's odometry, written by `base` every cycle.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BaseState {
    /// Position x (m, odometry frame).
    pub x_m: f64,
    /// Position y (m).
    pub y_m: f64,
    /// Heading (rad, wrapped into `(-pi, pi]`).
    pub theta_rad: f64,
    /// Forward speed (m/s).
    pub v_m_s: f64,
    /// Turn rate (rad/s).
    pub omega_rad_s: f64,
    /// Distance driven (m).
    pub distance_m: f64,
    /// `true` while stopped (or stopping) by the watchdog.
    pub watchdog: bool,
}

/// Parameters of the `base` kind.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BaseParams {
    /// Speed limit (m/s); commands are clamped to `+-` this.
    pub max_speed_m_s: f64,
    /// Turn rate limit (rad/s).
    pub max_turn_rate_rad_s: f64,
    /// Linear acceleration limit (m/s^2).
    pub max_accel_m_s2: f64,
    /// Angular acceleration limit (rad/s^2).
    pub max_angular_accel_rad_s2: f64,
    /// The command buffer is read every this many seconds (0: every cycle).
    pub command_period_s: f64,
    /// With no new command for this long the base stops (s, > 0).
    pub watchdog_s: f64,
    /// Start pose x (m).
    pub x_m: f64,
    /// Start pose y (m).
    pub y_m: f64,
    /// Start heading (rad).
    pub theta_rad: f64,
}

impl Default for BaseParams {
    fn default() -> Self {
        BaseParams {
            max_speed_m_s: 0.5,
            max_turn_rate_rad_s: 1.0,
            max_accel_m_s2: 0.5,
            max_angular_accel_rad_s2: 2.0,
            command_period_s: 1.0 / 3.0,
            watchdog_s: 1.0,
            x_m: 0.0,
            y_m: 0.0,
            theta_rad: 0.0,
        }
    }
}

impl BaseParams {
    /// Checks every field.
    ///
    /// # Errors
    /// A message naming the first bad field.
    pub fn validate(&self) -> Result<(), NodeError> {
        let positive = [
            ("max_speed_m_s", self.max_speed_m_s),
            ("max_turn_rate_rad_s", self.max_turn_rate_rad_s),
            ("max_accel_m_s2", self.max_accel_m_s2),
            ("max_angular_accel_rad_s2", self.max_angular_accel_rad_s2),
            ("watchdog_s", self.watchdog_s),
        ];
        for (name, v) in positive {
            if !(v > 0.0 && v.is_finite()) {
                return Err(NodeError::new(format!(
                    "{BASE}: {name} = {v} must be positive and finite"
                )));
            }
        }
        let finite = [
            ("command_period_s", self.command_period_s),
            ("x_m", self.x_m),
            ("y_m", self.y_m),
            ("theta_rad", self.theta_rad),
        ];
        for (name, v) in finite {
            if !v.is_finite() {
                return Err(NodeError::new(format!(
                    "{BASE}: {name} = {v} must be finite"
                )));
            }
        }
        if self.command_period_s < 0.0 {
            return Err(NodeError::new(format!(
                "{BASE}: command_period_s = {} must be >= 0",
                self.command_period_s
            )));
        }
        Ok(())
    }
}

impl BaseParams {
    /// The library's base parameters for these limits (track width: the library default).
    fn controller_params(&self) -> base::BaseParams {
        base::BaseParams {
            max_speed_m_per_s: self.max_speed_m_s,
            max_turn_rate_rad_per_s: self.max_turn_rate_rad_s,
            max_accel_m_per_s2: self.max_accel_m_s2,
            max_turn_accel_rad_per_s2: self.max_angular_accel_rad_s2,
            watchdog_timeout_s: self.watchdog_s,
            ..base::BaseParams::default()
        }
    }
}

/// The `base` node: a differential-drive base with latest-value commands. The control
/// (saturation, acceleration ramps, watchdog) is [`base::BaseController`]'s and the pose
/// [`base::Odometry`]'s; the node adds the command-buffer read period and the status.
pub struct BaseNode {
    params: BaseParams,
    controller: base::BaseController,
    odometry: base::Odometry,
    next_read_s: f64,
    executing: bool,
    executing_reported: bool,
    watchdog_reported: bool,
    input: Option<CommandInput<BaseCommand>>,
    output: Option<Writer<BaseState>>,
}

fn base(params: &Params) -> Result<NodeDecl, NodeError> {
    let p: BaseParams = params.parse()?;
    Ok(NodeDecl::bg(BaseNode::new(p)?)
        .accepts::<BaseCommand>()
        .writes::<BaseState>("state"))
}

fn start_pose(p: &BaseParams) -> base::Pose2 {
    base::Pose2 {
        x_m: p.x_m,
        y_m: p.y_m,
        heading_rad: wrap_angle(p.theta_rad),
    }
}

impl BaseNode {
    /// A node with validated parameters.
    ///
    /// # Errors
    /// As [`BaseParams::validate`].
    pub fn new(params: BaseParams) -> Result<Self, NodeError> {
        params.validate()?;
        let controller = base::BaseController::new(params.controller_params())
            .map_err(|e| NodeError::new(format!("{BASE}: {e}")))?;
        Ok(BaseNode {
            controller,
            odometry: base::Odometry::new(start_pose(&params)),
            next_read_s: 0.0,
            executing: false,
            executing_reported: false,
            watchdog_reported: false,
            input: None,
            output: None,
            params,
        })
    }
}

impl BehaviorGeneration for BaseNode {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.output = Some(ports.writer("state")?);
        Ok(())
    }

    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        // Validated in `new`: the controller cannot fail here.
        self.controller = base::BaseController::new(self.params.controller_params())
            .map_err(|e| NodeError::new(format!("{BASE}: {e}")))?;
        self.odometry = base::Odometry::new(start_pose(&self.params));
        self.next_read_s = secs(ctx.now());
        self.executing = false;
        self.watchdog_reported = false;
        Ok(())
    }

    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let now = secs(ctx.now());
        let dt = ctx.dt_s();
        let period = self.params.command_period_s;
        let input = self.input.as_mut().ok_or_else(missing)?;
        if now + 1e-9 >= self.next_read_s {
            self.next_read_s += period;
            if self.next_read_s <= now {
                self.next_read_s = now + period;
            }
            if let Some(c) = input.read_new() {
                let (v, w) = (c.value.v_m_s, c.value.omega_rad_s);
                drop(c);
                let cmd = base::VelocityCommand {
                    serial: input.current_serial(),
                    speed_m_per_s: v,
                    turn_rate_rad_per_s: w,
                };
                match self.controller.command(cmd, now) {
                    Ok(()) => {
                        self.executing = true;
                        self.executing_reported = false;
                        self.watchdog_reported = false;
                        input.report(ctx.now(), StatusState::Received, 0.0);
                    }
                    Err(e) => {
                        input.report(ctx.now(), StatusState::Error(Arc::from(e.to_string())), 0.0);
                    }
                }
            }
        }
        let before = self.controller.status();
        let st = self.controller.update(now, dt);
        let watchdog = st.mode == base::BaseMode::WatchdogStop;
        if watchdog && !self.watchdog_reported {
            self.watchdog_reported = true;
            self.executing = false;
            input.report(
                ctx.now(),
                StatusState::Error(Arc::from("watchdog: no new command, stopping")),
                0.0,
            );
        }
        // The base moves at the mean of the old and new velocities over the step.
        let v = 0.5 * (before.speed_m_per_s + st.speed_m_per_s);
        let w = 0.5 * (before.turn_rate_rad_per_s + st.turn_rate_rad_per_s);
        self.odometry.integrate(v, w, dt);
        if self.executing && !watchdog {
            let goal = self.controller.set_point();
            let reached = st.speed_m_per_s == goal.0 && st.turn_rate_rad_per_s == goal.1;
            if reached {
                self.executing = false;
                input.report(ctx.now(), StatusState::Done, 1.0);
            } else if !self.executing_reported {
                self.executing_reported = true;
                input.report(ctx.now(), StatusState::Executing, 0.0);
            }
        }
        let pose = self.odometry.pose();
        let state = BaseState {
            x_m: pose.x_m,
            y_m: pose.y_m,
            theta_rad: pose.heading_rad,
            v_m_s: st.speed_m_per_s,
            omega_rad_s: st.turn_rate_rad_per_s,
            distance_m: self.odometry.distance_m(),
            watchdog,
        };
        self.output
            .as_mut()
            .ok_or_else(missing)?
            .write(ctx.now(), state);
        Ok(())
    }
}
