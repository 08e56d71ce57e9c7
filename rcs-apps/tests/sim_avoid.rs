//! The avoidance logic on hand-made divergence fields.

use rcs_apps::indoor::{
    AvoidMode, AvoidParams, Avoider, DivergenceObservation, DriveLimit, HazardMaps,
    OdometryReading, StopCause, middle_row_into,
};
use rcs_vision::image::Image;

const W: usize = 64;
const H: usize = 32;

/// Odometry at heading `yaw`, the wheels turning at cruise speed (no stall).
fn odo(yaw: f64) -> OdometryReading {
    OdometryReading::new(yaw, params().cruise_speed_m_s)
}

fn params() -> AvoidParams {
    AvoidParams::default()
}

/// Column of bearing `deg` (positive left) in a 115-degree, 64-column image.
fn column_of(deg: f64) -> usize {
    let f = 0.5 * W as f64 / (0.5f64 * 115f64.to_radians()).tan();
    (0.5 * W as f64 - f * deg.to_radians().tan() - 0.5).round() as usize
}

/// A field with divergence `value` in columns whose bearing is in `lo..hi` degrees.
fn blob(lo: f64, hi: f64, value: f32) -> Image<f32> {
    let (c0, c1) = (column_of(hi), column_of(lo));
    Image::from_fn(W, H, |x, _| if x >= c0 && x <= c1 { value } else { 0.0 })
}

#[test]
fn middle_rows_are_averaged() {
    let f = Image::from_fn(4, 6, |x, y| (x + 10 * y) as f32);
    let mut out = [0.0f32; 4];
    middle_row_into(&f.view(), 2, &mut out).unwrap();
    assert_eq!(out, [25.0, 26.0, 27.0, 28.0]);
    assert!(middle_row_into(&f.view(), 2, &mut [0.0; 3]).is_err());
}

#[test]
fn an_obstacle_on_the_left_steers_right_and_no_hazard_follows_the_goal() {
    let mut maps = HazardMaps::new(params()).unwrap();
    let p = params();
    let best = maps
        .compute(&blob(-5.0, 30.0, 1.0).view(), 0.0, 0.0, 0.0)
        .unwrap();
    assert!(
        p.candidate_heading(best) < -10f64.to_radians(),
        "{}",
        p.candidate_heading(best).to_degrees()
    );
    let empty = Image::<f32>::new(W, H);
    let best = maps
        .compute(&empty.view(), 0.0, 0.0, 20f64.to_radians())
        .unwrap();
    let h = p.candidate_heading(best).to_degrees();
    assert!(h > 5.0 && h <= 20.0, "{h}");
    // The previous decision pulls too: with goal and previous both at 20 degrees, 20.
    let best = maps
        .compute(&empty.view(), 0.0, 20f64.to_radians(), 20f64.to_radians())
        .unwrap();
    assert!((p.candidate_heading(best).to_degrees() - 20.0).abs() < 2.5);
    // Negative divergence (receding surfaces) is no hazard.
    let best = maps
        .compute(&blob(-60.0, 60.0, -3.0).view(), 0.0, 0.0, 0.0)
        .unwrap();
    assert!(p.candidate_heading(best).abs() < 0.05);
}

#[test]
fn the_pan_angle_moves_the_hazard() {
    let mut maps = HazardMaps::new(params()).unwrap();
    let field = blob(-5.0, 5.0, 1.0);
    maps.compute(&field.view(), 0.0, 0.0, 0.0).unwrap();
    let straight: Vec<f32> = maps.divergence.clone();
    maps.compute(&field.view(), 30f64.to_radians(), 0.0, 0.0)
        .unwrap();
    let p = params();
    let peak = |v: &[f32]| {
        let i = (0..v.len()).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
        p.candidate_heading(i).to_degrees()
    };
    assert!(peak(&straight).abs() < 4.0);
    assert!(
        (peak(&maps.divergence) - 30.0).abs() < 4.0,
        "{}",
        peak(&maps.divergence)
    );
}

#[test]
fn imminent_collision_stops_turns_away_and_resumes() {
    let p = params();
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let dt = 0.05;
    let clear = Image::<f32>::new(W, H);
    // Wall ahead, a little more on the right: turn left.
    let wall = Image::from_fn(W, H, |x, _| {
        if (12..52).contains(&x) {
            0.35 + 0.005 * x as f32
        } else {
            0.0
        }
    });
    fn obs(f: &Image<f32>) -> DivergenceObservation<'_> {
        DivergenceObservation {
            field: f.view(),
            pan_rad: 0.0,
        }
    }
    let c = a.update(0.0, odo(0.0), Some(&obs(&clear))).unwrap();
    assert_eq!(c.mode, AvoidMode::Wander);
    // Speeds up gently from standing (speed_ramp_m_s2).
    assert!(
        c.speed_m_s >= 0.0 && c.speed_m_s <= p.cruise_speed_m_s,
        "{c:?}"
    );
    assert_eq!(a.last_stop_cause(), None);
    assert_eq!(a.drive_limit(), DriveLimit::Ramp);
    let c = a.update(dt, odo(0.0), Some(&obs(&wall))).unwrap();
    assert_eq!(c.mode, AvoidMode::Stop);
    assert_eq!(c.speed_m_s, 0.0);
    // The wall fills the sector ahead: the ahead test raised it; no wandering speed.
    assert_eq!(a.last_stop_cause(), Some(StopCause::Ahead));
    assert_eq!(a.drive_limit(), DriveLimit::None);
    // Integrate the turn with the commanded rates.
    let (mut t, mut yaw) = (dt, 0.0f64);
    let mut modes = vec![];
    while t < 10.0 {
        t += dt;
        let c = a.update(t, odo(yaw), None).unwrap();
        if modes.last() != Some(&c.mode) {
            modes.push(c.mode);
        }
        yaw += c.turn_rate_rad_s * dt;
        if c.mode == AvoidMode::Settle {
            assert!(c.speed_m_s > 0.0);
            break;
        }
    }
    assert_eq!(
        modes,
        vec![AvoidMode::Stop, AvoidMode::TurnAway, AvoidMode::Settle]
    );
    assert!(
        (yaw.to_degrees() - p.turn_away_deg).abs() < 5.0,
        "turned {}",
        yaw.to_degrees()
    );
    assert_eq!(a.stops(), 1);
    // Data during the settle time is ignored; afterwards clear data resumes wandering.
    let c = a.update(t + 0.1, odo(yaw), Some(&obs(&wall))).unwrap();
    assert_eq!(c.mode, AvoidMode::Settle);
    let c = a
        .update(t + p.settle_time_s + 0.1, odo(yaw), Some(&obs(&clear)))
        .unwrap();
    assert_eq!(c.mode, AvoidMode::Wander);
    assert!(
        c.turn_rate_rad_s.abs() < 1e-9,
        "wandering on along the new heading"
    );
}

#[test]
fn boxed_in_turns_right_round() {
    let p = params();
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let everywhere = Image::filled(W, H, 2.0f32);
    let obs = DivergenceObservation {
        field: everywhere.view(),
        pan_rad: 0.0,
    };
    let c = a.update(0.0, odo(0.0), Some(&obs)).unwrap();
    assert_eq!(c.mode, AvoidMode::Recover);
    let (mut t, mut yaw) = (0.0, 0.0f64);
    loop {
        t += 0.05;
        let c = a.update(t, odo(yaw), None).unwrap();
        if c.mode == AvoidMode::Settle {
            break;
        }
        yaw += c.turn_rate_rad_s * 0.05;
        assert!(t < 20.0);
    }
    assert!(
        (yaw.abs().to_degrees() - p.recovery_turn_deg).abs() < 5.0,
        "{}",
        yaw.to_degrees()
    );
    assert_eq!(a.recoveries(), 1);
}

#[test]
fn repeated_stops_count_as_boxed_in() {
    let p = AvoidParams {
        boxed_in_stops: 2,
        ..params()
    };
    let mut a = Avoider::new(p, 0.0).unwrap();
    let ahead = blob(-10.0, 10.0, 3.0);
    let obs = DivergenceObservation {
        field: ahead.view(),
        pan_rad: 0.0,
    };
    let mut t = 0.0;
    let mut yaw = 0.0f64;
    let mut recovered = false;
    for _ in 0..2000 {
        let fresh =
            (a.mode() == AvoidMode::Wander || a.mode() == AvoidMode::Settle).then_some(&obs);
        let c = a.update(t, odo(yaw), fresh).unwrap();
        recovered |= c.mode == AvoidMode::Recover;
        yaw += c.turn_rate_rad_s * 0.05;
        t += 0.05;
    }
    assert!(recovered && a.recoveries() >= 1 && a.stops() >= 2);
}

#[test]
fn params_set_validate_and_parse() {
    let mut p = AvoidParams::default();
    p.set("stop_divergence_per_s", "1.2").unwrap();
    assert_eq!(p.stop_divergence_per_s, 1.2);
    assert!(p.set("nope", "1").unwrap_err().to_string().contains("nope"));
    assert!(
        p.set("candidates", "x")
            .unwrap_err()
            .to_string()
            .contains("candidates")
    );
    p.slow_divergence_per_s = 5.0;
    assert!(
        p.validate()
            .unwrap_err()
            .to_string()
            .contains("slow_divergence_per_s")
    );
    let r: AvoidParams = ron::from_str("(turn_away_deg: 90.0, wander: false)").unwrap();
    assert_eq!((r.turn_away_deg, r.wander), (90.0, false));
    assert!(ron::from_str::<AvoidParams>("(bogus: 1)").is_err());
}

#[test]
fn after_a_source_reset_it_creeps_straight_until_fresh_divergence() {
    let p = params();
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let clear = Image::<f32>::new(W, H);
    let obs = DivergenceObservation {
        field: clear.view(),
        pan_rad: 0.0,
    };
    let mut t = 0.0;
    // Reach cruise on fresh, clear divergence.
    while t < 5.0 {
        a.update(t, odo(0.0), Some(&obs)).unwrap();
        t += 0.05;
    }
    let c = a.update(t, odo(0.3), Some(&obs)).unwrap();
    assert!((c.speed_m_s - p.cruise_speed_m_s).abs() < 1e-9, "{c:?}");
    // A saccade: the data is stale at once.
    a.note_source_reset();
    let c = a.update(t + 0.05, odo(0.3), None).unwrap();
    assert_eq!(c.mode, AvoidMode::Wander);
    assert!((c.speed_m_s - p.cruise_speed_m_s * p.blind_speed_fraction).abs() < 1e-9);
    assert_eq!(c.turn_rate_rad_s, 0.0);
    // Fresh data again: it steers and speeds up.
    let c = a.update(t + 0.1, odo(0.3), Some(&obs)).unwrap();
    assert!(c.turn_rate_rad_s != 0.0, "{c:?}");
    assert!(c.speed_m_s > p.cruise_speed_m_s * p.blind_speed_fraction);
}

#[test]
fn a_stall_told_by_odometry_backs_up_and_turns_away() {
    let p = params();
    let clear = Image::filled(W, H, 0.0f32);
    let obs = DivergenceObservation {
        field: clear.view(),
        pan_rad: 0.0,
    };
    let dt = 0.05;
    // Wheels turning as commanded: nothing happens however long it drives.
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let mut t = 0.0;
    let mut last = 0.0;
    while t < 10.0 {
        let fresh = (t % 0.3 < dt).then_some(&obs);
        last = a
            .update(t, OdometryReading::new(0.0, last), fresh)
            .unwrap()
            .speed_m_s;
        t += dt;
    }
    assert_eq!(a.stalls(), 0);
    assert_eq!(a.mode(), AvoidMode::Wander);
    // Commanded forward but the wheels measure nothing (pushing on something unseen).
    let mut stalled_at = None;
    let mut modes = vec![];
    while t < 20.0 {
        let fresh = (t % 0.3 < dt).then_some(&obs);
        let c = a.update(t, OdometryReading::new(0.0, 0.0), fresh).unwrap();
        if stalled_at.is_none() && a.stalls() == 1 {
            stalled_at = Some(t);
        }
        if modes.last() != Some(&c.mode) {
            modes.push(c.mode);
        }
        if c.mode == AvoidMode::Stop && c.speed_m_s < 0.0 {
            break;
        }
        t += dt;
    }
    let at = stalled_at.expect("no stall told");
    assert_eq!(a.last_stop_cause(), Some(StopCause::Stall));
    assert!(at - 10.0 >= p.stall_time_s - 1e-9 && at - 10.0 < p.stall_time_s + 1.0);
    // Stop, then back up (negative speed) before turning away.
    assert_eq!(modes.last(), Some(&AvoidMode::Stop), "{modes:?}");
}

/// Turns away from a wall ahead (a little more on the right: to the left) and returns the
/// behaviour in Settle with the heading it reached.
fn settled_after_a_left_turn(p: &AvoidParams) -> (Avoider, f64, f64) {
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let dt = 0.05;
    let wall = Image::from_fn(W, H, |x, _| {
        if (12..52).contains(&x) {
            0.35 + 0.005 * x as f32
        } else {
            0.0
        }
    });
    let obs = DivergenceObservation {
        field: wall.view(),
        pan_rad: 0.0,
    };
    assert_eq!(
        a.update(dt, odo(0.0), Some(&obs)).unwrap().mode,
        AvoidMode::Stop
    );
    let (mut t, mut yaw) = (dt, 0.0f64);
    while t < 10.0 {
        t += dt;
        let c = a.update(t, odo(yaw), None).unwrap();
        yaw += c.turn_rate_rad_s * dt;
        if c.mode == AvoidMode::Settle {
            return (a, t, yaw);
        }
    }
    panic!("no settle after the turn");
}

#[test]
fn settling_keeps_an_overshoot_rather_than_steering_back_towards_the_hazard() {
    let p = params();
    assert!(p.settle_keep_overshoot);
    // The base lags: the heading goes on past the turn's end (further left).
    let (mut a, t, yaw) = settled_after_a_left_turn(&p);
    let c = a.update(t + 0.05, odo(yaw + 0.2), None).unwrap();
    assert_eq!(c.mode, AvoidMode::Settle);
    assert!(c.turn_rate_rad_s.abs() < 1e-9, "{c:?}");
    // An undershoot is still made good (away from the hazard).
    let (mut a, t, yaw) = settled_after_a_left_turn(&p);
    let c = a.update(t + 0.05, odo(yaw - 0.2), None).unwrap();
    assert!(c.turn_rate_rad_s > 0.0, "{c:?}");
    // Switched off, the overshoot is steered back (to the right).
    let mut q = params();
    q.set("settle_keep_overshoot", "false").unwrap();
    let (mut a, t, yaw) = settled_after_a_left_turn(&q);
    let c = a.update(t + 0.05, odo(yaw + 0.2), None).unwrap();
    assert!(c.turn_rate_rad_s < 0.0, "{c:?}");
}

#[test]
fn a_corridor_hazard_must_persist_unless_it_is_close() {
    let p = AvoidParams {
        corridor_persist: 3,
        corridor_urgent_factor: 2.0,
        ..facing()
    };
    // A surface off to the left (outside the sector ahead) whose depth puts it in the
    // robot's corridor: 0.6 * 0.8 = 0.48 is over the stop threshold, under twice it.
    let side = blob(25.0, 30.0, 0.8);
    fn obs(f: &Image<f32>) -> DivergenceObservation<'_> {
        DivergenceObservation {
            field: f.view(),
            pan_rad: 0.0,
        }
    }
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let mut modes = vec![];
    for k in 0..3 {
        let c = a
            .update(0.3 * k as f64, odo(0.0), Some(&obs(&side)))
            .unwrap();
        assert!(a.maps().corridor > p.stop_divergence_per_s as f32, "{k}");
        assert!(a.maps().ahead_mean < p.stop_divergence_per_s as f32, "{k}");
        modes.push(c.mode);
    }
    assert_eq!(
        modes,
        vec![AvoidMode::Wander, AvoidMode::Wander, AvoidMode::Stop]
    );
    // A field without it in between starts the count again.
    let mut b = Avoider::new(p.clone(), 0.0).unwrap();
    let clear = Image::<f32>::new(W, H);
    for (k, f) in [&side, &side, &clear, &side, &side].into_iter().enumerate() {
        let c = b.update(0.3 * k as f64, odo(0.0), Some(&obs(f))).unwrap();
        assert_eq!(c.mode, AvoidMode::Wander, "{k}");
    }
    // Close (over twice the threshold): at once.
    let close = blob(25.0, 30.0, 1.2);
    let mut c = Avoider::new(p, 0.0).unwrap();
    let cmd = c.update(0.0, odo(0.0), Some(&obs(&close))).unwrap();
    assert_eq!(cmd.mode, AvoidMode::Stop);
}

#[test]
fn a_corridor_alarm_with_corridor_turn_deg_turns_at_once_without_backing() {
    let mut p = facing();
    p.set("corridor_turn_deg", "45").unwrap();
    assert!(p.set("corridor_turn_deg", "-1").is_ok() && p.validate().is_err());
    p.corridor_turn_deg = 45.0;
    fn obs(f: &Image<f32>) -> DivergenceObservation<'_> {
        DivergenceObservation {
            field: f.view(),
            pan_rad: 0.0,
        }
    }
    // A surface off to the left in the corridor, under the urgent level: a quick turn to
    // the right, no stopping time, no backing up.
    let side = blob(25.0, 30.0, 0.8);
    let mut a = Avoider::new(p.clone(), 0.0).unwrap();
    let c = a.update(0.0, odo(0.0), Some(&obs(&side))).unwrap();
    assert_eq!(c.mode, AvoidMode::TurnAway, "{c:?}");
    assert_eq!(a.stops(), 1);
    assert!(c.speed_m_s == 0.0 && c.turn_rate_rad_s < 0.0, "{c:?}");
    assert!(
        (c.heading_change_rad + 45f64.to_radians()).abs() < 1e-9,
        "{c:?}"
    );
    // Turn as commanded until the angle is done: then it drives on (settles).
    let (mut yaw, mut t, mut mode) = (0.0, 0.0, c.mode);
    while mode == AvoidMode::TurnAway && t < 5.0 {
        t += 0.05;
        yaw += c.turn_rate_rad_s.signum() * 60f64.to_radians() * 0.05;
        let c = a.update(t, OdometryReading::new(yaw, 0.0), None).unwrap();
        assert!(c.speed_m_s >= 0.0, "{c:?}");
        mode = c.mode;
    }
    assert_eq!(mode, AvoidMode::Settle);
    assert!(
        (yaw + 45f64.to_radians()).abs() < 6f64.to_radians(),
        "{yaw}"
    );
    // Close (over the urgent level), or ahead: the full stop as before.
    let close = blob(25.0, 30.0, 1.2);
    let mut b = Avoider::new(p.clone(), 0.0).unwrap();
    let c = b.update(0.0, odo(0.0), Some(&obs(&close))).unwrap();
    assert_eq!(c.mode, AvoidMode::Stop);
    let ahead = blob(-16.0, 16.0, 0.5);
    let mut d = Avoider::new(p, 0.0).unwrap();
    let c = d.update(0.0, odo(0.0), Some(&obs(&ahead))).unwrap();
    assert_eq!(c.mode, AvoidMode::Stop);
}

fn fresh(f: &Image<f32>) -> DivergenceObservation<'_> {
    DivergenceObservation {
        field: f.view(),
        pan_rad: 0.0,
    }
}

/// Parameters reading every corridor column as a facing surface, without caution.
fn facing() -> AvoidParams {
    AvoidParams {
        corridor_depth_factor: 1.0,
        corridor_caution: false,
        caution_stop_factor: 0.0,
        ..params()
    }
}

/// An avoider whose odometry speed average is at cruise (one cycle with a 0 s window),
/// then one cycle at 0.05 s with `field`: returns it and that cycle's mode.
fn warm_with(mut p: AvoidParams, field: &Image<f32>) -> (Avoider, AvoidMode) {
    p.speed_window_s = 0.0;
    let mut a = Avoider::new(p, 0.0).unwrap();
    a.update(0.0, odo(0.0), None).unwrap();
    let mode = a.update(0.05, odo(0.0), Some(&fresh(field))).unwrap().mode;
    (a, mode)
}

#[test]
fn a_flank_depth_factor_moves_side_surfaces_out_of_the_corridor_and_caution_slows_or_stops() {
    // 0.8 1/s at 25-30 degrees: as a facing surface 0.5 m away, 0.25 m to the left (in the
    // 0.3 m corridor); read as a flank (factor 2), 0.5 m to the left (outside it).
    let side = blob(25.0, 30.0, 0.8);
    assert_eq!(warm_with(facing(), &side).1, AvoidMode::Stop);
    let mut p = facing();
    p.set("corridor_depth_factor", "2").unwrap();
    assert!(p.set("corridor_depth_factor", "0").is_ok() && p.validate().is_err());
    p.corridor_depth_factor = 2.0;
    let (b, mode) = warm_with(p.clone(), &side);
    assert_eq!(mode, AvoidMode::Wander);
    let m = b.maps();
    assert_eq!(m.corridor, 0.0);
    assert!((m.caution - 0.48).abs() < 1e-3, "{}", m.caution);
    // Caution off: it does not slow the robot.
    assert_eq!(m.ahead_divergence, m.ahead_mean);
    // On: it slows it as the divergence ahead would; over caution_stop_factor times the
    // stop threshold it stops it.
    p.set("corridor_caution", "true").unwrap();
    p.set("caution_stop_factor", "2").unwrap();
    let (c, mode) = warm_with(p.clone(), &side);
    assert_eq!(mode, AvoidMode::Wander);
    assert_eq!(c.maps().ahead_divergence, c.maps().caution);
    let close = blob(25.0, 30.0, 1.2);
    assert_eq!(warm_with(p, &close).1, AvoidMode::Stop);
}

#[test]
fn a_remembered_obstacle_vetoes_driving_on_blind_into_it() {
    // 0.45 1/s at 8-12 degrees: a surface ~0.9 m ahead, 0.16 m to the left, under every
    // alarm. Then the flow is reset (as after a saccade) and the robot creeps on blind.
    let weak = blob(8.0, 12.0, 0.45);
    let run = |p: AvoidParams| {
        let (mut a, mode) = warm_with(p, &weak);
        assert_eq!(mode, AvoidMode::Wander);
        a.note_source_reset();
        let mut last = None;
        for k in 2..=80 {
            let t = 0.05 * f64::from(k);
            let c = a.update(t, odo(0.0), None).unwrap();
            last = Some((t, c, a.memory_vetoes()));
            if c.mode != AvoidMode::Wander {
                break;
            }
        }
        last.unwrap()
    };
    let (t, c, vetoes) = run(facing());
    assert_eq!((c.mode, vetoes), (AvoidMode::Wander, 0), "{t} {c:?}");
    let mut p = facing();
    p.set("memory_s", "5").unwrap();
    // Remembered at ~0.89 m; vetoed within 0.4 m: after ~0.48 m at 0.2 m/s, ~2.4 s.
    let (t, c, vetoes) = run(p);
    assert_eq!((c.mode, vetoes), (AvoidMode::TurnAway, 1), "{t} {c:?}");
    assert!((2.2..2.8).contains(&t), "{t}");
    // Away from it: it is on the left, the turn is to the right.
    assert!(c.turn_rate_rad_s < 0.0 && c.speed_m_s == 0.0, "{c:?}");
}

#[test]
fn a_corridor_alarm_with_corridor_steer_deg_steers_away_driving_on() {
    // The side surface of the flank test, read as a facing one (in the corridor): with
    // corridor_steer_deg it steers right (away from it) instead of stopping.
    let side = blob(25.0, 30.0, 0.8);
    let mut p = facing();
    p.set("corridor_steer_deg", "30").unwrap();
    let (a, mode) = warm_with(p.clone(), &side);
    assert_eq!(mode, AvoidMode::Wander);
    assert_eq!((a.stops(), a.corridor_steers()), (0, 1));
    let mut b = Avoider::new(p, 0.0).unwrap();
    b.update(0.0, odo(0.0), None).unwrap();
    let c = b.update(0.05, odo(0.0), Some(&fresh(&side))).unwrap();
    assert!(c.heading_change_rad <= -30f64.to_radians() + 1e-9, "{c:?}");
    assert!(c.turn_rate_rad_s < 0.0, "{c:?}");
}

#[test]
fn standstill_turn_turns_away_instead_of_standing_blind_before_a_hazard() {
    // Ahead, under the stop threshold but close to it: slowed, not stopped.
    let near = blob(-20.0, 20.0, 0.28);
    for on in [false, true] {
        // No speed ramp: the blind creep's own limit sets the speed.
        let p = AvoidParams {
            standstill_turn: on,
            speed_ramp_m_s2: 0.0,
            ..params()
        };
        let (mut a, mode) = warm_with(p.clone(), &near);
        assert_eq!(mode, AvoidMode::Wander);
        assert!((a.maps().ahead_divergence - 0.28).abs() < 1e-3);
        // A saccade: the data is stale and the creep fades before the hazard.
        a.note_source_reset();
        let c = a.update(0.1, odo(0.0), None).unwrap();
        if on {
            assert_eq!(c.mode, AvoidMode::Stop);
            assert_eq!(c.speed_m_s, 0.0);
            assert_eq!(a.last_stop_cause(), Some(StopCause::Standstill));
            assert_eq!(a.stops(), 1);
        } else {
            assert_eq!(c.mode, AvoidMode::Wander);
            assert_eq!(a.drive_limit(), DriveLimit::Blind);
            assert!(c.speed_m_s < 0.25 * p.blind_speed_fraction * p.cruise_speed_m_s);
            assert_eq!(a.stops(), 0);
        }
    }
}
