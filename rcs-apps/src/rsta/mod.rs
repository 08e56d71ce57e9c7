//! RSTA on the Move (the paper's Figures 1, 5 and 7): from a moving robot, scan the
//! terrain with the pan/tilt head, detect independently moving vehicles, acquire them and
//! keep them centred with pursuit.
//!
//! The pure logic, usable and testable without a hierarchy:
//! - [`world`]: the seeded outdoor scenario (terrain, vehicles, the base's path, the
//!   camera on the head) and its per-frame ground truth;
//! - [`patch`]: image-patch (template) tracking of the engaged target;
//! - [`track`]: detections in head and world angles, tracks (association, filtering,
//!   confirmation) — the world model of the targets;
//! - [`gaze`]: prim-level gaze control (stabilized fixation, predictive pursuit);
//! - [`engage`]: e-move-level acquisition and loss handling;
//! - [`mission`]: the task level (drive, scan, report, next target);
//! - [`eval`]: the evaluator that scores a run against the ground truth.
//!
//! [`nodes`] adapts them to the runtime (`examples/rsta_on_the_move.ron`); [`output`]
//! samples a running hierarchy for `rcs run`'s summary and pictures.

pub mod engage;
pub mod eval;
pub mod gaze;
pub mod mission;
pub mod nodes;
pub mod output;
pub mod patch;
pub mod track;
pub mod world;
