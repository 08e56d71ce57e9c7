//! The simulator's error type.

use std::path::PathBuf;

/// Everything that can go wrong in the simulator and the indoor avoidance logic.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// A parameter is outside its valid range.
    #[error("parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name as written in a hierarchy file or `--set KEY=VALUE`.
        name: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What the valid range is.
        reason: &'static str,
    },
    /// `--set KEY=VALUE` named a key the parameters do not have.
    #[error("unknown parameter `{key}` (known: {known})")]
    UnknownKey {
        /// The key given.
        key: String,
        /// The keys that exist, comma separated.
        known: &'static str,
    },
    /// `--set KEY=VALUE` gave a value that does not parse.
    #[error("parameter `{key}`: cannot parse `{value}`")]
    BadValue {
        /// The key given.
        key: String,
        /// The value given.
        value: String,
    },
    /// A caller's buffer has the wrong size.
    #[error("{what}: expected {expected_width}x{expected_height}, got {width}x{height}")]
    SizeMismatch {
        /// What was being checked.
        what: &'static str,
        /// Width that was required.
        expected_width: usize,
        /// Height that was required.
        expected_height: usize,
        /// Width that was given.
        width: usize,
        /// Height that was given.
        height: usize,
    },
    /// A random world could not be generated with the requested properties.
    #[error("random world (seed {seed}): {reason}")]
    WorldGeneration {
        /// The seed.
        seed: u64,
        /// What failed.
        reason: &'static str,
    },
    /// A picture could not be written.
    #[error("{}: {reason}", path.display())]
    Picture {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The vision pipeline reported an error.
    #[error("vision: {0}")]
    Vision(String),
    /// The base controller (rcs-motion) reported an error.
    #[error("base: {0}")]
    Motion(String),
}
