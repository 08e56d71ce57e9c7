//! The one error type of rcs-vision.

use std::path::PathBuf;

/// Everything that can go wrong in rcs-vision. Each variant carries the numbers or the
/// path that tell a user what was wrong and where.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum VisionError {
    /// Two images (or an image and a buffer) that must agree in size do not.
    #[error("{what}: expected {expected_width}x{expected_height}, got {width}x{height}")]
    SizeMismatch {
        /// What was being compared, e.g. "destination" or "frame 3".
        what: String,
        /// Width that was required.
        expected_width: usize,
        /// Height that was required.
        expected_height: usize,
        /// Width that was given.
        width: usize,
        /// Height that was given.
        height: usize,
    },
    /// A buffer's length does not match the image dimensions it is said to have.
    #[error("buffer of {len} elements cannot hold a {width}x{height} image with stride {stride}")]
    BadBuffer {
        /// Buffer length.
        len: usize,
        /// Claimed width.
        width: usize,
        /// Claimed height.
        height: usize,
        /// Claimed row stride.
        stride: usize,
    },
    /// A rectangle lies (partly) outside its image.
    #[error("rectangle {x},{y} {width}x{height} is outside the {image_width}x{image_height} image")]
    OutOfBounds {
        /// Left column of the rectangle.
        x: usize,
        /// Top row of the rectangle.
        y: usize,
        /// Rectangle width.
        width: usize,
        /// Rectangle height.
        height: usize,
        /// Image width.
        image_width: usize,
        /// Image height.
        image_height: usize,
    },
    /// An algorithm parameter is outside its valid range.
    #[error("parameter `{name}` = {value}: {reason}")]
    InvalidParameter {
        /// Parameter name as written in a hierarchy file or `--set KEY=VALUE`.
        name: &'static str,
        /// The offending value, formatted.
        value: String,
        /// What the valid range is.
        reason: &'static str,
    },
    /// An algorithm needs more frames than it was given.
    #[error("{what} needs at least {needed} frames, got {got}")]
    TooFewFrames {
        /// Which algorithm or step.
        what: &'static str,
        /// Frames needed.
        needed: usize,
        /// Frames given.
        got: usize,
    },
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// A file was read but its contents are not what was expected.
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// A `--set KEY=VALUE` or hierarchy-file key that the algorithm does not have.
    #[error("{algorithm} has no parameter `{key}` (known: {known})")]
    UnknownParameter {
        /// Which algorithm's parameters.
        algorithm: &'static str,
        /// The key given.
        key: String,
        /// The keys it has, comma separated.
        known: &'static str,
    },
}

/// Result alias for rcs-vision.
pub type Result<T, E = VisionError> = std::result::Result<T, E>;

/// Parses the text of parameter `name` (trimmed), as `--set KEY=VALUE` gives it: a value
/// that does not parse is [`VisionError::InvalidParameter`] naming the key, the value
/// and `reason`. Every parameter struct's `set` uses this.
pub(crate) fn parse_param<T: std::str::FromStr>(
    name: &'static str,
    value: &str,
    reason: &'static str,
) -> Result<T> {
    value
        .trim()
        .parse()
        .map_err(|_| VisionError::InvalidParameter {
            name,
            value: value.to_string(),
            reason,
        })
}
