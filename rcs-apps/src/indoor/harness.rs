//! A closed-loop test harness for the avoidance logic, without the runtime: the simulated
//! world, the robot base, the camera on its pan axis, a divergence source fed by the
//! camera's frames only (vision alone: no range data reaches the behaviour), and the
//! [`Avoider`], each at its own rate as in the paper's Figure 12:
//!
//! - the world and the base are integrated every `sim_step_s`;
//! - the camera renders at `camera_hz`; each frame goes to the [`DivergenceSource`], which
//!   says when it has a fresh divergence field (about every 260 ms for the paper's flow);
//! - the behaviour runs at `behavior_hz`, taking any fresh divergence, and writes its
//!   command into a single buffer;
//! - the base reads that buffer at `base_command_hz` (only the newest command is seen);
//! - gaze: while wandering, the camera is rotationally stabilised (the pan axis cancels
//!   the base's turning) and saccades back to the heading when it strays more than
//!   `max_gaze_deg`; while turning in place it looks along the heading.
//!
//! The same loop is what the indoor hierarchy runs with nodes; this harness exists to tune
//! and test the behaviour quickly and deterministically.

use serde::{Deserialize, Serialize};

use rcs_vision::image::Image;

use rcs_motion::base::BaseParams;

use super::avoid::{AvoidMode, AvoidParams, Avoider, DivergenceObservation, OdometryReading};
use super::nodes::{IndoorSummary, mean_speed};
use crate::sim::geom::Vec2;
use crate::sim::{Camera, CameraParams, Robot, SimError, Twist, World, check};

/// How far ahead a saccade anticipates the heading, seconds.
pub const SACCADE_LEAD_S: f64 = 0.5;

/// Something that turns camera frames into a divergence field (1/s).
pub trait DivergenceSource {
    /// Takes the next frame, taken at `time_s`. Returns `true` when a fresh divergence
    /// field is ready in [`DivergenceSource::divergence`].
    ///
    /// # Errors
    /// Whatever the estimator reports, as a [`SimError`].
    fn push_frame(&mut self, frame: &Image<u8>, time_s: f64) -> Result<bool, SimError>;
    /// The newest divergence field, 1/s.
    fn divergence(&self) -> &Image<f32>;
    /// Forgets the frames seen so far: the gaze jumped (a saccade, or the end of a turn in
    /// place) and frames from before would mix two views into one flow field.
    fn reset(&mut self);
}

/// Rates and options of the harness.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HarnessParams {
    /// World and base integration step, seconds.
    pub sim_step_s: f64,
    /// Camera frame rate, Hz.
    pub camera_hz: f64,
    /// Behaviour rate, Hz.
    pub behavior_hz: f64,
    /// Rate at which the base reads its command buffer, Hz.
    pub base_command_hz: f64,
    /// Largest gaze offset from the heading before a saccade, degrees.
    pub max_gaze_deg: f64,
    /// Stabilise the camera against the base's rotation while wandering.
    pub stabilize_gaze: bool,
    /// Robot footprint radius, metres.
    pub robot_radius_m: f64,
    /// Path samples are kept this often, seconds.
    pub path_every_s: f64,
    /// Hazard vectors are kept at most this often (for the hazard picture), seconds.
    pub hazard_every_s: f64,
}

impl Default for HarnessParams {
    fn default() -> Self {
        Self {
            sim_step_s: 0.01,
            camera_hz: 10.0,
            behavior_hz: 20.0,
            base_command_hz: 3.0,
            max_gaze_deg: 20.0,
            stabilize_gaze: true,
            robot_radius_m: 0.2,
            path_every_s: 0.25,
            hazard_every_s: 1.0,
        }
    }
}

impl HarnessParams {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.sim_step_s > 0.0 && self.sim_step_s <= 0.1,
            "sim_step_s",
            self.sim_step_s,
            "must be in (0, 0.1] s",
        )?;
        for (name, hz) in [
            ("camera_hz", self.camera_hz),
            ("behavior_hz", self.behavior_hz),
            ("base_command_hz", self.base_command_hz),
        ] {
            check(
                hz > 0.0 && hz <= 1.0 / self.sim_step_s + 1e-9,
                name,
                hz,
                "must be positive and at most 1 / sim_step_s",
            )?;
        }
        check(
            self.max_gaze_deg > 0.0,
            "max_gaze_deg",
            self.max_gaze_deg,
            "must be positive",
        )?;
        check(
            self.robot_radius_m > 0.0,
            "robot_radius_m",
            self.robot_radius_m,
            "must be positive",
        )?;
        check(
            self.path_every_s > 0.0,
            "path_every_s",
            self.path_every_s,
            "must be positive",
        )?;
        check(
            self.hazard_every_s > 0.0,
            "hazard_every_s",
            self.hazard_every_s,
            "must be positive",
        )?;
        Ok(())
    }
}

/// What a run measured.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RunSummary {
    /// The same figures as a run of the indoor hierarchy reports.
    #[serde(flatten)]
    pub indoor: IndoorSummary,
    /// Camera frames rendered.
    pub frames: u64,
}

/// The closed loop: world, robot, camera, divergence source and behaviour.
pub struct ClosedLoop<S> {
    /// The world.
    pub world: World,
    /// The robot (base model, pose, collisions).
    pub robot: Robot,
    /// The camera.
    pub camera: Camera,
    /// The divergence source.
    pub source: S,
    /// The behaviour.
    pub avoider: Avoider,
    /// The newest frame.
    pub frame: Image<u8>,
    /// Robot centre positions, every `path_every_s`.
    pub path: Vec<Vec2>,
    /// Composite hazard vectors and chosen candidates, at most every `hazard_every_s`.
    pub hazard_history: Vec<(Vec<f32>, usize)>,
    params: HarnessParams,
    pan_rad: f64,
    /// Pan when the frame that completed the newest divergence was taken.
    frame_pan: f64,
    /// A fresh divergence field waits for the behaviour.
    pending: bool,
    command_buffer: Twist,
    time_s: f64,
    step: u64,
    saccades: usize,
    updates: usize,
    last_path_s: f64,
    last_hazard_s: f64,
}

impl<S: DivergenceSource> ClosedLoop<S> {
    /// A loop in `world` with the robot (base parameters `base`, e.g.
    /// [`default_base_params`](crate::sim::default_base_params)) at the world's start pose,
    /// driving towards its heading.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] or [`SimError::Motion`] for bad parameters.
    pub fn new(
        world: World,
        base: BaseParams,
        camera: CameraParams,
        source: S,
        avoid: AvoidParams,
        params: HarnessParams,
    ) -> Result<Self, SimError> {
        params.validate()?;
        let camera = Camera::new(camera)?;
        let frame = Image::new(camera.params().width, camera.params().height);
        let start = world.start;
        Ok(Self {
            robot: Robot::new(base, start, params.robot_radius_m)?,
            avoider: Avoider::new(avoid, start.yaw)?,
            camera,
            source,
            frame,
            path: vec![start.position()],
            hazard_history: Vec::new(),
            world,
            pan_rad: 0.0,
            frame_pan: 0.0,
            pending: false,
            command_buffer: Twist::default(),
            time_s: 0.0,
            step: 0,
            saccades: 0,
            updates: 0,
            last_path_s: 0.0,
            last_hazard_s: f64::NEG_INFINITY,
            params,
        })
    }

    /// Simulated time, seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The camera's pan relative to the base, radians.
    pub fn pan_rad(&self) -> f64 {
        self.pan_rad
    }

    fn every(&self, hz: f64) -> bool {
        // Fires on the step nearest each multiple of the period.
        let per = (1.0 / (hz * self.params.sim_step_s)).round().max(1.0) as u64;
        self.step.is_multiple_of(per)
    }

    /// One simulation step.
    ///
    /// # Errors
    /// Errors of the camera, the divergence source or the behaviour.
    pub fn step(&mut self) -> Result<(), SimError> {
        let dt = self.params.sim_step_s;
        let mode_before = self.avoider.mode();
        if self.every(self.params.camera_hz) {
            self.camera
                .render_into(&self.world, self.robot.pose, self.pan_rad, &mut self.frame)?;
            if self.source.push_frame(&self.frame, self.time_s)? {
                self.updates += 1;
                self.frame_pan = self.pan_rad;
                self.pending = true;
            }
        }
        if self.every(self.params.behavior_hz) {
            let obs = DivergenceObservation {
                field: self.source.divergence().view(),
                pan_rad: self.frame_pan,
            };
            let fresh = std::mem::take(&mut self.pending);
            let odometry = OdometryReading {
                yaw_rad: self.robot.pose.yaw,
                speed_m_s: self.robot.twist().v_m_s,
            };
            let cmd = self
                .avoider
                .update(self.time_s, odometry, fresh.then_some(&obs))?;
            self.command_buffer = Twist::new(cmd.speed_m_s, cmd.turn_rate_rad_s);
            if fresh && self.time_s - self.last_hazard_s >= self.params.hazard_every_s {
                self.last_hazard_s = self.time_s;
                let maps = self.avoider.maps();
                self.hazard_history
                    .push((maps.composite.clone(), self.avoider.best_candidate()));
            }
        }
        if self.every(self.params.base_command_hz) {
            self.robot.command(self.command_buffer)?;
        }
        let yaw_before = self.robot.pose.yaw;
        self.robot.step(&self.world, dt);
        let turned = crate::sim::geom::wrap_angle(self.robot.pose.yaw - yaw_before);
        let wandering = matches!(self.avoider.mode(), AvoidMode::Wander | AvoidMode::Settle);
        if wandering && self.params.stabilize_gaze {
            self.pan_rad -= turned;
            if self.pan_rad.abs() > self.params.max_gaze_deg.to_radians() {
                // Saccade to the anticipated heading: where the base will point
                // `SACCADE_LEAD_S` from now at its present turn rate.
                let half = 0.5 * self.params.max_gaze_deg.to_radians();
                let ahead = self.robot.twist().omega_rad_s * SACCADE_LEAD_S;
                self.pan_rad = ahead.clamp(-half, half);
                self.saccades += 1;
                self.source.reset();
                self.avoider.note_source_reset();
                self.pending = false;
            }
        } else {
            self.pan_rad = 0.0;
        }
        if matches!(mode_before, AvoidMode::TurnAway | AvoidMode::Recover)
            && self.avoider.mode() == AvoidMode::Settle
        {
            // The turn is over: start the flow afresh on the new view.
            self.source.reset();
            self.avoider.note_source_reset();
            self.pending = false;
        }
        self.time_s += dt;
        self.step += 1;
        if self.time_s - self.last_path_s >= self.params.path_every_s {
            self.last_path_s = self.time_s;
            self.path.push(self.robot.pose.position());
        }
        Ok(())
    }

    /// Runs until `duration_s` of simulated time have passed; returns the summary.
    ///
    /// # Errors
    /// The first error of a step.
    pub fn run(&mut self, duration_s: f64) -> Result<RunSummary, SimError> {
        let steps = (duration_s / self.params.sim_step_s).round() as u64;
        for _ in 0..steps {
            self.step()?;
        }
        Ok(self.summary())
    }

    /// The summary so far.
    pub fn summary(&self) -> RunSummary {
        let distance = self.robot.distance_m();
        RunSummary {
            indoor: IndoorSummary {
                sim_time_s: self.time_s,
                collisions: self.robot.collisions.count(),
                collision_events: self.robot.collisions.events().to_vec(),
                distance_m: distance,
                forward_distance_m: self.robot.forward_distance_m(),
                backward_distance_m: self.robot.backward_distance_m(),
                min_clearance_m: self.robot.collisions.min_clearance(),
                mean_speed_m_s: mean_speed(distance, self.time_s),
                stops: self.avoider.stops(),
                recoveries: self.avoider.recoveries(),
                stalls: self.avoider.stalls(),
                saccades: self.saccades,
                divergence_updates: self.updates,
            },
            frames: self.camera.frames(),
        }
    }
}
