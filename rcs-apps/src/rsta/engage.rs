//! Target engagement at the e-move level: scan the sector with stop-and-stare fixations,
//! acquire a confirmed track (a saccade to its predicted position, then pursuit), and
//! handle its loss (keep pursuing the prediction, search near it, give up).
//!
//! The [`Engager`] is pure logic over the tracks and the head's and base's state; the
//! `rsta_engage` node wraps it.

use serde::{Deserialize, Serialize};

use rcs_motion::nodes::wrap_angle;

use super::gaze::GazeGoal;
use super::track::{Track, TrackSet};
use crate::sim::{SimError, check};

/// Most track ids a search command can exclude.
pub const MAX_EXCLUDED: usize = 4;

/// The order of the scan's fixations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ScanOrder {
    /// Left to right, then a saccade back to the left end.
    #[default]
    Sweep,
    /// Left to right and back (every saccade one step; the inner fixations come round
    /// twice as often as the ends).
    PingPong,
}

/// Command of the engagement node (from the task level).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub enum EngageCommand {
    /// Scan for targets and engage the first confirmed one not excluded.
    Search {
        /// Track ids not to engage (already reported).
        exclude: [Option<u32>; MAX_EXCLUDED],
    },
    /// Stop scanning; hold the head.
    #[default]
    Stand,
}

impl EngageCommand {
    /// A search excluding nothing.
    pub fn search() -> Self {
        Self::Search {
            exclude: [None; MAX_EXCLUDED],
        }
    }
}

/// What the engagement is doing.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub enum EngageMode {
    /// Not searching.
    #[default]
    Standing,
    /// Stop-and-stare scan of the sector.
    Scanning,
    /// A saccade to a confirmed track, pursuit started when the head is on it.
    Acquiring,
    /// Pursuit of the target.
    Tracking,
    /// The target is not seen: pursuing its prediction.
    Predicting,
    /// Looking around the predicted position.
    Searching,
}

/// The `engagement` world-model entry.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Engagement {
    /// Time, s.
    pub time_s: f64,
    /// Mode.
    pub mode: EngageMode,
    /// Since when, s.
    pub mode_since_s: f64,
    /// The target's track id.
    pub target_id: Option<u32>,
    /// When pursuit of this target started, s.
    pub pursuit_since_s: Option<f64>,
    /// The target's estimated pan and tilt now (head angles), rad.
    pub target_head_rad: (f64, f64),
    /// The target's last box, pixels, and its frame.
    pub target_box: Option<(rcs_vision::imo::PixelBox, u64)>,
    /// Targets given up.
    pub given_up: u32,
    /// Step of the scan's order ([`EngageParams::scan_step`] gives the fixation).
    pub scan_index: usize,
}

/// Parameters of the [`Engager`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EngageParams {
    /// Pan range scanned, degrees (min, max).
    pub pan_range_deg: (f64, f64),
    /// Tilt of the scan, degrees.
    pub scan_tilt_deg: f64,
    /// Horizontal field of view, degrees (the fixations overlap by `overlap`).
    pub hfov_deg: f64,
    /// Fraction of the field of view two neighbouring fixations share.
    pub overlap: f64,
    /// Stare at each fixation this long once the head is on it, s.
    pub dwell_s: f64,
    /// Stay at a fixation up to this much longer while a tentative (not yet confirmed)
    /// track is in its view, s (0: never): the confirmation gets its frames.
    pub dwell_extend_s: f64,
    /// The order of the fixations.
    pub scan_order: ScanOrder,
    /// The step of the order the first scan starts at (with 3 fixations in ping-pong
    /// order, 1 starts at the centre, where the head is at the start).
    pub scan_start: usize,
    /// The head is on a fixation or target within this, degrees.
    pub on_target_deg: f64,
    /// A target unseen this long is lost, s.
    pub lost_after_s: f64,
    /// While acquiring (the saccade to a newly engaged target), it is lost only when
    /// unseen this long, s (0: `lost_after_s`): a track confirmed on the last frames of a
    /// fixation is engaged while the scan's next saccade already takes the head away,
    /// and the way back takes longer than `lost_after_s`.
    pub acquire_lost_after_s: f64,
    /// Pursue the prediction this long after the loss, s.
    pub predict_s: f64,
    /// Then look this far either side of the prediction, degrees.
    pub search_offset_deg: f64,
    /// At each search fixation this long, s.
    pub search_dwell_s: f64,
    /// A new confirmed track within this of the prediction is taken as the target, deg.
    pub reacquire_gate_deg: f64,
    /// Give up after searching this long, s.
    pub search_s: f64,
    /// Pursuit starts when the head is on the target, or this long after the saccade
    /// began (a target at the edge of the pan range is never quite reached), s.
    pub acquire_s: f64,
    /// A target predicted this far beyond the pan range cannot be centred: let it go
    /// (it is leaving the field of regard), degrees.
    pub reach_margin_deg: f64,
}

impl Default for EngageParams {
    fn default() -> Self {
        Self {
            pan_range_deg: (-30.0, 30.0),
            scan_tilt_deg: 0.0,
            hfov_deg: 50.0,
            overlap: 0.15,
            dwell_s: 0.45,
            dwell_extend_s: 0.0,
            scan_order: ScanOrder::Sweep,
            scan_start: 0,
            on_target_deg: 2.0,
            lost_after_s: 0.4,
            acquire_lost_after_s: 0.0,
            predict_s: 0.6,
            search_offset_deg: 8.0,
            search_dwell_s: 0.4,
            reacquire_gate_deg: 10.0,
            search_s: 1.2,
            reach_margin_deg: 5.0,
            acquire_s: 0.5,
        }
    }
}

impl EngageParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        let (a, b) = self.pan_range_deg;
        check(
            a.is_finite() && b.is_finite() && a <= b,
            "pan_range_deg",
            a,
            "must be (min, max) with min <= max",
        )?;
        check(
            self.hfov_deg > 1.0 && self.hfov_deg < 180.0,
            "hfov_deg",
            self.hfov_deg,
            "must be in (1, 180)",
        )?;
        check(
            (0.0..0.9).contains(&self.overlap),
            "overlap",
            self.overlap,
            "must be in 0..0.9",
        )?;
        check(
            self.acquire_lost_after_s >= 0.0 && self.acquire_lost_after_s.is_finite(),
            "acquire_lost_after_s",
            self.acquire_lost_after_s,
            "must be >= 0",
        )?;
        check(
            self.dwell_extend_s >= 0.0 && self.dwell_extend_s.is_finite(),
            "dwell_extend_s",
            self.dwell_extend_s,
            "must be >= 0",
        )?;
        for (name, v) in [
            ("dwell_s", self.dwell_s),
            ("on_target_deg", self.on_target_deg),
            ("lost_after_s", self.lost_after_s),
            ("predict_s", self.predict_s),
            ("search_dwell_s", self.search_dwell_s),
            ("reacquire_gate_deg", self.reacquire_gate_deg),
            ("search_s", self.search_s),
            ("acquire_s", self.acquire_s),
        ] {
            check(v > 0.0 && v.is_finite(), name, v, "must be positive")?;
        }
        Ok(())
    }

    /// The scan's fixations (pan, rad), left to right... evenly over the pan range.
    pub fn fixation(&self, i: usize) -> f64 {
        let n = self.fixations();
        let (a, b) = self.pan_range_deg;
        if n <= 1 {
            return (0.5 * (a + b)).to_radians();
        }
        (a + (b - a) * (i % n) as f64 / (n - 1) as f64).to_radians()
    }

    /// Steps in one period of the scan's order.
    pub fn scan_period(&self) -> usize {
        let n = self.fixations();
        match self.scan_order {
            ScanOrder::Sweep => n,
            ScanOrder::PingPong => (2 * n).saturating_sub(2).max(1),
        }
    }

    /// The fixation (index for [`Self::fixation`]) at step `k` of the scan's order.
    pub fn scan_step(&self, k: usize) -> usize {
        let n = self.fixations();
        let k = k % self.scan_period();
        match self.scan_order {
            ScanOrder::Sweep => k,
            ScanOrder::PingPong if k < n => k,
            ScanOrder::PingPong => 2 * n - 2 - k,
        }
    }

    /// Number of fixations covering the range widened by half the field of view.
    pub fn fixations(&self) -> usize {
        let (a, b) = self.pan_range_deg;
        let step = self.hfov_deg * (1.0 - self.overlap);
        ((b - a + self.hfov_deg) / step).ceil().max(1.0) as usize
    }
}

/// The head's and the base's state for the engager.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Pointing {
    /// Head pan, tilt, rad.
    pub head_rad: (f64, f64),
    /// Base odometry yaw, rad.
    pub yaw_rad: f64,
}

/// The engagement state machine (module docs).
#[derive(Clone, Debug)]
pub struct Engager {
    params: EngageParams,
    command: EngageCommand,
    state: Engagement,
    /// Scanning: the current fixation's azimuth and when the head got there.
    fixation_az: f64,
    settled_s: Option<f64>,
    /// The target's last known state (for prediction after a loss).
    last: Option<Track>,
    lost_since_s: f64,
}

impl Engager {
    /// An engager.
    ///
    /// # Errors
    /// Bad parameters.
    pub fn new(params: EngageParams) -> Result<Self, SimError> {
        params.validate()?;
        let state = Engagement {
            scan_index: params.scan_start,
            ..Engagement::default()
        };
        Ok(Self {
            params,
            command: EngageCommand::Stand,
            state,
            fixation_az: 0.0,
            settled_s: None,
            last: None,
            lost_since_s: 0.0,
        })
    }

    /// The engagement now.
    pub fn state(&self) -> &Engagement {
        &self.state
    }

    /// Takes a new command from the task level.
    pub fn command(&mut self, cmd: EngageCommand, now_s: f64, at: &Pointing) {
        self.command = cmd;
        match cmd {
            EngageCommand::Stand => self.set_mode(EngageMode::Standing, now_s),
            EngageCommand::Search { .. } => {
                let excluded = self.state.target_id.is_some_and(|id| self.excluded(id));
                if self.state.mode == EngageMode::Standing || excluded {
                    self.start_scan(now_s, at, self.state.scan_index);
                }
            }
        }
    }

    fn excluded(&self, id: u32) -> bool {
        match self.command {
            EngageCommand::Search { exclude } => exclude.contains(&Some(id)),
            EngageCommand::Stand => true,
        }
    }

    fn set_mode(&mut self, mode: EngageMode, now_s: f64) {
        if self.state.mode != mode {
            self.state.mode = mode;
            self.state.mode_since_s = now_s;
        }
        if matches!(mode, EngageMode::Standing | EngageMode::Scanning) {
            self.state.target_id = None;
            self.state.pursuit_since_s = None;
            self.state.target_box = None;
            self.last = None;
        }
    }

    fn start_scan(&mut self, now_s: f64, at: &Pointing, step: usize) {
        self.set_mode(EngageMode::Scanning, now_s);
        self.state.scan_index = step % self.params.scan_period();
        let fix = self.params.scan_step(self.state.scan_index);
        self.fixation_az = wrap_angle(at.yaw_rad + self.params.fixation(fix));
        self.settled_s = None;
    }

    /// Whether a fresh tentative track lies inside the view of the head's direction.
    fn tentative_in_view(&self, tracks: &TrackSet, now_s: f64, at: &Pointing) -> bool {
        let half = (0.45 * self.params.hfov_deg).to_radians();
        tracks.tracks.iter().any(|t| {
            !t.confirmed
                && now_s - t.last_seen_s < self.params.lost_after_s
                && wrap_angle(t.predict(now_s).0 - at.yaw_rad - at.head_rad.0).abs() < half
        })
    }

    fn engage(&mut self, t: &Track, now_s: f64) {
        self.set_mode(EngageMode::Acquiring, now_s);
        self.state.target_id = Some(t.id);
        self.state.pursuit_since_s = None;
        self.last = Some(*t);
    }

    fn pursue(t: &Track) -> GazeGoal {
        GazeGoal::Pursue {
            time_s: t.time_s,
            az_rad: t.az_rad,
            az_rate_rad_s: t.az_rate_rad_s,
            tilt_rad: t.tilt_rad,
            tilt_rate_rad_s: t.tilt_rate_rad_s,
        }
    }

    /// A confirmed, not excluded track whose predicted pan is reachable (within the pan
    /// range widened by the reach margin, as in [`Self::out_of_reach`]: a track beyond it
    /// would be let go on the next cycle and restart the fixation): the one seen on most
    /// frames.
    fn candidate<'a>(&self, tracks: &'a TrackSet, now_s: f64, at: &Pointing) -> Option<&'a Track> {
        let (a, b) = self.params.pan_range_deg;
        let slack = self.params.reach_margin_deg.min(self.params.hfov_deg / 2.0);
        tracks
            .tracks
            .iter()
            .filter(|t| t.confirmed && !self.excluded(t.id))
            .filter(|t| now_s - t.last_seen_s < self.params.lost_after_s)
            .filter(|t| {
                let pan = wrap_angle(t.predict(now_s).0 - at.yaw_rad).to_degrees();
                pan >= a - slack && pan <= b + slack
            })
            .max_by_key(|t| t.hits)
    }

    /// Whether the target's prediction is beyond the pan range by the reach margin.
    fn out_of_reach(&self, now_s: f64, at: &Pointing) -> bool {
        let Some(t) = self.last else {
            return false;
        };
        let pan = wrap_angle(t.predict(now_s).0 - at.yaw_rad).to_degrees();
        let (a, b) = self.params.pan_range_deg;
        let m = self.params.reach_margin_deg;
        pan < a - m || pan > b + m
    }

    /// One e-move cycle: the gaze goal to send.
    pub fn update(&mut self, now_s: f64, tracks: &TrackSet, at: &Pointing) -> GazeGoal {
        self.state.time_s = now_s;
        let p = self.params.clone();
        let on = p.on_target_deg.to_radians();
        let goal = match self.state.mode {
            EngageMode::Standing => GazeGoal::Hold,
            EngageMode::Scanning => {
                if let Some(t) = self.candidate(tracks, now_s, at).copied() {
                    self.engage(&t, now_s);
                    Self::pursue(&t)
                } else {
                    let pan = wrap_angle(self.fixation_az - at.yaw_rad);
                    let tilt = p.scan_tilt_deg.to_radians();
                    let err = (pan - at.head_rad.0).hypot(tilt - at.head_rad.1);
                    if self.settled_s.is_none() && err < on {
                        self.settled_s = Some(now_s);
                    }
                    let dwell =
                        if p.dwell_extend_s > 0.0 && self.tentative_in_view(tracks, now_s, at) {
                            p.dwell_s + p.dwell_extend_s
                        } else {
                            p.dwell_s
                        };
                    if self.settled_s.is_some_and(|s| now_s - s >= dwell) {
                        let next = self.state.scan_index + 1;
                        self.start_scan(now_s, at, next);
                    }
                    GazeGoal::Look {
                        az_rad: self.fixation_az,
                        tilt_rad: tilt,
                    }
                }
            }
            EngageMode::Acquiring
            | EngageMode::Tracking
            | EngageMode::Predicting
            | EngageMode::Searching => self.follow(now_s, tracks, at),
        };
        if let (Some(id), Some(t)) = (self.state.target_id, self.last) {
            let (az, tilt) = t.predict(now_s);
            self.state.target_head_rad = (wrap_angle(az - at.yaw_rad), tilt);
            self.state.target_box = tracks.get(id).map(|k| (k.bbox, k.frame_index));
        }
        goal
    }

    fn follow(&mut self, now_s: f64, tracks: &TrackSet, at: &Pointing) -> GazeGoal {
        let p = self.params.clone();
        let Some(id) = self.state.target_id else {
            self.start_scan(now_s, at, self.state.scan_index);
            return GazeGoal::Hold;
        };
        if self.excluded(id) || self.out_of_reach(now_s, at) {
            self.start_scan(now_s, at, self.state.scan_index);
            return GazeGoal::Hold;
        }
        let lost_after = if self.state.mode == EngageMode::Acquiring {
            p.lost_after_s.max(p.acquire_lost_after_s)
        } else {
            p.lost_after_s
        };
        let seen = tracks
            .get(id)
            .filter(|t| now_s - t.last_seen_s < lost_after)
            .copied();
        let seen = seen.or_else(|| {
            // After a loss, a new confirmed track near the prediction is the target.
            if !matches!(
                self.state.mode,
                EngageMode::Predicting | EngageMode::Searching
            ) {
                return None;
            }
            let last = self.last?;
            let (az, tilt) = last.predict(now_s);
            let gate = p.reacquire_gate_deg.to_radians();
            tracks
                .tracks
                .iter()
                .filter(|t| t.confirmed && !self.excluded(t.id))
                .filter(|t| now_s - t.last_seen_s < p.lost_after_s)
                .find(|t| {
                    let (a, b) = t.predict(now_s);
                    wrap_angle(a - az).hypot(b - tilt) < gate
                })
                .copied()
        });
        if let Some(t) = seen {
            self.last = Some(t);
            self.state.target_id = Some(t.id);
            let (az, tilt) = t.predict(now_s);
            let err = wrap_angle(az - at.yaw_rad - at.head_rad.0).hypot(tilt - at.head_rad.1);
            match self.state.mode {
                EngageMode::Acquiring
                    if err < p.on_target_deg.to_radians()
                        || now_s - self.state.mode_since_s >= p.acquire_s =>
                {
                    self.set_mode(EngageMode::Tracking, now_s);
                    self.state.pursuit_since_s = Some(now_s);
                }
                EngageMode::Predicting | EngageMode::Searching => {
                    self.set_mode(EngageMode::Tracking, now_s);
                }
                _ => {}
            }
            return Self::pursue(&t);
        }
        let Some(last) = self.last else {
            self.start_scan(now_s, at, self.state.scan_index);
            return GazeGoal::Hold;
        };
        match self.state.mode {
            EngageMode::Acquiring | EngageMode::Tracking => {
                self.set_mode(EngageMode::Predicting, now_s);
                self.lost_since_s = now_s;
                Self::pursue(&last)
            }
            EngageMode::Predicting if now_s - self.lost_since_s < p.predict_s => {
                Self::pursue(&last)
            }
            EngageMode::Predicting | EngageMode::Searching => {
                self.set_mode(EngageMode::Searching, now_s);
                let searched = now_s - self.lost_since_s - p.predict_s;
                if searched >= p.search_s {
                    self.state.given_up += 1;
                    self.start_scan(now_s, at, self.state.scan_index);
                    return GazeGoal::Hold;
                }
                // Around the prediction: left, right, centre, ...
                let k = (searched / p.search_dwell_s) as usize % 3;
                let off = [1.0, -1.0, 0.0][k] * p.search_offset_deg.to_radians();
                let (az, tilt) = last.predict(now_s);
                GazeGoal::Look {
                    az_rad: wrap_angle(az + off),
                    tilt_rad: tilt,
                }
            }
            EngageMode::Standing | EngageMode::Scanning => GazeGoal::Hold,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn track(id: u32, az: f64, t: f64, hits: u32) -> Track {
        Track {
            id,
            az_rad: az,
            time_s: t,
            last_seen_s: t,
            hits,
            confirmed: hits >= 4,
            ..Default::default()
        }
    }

    #[test]
    fn ping_pong_order_steps_one_fixation_at_a_time() {
        let p = EngageParams {
            scan_order: ScanOrder::PingPong,
            ..Default::default()
        };
        assert_eq!(p.scan_period(), 4);
        let order: Vec<usize> = (0..8).map(|k| p.scan_step(k)).collect();
        assert_eq!(order, [0, 1, 2, 1, 0, 1, 2, 1]);
        let sweep = EngageParams::default();
        let order: Vec<usize> = (0..4).map(|k| sweep.scan_step(k)).collect();
        assert_eq!(order, [0, 1, 2, 0]);
    }

    #[test]
    fn an_acquisition_waits_longer_for_its_target_when_asked() {
        let run = |acquire_lost_after_s| {
            let mut e = Engager::new(EngageParams {
                acquire_lost_after_s,
                ..Default::default()
            })
            .unwrap();
            let at = Pointing::default();
            e.command(EngageCommand::search(), 0.0, &at);
            // Confirmed at 1.0, last seen then; the head is far away (mid-saccade).
            let set = TrackSet {
                time_s: 1.0,
                tracks: vec![track(7, 0.5, 1.0, 5)],
            };
            e.update(1.0, &set, &at);
            assert_eq!(e.state().mode, EngageMode::Acquiring);
            e.update(1.45, &set, &at);
            e.state().mode
        };
        assert_eq!(run(0.0), EngageMode::Predicting);
        assert_eq!(run(1.0), EngageMode::Acquiring);
    }

    #[test]
    fn a_tentative_track_in_view_extends_the_dwell() {
        let params = EngageParams {
            dwell_extend_s: 0.3,
            ..Default::default()
        };
        let fix = params.fixation(0);
        let mut e = Engager::new(params).unwrap();
        let at = Pointing {
            head_rad: (fix, 0.0),
            yaw_rad: 0.0,
        };
        e.command(EngageCommand::search(), 0.0, &at);
        let tentative = |t: f64| TrackSet {
            time_s: t,
            tracks: vec![Track {
                confirmed: false,
                ..track(3, fix + 0.05, t, 2)
            }],
        };
        e.update(0.1, &tentative(0.1), &at);
        e.update(0.6, &tentative(0.6), &at);
        assert_eq!(e.state().scan_index, 0, "still dwelling");
        e.update(0.9, &tentative(0.9), &at);
        assert_eq!(e.state().scan_index, 1, "moved on after the extension");
    }

    #[test]
    fn scans_acquires_tracks_loses_and_gives_up() {
        let mut e = Engager::new(EngageParams::default()).unwrap();
        let mut at = Pointing::default();
        e.command(EngageCommand::search(), 0.0, &at);
        assert_eq!(e.state().mode, EngageMode::Scanning);
        assert_eq!(EngageParams::default().fixations(), 3);
        // The head reaches the first fixation, dwells, moves on.
        let fix = EngageParams::default().fixation(0);
        at.head_rad = (fix, 0.0);
        let empty = TrackSet::default();
        e.update(0.1, &empty, &at);
        e.update(0.6, &empty, &at);
        assert_eq!(e.state().scan_index, 1);
        // A confirmed track: saccade, then pursuit once the head is on it.
        let set = TrackSet {
            time_s: 1.0,
            tracks: vec![track(7, 0.2, 1.0, 5)],
        };
        let g = e.update(1.0, &set, &at);
        assert!(matches!(g, GazeGoal::Pursue { .. }));
        assert_eq!(e.state().mode, EngageMode::Acquiring);
        at.head_rad = (0.2, 0.0);
        e.update(1.05, &set, &at);
        assert_eq!(e.state().mode, EngageMode::Tracking);
        assert_eq!(e.state().pursuit_since_s, Some(1.05));
        // Not seen any more: predict, search, give up, scan.
        e.update(1.5, &set, &at);
        assert_eq!(e.state().mode, EngageMode::Predicting);
        let g = e.update(2.2, &set, &at);
        assert_eq!(e.state().mode, EngageMode::Searching);
        assert!(matches!(g, GazeGoal::Look { .. }));
        e.update(3.5, &set, &at);
        assert_eq!(e.state().mode, EngageMode::Scanning);
        assert_eq!(e.state().given_up, 1);
        // An excluded track is not engaged.
        let mut exclude = [None; MAX_EXCLUDED];
        exclude[0] = Some(9);
        e.command(EngageCommand::Search { exclude }, 4.0, &at);
        let set = TrackSet {
            time_s: 4.0,
            tracks: vec![track(9, 0.1, 4.0, 9)],
        };
        e.update(4.0, &set, &at);
        assert_eq!(e.state().mode, EngageMode::Scanning);
    }
}
