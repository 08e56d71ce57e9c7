//! The built-in simulator: a 2-D floor plan with 3-D rendering for the camera.
//!
//! - [`world`]: the floor plan ([`World`]): walls, chair-like and box obstacles, each an
//!   extruded 2-D [`Shape`] with a height range and a procedural texture; the `gauntlet`
//!   layout and seeded `random` rooms with connected free space ([`WorldParams`]).
//! - [`camera`]: a pinhole camera on a pan axis that renders grayscale frames by casting one
//!   ray per (sub)column against the floor plan ([`Camera`], [`CameraParams`]).
//! - [`collision`]: the robot's circular footprint against the obstacles: exact overlap
//!   tests, clearance, collision events ([`CollisionMonitor`]).
//! - [`base`]: [`Robot`], which drives the pose by rcs-motion's differential-drive base
//!   controller (limits, acceleration ramps, watchdog) and stalls at contact.
//! - [`picture`]: an RGB canvas for the run's pictures (`path.png`, `hazard.png`); [`png`]
//!   writes it.
//!
//! Everything is deterministic: the same parameters and seed give the same world, the same
//! frames and the same run, bit for bit, on one machine.
//!
//! ```
//! use rcs_apps::sim::{Camera, CameraParams, Pose2, World, WorldParams};
//! use rcs_vision::image::Image;
//!
//! let world = World::gauntlet(&WorldParams::default());
//! let mut camera = Camera::new(CameraParams::default()).unwrap();
//! let mut frame = Image::<u8>::new(64, 64);
//! camera.render_into(&world, world.start, 0.0, &mut frame).unwrap();
//! assert!(frame.pixels().any(|p| p != frame.get(0, 0)));
//! ```

pub mod base;
pub mod camera;
pub mod collision;
mod error;
pub mod geom;
pub mod picture;
pub mod png;
pub mod texture;
pub mod world;

pub use base::{Robot, Twist, default_base_params};
pub use camera::{Camera, CameraParams, true_flow_into};
pub use collision::{CollisionEvent, CollisionMonitor};
pub use error::SimError;
pub use geom::{Pose2, Shape, Vec2};
pub use picture::{RgbCanvas, draw_plan, hazard_picture};
pub use world::{Obstacle, ObstacleKind, World, WorldKind, WorldParams};

/// Parses `value` as a number for the parameter `key` (used by the `set` methods).
pub(crate) fn parse_value<T: std::str::FromStr>(key: &str, value: &str) -> Result<T, SimError> {
    value.trim().parse().map_err(|_| SimError::BadValue {
        key: key.to_string(),
        value: value.to_string(),
    })
}

/// Checks `ok`, or returns [`SimError::InvalidParameter`] naming `key`.
pub(crate) fn check(
    ok: bool,
    key: &'static str,
    value: f64,
    reason: &'static str,
) -> Result<(), SimError> {
    if ok {
        Ok(())
    } else {
        Err(SimError::InvalidParameter {
            name: key,
            value: value.to_string(),
            reason,
        })
    }
}
