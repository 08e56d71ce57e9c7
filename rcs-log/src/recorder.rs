//! The recorder: producers push into a bounded queue, a writer thread encodes,
//! compresses and writes chunked, indexed MCAP.
//!
//! ```no_run
//! use rcs_log::{ChannelKind, ChannelSpec, Payload, Recorder, RecorderConfig};
//! let mut config = RecorderConfig::default();
//! let pose = config.add_channel(ChannelSpec::new("/pose", ChannelKind::json("rcs.Pose")));
//! let rec = Recorder::start("run.mcap", config)?;
//! let producer = rec.producer();
//! producer.push(pose, 1_000_000, Payload::Json(std::sync::Arc::new([1.0, 2.0])));
//! let report = rec.finish()?;
//! assert_eq!(report.total_dropped(), 0);
//! # Ok::<(), rcs_log::LogError>(())
//! ```

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde::Serialize;

use crate::LogError;
use crate::schema::{ChannelKind, ImageEncoding, Payload, encode_payload};
use crate::sink::FileSink;

/// Topic of the channel on which the recorder writes its own statistics at the end.
pub const STATS_TOPIC: &str = "/rcs/recorder_stats";
/// Name of the metadata record describing the run (hierarchy text, version, seed, ...).
pub const RUN_METADATA: &str = "rcs.run";
/// Name of the metadata record describing each channel's level, node and kind.
pub const CHANNELS_METADATA: &str = "rcs.channels";
/// Name of the metadata record with the per-channel drop counts, written at the end.
pub const DROPS_METADATA: &str = "rcs.recorder.drops";
/// Name of the metadata record that says how often the recording was paused
/// ([`PauseSwitch`]; key `pauses`), present only when it was.
pub const PAUSES_METADATA: &str = "rcs.recorder.pauses";
/// How long the writer sleeps when the queue is empty (at most the flush interval).
const WRITER_IDLE_POLL: Duration = Duration::from_millis(1);

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Compression {
    /// Zstandard: smaller files.
    #[default]
    Zstd,
    /// LZ4: faster.
    Lz4,
    /// No compression.
    None,
}

impl std::str::FromStr for Compression {
    type Err = LogError;
    fn from_str(s: &str) -> Result<Self, LogError> {
        match s {
            "zstd" => Ok(Compression::Zstd),
            "lz4" => Ok(Compression::Lz4),
            "none" => Ok(Compression::None),
            _ => Err(LogError::Config(format!(
                "compression {s:?}: expected zstd, lz4 or none"
            ))),
        }
    }
}

/// What a push does when the queue is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum WhenFull {
    /// Drop the message and count it (never blocks: for real-time runs).
    #[default]
    Drop,
    /// Block until the writer makes room (for simulated time only).
    Wait,
}

/// Which clock bounds how long a message waits in an unfinished chunk.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlushClock {
    /// Wall time: a chunk is finished when its oldest message was written
    /// `flush_interval` ago (crash safety for real-time runs).
    #[default]
    Wall,
    /// Log time: a chunk is finished when a message's log time is `flush_interval` past
    /// the chunk's first message. Chunk boundaries then depend only on the messages, so
    /// the same messages in the same order give a byte-identical file (simulated runs
    /// and replay).
    LogTime,
}

/// Per-channel decimation, applied on the producer's side before the queue.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Decimation {
    /// Record every message.
    #[default]
    All,
    /// Record every Nth message (the first, the N+1th, ...).
    EveryNth(u32),
    /// Record at most this many messages per second of log time.
    MaxHz(f64),
}

impl Decimation {
    fn validate(&self, topic: &str) -> Result<(), LogError> {
        match *self {
            Decimation::EveryNth(0) => Err(LogError::Config(format!(
                "channel {topic}: every_nth must be >= 1"
            ))),
            Decimation::MaxHz(hz) if !(hz.is_finite() && hz > 0.0) => Err(LogError::Config(
                format!("channel {topic}: max_hz must be positive and finite, got {hz}"),
            )),
            _ => Ok(()),
        }
    }
}

/// One channel of the log.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelSpec {
    /// Topic name (unique in a log).
    pub topic: String,
    /// Schema and encoding.
    pub kind: ChannelKind,
    /// The hierarchy level that produces it (e.g. `servo`), empty when none.
    pub level: String,
    /// The node that produces it, empty when none.
    pub node: String,
    /// Decimation.
    pub decimation: Decimation,
}

impl ChannelSpec {
    /// A channel with no level or node and no decimation.
    pub fn new(topic: impl Into<String>, kind: ChannelKind) -> Self {
        ChannelSpec {
            topic: topic.into(),
            kind,
            level: String::new(),
            node: String::new(),
            decimation: Decimation::All,
        }
    }
    /// Set level and node.
    pub fn produced_by(mut self, level: impl Into<String>, node: impl Into<String>) -> Self {
        self.level = level.into();
        self.node = node.into();
        self
    }
    /// Set decimation.
    pub fn decimated(mut self, decimation: Decimation) -> Self {
        self.decimation = decimation;
        self
    }
}

/// What the log says about the run that produced it.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunMetadata {
    /// The hierarchy file's text.
    pub hierarchy: String,
    /// The seed of the run, if any.
    pub seed: Option<u64>,
    /// Clock mode (`simulated`, `real_time`, `replay`).
    pub clock_mode: String,
    /// Anything else worth keeping (command line, host, ...).
    pub extra: BTreeMap<String, String>,
}

/// Index of a channel in [`RecorderConfig::channels`], returned by
/// [`RecorderConfig::add_channel`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ChannelId(pub usize);

/// Recorder configuration.
#[derive(Debug, Clone)]
pub struct RecorderConfig {
    /// Chunk compression.
    pub compression: Compression,
    /// How image channels are encoded.
    pub image_encoding: ImageEncoding,
    /// Compression level (0: the codec's default).
    pub compression_level: u32,
    /// zstd worker threads (0: compress on the writer thread itself).
    pub compression_threads: u32,
    /// Target uncompressed chunk size in bytes.
    pub chunk_size_bytes: u64,
    /// Longest time a written message stays in an unfinished chunk: the writer finishes
    /// and flushes the chunk when it is this old, so a killed process loses at most this
    /// much (plus what was still queued).
    pub flush_interval: Duration,
    /// The clock `flush_interval` is measured on.
    pub flush_clock: FlushClock,
    /// Capacity of the queue in messages. A push onto a full queue drops the message.
    pub queue_capacity: usize,
    /// Run metadata.
    pub run: RunMetadata,
    /// Channels.
    pub channels: Vec<ChannelSpec>,
    /// When the queue is full: drop (the default, for real-time runs) or wait for room
    /// (for simulated runs and replay, whose clock is virtual: nothing is lost and the
    /// simulation runs at the writer's pace).
    pub when_full: WhenFull,
    /// For tests of drop accounting: the writer sleeps this long after each message.
    pub writer_delay_per_message: Option<Duration>,
    /// Pin the writer thread to this CPU (0-based), e.g. away from a real-time servo
    /// level's CPU. Granted or refused, reported in [`RecordReport::writer_pinned`],
    /// never fatal. The writer always runs at normal (not real-time) priority.
    pub writer_cpu: Option<usize>,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        RecorderConfig {
            compression: Compression::Zstd,
            image_encoding: ImageEncoding::Ros2Cdr,
            compression_level: 1,
            compression_threads: 0,
            chunk_size_bytes: 4 << 20,
            flush_interval: Duration::from_millis(250),
            flush_clock: FlushClock::Wall,
            queue_capacity: 8192,
            run: RunMetadata::default(),
            channels: Vec::new(),
            writer_delay_per_message: None,
            when_full: WhenFull::Drop,
            writer_cpu: None,
        }
    }
}

impl RecorderConfig {
    /// Add a channel; returns its id for [`Producer::push`].
    pub fn add_channel(&mut self, spec: ChannelSpec) -> ChannelId {
        self.channels.push(spec);
        ChannelId(self.channels.len() - 1)
    }

    /// Check the configuration.
    ///
    /// # Errors
    /// On a duplicate or empty topic, a reserved topic, bad decimation, zero queue
    /// capacity or zero flush interval.
    pub fn validate(&self) -> Result<(), LogError> {
        if self.queue_capacity == 0 {
            return Err(LogError::Config("queue_capacity must be >= 1".into()));
        }
        if self.flush_interval.is_zero() {
            return Err(LogError::Config("flush_interval must be > 0".into()));
        }
        let mut seen = std::collections::HashSet::new();
        for c in &self.channels {
            if c.topic.is_empty() {
                return Err(LogError::Config("a channel has an empty topic".into()));
            }
            if c.topic == STATS_TOPIC {
                return Err(LogError::Config(format!("topic {STATS_TOPIC} is reserved")));
            }
            if !seen.insert(c.topic.as_str()) {
                return Err(LogError::Config(format!("duplicate topic {}", c.topic)));
            }
            c.decimation.validate(&c.topic)?;
        }
        if self.channels.len() >= usize::from(u16::MAX) {
            return Err(LogError::Config("too many channels".into()));
        }
        Ok(())
    }
}

/// Counters of one channel, shared between producers and the writer.
#[derive(Debug, Default)]
struct ChannelCounters {
    offered: AtomicU64,
    decimated: AtomicU64,
    dropped: AtomicU64,
    written: AtomicU64,
    /// Decimation state: log time of the last accepted message (+1, 0 = none).
    last_accepted_plus1: AtomicU64,
}

#[derive(Debug)]
struct Shared {
    when_full: WhenFull,
    specs: Vec<ChannelSpec>,
    counters: Vec<ChannelCounters>,
    stopping: AtomicBool,
    /// Pushes are ignored while set ([`PauseSwitch`]).
    paused: AtomicBool,
    /// Times the recording went from running to paused.
    pauses: AtomicU64,
    rejected_after_finish: AtomicU64,
    encode_errors: Mutex<Vec<String>>,
    /// Metadata records handed to [`Recorder::finish_with`], written at the end.
    final_metadata: Mutex<Vec<(String, BTreeMap<String, String>)>>,
}

struct QueuedMessage {
    channel: u16,
    log_time_ns: u64,
    payload: Payload,
}

/// A cheap, cloneable handle that pushes messages; give one to each producing thread.
#[derive(Clone)]
pub struct Producer {
    shared: Arc<Shared>,
    tx: SyncSender<QueuedMessage>,
}

/// What happened to a pushed message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PushOutcome {
    /// Queued for writing.
    Queued,
    /// Skipped by the channel's decimation.
    Decimated,
    /// Dropped because the queue was full (counted).
    Dropped,
    /// Ignored because the recording is paused ([`PauseSwitch`]); not counted as offered.
    Paused,
    /// Rejected: unknown channel, wrong payload type, or the recorder is finishing.
    Rejected,
}

impl Producer {
    /// Push one message. Never blocks (unless the config says [`WhenFull::Wait`]), never
    /// locks (the writer polls the queue, so there is no sleeping receiver to wake: the
    /// push is a few atomic operations on a bounded array queue) and
    /// never allocates beyond the payload the caller made: a full queue drops the
    /// message and counts it on its channel.
    pub fn push(&self, channel: ChannelId, log_time_ns: u64, payload: Payload) -> PushOutcome {
        let Some(counters) = self.shared.counters.get(channel.0) else {
            return PushOutcome::Rejected;
        };
        let spec = &self.shared.specs[channel.0];
        if self.shared.stopping.load(Ordering::Acquire) {
            self.shared
                .rejected_after_finish
                .fetch_add(1, Ordering::Relaxed);
            return PushOutcome::Rejected;
        }
        if !payload.fits(&spec.kind) {
            return PushOutcome::Rejected;
        }
        if self.shared.paused.load(Ordering::Relaxed) {
            return PushOutcome::Paused;
        }
        let n = counters.offered.fetch_add(1, Ordering::Relaxed);
        let keep = match spec.decimation {
            Decimation::All => true,
            Decimation::EveryNth(k) => n % u64::from(k) == 0,
            Decimation::MaxHz(hz) => {
                let last = counters.last_accepted_plus1.load(Ordering::Relaxed);
                let min_gap = (1e9 / hz) as u64;
                last == 0 || log_time_ns.saturating_sub(last - 1) >= min_gap
            }
        };
        if !keep {
            counters.decimated.fetch_add(1, Ordering::Relaxed);
            return PushOutcome::Decimated;
        }
        let msg = QueuedMessage {
            channel: channel.0 as u16,
            log_time_ns,
            payload,
        };
        let sent = match self.shared.when_full {
            WhenFull::Drop => self.tx.try_send(msg),
            WhenFull::Wait => self
                .tx
                .send(msg)
                .map_err(|e| TrySendError::Disconnected(e.0)),
        };
        match sent {
            Ok(()) => {
                if matches!(spec.decimation, Decimation::MaxHz(_)) {
                    counters
                        .last_accepted_plus1
                        .store(log_time_ns.saturating_add(1), Ordering::Relaxed);
                }
                PushOutcome::Queued
            }
            Err(TrySendError::Full(_)) => {
                counters.dropped.fetch_add(1, Ordering::Relaxed);
                PushOutcome::Dropped
            }
            Err(TrySendError::Disconnected(_)) => {
                counters.dropped.fetch_add(1, Ordering::Relaxed);
                PushOutcome::Dropped
            }
        }
    }

    /// `true` while the recording is paused (see [`PauseSwitch`]).
    pub fn is_paused(&self) -> bool {
        self.shared.paused.load(Ordering::Relaxed)
    }

    /// The id of the channel on `topic`.
    pub fn channel(&self, topic: &str) -> Option<ChannelId> {
        self.shared
            .specs
            .iter()
            .position(|s| s.topic == topic)
            .map(ChannelId)
    }
}

/// Pauses and resumes a recording from any thread: while paused, pushes return
/// [`PushOutcome::Paused`] and are neither queued nor counted (the log has a gap, not
/// drops); the writer keeps draining what was queued before. The number of pauses is in
/// [`RecordReport::pauses`] and, when not zero, in the log's [`PAUSES_METADATA`] record.
/// Cheap to clone; a relaxed atomic flag, so it may be flipped from a cycle thread.
#[derive(Clone)]
pub struct PauseSwitch(Arc<Shared>);

impl PauseSwitch {
    /// Stops recording new messages (no effect when already paused).
    pub fn pause(&self) {
        if !self.0.paused.swap(true, Ordering::Relaxed) {
            self.0.pauses.fetch_add(1, Ordering::Relaxed);
        }
    }
    /// Records again.
    pub fn resume(&self) {
        self.0.paused.store(false, Ordering::Relaxed);
    }
    /// `true` while paused.
    pub fn is_paused(&self) -> bool {
        self.0.paused.load(Ordering::Relaxed)
    }
}

/// Per-channel figures at the end of a recording.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChannelReport {
    /// Topic.
    pub topic: String,
    /// Messages pushed.
    pub offered: u64,
    /// Messages skipped by decimation.
    pub decimated: u64,
    /// Messages dropped because the queue was full.
    pub dropped: u64,
    /// Messages written.
    pub written: u64,
}

/// The outcome of a recording.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordReport {
    /// The file written.
    pub path: PathBuf,
    /// Per channel.
    pub channels: Vec<ChannelReport>,
    /// Bytes of encoded messages written (before compression).
    pub message_bytes: u64,
    /// Size of the file.
    pub file_bytes: u64,
    /// Messages rejected because they came after `finish` began.
    pub rejected_after_finish: u64,
    /// Times the recording was paused ([`PauseSwitch`]).
    pub pauses: u64,
    /// Messages the writer could not encode (first few reasons).
    pub encode_errors: Vec<String>,
    /// CPU time the writer thread used (Linux; `None` elsewhere), for throughput per core.
    pub writer_cpu_seconds: Option<f64>,
    /// The outcome of [`RecorderConfig::writer_cpu`] (None: not asked for).
    pub writer_pinned: Option<rcs_core::realtime::RtOutcome>,
}

impl RecordReport {
    /// Sum of the queue-full drops over all channels.
    pub fn total_dropped(&self) -> u64 {
        self.channels.iter().map(|c| c.dropped).sum()
    }
    /// Sum of written messages over all channels.
    pub fn total_written(&self) -> u64 {
        self.channels.iter().map(|c| c.written).sum()
    }
}

/// A running recording. Call [`Recorder::finish`] to drain the queue, write the drop
/// report and the summary, and close the file; dropping it without `finish` also
/// finishes (errors are then lost).
pub struct Recorder {
    producer: Option<Producer>,
    thread: Option<JoinHandle<Result<WriterTotals, LogError>>>,
    path: PathBuf,
}

impl Recorder {
    /// Create `path` and start the writer thread.
    ///
    /// # Errors
    /// On an invalid config or when the file cannot be created or the header written.
    pub fn start(path: impl AsRef<Path>, config: RecorderConfig) -> Result<Recorder, LogError> {
        config.validate()?;
        let path = path.as_ref().to_path_buf();
        let file = File::create(&path).map_err(|e| LogError::io(&path, e))?;
        let compression = match config.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let opts = mcap::WriteOptions::new()
            .compression(compression)
            .compression_level(config.compression_level)
            .compression_threads(config.compression_threads)
            .chunk_size(Some(config.chunk_size_bytes))
            .profile("")
            .library(format!("rcs-log {}", env!("CARGO_PKG_VERSION")));
        // Twice the chunk size: a whole chunk, header rewrite included, reaches the file
        // in one write (see `sink`).
        let buffer = usize::try_from(config.chunk_size_bytes.saturating_mul(2))
            .unwrap_or(usize::MAX)
            .clamp(1 << 20, 64 << 20);
        let mut writer = opts.create(FileSink::new(file, buffer))?;

        // Self-description first, so even a crashed log describes itself.
        let mut run = BTreeMap::new();
        run.insert(
            "library_version".to_string(),
            env!("CARGO_PKG_VERSION").to_string(),
        );
        run.insert("hierarchy".to_string(), config.run.hierarchy.clone());
        if let Some(seed) = config.run.seed {
            run.insert("seed".to_string(), seed.to_string());
        }
        run.insert("clock_mode".to_string(), config.run.clock_mode.clone());
        for (k, v) in &config.run.extra {
            run.entry(k.clone()).or_insert_with(|| v.clone());
        }
        writer.write_metadata(&mcap::records::Metadata {
            name: RUN_METADATA.to_string(),
            metadata: run,
        })?;
        let mut chans = BTreeMap::new();
        for c in &config.channels {
            chans.insert(
                c.topic.clone(),
                serde_json::json!({"level": c.level, "node": c.node, "kind": c.kind.label(),
                    "decimation": c.decimation})
                .to_string(),
            );
        }
        writer.write_metadata(&mcap::records::Metadata {
            name: CHANNELS_METADATA.to_string(),
            metadata: chans,
        })?;

        let mut ids = Vec::with_capacity(config.channels.len() + 1);
        let stats_spec = ChannelSpec::new(STATS_TOPIC, ChannelKind::json("rcs.RecorderStats"));
        for c in config.channels.iter().chain(std::iter::once(&stats_spec)) {
            let (menc, sname, senc, sdata) = c.kind.schema(config.image_encoding);
            let sid = writer.add_schema(&sname, &senc, &sdata)?;
            let mut meta = BTreeMap::new();
            meta.insert("level".to_string(), c.level.clone());
            meta.insert("node".to_string(), c.node.clone());
            ids.push(writer.add_channel(sid, &c.topic, &menc, &meta)?);
        }
        writer.flush()?;

        let (tx, rx) = sync_channel(config.queue_capacity);
        let shared = Arc::new(Shared {
            when_full: config.when_full,
            counters: config
                .channels
                .iter()
                .map(|_| ChannelCounters::default())
                .collect(),
            specs: config.channels.clone(),
            stopping: AtomicBool::new(false),
            paused: AtomicBool::new(false),
            pauses: AtomicU64::new(0),
            rejected_after_finish: AtomicU64::new(0),
            encode_errors: Mutex::new(Vec::new()),
            final_metadata: Mutex::new(Vec::new()),
        });
        let thread_shared = Arc::clone(&shared);
        let flush = (config.flush_interval, config.flush_clock);
        let delay = config.writer_delay_per_message;
        let images = config.image_encoding;
        let cpu = config.writer_cpu;
        let thread = std::thread::Builder::new()
            .name("rcs-log-writer".into())
            .spawn(move || {
                let pinned = cpu.map(rcs_core::realtime::pin_to_cpu);
                let mut totals =
                    writer_loop(writer, rx, &thread_shared, &ids, flush, delay, images)?;
                totals.pinned = pinned;
                Ok(totals)
            })
            .map_err(|e| LogError::Writer(e.to_string()))?;
        Ok(Recorder {
            producer: Some(Producer { shared, tx }),
            thread: Some(thread),
            path,
        })
    }

    /// A handle to push with (clone it for each producing thread).
    pub fn producer(&self) -> Producer {
        // `producer` is only taken in `finish_inner`, which consumes or drops self.
        match &self.producer {
            Some(p) => p.clone(),
            None => unreachable_producer(),
        }
    }

    /// A switch that pauses and resumes this recording from any thread.
    pub fn pause_switch(&self) -> PauseSwitch {
        PauseSwitch(Arc::clone(&self.producer().shared))
    }

    /// Push through the recorder's own handle (see [`Producer::push`]).
    pub fn push(&self, channel: ChannelId, log_time_ns: u64, payload: Payload) -> PushOutcome {
        match &self.producer {
            Some(p) => p.push(channel, log_time_ns, payload),
            None => PushOutcome::Rejected,
        }
    }

    /// Drain the queue, write the statistics message and drop metadata, the summary
    /// (chunk and message indexes) and the footer; return the figures.
    ///
    /// # Errors
    /// When writing failed at any point of the recording.
    pub fn finish(mut self) -> Result<RecordReport, LogError> {
        self.finish_inner(Vec::new())
    }

    /// [`Recorder::finish`], writing the metadata records `metadata` (name, map) before
    /// the drop report (for what is only known at the end).
    ///
    /// # Errors
    /// As [`Recorder::finish`].
    pub fn finish_with(
        mut self,
        metadata: Vec<(String, BTreeMap<String, String>)>,
    ) -> Result<RecordReport, LogError> {
        self.finish_inner(metadata)
    }

    fn finish_inner(
        &mut self,
        metadata: Vec<(String, BTreeMap<String, String>)>,
    ) -> Result<RecordReport, LogError> {
        let Some(producer) = self.producer.take() else {
            return Err(LogError::Writer("already finished".into()));
        };
        let shared = Arc::clone(&producer.shared);
        if let Ok(mut m) = shared.final_metadata.lock() {
            *m = metadata;
        }
        shared.stopping.store(true, Ordering::Release);
        drop(producer);
        let totals = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => return Err(LogError::Writer("writer thread panicked".into())),
            None => return Err(LogError::Writer("no writer thread".into())),
        };
        Ok(RecordReport {
            path: self.path.clone(),
            channels: channel_reports(&shared),
            message_bytes: totals.message_bytes,
            file_bytes: totals.file_bytes,
            writer_cpu_seconds: totals.cpu_seconds,
            writer_pinned: totals.pinned,
            rejected_after_finish: shared.rejected_after_finish.load(Ordering::Relaxed),
            pauses: shared.pauses.load(Ordering::Relaxed),
            encode_errors: shared
                .encode_errors
                .lock()
                .map(|e| e.clone())
                .unwrap_or_default(),
        })
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        if self.producer.is_some() {
            let _ = self.finish_inner(Vec::new());
        }
    }
}

#[cold]
fn unreachable_producer() -> Producer {
    // A Recorder always holds its producer until finish; `finish` consumes the
    // recorder, so this cannot be reached through the public API.
    let (tx, _rx) = sync_channel(1);
    Producer {
        shared: Arc::new(Shared {
            when_full: WhenFull::Drop,
            specs: Vec::new(),
            counters: Vec::new(),
            stopping: AtomicBool::new(true),
            paused: AtomicBool::new(false),
            pauses: AtomicU64::new(0),
            rejected_after_finish: AtomicU64::new(0),
            encode_errors: Mutex::new(Vec::new()),
            final_metadata: Mutex::new(Vec::new()),
        }),
        tx,
    }
}

fn channel_reports(shared: &Shared) -> Vec<ChannelReport> {
    shared
        .specs
        .iter()
        .zip(&shared.counters)
        .map(|(s, c)| ChannelReport {
            topic: s.topic.clone(),
            offered: c.offered.load(Ordering::Relaxed),
            decimated: c.decimated.load(Ordering::Relaxed),
            dropped: c.dropped.load(Ordering::Relaxed),
            written: c.written.load(Ordering::Relaxed),
        })
        .collect()
}

type McapWriter = mcap::Writer<FileSink>;

struct WriterTotals {
    message_bytes: u64,
    file_bytes: u64,
    cpu_seconds: Option<f64>,
    pinned: Option<rcs_core::realtime::RtOutcome>,
}

/// CPU time of the calling thread from `/proc/thread-self/stat` (Linux), in seconds.
fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/stat").ok()?;
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = &s[s.rfind(')')? + 2..];
    let f: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    // The kernel reports clock ticks; USER_HZ is 100 on every Linux ABI.
    Some((utime + stime) / 100.0)
}

fn writer_loop(
    mut writer: McapWriter,
    rx: Receiver<QueuedMessage>,
    shared: &Shared,
    ids: &[u16],
    (flush_interval, flush_clock): (Duration, FlushClock),
    delay: Option<Duration>,
    images: ImageEncoding,
) -> Result<WriterTotals, LogError> {
    let cpu0 = thread_cpu_seconds();
    let mut buf = Vec::with_capacity(1 << 16);
    let mut sequences = vec![0u32; ids.len()];
    let mut message_bytes = 0u64;
    // Time the oldest unflushed message was written, if any (wall or log time).
    let mut dirty_since: Option<Instant> = None;
    let mut chunk_start_log: Option<u64> = None;
    // The writer polls: it never blocks on the queue, so a push never has a sleeping
    // receiver to wake (no lock and no futex call on the producer's cycle thread).
    let idle = flush_interval.min(WRITER_IDLE_POLL);
    let mut write_one = |writer: &mut McapWriter, m: QueuedMessage| -> Result<(), LogError> {
        let ch = usize::from(m.channel);
        if let Err(reason) = encode_payload(&m.payload, m.log_time_ns, images, &mut buf) {
            if let Ok(mut errs) = shared.encode_errors.lock()
                && errs.len() < 16
            {
                errs.push(format!("{}: {reason}", shared.specs[ch].topic));
            }
            return Ok(());
        }
        sequences[ch] = sequences[ch].wrapping_add(1);
        writer.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ids[ch],
                sequence: sequences[ch],
                log_time: m.log_time_ns,
                publish_time: m.log_time_ns,
            },
            &buf,
        )?;
        message_bytes += buf.len() as u64;
        shared.counters[ch].written.fetch_add(1, Ordering::Relaxed);
        if flush_clock == FlushClock::LogTime {
            // Every message passes here (also those drained at the end), so chunk
            // boundaries depend only on the messages and their order.
            let start = *chunk_start_log.get_or_insert(m.log_time_ns);
            if m.log_time_ns.saturating_sub(start) >= flush_interval.as_nanos() as u64 {
                writer.flush()?;
                chunk_start_log = None;
            }
        }
        if let Some(d) = delay {
            std::thread::sleep(d);
        }
        Ok(())
    };
    let mut last_time = 0u64;
    loop {
        match rx.try_recv() {
            Ok(m) => {
                last_time = last_time.max(m.log_time_ns);
                write_one(&mut writer, m)?;
                if flush_clock == FlushClock::Wall {
                    dirty_since.get_or_insert_with(Instant::now);
                }
            }
            Err(TryRecvError::Empty) => std::thread::sleep(idle),
            Err(TryRecvError::Disconnected) => break,
        }
        if let Some(t) = dirty_since
            && t.elapsed() >= flush_interval
        {
            writer.flush()?;
            dirty_since = None;
        }
        if shared.stopping.load(Ordering::Acquire) {
            while let Ok(m) = rx.try_recv() {
                last_time = last_time.max(m.log_time_ns);
                write_one(&mut writer, m)?;
            }
            break;
        }
    }
    // Late pushes that raced with `stopping` are still in the queue: write them too.
    while let Ok(m) = rx.try_recv() {
        last_time = last_time.max(m.log_time_ns);
        write_one(&mut writer, m)?;
    }
    // The drop report: a message on the stats channel and a metadata record.
    let reports = channel_reports(shared);
    let stats = serde_json::json!({
        "channels": reports,
        "total_dropped": reports.iter().map(|r| r.dropped).sum::<u64>(),
        "total_written": reports.iter().map(|r| r.written).sum::<u64>(),
    });
    buf.clear();
    serde_json::to_writer(&mut buf, &stats)?;
    let stats_ch = ids[ids.len() - 1];
    writer.write_to_known_channel(
        &mcap::records::MessageHeader {
            channel_id: stats_ch,
            sequence: 1,
            log_time: last_time,
            publish_time: last_time,
        },
        &buf,
    )?;
    let finals = shared
        .final_metadata
        .lock()
        .map(|mut m| std::mem::take(&mut *m))
        .unwrap_or_default();
    for (name, metadata) in finals {
        writer.write_metadata(&mcap::records::Metadata { name, metadata })?;
    }
    let drops: BTreeMap<String, String> = reports
        .iter()
        .map(|r| {
            (
                r.topic.clone(),
                format!(
                    "dropped={} decimated={} written={}",
                    r.dropped, r.decimated, r.written
                ),
            )
        })
        .collect();
    writer.write_metadata(&mcap::records::Metadata {
        name: DROPS_METADATA.to_string(),
        metadata: drops,
    })?;
    let pauses = shared.pauses.load(Ordering::Relaxed);
    if pauses > 0 {
        writer.write_metadata(&mcap::records::Metadata {
            name: PAUSES_METADATA.to_string(),
            metadata: BTreeMap::from([("pauses".to_string(), pauses.to_string())]),
        })?;
    }
    writer.finish()?;
    let file = writer
        .into_inner()
        .into_file()
        .map_err(|(_, e)| LogError::Writer(format!("flush: {e}")))?;
    let file_bytes = file.metadata().map(|m| m.len()).unwrap_or(0);
    let cpu_seconds = match (cpu0, thread_cpu_seconds()) {
        (Some(a), Some(b)) => Some(b - a),
        _ => None,
    };
    Ok(WriterTotals {
        message_bytes,
        file_bytes,
        cpu_seconds,
        pinned: None,
    })
}
