//! Closed-loop avoidance by vision alone: camera frames -> Camus flow -> divergence ->
//! median -> hazard maps -> steering, in the gauntlet and in random rooms.
//!
//! The long runs of issue 8 are ignored by default; run them with
//! `cargo test -p rcs-apps --release --test sim_closed_loop -- --ignored --nocapture`
//! (`RCS_SIM_OUT=DIR` writes each run's `*-path.png` and `*-hazard.png`). They print the
//! figures and assert the targets (0 collisions, forward distance >= 50% of
//! nominal: backing up is not counted as progress; the total, both ways, is printed too).
//! `RCS_SIM_TRACE=1` prints the last seconds before the first collision; `RCS_SIM_DIAG=1`
//! prints how far the footprint could truly have gone on at each stop (ground truth for
//! judging false alarms: the behaviour never sees it), per stop cause
//! ([`StopCause`](rcs_apps::indoor::StopCause)) its quantiles and how many stops had less
//! than 0.4 m or at least 1 m free, and the time, distance (forward, backward) and forward
//! distance lost against cruise speed in each mode, wandering split by what set its speed
//! ([`DriveLimit`](rcs_apps::indoor::DriveLimit): cruise, slowed, blind, ramp); with
//! `RCS_SIM_DIAG_STOPS=1` also, for each stop made by the corridor test, the true range,
//! forward and lateral offset of the surface along the bearing of the column that raised
//! it. `RCS_SIM_TRACE=all` prints, for every collision
//! (not only the first) and without stopping the run, the obstacle hit (kind, height
//! range), the contact's bearing, and the last 8 s of mode, speed and the signals.

use rcs_apps::indoor::{
    AvoidParams, CamusDivergence, ClosedLoop, DivergenceSource, HarnessParams, RunSummary,
    VisionParams,
};
use rcs_apps::sim::{
    CameraParams, World, WorldKind, WorldParams, default_base_params, draw_plan, hazard_picture,
    png,
};

/// `RCS_SIM_SET="avoid.KEY=VALUE,vision.KEY=VALUE,camera.KEY=VALUE"` overrides parameters
/// (for tuning).
fn overrides() -> (AvoidParams, VisionParams, CameraParams) {
    let mut avoid = AvoidParams::default();
    let mut camera = CameraParams::default();
    let mut vision = VisionParams {
        frame_hz: HarnessParams::default().camera_hz,
        ..VisionParams::default()
    };
    if let Ok(list) = std::env::var("RCS_SIM_SET") {
        for kv in list.split(',').filter(|s| !s.trim().is_empty()) {
            let (k, v) = kv.split_once('=').unwrap();
            match k.trim().split_once('.') {
                Some(("avoid", k)) => avoid.set(k, v).unwrap(),
                Some(("vision", k)) => vision.set(k, v).unwrap(),
                Some(("camera", k)) => camera.set(k, v).unwrap(),
                _ => panic!("RCS_SIM_SET: {kv}: use avoid.KEY=V, vision.KEY=V or camera.KEY=V"),
            }
        }
    }
    (avoid, vision, camera)
}

fn run(world: World, seconds: f64, name: &str) -> RunSummary {
    let harness = HarnessParams::default();
    let (avoid, vision, camera) = overrides();
    let mut lp = ClosedLoop::new(
        world,
        default_base_params(),
        camera,
        CamusDivergence::new(vision).unwrap(),
        avoid,
        harness,
    )
    .unwrap();
    let wall = std::time::Instant::now();
    let trace_all = std::env::var("RCS_SIM_TRACE").is_ok_and(|v| v == "all");
    let trace = std::env::var_os("RCS_SIM_TRACE").is_some() && !trace_all;
    let mut trace_log = std::collections::VecDeque::new();
    let mut seen_collisions = 0;
    let mut log = std::collections::VecDeque::new();
    let steps = (seconds / 0.01).round() as u64;
    let diag = std::env::var_os("RCS_SIM_DIAG").is_some();
    let (mut last_stops, mut free_at_stop, mut corridor_stops) = (0, Vec::new(), 0);
    let mut free_corridor = Vec::new();
    // Free distance ahead at each stop, by what raised it.
    let mut by_cause: std::collections::BTreeMap<String, Vec<f64>> = Default::default();
    // Time and distance (forward, backward) per mode.
    let mut per_mode: std::collections::BTreeMap<String, (f64, f64, f64)> = Default::default();
    for i in 0..steps {
        lp.step().unwrap();
        if diag {
            let mode = lp.avoider.mode();
            let key = if mode == rcs_apps::indoor::AvoidMode::Wander {
                format!("W-{:?}", lp.avoider.drive_limit())
            } else {
                format!("{mode:?}")
            };
            let e = per_mode.entry(key).or_default();
            let v = lp.robot.twist().v_m_s * 0.01;
            e.0 += 0.01;
            if v >= 0.0 {
                e.1 += v;
            } else {
                e.2 -= v;
            }
        }
        if diag && lp.avoider.stops() != last_stops {
            // Diagnostics only: how far the footprint could really have gone straight on.
            last_stops = lp.avoider.stops();
            let free = free_ahead(&lp.world, lp.robot.pose);
            free_at_stop.push(free);
            by_cause
                .entry(format!("{:?}", lp.avoider.last_stop_cause()))
                .or_default()
                .push(free);
            let m = lp.avoider.maps();
            if m.corridor > m.ahead_mean {
                corridor_stops += 1;
                free_corridor.push(free);
                let b = m.corridor_bearing_rad;
                let r = ray_depth(&lp.world, lp.robot.pose, b);
                if std::env::var_os("RCS_SIM_DIAG_STOPS").is_some() {
                    println!(
                        "stop t {:.1} bearing {:5.1} est_div {:.2} true: range {:.2} forward {:.2} lateral {:.2} free {:.2}",
                        lp.time_s(),
                        b.to_degrees(),
                        m.corridor / lp.avoider.maps().params().corridor_weight as f32,
                        r,
                        r * b.cos(),
                        r * b.sin(),
                        free
                    );
                }
            }
        }
        if trace_all {
            if i % 10 == 0 {
                let m = lp.avoider.maps();
                let (kind, dist, zr) = nearest_obstacle(&lp.world, lp.robot.pose.position());
                let mode = format!("{:?}", lp.avoider.mode());
                trace_log.push_back(format!(
                    "  t {:7.1} {mode:8} v {:5.2} w {:5.2} ahead {:.2} corr {:.2}@{:5.1} near {:.2} pan {:5.1} free {:.2} nearest {kind:?} {:.2} m z {:.2}-{:.2}",
                    lp.time_s(),
                    lp.robot.twist().v_m_s,
                    lp.robot.twist().omega_rad_s,
                    m.ahead_mean,
                    m.corridor,
                    m.corridor_bearing_rad.to_degrees(),
                    m.caution,
                    lp.pan_rad().to_degrees(),
                    free_ahead(&lp.world, lp.robot.pose),
                    dist - 0.2,
                    zr.0,
                    zr.1
                ));
                if trace_log.len() > 80 {
                    trace_log.pop_front();
                }
            }
            let n = lp.robot.collisions.count();
            if n != seen_collisions {
                seen_collisions = n;
                let pose = lp.robot.pose;
                let (kind, _, zr) = nearest_obstacle(&lp.world, pose.position());
                let bearing = contact_bearing(&lp.world, pose);
                println!(
                    "COLLISION {n} at t {:.1} ({:.2}, {:.2}) {:?} v {:.2}: {kind:?} z {:.2}-{:.2}, contact bearing {:.0} deg",
                    lp.time_s(),
                    pose.x,
                    pose.y,
                    lp.avoider.mode(),
                    lp.robot.twist().v_m_s,
                    zr.0,
                    zr.1,
                    bearing.to_degrees()
                );
                for l in &trace_log {
                    println!("{l}");
                }
            }
        }
        if trace && i % 5 == 0 {
            // Diagnostics only: the true clearance never reaches the behaviour.
            let c = lp.world.clearance(lp.robot.pose.position()) - 0.2;
            log.push_back(format!(
                "t {:.2} {:?} v {:.3} w {:.2} ahead {:.3} pan {:.1} clear {:.3}",
                lp.time_s(),
                lp.avoider.mode(),
                lp.robot.twist().v_m_s,
                lp.robot.twist().omega_rad_s,
                lp.avoider.maps().ahead_divergence,
                lp.pan_rad().to_degrees(),
                c
            ));
            if log.len() > 400 {
                log.pop_front();
            }
            if lp.robot.collisions.count() > 0 {
                for l in &log {
                    println!("{l}");
                }
                break;
            }
        }
    }
    let s = lp.summary();
    let wall_s = wall.elapsed().as_secs_f64();
    if diag {
        free_at_stop.sort_by(f64::total_cmp);
        let q = |f: f64| free_at_stop.get(((free_at_stop.len() as f64 - 1.0) * f) as usize);
        println!(
            "{name}: free distance ahead at stops: n {} ({corridor_stops} by the corridor) q10 {:?} median {:?} q90 {:?}",
            free_at_stop.len(),
            q(0.1),
            q(0.5),
            q(0.9)
        );
        free_corridor.sort_by(f64::total_cmp);
        let qc = |f: f64| free_corridor.get(((free_corridor.len() as f64 - 1.0) * f) as usize);
        println!(
            "{name}: corridor stops: free q10 {:?} median {:?} q90 {:?}",
            qc(0.1),
            qc(0.5),
            qc(0.9)
        );
        let cruise = AvoidParams::default().cruise_speed_m_s;
        for (mode, (t, fwd, back)) in &per_mode {
            println!(
                "{name}: {mode:>12}: {:5.1}% of the time, forward {fwd:6.1} m, backward {back:5.1} m, \
                 lost {:6.1} m ({:4.1}% of nominal)",
                100.0 * t / seconds,
                cruise * t - fwd,
                100.0 * (cruise * t - fwd) / nominal(seconds)
            );
        }
        for (cause, free) in &mut by_cause {
            free.sort_by(f64::total_cmp);
            let q = |f: f64| free[((free.len() as f64 - 1.0) * f) as usize];
            let needed = free.iter().filter(|&&d| d < 0.4).count();
            let clear = free.iter().filter(|&&d| d >= 1.0).count();
            println!(
                "{name}: stops by {cause:>20}: n {:4}, free q10 {:.2} median {:.2} q90 {:.2}, \
                 < 0.4 m {needed}, >= 1 m {clear}",
                free.len(),
                q(0.1),
                q(0.5),
                q(0.9)
            );
        }
    }
    if let Some(dir) = std::env::var_os("RCS_SIM_OUT") {
        let dir = std::path::PathBuf::from(dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (plan, _) = draw_plan(&lp.world, &lp.path, &s.indoor.collision_events, 0.2, 50.0);
        png::write_png(&plan, &dir.join(format!("{name}-path.png"))).unwrap();
        let hazard = hazard_picture(
            &lp.frame,
            None,
            lp.source.divergence(),
            0.5,
            &lp.hazard_history,
            4,
            200,
        );
        png::write_png(&hazard, &dir.join(format!("{name}-hazard.png"))).unwrap();
    }
    println!(
        "{name}: {:.1} min, {} collisions (first at {:?} s), forward {:.1}% of nominal \
         (total {:.1}%, backward {:.1} m), {:.0}x real time, stops {}, recoveries {}, saccades {}, \
         memory vetoes {}, corridor steers {}",
        s.indoor.sim_time_s / 60.0,
        s.indoor.collisions,
        s.indoor.collision_events.first().map(|e| e.time_s),
        100.0 * s.indoor.forward_distance_m / nominal(s.indoor.sim_time_s),
        100.0 * s.indoor.distance_m / nominal(s.indoor.sim_time_s),
        s.indoor.backward_distance_m,
        s.indoor.sim_time_s / wall_s,
        s.indoor.stops,
        s.indoor.recoveries,
        s.indoor.saccades,
        lp.avoider.memory_vetoes(),
        lp.avoider.corridor_steers()
    );
    s
}

/// How far the footprint can move straight along the heading before it touches (up to
/// 3 m): ground truth for diagnostics, never seen by the behaviour.
fn free_ahead(world: &World, pose: rcs_apps::sim::Pose2) -> f64 {
    let dir = rcs_apps::sim::Vec2::from_angle(pose.yaw);
    let mut d = 0.0;
    while d < 3.0 && world.clearance(pose.position() + dir.scale(d)) > 0.2 {
        d += 0.02;
    }
    d
}

/// The obstacle nearest `p`: its kind, distance and height range (diagnostics).
fn nearest_obstacle(
    world: &World,
    p: rcs_apps::sim::Vec2,
) -> (rcs_apps::sim::ObstacleKind, f64, (f64, f64)) {
    let mut best = (rcs_apps::sim::ObstacleKind::Wall, f64::INFINITY, (0.0, 0.0));
    for o in &world.obstacles {
        let d = o.shape.distance(p);
        if d < best.1 {
            best = (o.kind, d, (o.z_min_m, o.z_max_m));
        }
    }
    best
}

/// Bearing (relative to the heading) of the footprint's point nearest an obstacle.
fn contact_bearing(world: &World, pose: rcs_apps::sim::Pose2) -> f64 {
    (0..72)
        .map(|k| f64::from(k) * 5f64.to_radians() - std::f64::consts::PI)
        .min_by(|&a, &b| {
            let c = |t: f64| {
                world.clearance(
                    pose.position() + rcs_apps::sim::Vec2::from_angle(pose.yaw + t).scale(0.2),
                )
            };
            c(a).total_cmp(&c(b))
        })
        .unwrap_or(0.0)
}

/// Range to the first surface along `bearing` from the robot (up to 5 m): ground truth for
/// diagnostics.
fn ray_depth(world: &World, pose: rcs_apps::sim::Pose2, bearing: f64) -> f64 {
    let dir = rcs_apps::sim::Vec2::from_angle(pose.yaw + bearing);
    let mut d = 0.0;
    loop {
        let c = world.clearance(pose.position() + dir.scale(d));
        if c < 0.005 || d > 5.0 {
            return d;
        }
        d += c.max(0.005);
    }
}

fn nominal(seconds: f64) -> f64 {
    AvoidParams::default().cruise_speed_m_s * seconds
}

#[test]
fn a_short_gauntlet_run_drives_on_vision_and_is_reproducible() {
    let world = World::gauntlet(&WorldParams::default());
    let a = run(world.clone(), 10.0, "gauntlet-10s");
    assert!(a.indoor.divergence_updates > 20, "{a:?}");
    // From rest: the speed ramp (speed_ramp_m_s2) takes the first seconds.
    assert!(a.indoor.forward_distance_m > 0.4 * nominal(10.0), "{a:?}");
    assert_eq!(a.indoor.collisions, 0, "{a:?}");
    assert_eq!(a, run(world, 10.0, "gauntlet-10s"));
}

#[test]
#[ignore = "26 simulated minutes; run with --release --ignored"]
fn gauntlet_26_minutes() {
    let s = run(
        World::gauntlet(&WorldParams::default()),
        26.0 * 60.0,
        "gauntlet-26min",
    );
    assert_eq!(s.indoor.collisions, 0, "{s:?}");
    // Forward distance: backing up is not progress.
    assert!(
        s.indoor.forward_distance_m >= 0.5 * nominal(26.0 * 60.0),
        "{s:?}"
    );
}

#[test]
#[ignore = "10 seeds x 60 simulated minutes; run with --release --ignored"]
fn random_rooms_10_seeds_60_minutes() {
    let mut failures = Vec::new();
    for seed in 1..=10 {
        let world = World::from_params(&WorldParams {
            kind: WorldKind::Random,
            seed,
            ..WorldParams::default()
        })
        .unwrap();
        let s = run(world, 3600.0, &format!("random-{seed}"));
        if s.indoor.collisions > 0 || s.indoor.forward_distance_m < 0.5 * nominal(3600.0) {
            failures.push((seed, s.indoor.collisions, s.indoor.forward_distance_m));
        }
    }
    assert!(
        failures.is_empty(),
        "seed, collisions, forward distance: {failures:?}"
    );
}

/// One run chosen by the environment, for tuning: `RCS_SIM_WORLD=gauntlet|random`,
/// `RCS_SIM_SEED=N`, `RCS_SIM_MINUTES=M` (and `RCS_SIM_SET`, see [`overrides`]).
#[test]
#[ignore = "tuning run chosen by environment variables"]
fn one_run_from_env() {
    let var = |k: &str, d: &str| std::env::var(k).unwrap_or_else(|_| d.to_string());
    let seed: u64 = var("RCS_SIM_SEED", "1").parse().unwrap();
    let minutes: f64 = var("RCS_SIM_MINUTES", "26").parse().unwrap();
    let kind = var("RCS_SIM_WORLD", "gauntlet");
    let world = if kind == "gauntlet" {
        World::gauntlet(&WorldParams::default())
    } else {
        World::from_params(&WorldParams {
            kind: WorldKind::Random,
            seed,
            ..WorldParams::default()
        })
        .unwrap()
    };
    let s = run(world, minutes * 60.0, &format!("{kind}-{seed}"));
    println!("{}", serde_json::to_string(&s).unwrap());
}
