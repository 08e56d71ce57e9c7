//! # rcs-log
//!
//! MCAP logs for rcs hierarchies: a recorder fed by the runtime's observation hook, a
//! robust reader that survives damaged files, the log tools (`check`, `recover`,
//! `info`, `diff`) and decoding of camera images from foreign (ROS 2, Foxglove) logs.
//!
//! - [`Recorder`]: producers push `(channel, log_time_ns, payload)` into a bounded queue
//!   that never blocks; a writer thread encodes, compresses and writes chunked, indexed
//!   MCAP and reports per-channel drops at the end (also written into the log).
//! - [`scan`]: record-level reader with size limits, CRC checks and bounded
//!   decompression; never panics on any input.
//! - [`check`], [`recover`], [`info`], [`diff`]: the tools behind `rcs log`.
//! - [`ros`]: `sensor_msgs/msg/Image` (CDR) and `foxglove.RawImage` to 8-bit gray.
#![cfg_attr(not(test), warn(clippy::unwrap_used, clippy::expect_used))]

mod error;
pub mod observe;
pub mod reader;
pub mod recorder;
pub mod replay;
pub mod ros;
pub mod schema;
mod sink;
pub mod tools;

pub use error::LogError;
pub use reader::{
    ChannelRecord, ChunkInfo, Damage, MessageRef, ReadLimits, ScanSummary, SchemaRecord, Visitor,
    scan, scan_bytes,
};
pub use recorder::{
    ChannelId, ChannelReport, ChannelSpec, Compression, Decimation, FlushClock, PauseSwitch,
    Producer, PushOutcome, RecordReport, Recorder, RecorderConfig, RunMetadata, WhenFull,
};
pub use schema::{
    ChannelKind, CompressedImage, ErasedEncoder, FrameTransform, ImageEncoding, JsonPayload,
    LogLevel, LogLine, Payload, PixelFormat, RawImage,
};
pub use tools::{
    CheckReport, CheckStatus, DiffOutcome, LogInfo, RecoverReport, check, check_bytes, diff,
    diff_topics, info, read_messages, recover,
};
