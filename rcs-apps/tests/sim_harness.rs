//! The closed-loop harness's plumbing: rates, collisions, determinism, pictures.
//! (Avoidance by vision needs the Camus flow; these sources are stand-ins that see nothing
//! or everything, so they test the loop, not the avoidance.)

use rcs_apps::indoor::{AvoidParams, ClosedLoop, DivergenceSource, HarnessParams};
use rcs_apps::sim::picture::draw_plan;
use rcs_apps::sim::{CameraParams, SimError, World, WorldParams, default_base_params};
use rcs_vision::image::Image;

/// Reports a constant divergence field every `every` frames.
struct Constant {
    field: Image<f32>,
    every: u64,
    frames: u64,
    seen_texture: bool,
}

impl Constant {
    fn new(value: f32, every: u64) -> Self {
        Self {
            field: Image::filled(64, 32, value),
            every,
            frames: 0,
            seen_texture: false,
        }
    }
}

impl DivergenceSource for Constant {
    fn push_frame(&mut self, frame: &Image<u8>, _time_s: f64) -> Result<bool, SimError> {
        self.frames += 1;
        self.seen_texture |= frame.pixels().any(|p| p != frame.get(0, 0));
        Ok(self.frames.is_multiple_of(self.every))
    }
    fn divergence(&self) -> &Image<f32> {
        &self.field
    }
    fn reset(&mut self) {
        self.frames = 0;
    }
}

fn run(value: f32, seconds: f64) -> (rcs_apps::indoor::RunSummary, Vec<rcs_apps::sim::Vec2>, bool) {
    let world = World::gauntlet(&WorldParams::default());
    let mut lp = ClosedLoop::new(
        world,
        default_base_params(),
        CameraParams::default(),
        Constant::new(value, 3),
        AvoidParams::default(),
        HarnessParams {
            camera_hz: 10.0,
            ..HarnessParams::default()
        },
    )
    .unwrap();
    let s = lp.run(seconds).unwrap();
    (s, lp.path.clone(), lp.source.seen_texture)
}

#[test]
fn a_blind_robot_drives_into_a_chair_and_it_is_counted() {
    // Nothing is ever hazardous: the robot drives straight up from (0, 0), passes the
    // stool at (0.75, 1.5) and runs into the chair at (-0.2, 4.1) after about 18 s.
    let (s, path, textured) = run(0.0, 25.0);
    assert!(textured);
    assert!(s.indoor.collisions >= 1, "{s:?}");
    assert!(s.indoor.min_clearance_m >= 0.0);
    assert!((s.indoor.sim_time_s - 25.0).abs() < 1e-6);
    assert_eq!(s.frames, 250);
    // A field every 3rd frame, but for the restart after the stall recovery's turn.
    assert!(
        s.indoor.divergence_updates > 70 && s.indoor.divergence_updates <= 83,
        "{s:?}"
    );
    // Pushing against the chair it cannot see: the odometry tells the stall.
    assert!(s.indoor.stalls >= 1, "{s:?}");
    let first = s.indoor.collision_events[0];
    assert!(first.time_s > 15.0 && first.time_s < 21.0, "{first:?}");
    assert!(
        (first.x.abs()) < 0.01 && first.y > 3.3 && first.y < 3.7,
        "{first:?}"
    );
    assert!(path.len() > 90);
    // Same run, same summary.
    assert_eq!(run(0.0, 25.0).0, s);
}

#[test]
fn a_robot_that_sees_hazard_everywhere_turns_and_barely_moves() {
    let (s, _, _) = run(5.0, 15.0);
    assert_eq!(s.indoor.collisions, 0);
    assert!(s.indoor.recoveries >= 1, "{s:?}");
    assert!(s.indoor.distance_m < 3.0);
}

#[test]
fn the_path_picture_shows_the_run() {
    let world = World::gauntlet(&WorldParams::default());
    let (s, path, _) = run(0.0, 5.0);
    let (c, _) = draw_plan(&world, &path, &s.indoor.collision_events, 0.2, 40.0);
    assert!(c.width() > 200 && c.height() > 300);
}
