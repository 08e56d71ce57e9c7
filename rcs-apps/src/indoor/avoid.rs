//! Hazard maps and steering from flow divergence (the paper's Figures 12 and 13).
//!
//! Two pure pieces, no runtime:
//!
//! - [`HazardMaps`] turns the divergence field's middle rows into a hazard over candidate
//!   headings (relative to the base's heading): the divergence hazard (each column's
//!   positive divergence, spread over the headings a robot-wide path through that column
//!   would cover), the previous-steering hazard (turning away from the last decision
//!   costs) and the goal hazard (leaving the goal direction costs), summed into the
//!   composite hazard vector whose minimum is the heading to steer to.
//! - [`Avoider`] is the behaviour: wander along the composite hazard's best heading; when
//!   the divergence ahead shows imminent collision, stop, turn away (to the side with less
//!   hazard) and resume; when boxed in (hazard everywhere, or stops piling up), turn right
//!   round. It takes fresh divergence when there is some and the base's approximate heading
//!   (odometry), and returns a [`SteeringCommand`] every call (the behaviour runs at
//!   20 Hz, divergence arrives at ~4 Hz).
//!
//! The corridor test places each column's surface from its divergence. A surface facing
//! the robot reads `2 V / Z`, one parallel to the motion (a flank) `4 V / Z`: with
//! `corridor_depth_factor: 2` columns are read as flanks (their true offset), and
//! `corridor_caution` / `caution_stop_factor` keep the facing-surface reading as a second,
//! conservative signal that slows the robot and, when strong, stops it (chairs present
//! facing surfaces, and their bases reach beyond what the camera's middle rows see).
//!
//! Divergence is in 1/s (a frontal surface at distance Z approached at speed V has
//! divergence 2 V / Z, i.e. 2 / time-to-contact); a field in 1/frame is scaled by the
//! caller's frame rate ([`DivergenceObservation::per_s_from_per_frame`]).

use rcs_vision::image::ImageView;
use serde::{Deserialize, Serialize};

use crate::sim::geom::wrap_angle;
use crate::sim::{SimError, check, parse_value};

/// Gains, thresholds and rates of the avoidance behaviour.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AvoidParams {
    /// Horizontal field of view of the camera the divergence comes from, degrees.
    pub hfov_deg: f64,
    /// Number of candidate headings.
    pub candidates: usize,
    /// Candidate headings span this angle, centred on the current heading, degrees.
    pub candidate_span_deg: f64,
    /// Rows about the field's middle averaged into the divergence row.
    pub middle_rows: usize,
    /// Angular spread of one column's divergence over the candidate headings (a
    /// robot-wide corridor), degrees.
    pub spread_deg: f64,
    /// Weight of the divergence hazard, per (1/s) of divergence.
    pub divergence_weight: f64,
    /// Weight of the previous-steering hazard (at a heading opposite the previous
    /// decision; it grows as `(1 - cos)/2` of the angle from it, like the goal hazard).
    pub previous_weight: f64,
    /// Weight of the goal hazard (at a heading opposite the goal).
    pub goal_weight: f64,
    /// Mean positive divergence ahead above which a collision is imminent, 1/s.
    pub stop_divergence_per_s: f64,
    /// Half width of the sector "ahead" for the imminent-collision test, degrees.
    pub ahead_half_width_deg: f64,
    /// Divergence hazard (before weighting, 1/s) that every candidate must exceed for the
    /// robot to be boxed in.
    pub boxed_in_divergence_per_s: f64,
    /// Stops within `boxed_in_window_s` that mean boxed in.
    pub boxed_in_stops: usize,
    /// Window for counting stops, seconds.
    pub boxed_in_window_s: f64,
    /// Cruising speed, m/s.
    pub cruise_speed_m_s: f64,
    /// Speed is reduced linearly to `min_speed_fraction` of cruise as the divergence
    /// ahead rises from `slow_divergence_per_s` to the stop threshold.
    pub slow_divergence_per_s: f64,
    /// Smallest fraction of cruise speed while wandering.
    pub min_speed_fraction: f64,
    /// Turn rate per radian of heading change while wandering, 1/s.
    pub steer_gain_per_s: f64,
    /// Largest turn rate while wandering, degrees/s.
    pub max_steer_rate_deg_s: f64,
    /// Turn rate of a turn in place, degrees/s.
    pub turn_rate_deg_s: f64,
    /// Angle turned away from an imminent collision, degrees.
    pub turn_away_deg: f64,
    /// Angle turned when boxed in, degrees.
    pub recovery_turn_deg: f64,
    /// Time spent stopping before a turn, seconds.
    pub stop_time_s: f64,
    /// After a turn, divergence is ignored this long (the flow window and the temporal
    /// median refill), seconds.
    pub settle_time_s: f64,
    /// Speed fraction while settling.
    pub settle_speed_fraction: f64,
    /// Reset the goal direction to the heading after each turn (wandering).
    pub wander: bool,
    /// While wandering, divergence older than this is stale (the flow window is refilling
    /// after a saccade or a turn): the robot creeps at `blind_speed_fraction` without
    /// turning until fresh divergence arrives, seconds.
    pub blind_after_s: f64,
    /// Speed fraction while the divergence is stale (it must move a little to see flow).
    pub blind_speed_fraction: f64,
    /// Divergence scales with speed (2 V / Z): compare it with the thresholds as if
    /// measured at cruise speed, using the forward speed odometry measured over the flow
    /// window (at least `max(blind_speed_fraction, 0.25)` of cruise).
    pub speed_normalize: bool,
    /// Time constant of the commanded-speed average used by `speed_normalize`, seconds.
    pub speed_window_s: f64,
    /// Half width of the robot's corridor ahead, metres: a column whose divergence `d`
    /// puts its surface (depth `2 V / d`, V the odometry's speed over the flow window)
    /// inside the corridor counts
    /// as ahead whatever its bearing (close obstacles seen from the side). 0 disables.
    pub corridor_half_width_m: f64,
    /// Factor on a corridor column's divergence before it is compared with the stop and
    /// slow thresholds (a single column is noisier than the ahead sector's mean).
    pub corridor_weight: f64,
    /// Neighbouring columns a surface must cover to count in the corridor test (the test
    /// takes their least divergence). 1: every column on its own.
    pub corridor_columns: usize,
    /// After stopping for an imminent collision, back up along the way it came (free, by
    /// its own odometry) this long before turning, seconds. 0 disables.
    pub backup_time_s: f64,
    /// Backing-up speed, fraction of cruise.
    pub backup_speed_fraction: f64,
    /// Largest rise of the commanded forward speed while wandering, m/s^2 (after a stop,
    /// a turn or a blind spell the robot speeds up gently, so a few fresh divergence
    /// fields arrive before it is fast). 0 disables.
    pub speed_ramp_m_s2: f64,
    /// Stall check: while the commanded forward speed (averaged over `speed_window_s`) is
    /// above `stall_command_fraction` of cruise and the odometry's forward speed stays below
    /// `stall_speed_fraction` of it for `stall_time_s`, the robot is pushing against
    /// something it did not see: it backs up and turns away. 0 disables.
    pub stall_time_s: f64,
    /// Commanded speed (fraction of cruise) above which the stall check runs.
    pub stall_command_fraction: f64,
    /// Measured speed, as a fraction of the commanded speed, below which the wheels stall.
    pub stall_speed_fraction: f64,
    /// While settling after a turn away (blind: the flow is refilling), keep an overshoot
    /// of the turn instead of steering back towards the side the hazard was on.
    pub settle_keep_overshoot: bool,
    /// Fresh divergence fields in a row whose corridor test must exceed the stop threshold
    /// before the corridor alone stops the robot (a single field's peak is mostly noise:
    /// a real surface persists as the robot approaches it). Until then the robot slows
    /// down and steers by the hazard maps. 1: every field on its own.
    pub corridor_persist: usize,
    /// A corridor test above this factor times the stop threshold stops the robot at once,
    /// whatever `corridor_persist` says (a close surface).
    pub corridor_urgent_factor: f64,
    /// A stop raised by the corridor test alone, below its urgent level (see
    /// `corridor_urgent_factor`) and not boxed in, turns this many degrees in place at
    /// once instead: no stopping time, no backing up (most such alarms are surfaces
    /// beside the path or noise, with a metre or more free ahead). 0: a full stop.
    pub corridor_turn_deg: f64,
    /// Factor on the facing-surface depth `2 V / d` of a corridor column before its
    /// lateral offset is compared with `corridor_half_width_m`. 1: every column is read
    /// as a facing surface (conservative: a flank beside the path, which reads
    /// `4 V / Z`, is placed at half its offset). 2 (the default): every column is read as
    /// a flank (the physically right offset for surfaces parallel to the motion; a facing
    /// surface off the axis is placed at twice its offset, which `corridor_caution` and
    /// `caution_stop_factor` make up for). Held-out random seeds 6-15, 60 min each:
    /// factor 1 without caution 20.6% of nominal forward on average, 1 collision; factor 2
    /// with caution, stop at 1.5: 27.2%, 0; stop at 2: 29.8%, 4 (chairs approached
    /// slowly, their seat and post under the thresholds).
    pub corridor_depth_factor: f64,
    /// With `corridor_depth_factor` above 1: a column that only the facing-surface depth
    /// (factor 1) puts in the corridor slows the robot as the divergence ahead does
    /// (see [`HazardMaps::caution`]), without stopping it.
    pub corridor_caution: bool,
    /// A caution value (see [`HazardMaps::caution`]) above this factor times the stop
    /// threshold stops the robot as the corridor test does (a surface close enough that
    /// reading it as a flank is too risky). 0 disables.
    pub caution_stop_factor: f64,
    /// A corridor-only alarm below its urgent level (see `corridor_urgent_factor`) and not
    /// boxed in does not stop the robot: it steers this many degrees away from the side of
    /// the column that raised it, driving on at the slowed speed (the divergence ahead
    /// slows it), as the paper's robot steered by the flow's balance. 0: the alarm stops.
    pub corridor_steer_deg: f64,
    /// Obstacle memory: columns whose divergence (as in the corridor test) exceeds
    /// `memory_divergence_per_s` are remembered as floor points (at the corridor test's
    /// depth, placed by dead reckoning from the odometry) for this long, seconds. A
    /// remembered point that lies in the corridor within `memory_lookahead_m` ahead,
    /// outside the camera's view (it left the view while the robot steered) or while the
    /// divergence is stale (the flow window refills after a turn or a saccade), vetoes
    /// forward motion: the robot turns in place away from it. 0 disables.
    pub memory_s: f64,
    /// Least column divergence remembered, 1/s.
    pub memory_divergence_per_s: f64,
    /// How far ahead a remembered point vetoes forward motion, metres.
    pub memory_lookahead_m: f64,
    /// While the divergence is stale, the creep fades to a standstill as the last hazard
    /// seen ahead nears the stop threshold (see `blind_speed_fraction`). Standing, the flow
    /// shows no divergence, so the next field read clear and the robot drove on into what
    /// it had slowed for (traced: chair seats, after a saccade reset the flow). With this
    /// on, a blind creep slowed below a quarter of `blind_speed_fraction` by the hazard is a
    /// stop (it turns away as the divergence tests' stops do). Off: on the tuning set
    /// (gauntlet and random seeds 1-5, 26 min) 23.3% of nominal forward on average with 3
    /// collisions, against 23.0% and 0 (about 21 such stops a run, median 1 m free ahead;
    /// the collisions were blind creeps after a turn in place that ended facing a chair).
    pub standstill_turn: bool,
}

impl Default for AvoidParams {
    fn default() -> Self {
        Self {
            hfov_deg: 115.0,
            candidates: 31,
            candidate_span_deg: 100.0,
            middle_rows: 4,
            spread_deg: 12.0,
            divergence_weight: 4.0,
            previous_weight: 0.2,
            goal_weight: 0.4,
            stop_divergence_per_s: 0.3,
            ahead_half_width_deg: 15.0,
            boxed_in_divergence_per_s: 0.6,
            boxed_in_stops: 3,
            boxed_in_window_s: 20.0,
            cruise_speed_m_s: 0.2,
            slow_divergence_per_s: 0.15,
            min_speed_fraction: 0.5,
            steer_gain_per_s: 1.5,
            max_steer_rate_deg_s: 40.0,
            turn_rate_deg_s: 60.0,
            turn_away_deg: 70.0,
            recovery_turn_deg: 180.0,
            stop_time_s: 0.5,
            settle_time_s: 1.0,
            settle_speed_fraction: 0.4,
            wander: true,
            blind_after_s: 0.6,
            blind_speed_fraction: 0.4,
            speed_normalize: false,
            speed_window_s: 0.8,
            corridor_half_width_m: 0.3,
            corridor_weight: 0.6,
            corridor_columns: 3,
            backup_time_s: 1.0,
            backup_speed_fraction: 0.5,
            speed_ramp_m_s2: 0.05,
            stall_time_s: 1.0,
            stall_command_fraction: 0.25,
            stall_speed_fraction: 0.25,
            settle_keep_overshoot: true,
            corridor_persist: 1,
            corridor_urgent_factor: 2.0,
            corridor_turn_deg: 0.0,
            corridor_depth_factor: 2.0,
            corridor_caution: true,
            caution_stop_factor: 1.5,
            corridor_steer_deg: 0.0,
            memory_s: 0.0,
            memory_divergence_per_s: 0.3,
            memory_lookahead_m: 0.4,
            standstill_turn: false,
        }
    }
}

const AVOID_KEYS: &str = "hfov_deg, candidates, candidate_span_deg, middle_rows, spread_deg, divergence_weight, previous_weight, goal_weight, stop_divergence_per_s, ahead_half_width_deg, boxed_in_divergence_per_s, boxed_in_stops, boxed_in_window_s, cruise_speed_m_s, slow_divergence_per_s, min_speed_fraction, steer_gain_per_s, max_steer_rate_deg_s, turn_rate_deg_s, turn_away_deg, recovery_turn_deg, stop_time_s, settle_time_s, settle_speed_fraction, wander, blind_after_s, blind_speed_fraction, speed_normalize, speed_window_s, corridor_half_width_m, corridor_weight, corridor_columns, backup_time_s, backup_speed_fraction, speed_ramp_m_s2, stall_time_s, stall_command_fraction, stall_speed_fraction, settle_keep_overshoot, corridor_persist, corridor_urgent_factor, corridor_turn_deg, corridor_depth_factor, corridor_caution, caution_stop_factor, corridor_steer_deg, memory_s, memory_divergence_per_s, memory_lookahead_m, standstill_turn";

impl AvoidParams {
    /// Checks ranges.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.hfov_deg > 1.0 && self.hfov_deg < 170.0,
            "hfov_deg",
            self.hfov_deg,
            "must be in (1, 170) degrees",
        )?;
        check(
            (3..=361).contains(&self.candidates),
            "candidates",
            self.candidates as f64,
            "must be in 3..=361",
        )?;
        check(
            self.candidate_span_deg > 0.0 && self.candidate_span_deg <= 360.0,
            "candidate_span_deg",
            self.candidate_span_deg,
            "must be in (0, 360] degrees",
        )?;
        check(
            self.middle_rows >= 1,
            "middle_rows",
            self.middle_rows as f64,
            "must be at least 1",
        )?;
        check(
            self.corridor_columns >= 1,
            "corridor_columns",
            self.corridor_columns as f64,
            "must be at least 1",
        )?;
        let positive = [
            ("spread_deg", self.spread_deg),
            ("stop_divergence_per_s", self.stop_divergence_per_s),
            ("ahead_half_width_deg", self.ahead_half_width_deg),
            ("boxed_in_divergence_per_s", self.boxed_in_divergence_per_s),
            ("boxed_in_window_s", self.boxed_in_window_s),
            ("cruise_speed_m_s", self.cruise_speed_m_s),
            ("steer_gain_per_s", self.steer_gain_per_s),
            ("max_steer_rate_deg_s", self.max_steer_rate_deg_s),
            ("turn_rate_deg_s", self.turn_rate_deg_s),
            ("turn_away_deg", self.turn_away_deg),
            ("recovery_turn_deg", self.recovery_turn_deg),
            ("corridor_depth_factor", self.corridor_depth_factor),
        ];
        for (name, v) in positive {
            check(
                v > 0.0 && v.is_finite(),
                name,
                v,
                "must be positive and finite",
            )?;
        }
        let non_negative = [
            ("divergence_weight", self.divergence_weight),
            ("previous_weight", self.previous_weight),
            ("goal_weight", self.goal_weight),
            ("stop_time_s", self.stop_time_s),
            ("settle_time_s", self.settle_time_s),
            ("blind_after_s", self.blind_after_s),
            ("speed_window_s", self.speed_window_s),
            ("corridor_half_width_m", self.corridor_half_width_m),
            ("corridor_weight", self.corridor_weight),
            ("backup_time_s", self.backup_time_s),
            ("speed_ramp_m_s2", self.speed_ramp_m_s2),
            ("stall_time_s", self.stall_time_s),
            ("corridor_urgent_factor", self.corridor_urgent_factor),
            ("corridor_turn_deg", self.corridor_turn_deg),
            ("caution_stop_factor", self.caution_stop_factor),
            ("corridor_steer_deg", self.corridor_steer_deg),
            ("memory_s", self.memory_s),
            ("memory_divergence_per_s", self.memory_divergence_per_s),
            ("memory_lookahead_m", self.memory_lookahead_m),
        ];
        for (name, v) in non_negative {
            check(
                v >= 0.0 && v.is_finite(),
                name,
                v,
                "must be non-negative and finite",
            )?;
        }
        check(
            self.slow_divergence_per_s < self.stop_divergence_per_s
                && self.slow_divergence_per_s >= 0.0,
            "slow_divergence_per_s",
            self.slow_divergence_per_s,
            "must be in [0, stop_divergence_per_s)",
        )?;
        for (name, v) in [
            ("min_speed_fraction", self.min_speed_fraction),
            ("settle_speed_fraction", self.settle_speed_fraction),
            ("blind_speed_fraction", self.blind_speed_fraction),
            ("backup_speed_fraction", self.backup_speed_fraction),
            ("stall_command_fraction", self.stall_command_fraction),
            ("stall_speed_fraction", self.stall_speed_fraction),
        ] {
            check((0.0..=1.0).contains(&v), name, v, "must be in 0..=1")?;
        }
        Ok(())
    }

    /// Sets one field from text (`--set KEY=VALUE`).
    ///
    /// # Errors
    /// [`SimError::UnknownKey`] or [`SimError::BadValue`] naming the key.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SimError> {
        match key {
            "hfov_deg" => self.hfov_deg = parse_value(key, value)?,
            "candidates" => self.candidates = parse_value(key, value)?,
            "candidate_span_deg" => self.candidate_span_deg = parse_value(key, value)?,
            "middle_rows" => self.middle_rows = parse_value(key, value)?,
            "spread_deg" => self.spread_deg = parse_value(key, value)?,
            "divergence_weight" => self.divergence_weight = parse_value(key, value)?,
            "previous_weight" => self.previous_weight = parse_value(key, value)?,
            "goal_weight" => self.goal_weight = parse_value(key, value)?,
            "stop_divergence_per_s" => self.stop_divergence_per_s = parse_value(key, value)?,
            "ahead_half_width_deg" => self.ahead_half_width_deg = parse_value(key, value)?,
            "boxed_in_divergence_per_s" => {
                self.boxed_in_divergence_per_s = parse_value(key, value)?
            }
            "boxed_in_stops" => self.boxed_in_stops = parse_value(key, value)?,
            "boxed_in_window_s" => self.boxed_in_window_s = parse_value(key, value)?,
            "cruise_speed_m_s" => self.cruise_speed_m_s = parse_value(key, value)?,
            "slow_divergence_per_s" => self.slow_divergence_per_s = parse_value(key, value)?,
            "min_speed_fraction" => self.min_speed_fraction = parse_value(key, value)?,
            "steer_gain_per_s" => self.steer_gain_per_s = parse_value(key, value)?,
            "max_steer_rate_deg_s" => self.max_steer_rate_deg_s = parse_value(key, value)?,
            "turn_rate_deg_s" => self.turn_rate_deg_s = parse_value(key, value)?,
            "turn_away_deg" => self.turn_away_deg = parse_value(key, value)?,
            "recovery_turn_deg" => self.recovery_turn_deg = parse_value(key, value)?,
            "stop_time_s" => self.stop_time_s = parse_value(key, value)?,
            "settle_time_s" => self.settle_time_s = parse_value(key, value)?,
            "settle_speed_fraction" => self.settle_speed_fraction = parse_value(key, value)?,
            "wander" => self.wander = parse_value(key, value)?,
            "blind_after_s" => self.blind_after_s = parse_value(key, value)?,
            "blind_speed_fraction" => self.blind_speed_fraction = parse_value(key, value)?,
            "speed_normalize" => self.speed_normalize = parse_value(key, value)?,
            "speed_window_s" => self.speed_window_s = parse_value(key, value)?,
            "corridor_half_width_m" => self.corridor_half_width_m = parse_value(key, value)?,
            "corridor_weight" => self.corridor_weight = parse_value(key, value)?,
            "corridor_columns" => self.corridor_columns = parse_value(key, value)?,
            "backup_time_s" => self.backup_time_s = parse_value(key, value)?,
            "backup_speed_fraction" => self.backup_speed_fraction = parse_value(key, value)?,
            "speed_ramp_m_s2" => self.speed_ramp_m_s2 = parse_value(key, value)?,
            "stall_time_s" => self.stall_time_s = parse_value(key, value)?,
            "stall_command_fraction" => self.stall_command_fraction = parse_value(key, value)?,
            "stall_speed_fraction" => self.stall_speed_fraction = parse_value(key, value)?,
            "settle_keep_overshoot" => self.settle_keep_overshoot = parse_value(key, value)?,
            "corridor_persist" => self.corridor_persist = parse_value(key, value)?,
            "corridor_urgent_factor" => self.corridor_urgent_factor = parse_value(key, value)?,
            "corridor_turn_deg" => self.corridor_turn_deg = parse_value(key, value)?,
            "corridor_depth_factor" => self.corridor_depth_factor = parse_value(key, value)?,
            "corridor_caution" => self.corridor_caution = parse_value(key, value)?,
            "caution_stop_factor" => self.caution_stop_factor = parse_value(key, value)?,
            "corridor_steer_deg" => self.corridor_steer_deg = parse_value(key, value)?,
            "memory_s" => self.memory_s = parse_value(key, value)?,
            "memory_divergence_per_s" => self.memory_divergence_per_s = parse_value(key, value)?,
            "memory_lookahead_m" => self.memory_lookahead_m = parse_value(key, value)?,
            "standstill_turn" => self.standstill_turn = parse_value(key, value)?,
            _ => {
                return Err(SimError::UnknownKey {
                    key: key.to_string(),
                    known: AVOID_KEYS,
                });
            }
        }
        Ok(())
    }

    /// Candidate heading `i`, radians relative to the base's heading (positive left).
    pub fn candidate_heading(&self, i: usize) -> f64 {
        let span = self.candidate_span_deg.to_radians();
        let n = self.candidates.max(2) - 1;
        0.5 * span - span * i as f64 / n as f64
    }
}

/// Averages the `rows` rows about the middle of `field` into `out` (one value per column).
///
/// # Errors
/// [`SimError::SizeMismatch`] when `out` is not as long as the field is wide, or the
/// field is empty.
pub fn middle_row_into(
    field: &ImageView<'_, f32>,
    rows: usize,
    out: &mut [f32],
) -> Result<(), SimError> {
    let (w, h) = field.size();
    if out.len() != w || h == 0 {
        return Err(SimError::SizeMismatch {
            what: "middle row",
            expected_width: w,
            expected_height: 1,
            width: out.len(),
            height: h.min(1),
        });
    }
    let rows = rows.clamp(1, h);
    let first = (h - rows) / 2;
    out.fill(0.0);
    for y in first..first + rows {
        for (o, &v) in out.iter_mut().zip(field.row(y)) {
            *o += v;
        }
    }
    let k = 1.0 / rows as f32;
    out.iter_mut().for_each(|o| *o *= k);
    Ok(())
}

/// The hazard vectors over the candidate headings, with reusable buffers.
#[derive(Clone, Debug)]
pub struct HazardMaps {
    params: AvoidParams,
    /// Divergence hazard per candidate (1/s, before weighting).
    pub divergence: Vec<f32>,
    /// Previous-steering hazard per candidate (weighted).
    pub previous: Vec<f32>,
    /// Goal hazard per candidate (weighted).
    pub goal: Vec<f32>,
    /// Composite hazard: weighted divergence + previous + goal.
    pub composite: Vec<f32>,
    /// Mean positive divergence of the columns within the "ahead" sector, or the largest
    /// divergence of a column whose surface lies in the robot's corridor if larger, 1/s.
    pub ahead_divergence: f32,
    /// Mean positive divergence of the columns within the "ahead" sector, 1/s.
    pub ahead_mean: f32,
    /// Largest divergence of a column whose surface lies in the robot's corridor, times
    /// `corridor_weight`, 1/s.
    pub corridor: f32,
    /// Like `corridor`, with every column read as a facing surface (depth `2 V / d`,
    /// whatever `corridor_depth_factor` says): the conservative placement, 1/s.
    pub caution: f32,
    /// Bearing of the column behind `corridor` (relative to the base, positive left),
    /// radians; 0 when no column is in the corridor.
    pub corridor_bearing_rad: f64,
    row: Vec<f32>,
    /// Per column: bearing (relative to the base, radians) and the corridor test's
    /// divergence (least over `corridor_columns` neighbours, 1/s).
    columns: Vec<(f64, f32)>,
    /// Factor applied to the divergence before anything else (speed normalisation).
    gain: f32,
    /// Forward speed the divergence was measured at (after the gain), m/s: a column's
    /// surface is `2 V / d` ahead.
    depth_speed_m_s: f64,
}

impl HazardMaps {
    /// Empty maps for `params`.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] for bad parameters.
    pub fn new(params: AvoidParams) -> Result<Self, SimError> {
        params.validate()?;
        let n = params.candidates;
        Ok(Self {
            divergence: vec![0.0; n],
            previous: vec![0.0; n],
            goal: vec![0.0; n],
            composite: vec![0.0; n],
            ahead_divergence: 0.0,
            ahead_mean: 0.0,
            corridor: 0.0,
            caution: 0.0,
            corridor_bearing_rad: 0.0,
            row: Vec::new(),
            columns: Vec::new(),
            gain: 1.0,
            depth_speed_m_s: params.cruise_speed_m_s,
            params,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &AvoidParams {
        &self.params
    }

    /// Per column of the last field: bearing relative to the base (radians, positive
    /// left) and the corridor test's divergence (1/s, after the speed gain).
    pub fn columns(&self) -> &[(f64, f32)] {
        &self.columns
    }

    /// Depth of a facing surface of divergence `d` (1/s) at the speed the last field was
    /// measured at, times `corridor_depth_factor`, metres.
    pub fn corridor_depth_m(&self, d: f64) -> f64 {
        self.params.corridor_depth_factor * 2.0 * self.depth_speed_m_s / d.max(1e-6)
    }

    /// Computes the maps from a divergence field (1/s, width = image columns across
    /// `hfov_deg`), the camera's pan relative to the base (`pan_rad`, positive left), the
    /// previous steering decision and the goal direction (both radians relative to the
    /// base's heading). Returns the index of the best candidate (least composite hazard).
    ///
    /// # Errors
    /// [`SimError::SizeMismatch`] for an empty field.
    pub fn compute(
        &mut self,
        field: &ImageView<'_, f32>,
        pan_rad: f64,
        previous_rad: f64,
        goal_rad: f64,
    ) -> Result<usize, SimError> {
        let w = field.width();
        self.row.resize(w, 0.0);
        self.columns.resize(w, (0.0, 0.0));
        middle_row_into(field, self.params.middle_rows, &mut self.row)?;
        let p = &self.params;
        let focal = 0.5 * w as f64 / (0.5 * p.hfov_deg.to_radians()).tan();
        let inv_two_sigma2 = 1.0 / (2.0 * p.spread_deg.to_radians().powi(2));
        let ahead = p.ahead_half_width_deg.to_radians();
        let (mut ahead_sum, mut ahead_n) = (0.0f64, 0usize);
        let mut corridor_max = 0.0f64;
        let mut caution_max = 0.0f64;
        let mut corridor_bearing = 0.0f64;
        for v in self.divergence.iter_mut() {
            *v = 0.0;
        }
        for (x, &d) in self.row.iter().enumerate() {
            let bearing = -((x as f64 + 0.5 - 0.5 * w as f64) / focal).atan() + pan_rad;
            let d = f64::from((d * self.gain).max(0.0));
            if bearing.abs() <= ahead {
                ahead_sum += d;
                ahead_n += 1;
            }
            // A surface in the corridor must show on `corridor_columns` neighbouring
            // columns (their least divergence): one column's peak is mostly noise.
            let half = p.corridor_columns / 2;
            let (x0, x1) = (x.saturating_sub(half), (x + half).min(w - 1));
            let dc = self.row[x0..=x1]
                .iter()
                .fold(f32::INFINITY, |m, &v| m.min(v * self.gain))
                .max(0.0);
            let d_c = f64::from(dc);
            self.columns[x] = (bearing, dc);
            if p.corridor_half_width_m > 0.0 && d_c > 1e-6 && bearing.abs() < 1.4 {
                // Offset as a facing surface (depth 2 V / d): the caution signal. A flank
                // beside the path (parallel to the motion) reads 2 du/dx = 4 V / Z, twice
                // as much, so this places it at half its offset, into the corridor (most
                // stops were such). The corridor test proper uses `corridor_depth_factor`
                // (2: flanks at their true offset). Flanks alone (no caution) collided
                // with chairs: their facing seat and post are then placed twice as far
                // out, and their base reaches 0.27 m beyond the post, below these rows.
                let lateral = (2.0 * self.depth_speed_m_s / d_c * bearing.tan()).abs();
                if lateral < p.corridor_half_width_m {
                    caution_max = caution_max.max(d_c);
                }
                if p.corridor_depth_factor * lateral < p.corridor_half_width_m && d_c > corridor_max
                {
                    corridor_max = d_c;
                    corridor_bearing = bearing;
                }
            }
            for (i, h) in self.divergence.iter_mut().enumerate() {
                let diff = wrap_angle(p.candidate_heading(i) - bearing);
                let spread = d * (-diff * diff * inv_two_sigma2).exp();
                if spread as f32 > *h {
                    *h = spread as f32;
                }
            }
        }
        let mean_ahead = if ahead_n > 0 {
            ahead_sum / ahead_n as f64
        } else {
            0.0
        };
        self.ahead_mean = mean_ahead as f32;
        self.corridor = (p.corridor_weight * corridor_max) as f32;
        self.caution = (p.corridor_weight * caution_max) as f32;
        self.corridor_bearing_rad = corridor_bearing;
        self.ahead_divergence = self.ahead_mean.max(self.corridor);
        if p.corridor_caution {
            self.ahead_divergence = self.ahead_divergence.max(self.caution);
        }
        let mut best = 0;
        for i in 0..p.candidates {
            let h = p.candidate_heading(i);
            self.previous[i] =
                (p.previous_weight * 0.5 * (1.0 - wrap_angle(h - previous_rad).cos())) as f32;
            self.goal[i] = (p.goal_weight * 0.5 * (1.0 - wrap_angle(h - goal_rad).cos())) as f32;
            self.composite[i] =
                p.divergence_weight as f32 * self.divergence[i] + self.previous[i] + self.goal[i];
            if self.composite[i] < self.composite[best] {
                best = i;
            }
        }
        Ok(best)
    }
}

/// What the robot is doing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum AvoidMode {
    /// Driving, steering by the composite hazard.
    Wander,
    /// Imminent collision: stopping.
    Stop,
    /// Turning in place away from the hazard.
    TurnAway,
    /// Boxed in: turning right round.
    Recover,
    /// Driving on after a turn while the divergence data refill.
    Settle,
}

/// What raised the last stop (diagnostics: the behaviour acts the same whatever it is).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum StopCause {
    /// Divergence hazard on every candidate heading.
    AllHazard,
    /// The mean divergence of the "ahead" sector.
    Ahead,
    /// The facing-surface reading over `caution_stop_factor` times the threshold.
    Caution,
    /// The corridor test (flank reading), over its urgent level.
    CorridorUrgent,
    /// The corridor test (flank reading).
    Corridor,
    /// The stall check (odometry).
    Stall,
    /// A blind creep slowed to a standstill by the last hazard (`standstill_turn`).
    Standstill,
}

/// What set the forward speed of the last wandering command (diagnostics).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
pub enum DriveLimit {
    /// Not wandering or settling (stopping, backing up, turning in place).
    None,
    /// Cruise speed.
    Cruise,
    /// Slowed by the divergence ahead (or caution).
    Slowed,
    /// Creeping: the divergence is stale.
    Blind,
    /// Settling after a turn.
    Settle,
    /// Held back by the speed ramp.
    Ramp,
}

/// One steering decision.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SteeringCommand {
    /// Forward speed, m/s.
    pub speed_m_s: f64,
    /// Turn rate, rad/s, positive left.
    pub turn_rate_rad_s: f64,
    /// Heading change decided (relative to the heading now), radians.
    pub heading_change_rad: f64,
    /// The behaviour's mode.
    pub mode: AvoidMode,
}

/// Fresh divergence for the avoider.
#[derive(Clone, Copy, Debug)]
pub struct DivergenceObservation<'a> {
    /// Divergence field, 1/s.
    pub field: ImageView<'a, f32>,
    /// Camera pan relative to the base when the frames were taken, radians.
    pub pan_rad: f64,
}

impl DivergenceObservation<'_> {
    /// Factor from divergence in 1/frame to 1/s for frames `frame_interval_s` apart.
    pub fn per_s_from_per_frame(frame_interval_s: f64) -> f64 {
        1.0 / frame_interval_s
    }
}

/// What the behaviour knows of its own motion: the odometry (wheel encoders).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OdometryReading {
    /// Heading, radians (world frame of the odometry).
    pub yaw_rad: f64,
    /// Forward speed measured by the wheels, m/s.
    pub speed_m_s: f64,
}

impl OdometryReading {
    /// A reading of heading `yaw_rad` and measured forward speed `speed_m_s`.
    pub const fn new(yaw_rad: f64, speed_m_s: f64) -> Self {
        Self { yaw_rad, speed_m_s }
    }
}

/// The avoidance behaviour: stateful, pure (no runtime, no clock of its own).
#[derive(Clone, Debug)]
pub struct Avoider {
    maps: HazardMaps,
    mode: AvoidMode,
    mode_since_s: f64,
    /// World heading the robot steers to while wandering.
    target_yaw: f64,
    /// World goal direction.
    goal_yaw: f64,
    turn_sign: f64,
    /// Angle still to turn (positive), and the heading when it was last updated.
    turn_left_rad: f64,
    turn_last_yaw: f64,
    stops: Vec<f64>,
    best: usize,
    stops_total: usize,
    recoveries_total: usize,
    /// Time of the last fresh observation used.
    last_fresh_s: f64,
    /// Commanded speed, averaged over `speed_window_s`, m/s.
    speed_avg_m_s: f64,
    /// Forward speed measured by odometry, averaged over `speed_window_s`, m/s.
    measured_avg_m_s: f64,
    last_update_s: f64,
    last_speed_m_s: f64,
    /// Since when the wheels have been stalled while commanded forward.
    stall_since_s: Option<f64>,
    stalls_total: usize,
    /// Fresh fields in a row whose corridor test exceeded the stop threshold.
    corridor_streak: usize,
    /// Dead-reckoned position from the odometry (x, y), metres.
    position: (f64, f64),
    /// Remembered obstacle points (x, y, time seen), a ring of `MEMORY_POINTS`.
    memory: Vec<(f64, f64, f64)>,
    memory_next: usize,
    /// Camera pan of the last fresh field, radians.
    last_pan_rad: f64,
    memory_vetoes_total: usize,
    steers_total: usize,
    last_cause: Option<StopCause>,
    drive_limit: DriveLimit,
}

/// `standstill_turn`: the hazard slow-down (0..1) at which a blind creep has faded to a
/// quarter of its speed.
const STANDSTILL_SLOWDOWN: f64 = 0.75;

/// Capacity of the obstacle memory (points).
const MEMORY_POINTS: usize = 256;

impl Avoider {
    /// A behaviour that wanders towards world heading `goal_yaw`.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] for bad parameters.
    pub fn new(params: AvoidParams, goal_yaw: f64) -> Result<Self, SimError> {
        let boxed = params.boxed_in_stops;
        Ok(Self {
            maps: HazardMaps::new(params)?,
            mode: AvoidMode::Wander,
            mode_since_s: 0.0,
            target_yaw: goal_yaw,
            goal_yaw,
            turn_sign: 1.0,
            turn_left_rad: 0.0,
            turn_last_yaw: goal_yaw,
            stops: Vec::with_capacity(boxed + 1),
            best: 0,
            stops_total: 0,
            recoveries_total: 0,
            last_fresh_s: 0.0,
            speed_avg_m_s: 0.0,
            measured_avg_m_s: 0.0,
            last_update_s: 0.0,
            last_speed_m_s: 0.0,
            stall_since_s: None,
            stalls_total: 0,
            corridor_streak: 0,
            position: (0.0, 0.0),
            memory: Vec::with_capacity(MEMORY_POINTS),
            memory_next: 0,
            last_pan_rad: 0.0,
            memory_vetoes_total: 0,
            steers_total: 0,
            last_cause: None,
            drive_limit: DriveLimit::None,
        })
    }

    /// The hazard maps of the last fresh observation.
    pub fn maps(&self) -> &HazardMaps {
        &self.maps
    }

    /// The candidate chosen at the last fresh observation.
    pub fn best_candidate(&self) -> usize {
        self.best
    }

    /// The mode now.
    pub fn mode(&self) -> AvoidMode {
        self.mode
    }

    /// Imminent-collision stops so far.
    pub fn stops(&self) -> usize {
        self.stops_total
    }

    /// Boxed-in recoveries so far.
    pub fn recoveries(&self) -> usize {
        self.recoveries_total
    }

    /// Stalls (pushing against something unseen, told by odometry) so far.
    pub fn stalls(&self) -> usize {
        self.stalls_total
    }

    /// Corridor alarms answered by steering away instead of stopping, so far.
    pub fn corridor_steers(&self) -> usize {
        self.steers_total
    }

    /// What raised the last stop, `None` before the first.
    pub fn last_stop_cause(&self) -> Option<StopCause> {
        self.last_cause
    }

    /// What set the forward speed of the last command.
    pub fn drive_limit(&self) -> DriveLimit {
        self.drive_limit
    }

    /// Forward motions vetoed by a remembered obstacle out of view so far.
    pub fn memory_vetoes(&self) -> usize {
        self.memory_vetoes_total
    }

    /// Remembers the columns of the last field whose divergence reaches
    /// `memory_divergence_per_s`, as floor points at the corridor test's depth.
    fn remember(&mut self, now_s: f64, yaw_rad: f64) {
        let p = &self.maps.params;
        if p.memory_s <= 0.0 {
            return;
        }
        let (threshold, reach) = (
            p.memory_divergence_per_s,
            2.0 * p.corridor_half_width_m + 1.0,
        );
        for &(bearing, d) in &self.maps.columns {
            let d = f64::from(d);
            if d < threshold {
                continue;
            }
            let depth = self.maps.corridor_depth_m(d);
            if depth > reach {
                continue;
            }
            let (s, c) = (yaw_rad + bearing).sin_cos();
            let point = (
                self.position.0 + depth * c,
                self.position.1 + depth * s,
                now_s,
            );
            if self.memory.len() < MEMORY_POINTS {
                self.memory.push(point);
            } else {
                self.memory[self.memory_next] = point;
            }
            self.memory_next = (self.memory_next + 1) % MEMORY_POINTS;
        }
    }

    /// The side to turn to (+1 left, -1 right) when a remembered point out of the camera's
    /// view lies in the corridor ahead, else `None`.
    fn memory_veto(&self, now_s: f64, yaw_rad: f64) -> Option<f64> {
        let p = &self.maps.params;
        if p.memory_s <= 0.0 {
            return None;
        }
        let half_view = 0.45 * p.hfov_deg.to_radians();
        let (s, c) = yaw_rad.sin_cos();
        let mut nearest: Option<(f64, f64)> = None;
        for &(x, y, t) in &self.memory {
            if now_s - t > p.memory_s {
                continue;
            }
            let (dx, dy) = (x - self.position.0, y - self.position.1);
            let (fx, fy) = (c * dx + s * dy, -s * dx + c * dy);
            if fx < -0.05 || fx > p.memory_lookahead_m || fy.abs() >= p.corridor_half_width_m {
                continue;
            }
            // In view and looked at again by a field since: the fresh tests judge it. While
            // the data is stale (after a turn or a saccade) every remembered point counts.
            if t <= self.last_fresh_s
                && wrap_angle(fy.atan2(fx) - self.last_pan_rad).abs() < half_view
            {
                continue;
            }
            if nearest.is_none_or(|(f, _)| fx < f) {
                nearest = Some((fx, fy));
            }
        }
        nearest.map(|(_, fy)| if fy > 0.0 { -1.0 } else { 1.0 })
    }

    /// Tells the behaviour that the divergence source was reset (a saccade, or the end of
    /// a turn): the divergence it holds is stale from now on, so it creeps without
    /// turning until fresh divergence arrives instead of waiting `blind_after_s`.
    pub fn note_source_reset(&mut self) {
        self.last_fresh_s = f64::NEG_INFINITY;
    }

    /// +1 (left) or -1 (right): the side whose divergence hazard is smaller.
    fn freer_side(&self) -> f64 {
        let n = self.maps.divergence.len();
        let left: f32 = self.maps.divergence[..n / 2].iter().sum();
        let right: f32 = self.maps.divergence[n - n / 2..].iter().sum();
        if left <= right { 1.0 } else { -1.0 }
    }

    /// How close the last divergence ahead came to the stop threshold (0..1).
    fn hazard_slowdown(&self) -> f64 {
        let p = &self.maps.params;
        let a = f64::from(self.maps.ahead_divergence);
        ((a - p.slow_divergence_per_s) / (p.stop_divergence_per_s - p.slow_divergence_per_s))
            .clamp(0.0, 1.0)
    }

    /// The stall check: commanded forward (on average) but the wheels do not turn.
    fn stalled(&mut self, now_s: f64, measured_m_s: f64) -> bool {
        let p = &self.maps.params;
        let driving = matches!(self.mode, AvoidMode::Wander | AvoidMode::Settle);
        let commanded = self.speed_avg_m_s;
        if p.stall_time_s <= 0.0
            || !driving
            || commanded < p.stall_command_fraction * p.cruise_speed_m_s
            || measured_m_s >= p.stall_speed_fraction * commanded
        {
            self.stall_since_s = None;
            return false;
        }
        let since = *self.stall_since_s.get_or_insert(now_s);
        now_s - since >= p.stall_time_s
    }

    fn enter(&mut self, mode: AvoidMode, now_s: f64) {
        self.mode = mode;
        self.mode_since_s = now_s;
    }

    /// One behaviour cycle at time `now_s` with the base's odometry and, when there is one,
    /// a fresh divergence observation. Allocates nothing.
    ///
    /// # Errors
    /// [`SimError::SizeMismatch`] for an empty divergence field.
    pub fn update(
        &mut self,
        now_s: f64,
        odometry: OdometryReading,
        fresh: Option<&DivergenceObservation<'_>>,
    ) -> Result<SteeringCommand, SimError> {
        // Plain scalars: the copy allocates nothing.
        let p = self.maps.params.clone();
        let yaw_rad = odometry.yaw_rad;
        let step = odometry.speed_m_s * (now_s - self.last_update_s).max(0.0);
        self.position.0 += step * yaw_rad.cos();
        self.position.1 += step * yaw_rad.sin();
        if self.stalled(now_s, odometry.speed_m_s) {
            self.stalls_total += 1;
            self.last_cause = Some(StopCause::Stall);
            self.stall_since_s = None;
            self.turn_sign = self.freer_side();
            self.turn_left_rad = p.turn_away_deg.to_radians();
            self.turn_last_yaw = yaw_rad;
            self.enter(AvoidMode::Stop, now_s);
        }
        let in_mode = now_s - self.mode_since_s;
        // Data is used while wandering, and while settling once the settle time is over.
        let use_data = matches!(self.mode, AvoidMode::Wander)
            || (self.mode == AvoidMode::Settle && in_mode >= p.settle_time_s);
        if let (Some(obs), true) = (fresh, use_data) {
            let previous = wrap_angle(self.target_yaw - yaw_rad);
            let goal = wrap_angle(self.goal_yaw - yaw_rad);
            // The speed the flow window saw: the odometry's, not the command's (the base
            // lags its single-buffered commands and ramps; a stall shows no motion).
            let floor = p.cruise_speed_m_s * p.blind_speed_fraction.max(0.25);
            let seen = self.measured_avg_m_s.max(floor);
            if p.speed_normalize {
                self.maps.gain = (p.cruise_speed_m_s / seen) as f32;
                self.maps.depth_speed_m_s = p.cruise_speed_m_s;
            } else {
                self.maps.gain = 1.0;
                self.maps.depth_speed_m_s = seen;
            }
            self.last_fresh_s = now_s;
            self.best = self.maps.compute(&obs.field, obs.pan_rad, previous, goal)?;
            self.last_pan_rad = obs.pan_rad;
            self.remember(now_s, yaw_rad);
            if self.mode == AvoidMode::Settle {
                self.enter(AvoidMode::Wander, now_s);
            }
            let all_hazard = self
                .maps
                .divergence
                .iter()
                .all(|&d| f64::from(d) > p.boxed_in_divergence_per_s);
            let corridor_alarm = f64::from(self.maps.corridor) > p.stop_divergence_per_s;
            self.corridor_streak = if corridor_alarm {
                self.corridor_streak + 1
            } else {
                0
            };
            let ahead_alarm = f64::from(self.maps.ahead_mean) > p.stop_divergence_per_s;
            let urgent = f64::from(self.maps.corridor)
                > p.corridor_urgent_factor * p.stop_divergence_per_s
                || (p.caution_stop_factor > 0.0
                    && f64::from(self.maps.caution)
                        > p.caution_stop_factor * p.stop_divergence_per_s);
            let corridor_stop = corridor_alarm && self.corridor_streak >= p.corridor_persist;
            let steer = p.corridor_steer_deg > 0.0
                && corridor_stop
                && !(ahead_alarm || all_hazard || urgent)
                && self.stops.len() + 1 < p.boxed_in_stops;
            if steer {
                // Steer away from the column's side while driving on (slowed).
                self.steers_total += 1;
                let b = self.maps.corridor_bearing_rad;
                let away = if b.abs() < 1e-3 {
                    self.freer_side()
                } else {
                    -b.signum()
                };
                let best = p.candidate_heading(self.best);
                // At least the steer angle, more when the hazard maps say so.
                let change = away * (best * away).max(p.corridor_steer_deg.to_radians());
                self.target_yaw = wrap_angle(yaw_rad + change);
            } else if ahead_alarm || all_hazard || corridor_stop || urgent {
                self.corridor_streak = 0;
                self.stops.retain(|&t| now_s - t <= p.boxed_in_window_s);
                if self.stops.len() < self.stops.capacity() {
                    self.stops.push(now_s);
                }
                self.stops_total += 1;
                let corridor_urgent = f64::from(self.maps.corridor)
                    > p.corridor_urgent_factor * p.stop_divergence_per_s;
                self.last_cause = Some(if all_hazard {
                    StopCause::AllHazard
                } else if ahead_alarm {
                    StopCause::Ahead
                } else if corridor_urgent {
                    StopCause::CorridorUrgent
                } else if corridor_stop {
                    StopCause::Corridor
                } else {
                    StopCause::Caution
                });
                // To the side with less divergence hazard. (Away from the side of the
                // corridor column instead was measured worse: 5 collisions in the tuning
                // runs against 0.)
                self.turn_sign = self.freer_side();
                let boxed = all_hazard || self.stops.len() >= p.boxed_in_stops;
                let quick = p.corridor_turn_deg > 0.0 && !(boxed || ahead_alarm || urgent);
                let angle = if boxed {
                    self.recoveries_total += 1;
                    self.stops.clear();
                    p.recovery_turn_deg
                } else if quick {
                    p.corridor_turn_deg
                } else {
                    p.turn_away_deg
                };
                self.turn_left_rad = angle.to_radians();
                self.turn_last_yaw = yaw_rad;
                // A recovery stops first too; a quick corridor turn does not.
                self.enter(
                    if boxed {
                        AvoidMode::Recover
                    } else if quick {
                        AvoidMode::TurnAway
                    } else {
                        AvoidMode::Stop
                    },
                    now_s,
                );
            } else {
                self.target_yaw = wrap_angle(yaw_rad + p.candidate_heading(self.best));
            }
        }
        if matches!(self.mode, AvoidMode::Wander | AvoidMode::Settle)
            && let Some(side) = self.memory_veto(now_s, yaw_rad)
        {
            // Something seen before it left the view is in the way: turn away in place.
            self.memory_vetoes_total += 1;
            self.turn_sign = side;
            self.turn_left_rad = p.turn_away_deg.to_radians().min(45f64.to_radians());
            self.turn_last_yaw = yaw_rad;
            self.enter(AvoidMode::TurnAway, now_s);
        }
        if p.standstill_turn
            && self.mode == AvoidMode::Wander
            && now_s - self.last_fresh_s > p.blind_after_s
            && self.hazard_slowdown() >= STANDSTILL_SLOWDOWN
        {
            // Standing, the flow cannot tell what it slowed for: turn away instead.
            self.stops.retain(|&t| now_s - t <= p.boxed_in_window_s);
            if self.stops.len() < self.stops.capacity() {
                self.stops.push(now_s);
            }
            self.stops_total += 1;
            self.last_cause = Some(StopCause::Standstill);
            self.turn_sign = self.freer_side();
            let boxed = self.stops.len() >= p.boxed_in_stops;
            let angle = if boxed {
                self.recoveries_total += 1;
                self.stops.clear();
                p.recovery_turn_deg
            } else {
                p.turn_away_deg
            };
            self.turn_left_rad = angle.to_radians();
            self.turn_last_yaw = yaw_rad;
            let mode = if boxed {
                AvoidMode::Recover
            } else {
                AvoidMode::Stop
            };
            self.enter(mode, now_s);
        }
        let in_mode = now_s - self.mode_since_s;
        let mut wander_limit = DriveLimit::Cruise;
        let cmd = match self.mode {
            AvoidMode::Wander | AvoidMode::Settle => {
                if p.settle_keep_overshoot
                    && self.mode == AvoidMode::Settle
                    && wrap_angle(self.target_yaw - yaw_rad) * self.turn_sign < 0.0
                {
                    // The turn overshot: keep the overshoot rather than steer back, blind,
                    // towards the side the hazard was on (that re-hit obstacles beside
                    // the robot after a stop close to them).
                    self.target_yaw = yaw_rad;
                }
                let change = wrap_angle(self.target_yaw - yaw_rad);
                let max_rate = p.max_steer_rate_deg_s.to_radians();
                let rate = (p.steer_gain_per_s * change).clamp(-max_rate, max_rate);
                let blind = now_s - self.last_fresh_s > p.blind_after_s;
                let s = self.hazard_slowdown();
                wander_limit = if blind {
                    DriveLimit::Blind
                } else if s > 0.0 {
                    DriveLimit::Slowed
                } else {
                    DriveLimit::Cruise
                };
                let fraction = if self.mode == AvoidMode::Settle {
                    p.settle_speed_fraction
                } else if blind {
                    // No blind driving towards a hazard: the creep fades to a standstill
                    // as the last hazard seen ahead nears the stop threshold.
                    p.blind_speed_fraction * (1.0 - s)
                } else {
                    1.0 - s * (1.0 - p.min_speed_fraction)
                };
                SteeringCommand {
                    speed_m_s: p.cruise_speed_m_s * fraction,
                    // Blind: hold the heading (a turn would only add saccades).
                    turn_rate_rad_s: if blind && self.mode == AvoidMode::Wander {
                        0.0
                    } else {
                        rate
                    },
                    heading_change_rad: change,
                    mode: self.mode,
                }
            }
            AvoidMode::Stop | AvoidMode::Recover
                if in_mode >= p.stop_time_s && in_mode < p.stop_time_s + p.backup_time_s =>
            {
                // Back up straight: the way it came is free.
                self.turn_last_yaw = yaw_rad;
                SteeringCommand {
                    speed_m_s: -p.cruise_speed_m_s * p.backup_speed_fraction,
                    turn_rate_rad_s: 0.0,
                    heading_change_rad: self.turn_sign * self.turn_left_rad,
                    mode: self.mode,
                }
            }
            AvoidMode::Stop | AvoidMode::Recover if in_mode < p.stop_time_s => {
                // Still stopping; headings may drift a little, the turn counts from here.
                self.turn_last_yaw = yaw_rad;
                SteeringCommand {
                    speed_m_s: 0.0,
                    turn_rate_rad_s: 0.0,
                    heading_change_rad: self.turn_sign * self.turn_left_rad,
                    mode: self.mode,
                }
            }
            AvoidMode::Stop | AvoidMode::Recover | AvoidMode::TurnAway => {
                if self.mode == AvoidMode::Stop {
                    self.mode = AvoidMode::TurnAway;
                }
                // The angle left shrinks by what was turned since the last cycle (a turn
                // may be a half turn or more, so headings alone are ambiguous).
                self.turn_left_rad -= self.turn_sign * wrap_angle(yaw_rad - self.turn_last_yaw);
                self.turn_last_yaw = yaw_rad;
                let left = self.turn_sign * self.turn_left_rad;
                if self.turn_left_rad <= 0.05 {
                    self.target_yaw = yaw_rad;
                    if p.wander {
                        self.goal_yaw = yaw_rad;
                    }
                    self.maps.ahead_divergence = 0.0;
                    self.enter(AvoidMode::Settle, now_s);
                    SteeringCommand {
                        speed_m_s: p.cruise_speed_m_s * p.settle_speed_fraction,
                        turn_rate_rad_s: 0.0,
                        heading_change_rad: 0.0,
                        mode: AvoidMode::Settle,
                    }
                } else {
                    let rate = p.turn_rate_deg_s.to_radians();
                    // Slow down over the last 20 degrees so the turn does not overshoot.
                    let slow = (left.abs() / 20f64.to_radians()).clamp(0.25, 1.0);
                    SteeringCommand {
                        speed_m_s: 0.0,
                        turn_rate_rad_s: self.turn_sign * rate * slow,
                        heading_change_rad: left,
                        mode: self.mode,
                    }
                }
            }
        };
        let dt = (now_s - self.last_update_s).max(0.0);
        self.last_update_s = now_s;
        let mut cmd = cmd;
        let wander_speed = cmd.speed_m_s;
        if p.speed_ramp_m_s2 > 0.0 && cmd.mode == AvoidMode::Wander {
            let limit = self.last_speed_m_s.max(0.0) + p.speed_ramp_m_s2 * dt;
            cmd.speed_m_s = cmd.speed_m_s.min(limit);
        }
        self.drive_limit = match cmd.mode {
            AvoidMode::Settle => DriveLimit::Settle,
            AvoidMode::Wander if cmd.speed_m_s < wander_speed - 1e-9 => DriveLimit::Ramp,
            AvoidMode::Wander => wander_limit,
            _ => DriveLimit::None,
        };
        self.last_speed_m_s = cmd.speed_m_s;
        let k = if p.speed_window_s > 0.0 {
            (dt / p.speed_window_s).min(1.0)
        } else {
            1.0
        };
        self.speed_avg_m_s += (cmd.speed_m_s - self.speed_avg_m_s) * k;
        self.measured_avg_m_s += (odometry.speed_m_s - self.measured_avg_m_s) * k;
        Ok(cmd)
    }
}
