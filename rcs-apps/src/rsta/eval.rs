//! The evaluator: scores a run from the ground truth, outside the controller (nothing
//! in the controller reads what it writes).
//!
//! Per camera frame it compares the truth ([`FrameTruth`]) with what the controller is
//! doing ([`Engagement`]):
//! - `targets`: vehicles that were in the field of regard at some frame;
//! - `acquired`: of those, the ones pursued (engagement `Tracking` with the tracked
//!   direction within `match_gate_deg` of the vehicle's true bearing);
//!   `time_to_acquire_s`: from the first frame in the field of regard to the first such
//!   frame, one per acquired target in vehicle order;
//! - `centered_fraction`: of the time in `Tracking`, the fraction during which the
//!   tracked vehicle's true box centre is within `centered_fraction_of_width` of the
//!   image width from the image centre (time tracking something that is no vehicle
//!   counts as not centred);
//! - `false_tracks`: pursuits (one per target id) that stayed on no vehicle for more
//!   than `false_track_s` without a break.

use serde::{Deserialize, Serialize};

use rcs_motion::nodes::wrap_angle;

use super::engage::{EngageMode, Engagement};
use super::world::{FrameTruth, MAX_VEHICLES};
use crate::sim::{SimError, check};

/// Parameters of the [`Evaluator`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EvalParams {
    /// Centred: within this fraction of the image width from the centre.
    pub centered_fraction_of_width: f64,
    /// The tracked direction matches a vehicle within this, degrees.
    pub match_gate_deg: f64,
    /// A pursuit on no vehicle for longer than this is a false track, s.
    pub false_track_s: f64,
}

impl Default for EvalParams {
    fn default() -> Self {
        Self {
            centered_fraction_of_width: 0.1,
            match_gate_deg: 8.0,
            false_track_s: 1.0,
        }
    }
}

impl EvalParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.centered_fraction_of_width > 0.0,
            "centered_fraction_of_width",
            self.centered_fraction_of_width,
            "must be positive",
        )?;
        check(
            self.match_gate_deg > 0.0,
            "match_gate_deg",
            self.match_gate_deg,
            "must be positive",
        )?;
        check(
            self.false_track_s > 0.0,
            "false_track_s",
            self.false_track_s,
            "must be positive",
        )
    }
}

/// The figures of a run (what `rcs run --json` prints for an RSTA hierarchy, with the
/// summary's `sim_time_s` and `wall_time_s`).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct RstaFigures {
    /// Vehicles that entered the field of regard.
    pub targets: usize,
    /// Of those, how many were tracked.
    pub acquired: usize,
    /// Per acquired target (vehicle order): from entering the field of regard to the
    /// first pursuit, s.
    pub time_to_acquire_s: Vec<f64>,
    /// Fraction of tracking time with the target centred.
    pub centered_fraction: f64,
    /// Pursuits held more than `false_track_s` on something that is not a vehicle.
    pub false_tracks: usize,
    /// Time spent tracking, s.
    pub tracking_s: f64,
    /// While tracking a vehicle: mean angle between the head's direction and the
    /// vehicle's true bearing (the pursuit's error), degrees.
    pub mean_head_error_deg: f64,
    /// While tracking a vehicle: mean angle between the controller's estimate of the
    /// target and its true bearing (the detection's and tracker's error), degrees.
    pub mean_estimate_error_deg: f64,
}

/// One frame of the evaluation (the `eval_sample` entry: the pictures' time series).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct EvalSample {
    /// Time, s.
    pub time_s: f64,
    /// Head pan and tilt when the frame was taken, rad.
    pub head_rad: (f64, f64),
    /// The engagement's mode.
    pub mode: EngageMode,
    /// The vehicle tracked, when the pursuit is on one.
    pub tracked_vehicle: Option<usize>,
    /// True bearings (pan, tilt, rad) of the vehicles, and whether in the field of regard.
    pub bearings: [Option<(f64, f64, bool)>; MAX_VEHICLES],
}

/// The evaluator (module docs).
#[derive(Clone, Debug)]
pub struct Evaluator {
    params: EvalParams,
    first_in_for: [Option<f64>; MAX_VEHICLES],
    acquired_at: [Option<f64>; MAX_VEHICLES],
    last_time: Option<f64>,
    tracking_s: f64,
    centered_s: f64,
    episode: Option<u32>,
    episode_false: bool,
    unmatched_since: Option<f64>,
    false_tracks: usize,
    matched_frames: usize,
    head_error_sum: f64,
    estimate_error_sum: f64,
}

impl Evaluator {
    /// An evaluator.
    ///
    /// # Errors
    /// Bad parameters.
    pub fn new(params: EvalParams) -> Result<Self, SimError> {
        params.validate()?;
        Ok(Self {
            params,
            first_in_for: [None; MAX_VEHICLES],
            acquired_at: [None; MAX_VEHICLES],
            last_time: None,
            tracking_s: 0.0,
            centered_s: 0.0,
            episode: None,
            episode_false: false,
            unmatched_since: None,
            false_tracks: 0,
            matched_frames: 0,
            head_error_sum: 0.0,
            estimate_error_sum: 0.0,
        })
    }

    /// Scores one frame: its truth, the frame width, the head angles it was taken at and
    /// the engagement then. Returns the frame's sample.
    pub fn frame(
        &mut self,
        truth: &FrameTruth,
        width: usize,
        height: usize,
        head_rad: (f64, f64),
        eng: Option<&Engagement>,
    ) -> EvalSample {
        let t = truth.time_s;
        let dt = self.last_time.map_or(0.0, |l| (t - l).max(0.0));
        self.last_time = Some(t);
        let mut sample = EvalSample {
            time_s: t,
            head_rad,
            mode: eng.map_or(EngageMode::Standing, |e| e.mode),
            ..Default::default()
        };
        for (i, v) in truth.vehicles.iter().enumerate() {
            if let Some(v) = v {
                sample.bearings[i] = Some((v.pan_rad, v.tilt_rad, v.in_for));
                if v.in_for && self.first_in_for[i].is_none() {
                    self.first_in_for[i] = Some(t);
                }
            }
        }
        let tracking = eng.filter(|e| e.mode == EngageMode::Tracking);
        let Some(e) = tracking else {
            if eng.is_none_or(|e| e.target_id.is_none()) {
                self.episode = None;
            }
            self.unmatched_since = None;
            return sample;
        };
        if self.episode != e.target_id {
            self.episode = e.target_id;
            self.episode_false = false;
            self.unmatched_since = None;
        }
        self.tracking_s += dt;
        // The vehicle the pursuit is on: nearest true bearing within the gate.
        let gate = self.params.match_gate_deg.to_radians();
        let (pan, tilt) = e.target_head_rad;
        let matched = truth
            .vehicles
            .iter()
            .flatten()
            .map(|v| {
                (
                    v.id,
                    wrap_angle(v.pan_rad - pan).hypot(v.tilt_rad - tilt),
                    v,
                )
            })
            .filter(|x| x.1 <= gate)
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let Some((id, est_err, v)) = matched else {
            let since = *self.unmatched_since.get_or_insert(t);
            if !self.episode_false && t - since > self.params.false_track_s {
                self.episode_false = true;
                self.false_tracks += 1;
            }
            return sample;
        };
        self.unmatched_since = None;
        sample.tracked_vehicle = Some(id);
        self.matched_frames += 1;
        self.estimate_error_sum += est_err.to_degrees();
        self.head_error_sum += wrap_angle(v.pan_rad - head_rad.0)
            .hypot(v.tilt_rad - head_rad.1)
            .to_degrees();
        if self.acquired_at[id].is_none() {
            self.acquired_at[id] = Some(t);
            if self.first_in_for[id].is_none() {
                self.first_in_for[id] = Some(t);
            }
        }
        let centre = v.bbox.map(|b| {
            (
                (b.x0 + b.x1) as f64 / 2.0 - (width as f64 - 1.0) / 2.0,
                (b.y0 + b.y1) as f64 / 2.0 - (height as f64 - 1.0) / 2.0,
            )
        });
        if centre.is_some_and(|(x, y)| {
            x.hypot(y) <= self.params.centered_fraction_of_width * width as f64
        }) {
            self.centered_s += dt;
        }
        sample
    }

    /// The figures so far.
    pub fn figures(&self) -> RstaFigures {
        let mut f = RstaFigures::default();
        self.figures_into(&mut f);
        f
    }

    /// Writes the figures into `out` (no allocation once its list has room).
    pub fn figures_into(&self, out: &mut RstaFigures) {
        out.targets = self.first_in_for.iter().flatten().count();
        out.tracking_s = self.tracking_s;
        out.false_tracks = self.false_tracks;
        out.centered_fraction = if self.tracking_s > 0.0 {
            self.centered_s / self.tracking_s
        } else {
            0.0
        };
        let n = self.matched_frames.max(1) as f64;
        out.mean_head_error_deg = self.head_error_sum / n;
        out.mean_estimate_error_deg = self.estimate_error_sum / n;
        out.time_to_acquire_s.clear();
        for (a, e) in self.acquired_at.iter().zip(&self.first_in_for) {
            if let (Some(a), Some(e)) = (a, e) {
                out.time_to_acquire_s.push(a - e);
            }
        }
        out.acquired = out.time_to_acquire_s.len();
    }
}

#[cfg(test)]
mod tests {
    use super::super::world::VehicleTruth;
    use super::*;
    use rcs_vision::imo::PixelBox;

    #[test]
    fn scores_acquisition_centering_and_false_tracks() {
        let mut ev = Evaluator::new(EvalParams::default()).unwrap();
        let v = VehicleTruth {
            id: 0,
            pan_rad: 0.1,
            in_for: true,
            bbox: Some(PixelBox {
                x0: 75,
                y0: 55,
                x1: 85,
                y1: 65,
            }),
            ..Default::default()
        };
        let truth = |t: f64| FrameTruth {
            time_s: t,
            vehicles: [Some(v), None, None],
        };
        let mut eng = Engagement {
            mode: EngageMode::Scanning,
            ..Default::default()
        };
        ev.frame(&truth(0.0), 160, 120, (0.0, 0.0), Some(&eng));
        eng.mode = EngageMode::Tracking;
        eng.target_id = Some(1);
        eng.target_head_rad = (0.1, 0.0);
        for k in 1..=10 {
            ev.frame(
                &truth(0.5 + k as f64 * 0.1),
                160,
                120,
                (0.1, 0.0),
                Some(&eng),
            );
        }
        // Pursuit on nothing for 1.5 s: one false track.
        eng.target_id = Some(2);
        eng.target_head_rad = (0.5, 0.0);
        for k in 0..=15 {
            ev.frame(
                &truth(1.6 + k as f64 * 0.1),
                160,
                120,
                (0.5, 0.0),
                Some(&eng),
            );
        }
        let f = ev.figures();
        assert_eq!((f.targets, f.acquired, f.false_tracks), (1, 1, 1));
        assert!((f.time_to_acquire_s[0] - 0.6).abs() < 1e-9);
        assert!(
            f.centered_fraction > 0.3 && f.centered_fraction < 0.5,
            "{f:?}"
        );
        let mut g = RstaFigures::default();
        ev.figures_into(&mut g);
        assert_eq!(g, f);
    }
}
