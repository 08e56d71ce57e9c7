//! # rcs-apps
//!
//! The built-in simulator, the example hierarchies (indoor avoidance, RSTA on the move)
//! and the implementation of the `rcs` command line.
#![cfg_attr(not(test), warn(clippy::unwrap_used, clippy::expect_used))]

pub mod indoor;
pub mod rsta;
pub mod sim;
