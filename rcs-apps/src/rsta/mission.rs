//! The mission at the task level: drive the route while scanning; when a target has been
//! tracked long enough, report it and search for the next one (the reported target is
//! excluded for a while, then may be engaged again).

use serde::{Deserialize, Serialize};

use super::engage::{EngageCommand, EngageMode, Engagement, MAX_EXCLUDED};
use crate::sim::{SimError, check};

/// One report of a target.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Report {
    /// When, s.
    pub time_s: f64,
    /// Track id.
    pub track_id: u32,
    /// Pan and tilt then (head angles), degrees.
    pub head_deg: (f64, f64),
}

/// Parameters of the [`Mission`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MissionParams {
    /// Driving speed, m/s.
    pub speed_m_s: f64,
    /// Largest turn rate of the route (a slow weave), degrees per second.
    pub weave_deg_s: f64,
    /// Period of the weave, s.
    pub weave_period_s: f64,
    /// A target is reported after being tracked this long, s.
    pub report_after_s: f64,
    /// Then it is not engaged for this long, s.
    pub exclude_s: f64,
}

impl Default for MissionParams {
    fn default() -> Self {
        Self {
            speed_m_s: 1.0,
            weave_deg_s: 4.0,
            weave_period_s: 60.0,
            report_after_s: 3.0,
            exclude_s: 4.0,
        }
    }
}

impl MissionParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.speed_m_s.is_finite() && self.speed_m_s >= 0.0,
            "speed_m_s",
            self.speed_m_s,
            "must be >= 0",
        )?;
        check(
            self.weave_deg_s.is_finite(),
            "weave_deg_s",
            self.weave_deg_s,
            "must be finite",
        )?;
        for (name, v) in [
            ("weave_period_s", self.weave_period_s),
            ("report_after_s", self.report_after_s),
            ("exclude_s", self.exclude_s),
        ] {
            check(v > 0.0 && v.is_finite(), name, v, "must be positive")?;
        }
        Ok(())
    }
}

/// The mission (module docs).
#[derive(Clone, Debug)]
pub struct Mission {
    params: MissionParams,
    excluded: [Option<(u32, f64)>; MAX_EXCLUDED],
    reported_id: Option<u32>,
    reports: usize,
    sent: Option<EngageCommand>,
}

impl Mission {
    /// A mission.
    ///
    /// # Errors
    /// Bad parameters.
    pub fn new(params: MissionParams) -> Result<Self, SimError> {
        params.validate()?;
        Ok(Self {
            params,
            excluded: [None; MAX_EXCLUDED],
            reported_id: None,
            reports: 0,
            sent: None,
        })
    }

    /// Reports made.
    pub fn reports(&self) -> usize {
        self.reports
    }

    /// The base's command at `t_s`: (speed m/s, turn rate rad/s).
    pub fn drive(&self, t_s: f64) -> (f64, f64) {
        let p = &self.params;
        let w = std::f64::consts::TAU / p.weave_period_s;
        (p.speed_m_s, p.weave_deg_s.to_radians() * (w * t_s).sin())
    }

    /// One task cycle: a report if one is due, and the engagement command to send when
    /// it changed.
    pub fn update(
        &mut self,
        now_s: f64,
        eng: Option<&Engagement>,
    ) -> (Option<Report>, Option<EngageCommand>) {
        for e in &mut self.excluded {
            if e.is_some_and(|(_, until)| now_s >= until) {
                *e = None;
            }
        }
        let mut report = None;
        if let Some(e) = eng
            && e.mode == EngageMode::Tracking
            && let (Some(id), Some(since)) = (e.target_id, e.pursuit_since_s)
            && now_s - since >= self.params.report_after_s
            && self.reported_id != Some(id)
        {
            self.reported_id = Some(id);
            self.reports += 1;
            report = Some(Report {
                time_s: now_s,
                track_id: id,
                head_deg: (
                    e.target_head_rad.0.to_degrees(),
                    e.target_head_rad.1.to_degrees(),
                ),
            });
            // Exclude it (replacing the oldest exclusion when full).
            let slot = self
                .excluded
                .iter()
                .position(Option::is_none)
                .unwrap_or_else(|| {
                    self.excluded
                        .iter()
                        .enumerate()
                        .min_by(|a, b| {
                            let ta = a.1.map_or(0.0, |x| x.1);
                            let tb = b.1.map_or(0.0, |x| x.1);
                            ta.total_cmp(&tb)
                        })
                        .map_or(0, |x| x.0)
                });
            self.excluded[slot] = Some((id, now_s + self.params.exclude_s));
        }
        let cmd = EngageCommand::Search {
            exclude: self.excluded.map(|e| e.map(|x| x.0)),
        };
        let send = (self.sent != Some(cmd)).then_some(cmd);
        self.sent = Some(cmd);
        (report, send)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reports_after_tracking_and_excludes_for_a_while() {
        let mut m = Mission::new(MissionParams::default()).unwrap();
        let (r, c) = m.update(0.0, None);
        assert!(r.is_none() && c == Some(EngageCommand::search()));
        assert!(m.update(0.1, None).1.is_none());
        let e = Engagement {
            mode: EngageMode::Tracking,
            target_id: Some(3),
            pursuit_since_s: Some(1.0),
            ..Default::default()
        };
        assert!(m.update(3.0, Some(&e)).0.is_none());
        let (r, c) = m.update(4.0, Some(&e));
        assert_eq!(r.unwrap().track_id, 3);
        let Some(EngageCommand::Search { exclude }) = c else {
            panic!("{c:?}")
        };
        assert!(exclude.contains(&Some(3)));
        assert!(m.update(4.1, Some(&e)).0.is_none());
        // The exclusion expires.
        let (_, c) = m.update(8.0, None);
        assert_eq!(c, Some(EngageCommand::search()));
        assert_eq!(m.reports(), 1);
    }
}
