//! The log tools behind `rcs log`: [`check`], [`info`], [`recover`], [`diff`], and
//! [`read_messages`] (everything readable, owned).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::LogError;
use crate::reader::{
    ChannelRecord, ChunkInfo, Damage, MessageRef, ReadLimits, ScanSummary, SchemaRecord, Visitor,
    scan, scan_bytes,
};

/// Verdict of [`check`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckStatus {
    /// Every record and CRC is valid, the summary agrees with the data.
    Clean,
    /// Damage found (listed in the report); what is readable can be recovered.
    Damaged,
    /// Not an MCAP file, or it cannot be opened.
    Unreadable,
}

/// What [`check`] found.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CheckReport {
    /// Verdict.
    pub status: CheckStatus,
    /// The scan (absent when unreadable).
    pub scan: Option<ScanSummary>,
    /// Why the file is unreadable.
    pub error: Option<String>,
}

impl CheckReport {
    /// `rcs log check`'s exit code: 0 clean, 1 damaged, 2 unreadable.
    pub fn exit_code(&self) -> u8 {
        match self.status {
            CheckStatus::Clean => 0,
            CheckStatus::Damaged => 1,
            CheckStatus::Unreadable => 2,
        }
    }
}

struct NoVisit;
impl Visitor for NoVisit {}

fn report(r: Result<ScanSummary, LogError>) -> CheckReport {
    match r {
        Ok(s) => CheckReport {
            status: if s.is_clean() {
                CheckStatus::Clean
            } else {
                CheckStatus::Damaged
            },
            scan: Some(s),
            error: None,
        },
        Err(e) => CheckReport {
            status: CheckStatus::Unreadable,
            scan: None,
            error: Some(e.to_string()),
        },
    }
}

/// Validate every record, chunk CRC, the data and summary CRCs and the summary's
/// consistency with the data.
pub fn check(path: impl AsRef<Path>, limits: ReadLimits) -> CheckReport {
    report(scan(path, limits, &mut NoVisit))
}

/// [`check`] over bytes in memory.
pub fn check_bytes(bytes: &[u8], limits: ReadLimits) -> CheckReport {
    report(scan_bytes(bytes, limits, &mut NoVisit))
}

/// A message, owned.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OwnedMessage {
    /// Channel id.
    pub channel_id: u16,
    /// Sequence number.
    pub sequence: u32,
    /// Log time (ns).
    pub log_time: u64,
    /// Publish time (ns).
    pub publish_time: u64,
    /// Payload.
    pub data: Vec<u8>,
}

/// Everything readable in a log.
#[derive(Debug, Clone, Default)]
pub struct LogContents {
    /// Schemas by id.
    pub schemas: BTreeMap<u16, SchemaRecord>,
    /// Channels by id.
    pub channels: BTreeMap<u16, ChannelRecord>,
    /// Messages in file order.
    pub messages: Vec<OwnedMessage>,
    /// Metadata records `(name, map)` in file order.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// The scan.
    pub scan: ScanSummary,
}

impl LogContents {
    /// The channel on `topic`.
    pub fn channel(&self, topic: &str) -> Option<&ChannelRecord> {
        self.channels.values().find(|c| c.topic == topic)
    }
    /// The schema of channel `channel_id`.
    pub fn schema_of(&self, channel_id: u16) -> Option<&SchemaRecord> {
        self.channels
            .get(&channel_id)
            .and_then(|c| self.schemas.get(&c.schema_id))
    }
    /// Messages on `topic`, in file order.
    pub fn messages_on<'a>(&'a self, topic: &str) -> impl Iterator<Item = &'a OwnedMessage> + 'a {
        let id = self.channel(topic).map(|c| c.id);
        self.messages
            .iter()
            .filter(move |m| Some(m.channel_id) == id)
    }
    /// The first metadata record named `name`.
    pub fn metadata(&self, name: &str) -> Option<&BTreeMap<String, String>> {
        self.metadata
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, m)| m)
    }
}

#[derive(Default)]
struct Collect {
    c: LogContents,
    keep_messages: bool,
}

impl Visitor for Collect {
    fn schema(&mut self, s: &SchemaRecord) {
        self.c.schemas.entry(s.id).or_insert_with(|| s.clone());
    }
    fn channel(&mut self, ch: &ChannelRecord) {
        self.c.channels.entry(ch.id).or_insert_with(|| ch.clone());
    }
    fn message(&mut self, m: &MessageRef<'_>) {
        if self.keep_messages {
            self.c.messages.push(OwnedMessage {
                channel_id: m.channel_id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
                data: m.data.to_vec(),
            });
        }
    }
    fn metadata(&mut self, name: &str, map: &BTreeMap<String, String>) {
        self.c.metadata.push((name.to_string(), map.clone()));
    }
}

/// Read everything readable (damage is skipped and listed in `scan`).
///
/// # Errors
/// When the file cannot be opened or is not MCAP.
pub fn read_messages(path: impl AsRef<Path>, limits: ReadLimits) -> Result<LogContents, LogError> {
    let mut v = Collect {
        keep_messages: true,
        ..Collect::default()
    };
    v.c.scan = scan(path, limits, &mut v)?;
    Ok(v.c)
}

/// One channel in [`LogInfo`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ChannelInfo {
    /// Channel id.
    pub id: u16,
    /// Topic.
    pub topic: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Schema name (empty: none).
    pub schema_name: String,
    /// Schema encoding.
    pub schema_encoding: String,
    /// Messages read.
    pub messages: u64,
    /// First log time (ns).
    pub first_ns: Option<u64>,
    /// Last log time (ns).
    pub last_ns: Option<u64>,
    /// Channel metadata (level, node).
    pub metadata: BTreeMap<String, String>,
}

/// What [`info`] reports.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LogInfo {
    /// Writing library.
    pub library: String,
    /// Profile.
    pub profile: String,
    /// Channels by id.
    pub channels: Vec<ChannelInfo>,
    /// Metadata records.
    pub metadata: Vec<(String, BTreeMap<String, String>)>,
    /// Messages.
    pub messages: u64,
    /// Earliest log time (ns).
    pub start_ns: Option<u64>,
    /// Latest log time (ns).
    pub end_ns: Option<u64>,
    /// Chunks per compression.
    pub chunks_by_compression: BTreeMap<String, u64>,
    /// Compressed and uncompressed chunk bytes.
    pub chunk_bytes: (u64, u64),
    /// The scan.
    pub scan: ScanSummary,
}

#[derive(Default)]
struct InfoVisit {
    library: String,
    profile: String,
    schemas: BTreeMap<u16, SchemaRecord>,
    channels: BTreeMap<u16, ChannelRecord>,
    counts: BTreeMap<u16, (u64, u64, u64)>,
    metadata: Vec<(String, BTreeMap<String, String>)>,
    comp: BTreeMap<String, u64>,
    bytes: (u64, u64),
}

impl Visitor for InfoVisit {
    fn header(&mut self, profile: &str, library: &str) {
        self.profile = profile.to_string();
        self.library = library.to_string();
    }
    fn schema(&mut self, s: &SchemaRecord) {
        self.schemas.entry(s.id).or_insert_with(|| s.clone());
    }
    fn channel(&mut self, ch: &ChannelRecord) {
        self.channels.entry(ch.id).or_insert_with(|| ch.clone());
    }
    fn message(&mut self, m: &MessageRef<'_>) {
        let e = self.counts.entry(m.channel_id).or_insert((0, u64::MAX, 0));
        e.0 += 1;
        e.1 = e.1.min(m.log_time);
        e.2 = e.2.max(m.log_time);
    }
    fn metadata(&mut self, name: &str, map: &BTreeMap<String, String>) {
        self.metadata.push((name.to_string(), map.clone()));
    }
    fn chunk(&mut self, c: &ChunkInfo) {
        let key = if c.compression.is_empty() {
            "none".to_string()
        } else {
            c.compression.clone()
        };
        *self.comp.entry(key).or_insert(0) += 1;
        self.bytes.0 += c.compressed_bytes;
        self.bytes.1 += c.uncompressed_bytes;
    }
}

/// Channels, schemas, counts, time range, metadata, chunk figures.
///
/// # Errors
/// When the file cannot be opened or is not MCAP.
pub fn info(path: impl AsRef<Path>, limits: ReadLimits) -> Result<LogInfo, LogError> {
    let mut v = InfoVisit::default();
    let scan = scan(path, limits, &mut v)?;
    let mut ids: Vec<u16> = v.channels.keys().copied().collect();
    for id in v.counts.keys() {
        if !ids.contains(id) {
            ids.push(*id);
        }
    }
    ids.sort_unstable();
    let channels = ids
        .iter()
        .map(|id| {
            let ch = v.channels.get(id);
            let s = ch.and_then(|c| v.schemas.get(&c.schema_id));
            let cnt = v.counts.get(id).copied();
            ChannelInfo {
                id: *id,
                topic: ch
                    .map(|c| c.topic.clone())
                    .unwrap_or_else(|| format!("<unknown channel {id}>")),
                message_encoding: ch.map(|c| c.message_encoding.clone()).unwrap_or_default(),
                schema_name: s.map(|s| s.name.clone()).unwrap_or_default(),
                schema_encoding: s.map(|s| s.encoding.clone()).unwrap_or_default(),
                messages: cnt.map_or(0, |c| c.0),
                first_ns: cnt.map(|c| c.1),
                last_ns: cnt.map(|c| c.2),
                metadata: ch.map(|c| c.metadata.clone()).unwrap_or_default(),
            }
        })
        .collect::<Vec<_>>();
    Ok(LogInfo {
        library: v.library,
        profile: v.profile,
        messages: channels.iter().map(|c| c.messages).sum(),
        start_ns: channels.iter().filter_map(|c| c.first_ns).min(),
        end_ns: channels.iter().filter_map(|c| c.last_ns).max(),
        channels,
        metadata: v.metadata,
        chunks_by_compression: v.comp,
        chunk_bytes: v.bytes,
        scan,
    })
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct RecoverReport {
    /// Messages written to the output.
    pub messages: u64,
    /// Messages dropped because their channel is defined nowhere readable.
    pub orphan_messages: u64,
    /// Intact chunks read.
    pub chunks: u64,
    /// Damaged chunks skipped.
    pub bad_chunks: u64,
    /// Damage found in the input.
    pub damages: Vec<Damage>,
    /// Size of the output.
    pub output_bytes: u64,
    /// Latest log time recovered (ns).
    pub last_log_time_ns: Option<u64>,
}

struct RecoverVisit<'a> {
    w: mcap::Writer<std::io::BufWriter<std::fs::File>>,
    known: &'a BTreeMap<u16, ChannelRecord>,
    written: u64,
    orphans: u64,
    last: Option<u64>,
    err: Option<LogError>,
}

impl Visitor for RecoverVisit<'_> {
    fn message(&mut self, m: &MessageRef<'_>) {
        if self.err.is_some() {
            return;
        }
        if !self.known.contains_key(&m.channel_id) {
            self.orphans += 1;
            return;
        }
        let r = self.w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: m.channel_id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            m.data,
        );
        match r {
            Ok(()) => {
                self.written += 1;
                self.last = Some(self.last.map_or(m.log_time, |l| l.max(m.log_time)));
            }
            Err(e) => self.err = Some(e.into()),
        }
    }
}

/// Write `output`: every message of the readable prefix of `input` and of every intact
/// chunk after damage, with the schemas, channels and metadata found anywhere, as a
/// clean, indexed MCAP file.
///
/// # Errors
/// When the input is unreadable or the output cannot be written.
pub fn recover(
    input: impl AsRef<Path>,
    output: impl AsRef<Path>,
    limits: ReadLimits,
) -> Result<RecoverReport, LogError> {
    let input = input.as_ref();
    let output = output.as_ref();
    let mut defs = Collect::default();
    scan(input, limits, &mut defs)?;
    let defs = defs.c;
    let file = std::fs::File::create(output).map_err(|e| LogError::io(output, e))?;
    let mut w = mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(1)
        .compression_threads(0)
        .library(format!("rcs-log {} (recover)", env!("CARGO_PKG_VERSION")))
        .create(std::io::BufWriter::new(file))?;
    for s in defs.schemas.values() {
        w.add_schema_with_id(s.id, &s.name, &s.encoding, &s.data)?;
    }
    for c in defs.channels.values() {
        let sid = if defs.schemas.contains_key(&c.schema_id) {
            c.schema_id
        } else {
            0
        };
        w.add_channel_with_id(c.id, sid, &c.topic, &c.message_encoding, &c.metadata)?;
    }
    for (name, map) in &defs.metadata {
        w.write_metadata(&mcap::records::Metadata {
            name: name.clone(),
            metadata: map.clone(),
        })?;
    }
    let mut v = RecoverVisit {
        w,
        known: &defs.channels,
        written: 0,
        orphans: 0,
        last: None,
        err: None,
    };
    let scan = scan(input, limits, &mut v)?;
    if let Some(e) = v.err {
        return Err(e);
    }
    v.w.finish()?;
    drop(v.w);
    let output_bytes = std::fs::metadata(output).map(|m| m.len()).unwrap_or(0);
    Ok(RecoverReport {
        messages: v.written,
        orphan_messages: v.orphans,
        chunks: scan.chunks,
        bad_chunks: scan.bad_chunks,
        damages: scan.damages,
        output_bytes,
        last_log_time_ns: v.last,
    })
}

/// Result of [`diff`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum DiffOutcome {
    /// Same topics, schemas and message contents at the same log times.
    Identical {
        /// Messages compared.
        messages: u64,
    },
    /// The first difference (earliest log time over all topics).
    Different {
        /// Topic.
        topic: String,
        /// Log time of the first differing message (none: a whole-channel difference).
        log_time_ns: Option<u64>,
        /// What differs.
        what: String,
    },
}

/// Compare the message contents of two logs, topic by topic, in log-time order.
/// Topics in `ignore_topics` are skipped (e.g. [`crate::recorder::STATS_TOPIC`]).
///
/// # Errors
/// When either file cannot be read at all.
pub fn diff(
    a: impl AsRef<Path>,
    b: impl AsRef<Path>,
    ignore_topics: &[&str],
    limits: ReadLimits,
) -> Result<DiffOutcome, LogError> {
    diff_topics(a, b, ignore_topics, &[], limits)
}

/// [`diff`] over only the topics in `only_topics` (all when empty; a topic of
/// `only_topics` absent from both logs is a difference), less `ignore_topics`: to
/// compare the channels a replay recomputed.
///
/// # Errors
/// When either file cannot be read at all.
pub fn diff_topics(
    a: impl AsRef<Path>,
    b: impl AsRef<Path>,
    ignore_topics: &[&str],
    only_topics: &[&str],
    limits: ReadLimits,
) -> Result<DiffOutcome, LogError> {
    let a = read_messages(a, limits)?;
    let b = read_messages(b, limits)?;
    let ta = by_topic(&a, ignore_topics, only_topics);
    let tb = by_topic(&b, ignore_topics, only_topics);
    if let Some(t) = only_topics
        .iter()
        .find(|t| !ta.contains_key(**t) && !tb.contains_key(**t))
    {
        return Ok(DiffOutcome::Different {
            topic: (*t).to_string(),
            log_time_ns: None,
            what: "channel in neither log".into(),
        });
    }
    compare(&ta, &tb)
}

type Chan<'x> = (String, Vec<&'x OwnedMessage>);

fn by_topic<'c>(
    c: &'c LogContents,
    ignore_topics: &[&str],
    only_topics: &[&str],
) -> BTreeMap<String, Chan<'c>> {
    let mut m: BTreeMap<String, Chan<'c>> = BTreeMap::new();
    for ch in c.channels.values() {
        if ignore_topics.contains(&ch.topic.as_str())
            || (!only_topics.is_empty() && !only_topics.contains(&ch.topic.as_str()))
        {
            continue;
        }
        let s = c.schemas.get(&ch.schema_id);
        let sig = format!(
            "{} / {} / {}",
            ch.message_encoding,
            s.map_or("", |s| s.encoding.as_str()),
            s.map_or("", |s| s.name.as_str())
        );
        m.insert(ch.topic.clone(), (sig, Vec::new()));
    }
    for msg in &c.messages {
        if let Some(ch) = c.channels.get(&msg.channel_id)
            && let Some(e) = m.get_mut(&ch.topic)
        {
            e.1.push(msg);
        }
    }
    for e in m.values_mut() {
        e.1.sort_by_key(|m| m.log_time);
    }
    m
}

fn compare(
    ta: &BTreeMap<String, Chan<'_>>,
    tb: &BTreeMap<String, Chan<'_>>,
) -> Result<DiffOutcome, LogError> {
    let mut first: Option<(u64, String, String)> = None;
    let mut consider = |t: u64, topic: &str, what: String| {
        if first.as_ref().is_none_or(|f| t < f.0) {
            first = Some((t, topic.to_string(), what));
        }
    };
    for (topic, (sa, ma)) in ta {
        let Some((sb, mb)) = tb.get(topic) else {
            return Ok(DiffOutcome::Different {
                topic: topic.clone(),
                log_time_ns: None,
                what: "channel only in A".into(),
            });
        };
        if sa != sb {
            return Ok(DiffOutcome::Different {
                topic: topic.clone(),
                log_time_ns: None,
                what: format!("schema differs: A {sa}, B {sb}"),
            });
        }
        let n = ma.len().min(mb.len());
        let mut found = false;
        for i in 0..n {
            let (x, y) = (ma[i], mb[i]);
            if x.log_time != y.log_time {
                consider(
                    x.log_time.min(y.log_time),
                    topic,
                    format!(
                        "message {i}: log time A {} ns, B {} ns",
                        x.log_time, y.log_time
                    ),
                );
                found = true;
                break;
            }
            if x.data != y.data {
                let at = x
                    .data
                    .iter()
                    .zip(&y.data)
                    .position(|(p, q)| p != q)
                    .unwrap_or(n);
                consider(
                    x.log_time,
                    topic,
                    format!(
                        "message {i}: content differs ({} vs {} bytes, first at byte {at})",
                        x.data.len(),
                        y.data.len()
                    ),
                );
                found = true;
                break;
            }
        }
        if !found && ma.len() != mb.len() {
            let (t, who) = if ma.len() > mb.len() {
                (ma[n].log_time, "A")
            } else {
                (mb[n].log_time, "B")
            };
            consider(
                t,
                topic,
                format!("{who} has more messages (A {}, B {})", ma.len(), mb.len()),
            );
        }
    }
    if let Some(topic) = tb.keys().find(|t| !ta.contains_key(*t)) {
        return Ok(DiffOutcome::Different {
            topic: topic.clone(),
            log_time_ns: None,
            what: "channel only in B".into(),
        });
    }
    Ok(match first {
        Some((t, topic, what)) => DiffOutcome::Different {
            topic,
            log_time_ns: Some(t),
            what,
        },
        None => DiffOutcome::Identical {
            messages: ta.values().map(|(_, m)| m.len() as u64).sum(),
        },
    })
}
