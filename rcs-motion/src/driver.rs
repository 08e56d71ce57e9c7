//! Driver traits for real hardware, and the simulated drivers that implement them.
//!
//! A head controller (the PMAC on the NIST platform) runs its own servo loop: it takes a
//! [`HeadCommand`] (a move or PVT segments, latest value: a new command replaces the
//! running one) and reports encoder angles. A base takes latest-value
//! [`VelocityCommand`]s and reports odometry. Implement these traits to plug in hardware;
//! the BG nodes use only the traits.
//!
//! The simulated drivers advance when the simulator calls `advance(dt_s)`, or, for the
//! head, when the `head_servo` node calls [`HeadDriver::advance_cycles`] once per cycle.
//!
//! # Plugging in a real head
//! Implement [`HeadDriver`] for your controller: `command` forwards the move (or PVT
//! segments) to it, `reference_state` returns the controller's commanded state (the
//! start of the next plan), `read` returns encoder angles, velocity estimates and
//! following errors. Leave [`HeadDriver::advance_cycles`] at its default (a real
//! controller servos on its own clock). Then register a node kind that uses it with
//! `rcs_motion::nodes::head_servo_with` (see the `nodes` module).

use crate::axis::{HEAD_AXES, HeadLimits};
use crate::base::{BaseParams, BaseState, Pose2, SimBase, VelocityCommand};
use crate::error::{Result, check_finite};
use crate::gaze::HeadCommand;
use crate::kinematics::HeadAngles;
use crate::servo::SimHead;
use crate::trajectory::AxisState;

/// What a head controller reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HeadReading {
    /// Controller time of the reading (s).
    pub time_s: f64,
    /// Encoder angles.
    pub angles: HeadAngles,
    /// The controller's velocity estimate per axis, from the encoder (rad/s).
    pub velocity_rad_per_s: [f64; HEAD_AXES],
    /// Following error per axis (reference minus encoder, rad).
    pub following_error: [f64; HEAD_AXES],
    /// Whether the current command's motion is still running.
    pub moving: bool,
}

/// A pan/tilt/vergence head controller.
pub trait HeadDriver {
    /// The axes' limits the controller enforces.
    fn limits(&self) -> &HeadLimits;

    /// Replaces the running command (latest value). Times in the command are the
    /// controller's clock ([`HeadReading::time_s`]).
    ///
    /// # Errors
    /// A command the controller refuses, or a communication failure.
    fn command(&mut self, cmd: &HeadCommand) -> Result<()>;

    /// The commanded (reference) state of each axis now: the start state for planning the
    /// next command.
    fn reference_state(&self) -> [AxisState; HEAD_AXES];

    /// Reads encoders and status.
    ///
    /// # Errors
    /// A communication failure.
    fn read(&mut self) -> Result<HeadReading>;

    /// The controller's servo period (s); the `head_servo` node's period must be a whole
    /// multiple of it. Default: the PMAC's 2 kHz ([`crate::servo::SERVO_RATE_HZ`]).
    fn servo_period_s(&self) -> f64 {
        1.0 / crate::servo::SERVO_RATE_HZ
    }

    /// Lets `n` servo periods of controller time pass. A simulated controller runs `n`
    /// servo cycles here; a real one, whose servo loop runs on its own clock, does
    /// nothing (the default). Called by the `head_servo` node once per cycle.
    ///
    /// # Errors
    /// A communication failure.
    fn advance_cycles(&mut self, n: u32) -> Result<()> {
        let _ = n;
        Ok(())
    }
}

/// What a base reports.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct BaseReading {
    /// Base time of the reading (s).
    pub time_s: f64,
    /// Odometry pose.
    pub pose: Pose2,
    /// Forward speed (m/s).
    pub speed_m_per_s: f64,
    /// Turn rate (rad/s).
    pub turn_rate_rad_per_s: f64,
    /// Serial of the latest command the base accepted.
    pub serial: u64,
    /// Whether the watchdog has stopped the base.
    pub watchdog_stopped: bool,
}

/// A differential-drive base.
pub trait BaseDriver {
    /// Sends the newest set point (latest value).
    ///
    /// # Errors
    /// An invalid set point or a communication failure.
    fn command(&mut self, cmd: VelocityCommand) -> Result<()>;

    /// Reads odometry and status.
    ///
    /// # Errors
    /// A communication failure.
    fn read(&mut self) -> Result<BaseReading>;
}

/// The simulated head as a [`HeadDriver`]: a [`SimHead`] servoed at its rate toward the
/// latest command.
#[derive(Debug, Clone)]
pub struct SimHeadDriver {
    limits: HeadLimits,
    head: SimHead,
    command: HeadCommand,
}

impl SimHeadDriver {
    /// A head at rest at `angles`.
    ///
    /// # Errors
    /// Invalid limits, or angles outside them.
    pub fn new(limits: HeadLimits, angles: HeadAngles) -> Result<Self> {
        let head = SimHead::new(&limits, angles)?;
        let a = angles.to_array();
        let axes = limits.axes();
        for (l, &p) in axes.iter().zip(&a) {
            l.check_target(p)?;
        }
        let state = a.map(AxisState::at_rest);
        let command = crate::gaze::saccade(&limits, &state, 0.0, &angles)?;
        Ok(Self {
            limits,
            head,
            command,
        })
    }

    /// Runs servo cycles for `dt_s`, rounded to whole cycles (none for a `dt_s` below half
    /// a period or not finite). Returns the number of cycles run.
    pub fn advance(&mut self, dt_s: f64) -> usize {
        let period = self.head.period_s();
        let n = if dt_s.is_finite() && dt_s > 0.0 {
            (dt_s / period).round() as usize
        } else {
            0
        };
        self.run_cycles(n);
        n
    }

    /// Runs `n` servo cycles, each toward the command's reference at the cycle's end.
    fn run_cycles(&mut self, n: usize) {
        let period = self.head.period_s();
        for _ in 0..n {
            let t = self.head.time_s() + period;
            let r = self.command.sample(t);
            self.head.step(&r);
        }
    }

    /// The simulated head (true angles for rendering, servo statistics).
    pub fn head(&self) -> &SimHead {
        &self.head
    }
}

impl HeadDriver for SimHeadDriver {
    fn limits(&self) -> &HeadLimits {
        &self.limits
    }

    fn command(&mut self, cmd: &HeadCommand) -> Result<()> {
        // A command whose samples are not finite would be refused by a real controller.
        let t = self.head.time_s();
        for s in cmd.sample(t) {
            check_finite("head", "command sample", s.position)?;
        }
        self.command = *cmd;
        Ok(())
    }

    fn reference_state(&self) -> [AxisState; HEAD_AXES] {
        self.command.state(self.head.time_s())
    }

    fn read(&mut self) -> Result<HeadReading> {
        let last = self.head.last();
        Ok(HeadReading {
            time_s: self.head.time_s(),
            angles: self.head.measured_angles(),
            velocity_rad_per_s: std::array::from_fn(|i| last[i].estimated_velocity),
            following_error: std::array::from_fn(|i| last[i].following_error),
            moving: self.head.time_s() < self.command.end_time_s(),
        })
    }

    fn servo_period_s(&self) -> f64 {
        self.head.period_s()
    }

    fn advance_cycles(&mut self, n: u32) -> Result<()> {
        self.run_cycles(n as usize);
        Ok(())
    }
}

/// The simulated base as a [`BaseDriver`].
#[derive(Debug, Clone)]
pub struct SimBaseDriver {
    base: SimBase,
}

impl SimBaseDriver {
    /// A base at rest at `pose`.
    ///
    /// # Errors
    /// Invalid parameters.
    pub fn new(params: BaseParams, pose: Pose2) -> Result<Self> {
        Ok(Self {
            base: SimBase::new(params, pose)?,
        })
    }

    /// Advances the simulation by `dt_s` (the simulator calls this at the servo rate).
    pub fn advance(&mut self, dt_s: f64) -> BaseState {
        self.base.step(dt_s)
    }

    /// The simulated base.
    pub fn base(&self) -> &SimBase {
        &self.base
    }
}

impl BaseDriver for SimBaseDriver {
    fn command(&mut self, cmd: VelocityCommand) -> Result<()> {
        self.base.command(cmd)
    }

    fn read(&mut self) -> Result<BaseReading> {
        let s = self.base.state();
        Ok(BaseReading {
            time_s: s.time_s,
            pose: s.pose,
            speed_m_per_s: s.speed_m_per_s,
            turn_rate_rad_per_s: s.turn_rate_rad_per_s,
            serial: s.status.serial,
            watchdog_stopped: s.status.mode == crate::base::BaseMode::WatchdogStop,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::axis::deg;

    /// Issues a saccade through the trait only.
    fn start_saccade(d: &mut dyn HeadDriver) {
        let target = HeadAngles {
            pan_rad: deg(20.0),
            tilt_rad: deg(5.0),
            vergence_left_rad: deg(3.0),
            vergence_right_rad: deg(3.0),
        };
        let now = d.read().unwrap().time_s;
        let cmd = crate::gaze::saccade(d.limits(), &d.reference_state(), now, &target).unwrap();
        d.command(&cmd).unwrap();
    }

    #[test]
    fn sim_head_driver_executes_a_saccade_through_the_trait() {
        let mut d = SimHeadDriver::new(HeadLimits::trc(), HeadAngles::default()).unwrap();
        start_saccade(&mut d);
        assert_eq!(d.advance(0.05), 100);
        assert!(d.read().unwrap().moving);
        d.advance(1.0);
        let r = d.read().unwrap();
        assert!(!r.moving);
        assert!((r.angles.pan_rad - deg(20.0)).abs() < deg(0.05));
        assert!((r.angles.vergence_right_rad - deg(3.0)).abs() < deg(0.05));
    }

    #[test]
    fn sim_base_driver_reports_serial_and_pose() {
        let mut d = SimBaseDriver::new(BaseParams::default(), Pose2::default()).unwrap();
        let drv: &mut dyn BaseDriver = &mut d;
        drv.command(VelocityCommand {
            serial: 7,
            speed_m_per_s: 0.2,
            turn_rate_rad_per_s: 0.0,
        })
        .unwrap();
        for _ in 0..200 {
            d.advance(0.0005);
        }
        let r = d.read().unwrap();
        assert_eq!(r.serial, 7);
        assert!(r.pose.x_m > 0.0 && !r.watchdog_stopped);
    }
}
