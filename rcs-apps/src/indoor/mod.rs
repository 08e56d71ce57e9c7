//! Indoor obstacle avoidance from optical-flow divergence (the paper's Figure 12): the
//! pure logic, usable without a hierarchy.
//!
//! - [`avoid`]: hazard maps over candidate headings from the divergence field's middle
//!   rows, the previous steering decision and the goal direction; the wander /
//!   stop-turn-resume / recovery behaviour ([`Avoider`]).
//! - [`vision`]: frames to divergence by vision alone: half-height images, Camus flow, a
//!   wide-baseline divergence of the middle band, a spatio-temporal median
//!   ([`CamusDivergence`]).
//! - [`harness`]: the closed loop without the runtime ([`ClosedLoop`]).

pub mod avoid;

pub use avoid::{
    AvoidMode, AvoidParams, Avoider, DivergenceObservation, DriveLimit, HazardMaps,
    OdometryReading, SteeringCommand, StopCause, middle_row_into,
};
pub mod harness;
pub mod vision;

pub use harness::{ClosedLoop, DivergenceSource, HarnessParams, RunSummary};
pub use vision::{
    CamusDivergence, VisionParams, band_divergence_fit_into, band_divergence_into, half_height_into,
};
pub mod nodes;
