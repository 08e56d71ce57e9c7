//! RSTA on the Move (the paper's Figures 1, 5 and 7): from a moving robot, scan the
//! terrain with the pan/tilt head, detect independently moving vehicles, acquire them and
//! keep them centred with pursuit.
//!
//! - [`world`]: the seeded outdoor scenario (terrain, vehicles, the base's path, the
//!   camera on the head) and its per-frame ground truth.
pub mod world;
