//! The robot in the world: rcs-motion's differential-drive base controller, the pose, the
//! footprint, contact.
//!
//! The base model is the library's: [`BaseController`] from `rcs_motion::base` (latest-value
//! velocity set points with serial numbers, speed and acceleration limits, the watchdog).
//! Its output is the set point of the wheel servos. [`Robot`] drives the pose along exact
//! arcs at that output unless the footprint would overlap an obstacle: then the wheels
//! stall (translation blocked, the robot can still pivot, since the footprint is a
//! disc), a collision event begins, and the measured twist ([`Robot::twist`], what wheel
//! odometry reports) differs from the controller's output, which is how a real base tells
//! a stall.

use rcs_motion::base::{BaseController, BaseMode, BaseParams, VelocityCommand};
use serde::{Deserialize, Serialize};

use super::SimError;
use super::collision::{CollisionMonitor, footprint_clearance};
use super::geom::Pose2;
use super::world::World;

/// Forward speed and turn rate.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Forward speed, m/s.
    pub v_m_s: f64,
    /// Turn rate, rad/s, positive counter-clockwise.
    pub omega_rad_s: f64,
}

impl Twist {
    /// A twist.
    pub const fn new(v_m_s: f64, omega_rad_s: f64) -> Self {
        Self { v_m_s, omega_rad_s }
    }
}

/// The base parameters the simulated indoor robot uses by default: rcs-motion's defaults
/// (0.5 m/s, 1.5 rad/s, 1 m/s^2, 3 rad/s^2) with a 1 s watchdog, since the indoor base
/// reads its command buffer at about 3 Hz and the watchdog must outlast that period.
pub fn default_base_params() -> BaseParams {
    BaseParams {
        watchdog_timeout_s: 1.0,
        ..BaseParams::default()
    }
}

/// Clearance at which a contact is over, metres.
pub const CONTACT_RELEASE_M: f64 = 0.01;

/// A robot in a world: base controller, pose, footprint and collision record.
#[derive(Clone, Debug)]
pub struct Robot {
    /// The base controller (rcs-motion's): its output drives the wheels.
    pub base: BaseController,
    /// The pose now (in simulation the odometry is exact, so this is also the odometry).
    pub pose: Pose2,
    /// Collisions and clearance.
    pub collisions: CollisionMonitor,
    twist: Twist,
    serial: u64,
    distance: f64,
    backward: f64,
    time: f64,
}

impl Robot {
    /// A robot at rest at `pose` with a footprint of `radius_m`.
    ///
    /// # Errors
    /// [`SimError::Motion`] for bad base parameters.
    pub fn new(base: BaseParams, pose: Pose2, radius_m: f64) -> Result<Self, SimError> {
        Ok(Self {
            base: BaseController::new(base).map_err(|e| SimError::Motion(e.to_string()))?,
            pose,
            collisions: CollisionMonitor::new(radius_m),
            twist: Twist::default(),
            serial: 0,
            distance: 0.0,
            backward: 0.0,
            time: 0.0,
        })
    }

    /// Sends a velocity set point to the base now (latest value: it replaces any set point
    /// not yet acted on; the watchdog stops the base when they stop coming).
    ///
    /// # Errors
    /// [`SimError::Motion`] for a non-finite set point (it is then ignored).
    pub fn command(&mut self, set_point: Twist) -> Result<(), SimError> {
        self.serial += 1;
        self.base
            .command(
                VelocityCommand {
                    serial: self.serial,
                    speed_m_per_s: set_point.v_m_s,
                    turn_rate_rad_per_s: set_point.omega_rad_s,
                },
                self.time,
            )
            .map_err(|e| SimError::Motion(e.to_string()))
    }

    /// Advances `dt_s`: the controller ramps its output (and checks its watchdog), the
    /// robot moves at the mean of the old and new output over the step. A step whose
    /// translation would overlap an obstacle is blocked: the robot only pivots, a collision
    /// event begins (if one was not already going on; it ends once clearance exceeds
    /// [`CONTACT_RELEASE_M`]). Returns whether the step was taken in full.
    pub fn step(&mut self, world: &World, dt_s: f64) -> bool {
        let before = self.base.status();
        self.time += dt_s;
        let after = self.base.update(self.time, dt_s);
        let v = 0.5 * (before.speed_m_per_s + after.speed_m_per_s);
        let w = 0.5 * (before.turn_rate_rad_per_s + after.turn_rate_rad_per_s);
        let next = self.pose.integrate(v, w, dt_s);
        let r = self.collisions.radius();
        let clearance = footprint_clearance(world, next.position(), r);
        if clearance < 0.0 {
            // Stalled against the obstacle: no translation, the pivot goes on.
            self.pose = self.pose.integrate(0.0, w, dt_s);
            self.twist = Twist::new(0.0, w);
            self.collisions
                .contact(true, self.pose.position(), self.time);
            return false;
        }
        self.collisions.note_clearance(clearance);
        // A contact ends only once the robot is clear by a margin, so creeping along an
        // obstacle is one collision, not many.
        let still = self.collisions.in_contact() && clearance < CONTACT_RELEASE_M;
        self.collisions.contact(still, next.position(), self.time);
        let step = (next.position() - self.pose.position()).norm();
        self.distance += step;
        if v < 0.0 {
            self.backward += step;
        }
        self.pose = next;
        self.twist = Twist::new(v, w);
        true
    }

    /// The twist actually driven over the last step (what wheel odometry measures: zero
    /// forward speed while stalled against an obstacle).
    pub fn twist(&self) -> Twist {
        self.twist
    }

    /// The base controller's output now (the wheel servos' set point).
    pub fn output(&self) -> Twist {
        let s = self.base.status();
        Twist::new(s.speed_m_per_s, s.turn_rate_rad_per_s)
    }

    /// Whether the watchdog has stopped (or is stopping) the base.
    pub fn watchdog_stopped(&self) -> bool {
        self.base.status().mode == BaseMode::WatchdogStop
    }

    /// Distance driven, metres: forward and backward alike.
    pub fn distance_m(&self) -> f64 {
        self.distance
    }

    /// Distance driven forwards (steps with a non-negative forward speed), metres.
    pub fn forward_distance_m(&self) -> f64 {
        self.distance - self.backward
    }

    /// Distance driven backwards (steps with a negative forward speed), metres.
    pub fn backward_distance_m(&self) -> f64 {
        self.backward
    }

    /// Time simulated, seconds.
    pub fn time_s(&self) -> f64 {
        self.time
    }
}
