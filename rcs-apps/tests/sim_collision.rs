//! Collision detection against exact geometry, and the robot stopping at contact.

use proptest::prelude::*;
use rcs_apps::sim::collision::{footprint_clearance, footprint_overlaps};
use rcs_apps::sim::texture::SurfaceTexture;
use rcs_apps::sim::{
    Obstacle, ObstacleKind, Pose2, Robot, Shape, Twist, Vec2, World, WorldParams,
    default_base_params,
};

fn world_with(shapes: &[Shape]) -> World {
    let mut w = World::gauntlet(&WorldParams::default());
    let texture = SurfaceTexture {
        albedo: 100.0,
        contrast: 0.0,
        density_per_m: 1.0,
        seed: 0,
    };
    w.obstacles = shapes
        .iter()
        .map(|&shape| Obstacle {
            shape,
            z_min_m: 0.0,
            z_max_m: 1.0,
            texture,
            kind: ObstacleKind::Box,
        })
        .collect();
    w
}

#[test]
fn overlaps_begin_exactly_at_the_radius() {
    let r = 0.2;
    let eps = 1e-9;
    let seg = Shape::Segment {
        a: Vec2::new(0.0, 0.0),
        b: Vec2::new(1.0, 0.0),
    };
    let w = world_with(&[seg]);
    assert!(!footprint_overlaps(&w, Vec2::new(0.5, r + eps), r));
    assert!(footprint_overlaps(&w, Vec2::new(0.5, r - eps), r));
    // Past the segment's end the distance is to the end point: (0.6 r, 0.8 r) is r away.
    assert!(!footprint_overlaps(
        &w,
        Vec2::new(1.0 + 0.6 * r, 0.8 * r + 1e-6),
        r
    ));
    assert!(footprint_overlaps(
        &w,
        Vec2::new(1.0 + 0.6 * r, 0.8 * r - 1e-6),
        r
    ));

    let b = Shape::Box {
        center: Vec2::new(0.0, 0.0),
        half: Vec2::new(0.5, 0.3),
        yaw: 0.5,
    };
    let w = world_with(&[b]);
    // Along the box's own x axis the face is 0.5 away.
    let dir = Vec2::from_angle(0.5);
    assert!(!footprint_overlaps(&w, dir.scale(0.5 + r + eps), r));
    assert!(footprint_overlaps(&w, dir.scale(0.5 + r - eps), r));
    // Off the corner (0.5, 0.3) in the box frame, diagonally.
    let corner = Vec2::new(0.5, 0.3).rotated(0.5);
    let diag = Vec2::new(1.0, 1.0).scale(0.5f64.sqrt()).rotated(0.5);
    assert!(!footprint_overlaps(&w, corner + diag.scale(r + 1e-6), r));
    assert!(footprint_overlaps(&w, corner + diag.scale(r - 1e-6), r));

    let d = Shape::Disc {
        center: Vec2::new(2.0, 2.0),
        radius: 0.4,
    };
    let w = world_with(&[d]);
    assert!((footprint_clearance(&w, Vec2::new(3.0, 2.0), r) - 0.4).abs() < 1e-12);
    assert!(footprint_overlaps(&w, Vec2::new(2.0, 2.6 - 1e-6), r));
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// The exact box distance equals the distance to a dense sampling of its outline,
    /// within the sampling error.
    #[test]
    fn box_distance_matches_its_sampled_outline(
        cx in -2.0f64..2.0, cy in -2.0f64..2.0, hx in 0.05f64..1.0, hy in 0.05f64..1.0,
        yaw in -3.2f64..3.2, px in -4.0f64..4.0, py in -4.0f64..4.0,
    ) {
        let shape = Shape::Box { center: Vec2::new(cx, cy), half: Vec2::new(hx, hy), yaw };
        let p = Vec2::new(px, py);
        let d = shape.distance(p);
        let n = 2000;
        let mut best = f64::INFINITY;
        for i in 0..n {
            let s = i as f64 / n as f64 * 4.0;
            let local = match s as u32 {
                0 => Vec2::new(-hx + 2.0 * hx * s.fract(), -hy),
                1 => Vec2::new(hx, -hy + 2.0 * hy * s.fract()),
                2 => Vec2::new(hx - 2.0 * hx * s.fract(), hy),
                _ => Vec2::new(-hx, hy - 2.0 * hy * s.fract()),
            };
            best = best.min((Vec2::new(cx, cy) + local.rotated(yaw) - p).norm());
        }
        let tol = 4.0 * (hx + hy) / n as f64;
        prop_assert!((d.abs() - best).abs() <= tol, "exact {d}, sampled {best}");
    }
}

/// Drives `robot` for `steps` steps of `dt` under `set_point`, re-sent every 0.3 s (the
/// indoor base's ~3 Hz); returns whether any step was blocked.
fn drive(robot: &mut Robot, w: &World, set_point: Twist, steps: usize, dt: f64) -> bool {
    let mut blocked = false;
    for i in 0..steps {
        if i % 30 == 0 {
            robot.command(set_point).unwrap();
        }
        blocked |= !robot.step(w, dt);
    }
    blocked
}

#[test]
fn the_robot_stalls_at_a_wall_and_counts_one_collision() {
    let wall = Shape::Segment {
        a: Vec2::new(2.0, -5.0),
        b: Vec2::new(2.0, 5.0),
    };
    let w = world_with(&[wall]);
    let r = 0.2;
    let mut robot = Robot::new(default_base_params(), Pose2::new(0.0, 0.0, 0.0), r).unwrap();
    let dt = 0.01;
    assert!(drive(&mut robot, &w, Twist::new(0.3, 0.0), 1000, dt));
    assert_eq!(robot.collisions.count(), 1, "pushing on is one event");
    let x = robot.pose.x;
    assert!(x <= 2.0 - r && x > 2.0 - r - 0.3 * dt, "stopped at {x}");
    assert!(robot.collisions.min_clearance() >= 0.0);
    let e = robot.collisions.events()[0];
    assert!(e.time_s > 5.0 && e.time_s < 7.0, "{e:?}");
    // Stalled: the controller drives on, the wheels measure nothing; pivoting still works.
    assert!((robot.output().v_m_s - 0.3).abs() < 1e-9);
    assert_eq!(robot.twist().v_m_s, 0.0);
    let yaw = robot.pose.yaw;
    drive(&mut robot, &w, Twist::new(0.3, 0.5), 100, dt);
    assert!(robot.pose.yaw > yaw + 0.3, "pivots while stalled");
    assert!((robot.pose.x - x).abs() < 1e-12);
    // Backing off ends the contact; driving on again is a second event.
    drive(&mut robot, &w, Twist::new(-0.2, 0.0), 100, dt);
    assert!(!robot.collisions.in_contact());
    drive(&mut robot, &w, Twist::new(0.3, 0.0), 300, dt);
    assert_eq!(robot.collisions.count(), 2);
}

#[test]
fn the_base_is_rcs_motions_with_its_limits_and_watchdog() {
    let p = default_base_params();
    let w = world_with(&[]);
    let mut robot = Robot::new(p.clone(), Pose2::new(0.0, 0.0, 0.0), 0.2).unwrap();
    robot.command(Twist::new(10.0, 10.0)).unwrap();
    robot.step(&w, 0.1);
    // Acceleration-limited ramp; the step moves at the mean of old and new output.
    assert!((robot.output().v_m_s - p.max_accel_m_per_s2 * 0.1).abs() < 1e-12);
    assert!((robot.twist().v_m_s - 0.5 * p.max_accel_m_per_s2 * 0.1).abs() < 1e-12);
    for _ in 0..5 {
        robot.command(Twist::new(10.0, 10.0)).unwrap();
        for _ in 0..3 {
            robot.step(&w, 0.1);
        }
    }
    assert!((robot.output().v_m_s - p.max_speed_m_per_s).abs() < 1e-12);
    assert!((robot.output().omega_rad_s - p.max_turn_rate_rad_per_s).abs() < 1e-12);
    // No more commands: the watchdog brakes the base to rest within its bound.
    let last = robot.time_s();
    let mut stopped = None;
    for _ in 0..400 {
        robot.step(&w, 0.01);
        if stopped.is_none() && robot.output() == Twist::default() {
            stopped = Some(robot.time_s());
        }
    }
    assert!(robot.watchdog_stopped());
    let t = stopped.expect("the watchdog never stopped the base") - last;
    assert!(
        t > p.watchdog_timeout_s && t <= p.watchdog_stop_bound_s() + 0.02,
        "{t}"
    );
    assert!(robot.command(Twist::new(f64::NAN, 0.0)).is_err());
    let bad = rcs_motion::base::BaseParams {
        max_speed_m_per_s: -1.0,
        ..p
    };
    assert!(Robot::new(bad, Pose2::new(0.0, 0.0, 0.0), 0.2).is_err());
}

#[test]
fn backing_up_is_counted_apart_from_forward_distance() {
    let w = world_with(&[]);
    let mut robot = Robot::new(default_base_params(), Pose2::new(0.0, 2.0, 0.0), 0.2).unwrap();
    drive(&mut robot, &w, Twist::new(0.2, 0.0), 200, 0.01);
    let forward = robot.forward_distance_m();
    assert!(forward > 0.2 && robot.backward_distance_m() == 0.0);
    drive(&mut robot, &w, Twist::new(-0.1, 0.0), 300, 0.01);
    assert!(robot.backward_distance_m() > 0.1, "{robot:?}");
    // Slowing down from forward speed still counts as forward.
    assert!(robot.forward_distance_m() >= forward);
    let total = robot.forward_distance_m() + robot.backward_distance_m();
    assert!((robot.distance_m() - total).abs() < 1e-12);
}
