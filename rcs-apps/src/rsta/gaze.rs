//! Gaze control at the prim level: turns a [`GazeGoal`] (fixate a world direction, pursue
//! a moving target) into pan/tilt targets for the head's servo, stabilized against the
//! base's rotation and predicted over the vision latency.
//!
//! The head servo (rcs-motion's `head_servo`) moves time-optimally to rest at each target
//! it gets; re-issued every prim cycle, a target that moves gives smooth pursuit, and a
//! target far from the head gives a saccade (the servo's S-curve move at the head's
//! limits).

use serde::{Deserialize, Serialize};

use rcs_motion::HeadLimits;
use rcs_motion::nodes::wrap_angle;

use crate::sim::{SimError, check};

/// Command of the gaze node (from the e-move level).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum GazeGoal {
    /// Keep the gaze at a direction fixed in the odometry frame (a stabilized
    /// fixation: the pan counter-rotates against the base's turning).
    Look {
        /// Azimuth, odometry frame, rad.
        az_rad: f64,
        /// Tilt, rad.
        tilt_rad: f64,
    },
    /// Follow a target observed at `time_s` at these angles and rates, predicted to the
    /// time the head gets there.
    Pursue {
        /// Time of the observation, s.
        time_s: f64,
        /// Azimuth, odometry frame, rad.
        az_rad: f64,
        /// Azimuth rate, rad/s.
        az_rate_rad_s: f64,
        /// Tilt, rad.
        tilt_rad: f64,
        /// Tilt rate, rad/s.
        tilt_rate_rad_s: f64,
    },
    /// Stay where the head is.
    #[default]
    Hold,
}

/// Parameters of [`GazeControl`].
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GazeControlParams {
    /// The head's limits: targets are clamped into the pan and tilt ranges.
    pub limits: HeadLimits,
    /// How far ahead targets are predicted (covers the servo's lag), s.
    pub lead_s: f64,
    /// A target closer than this to the last one sent is not sent again, rad.
    pub tolerance_rad: f64,
}

impl Default for GazeControlParams {
    fn default() -> Self {
        Self {
            limits: HeadLimits::trc(),
            lead_s: 0.04,
            tolerance_rad: 1e-4,
        }
    }
}

impl GazeControlParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        self.limits
            .validate()
            .map_err(|e| SimError::Vision(format!("gaze limits: {e}")))?;
        check(
            (0.0..=1.0).contains(&self.lead_s),
            "lead_s",
            self.lead_s,
            "must be in 0..=1",
        )?;
        check(
            self.tolerance_rad >= 0.0 && self.tolerance_rad.is_finite(),
            "tolerance_rad",
            self.tolerance_rad,
            "must be >= 0",
        )
    }
}

/// The base's state as the gaze needs it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BaseYaw {
    /// Odometry yaw, rad.
    pub yaw_rad: f64,
    /// Yaw rate, rad/s.
    pub yaw_rate_rad_s: f64,
}

/// The gaze controller (module docs).
#[derive(Clone, Debug)]
pub struct GazeControl {
    params: GazeControlParams,
    sent: Option<(f64, f64)>,
}

impl GazeControl {
    /// A controller.
    ///
    /// # Errors
    /// Bad parameters.
    pub fn new(params: GazeControlParams) -> Result<Self, SimError> {
        params.validate()?;
        Ok(Self { params, sent: None })
    }

    /// Clamps (pan, tilt) into the head's ranges.
    pub fn clamp(&self, pan: f64, tilt: f64) -> (f64, f64) {
        let l = &self.params.limits;
        (
            pan.clamp(l.pan.min_position_rad, l.pan.max_position_rad),
            tilt.clamp(l.tilt.min_position_rad, l.tilt.max_position_rad),
        )
    }

    /// The (pan, tilt) the goal asks for at `now_s`, before clamping.
    pub fn aim(&self, goal: &GazeGoal, now_s: f64, base: &BaseYaw) -> Option<(f64, f64)> {
        let lead = self.params.lead_s;
        let yaw_ahead = base.yaw_rad + base.yaw_rate_rad_s * lead;
        match *goal {
            GazeGoal::Look { az_rad, tilt_rad } => Some((wrap_angle(az_rad - yaw_ahead), tilt_rad)),
            GazeGoal::Pursue {
                time_s,
                az_rad,
                az_rate_rad_s,
                tilt_rad,
                tilt_rate_rad_s,
            } => {
                let dt = now_s + lead - time_s;
                Some((
                    wrap_angle(az_rad + az_rate_rad_s * dt - yaw_ahead),
                    tilt_rad + tilt_rate_rad_s * dt,
                ))
            }
            GazeGoal::Hold => None,
        }
    }

    /// The head target to send now, if it differs from the last one sent.
    pub fn update(&mut self, goal: &GazeGoal, now_s: f64, base: &BaseYaw) -> Option<(f64, f64)> {
        let (pan, tilt) = self.aim(goal, now_s, base)?;
        let target = self.clamp(pan, tilt);
        let tol = self.params.tolerance_rad;
        if self
            .sent
            .is_some_and(|s| (s.0 - target.0).abs() <= tol && (s.1 - target.1).abs() <= tol)
        {
            return None;
        }
        self.sent = Some(target);
        Some(target)
    }

    /// Forgets the last target sent (the next update sends).
    pub fn reset(&mut self) {
        self.sent = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_counter_rotates_and_pursuit_predicts() {
        let mut g = GazeControl::new(GazeControlParams {
            lead_s: 0.0,
            ..Default::default()
        })
        .unwrap();
        let look = GazeGoal::Look {
            az_rad: 0.5,
            tilt_rad: 0.0,
        };
        let a = g.update(&look, 0.0, &BaseYaw::default()).unwrap();
        assert!((a.0 - 0.5).abs() < 1e-12);
        let turned = BaseYaw {
            yaw_rad: 0.2,
            yaw_rate_rad_s: 0.0,
        };
        let b = g.update(&look, 1.0, &turned).unwrap();
        assert!((b.0 - 0.3).abs() < 1e-12);
        let p = GazeGoal::Pursue {
            time_s: 1.0,
            az_rad: 0.1,
            az_rate_rad_s: 0.1,
            tilt_rad: 0.0,
            tilt_rate_rad_s: 0.0,
        };
        let c = g.update(&p, 2.0, &BaseYaw::default()).unwrap();
        assert!((c.0 - 0.2).abs() < 1e-12);
        // Clamped into the limits.
        let far = GazeGoal::Look {
            az_rad: 3.1,
            tilt_rad: 2.0,
        };
        let d = g.update(&far, 2.0, &BaseYaw::default()).unwrap();
        let l = HeadLimits::trc();
        assert_eq!(d, (l.pan.max_position_rad, l.tilt.max_position_rad));
        assert!(g.update(&far, 2.1, &BaseYaw::default()).is_none());
    }
}
