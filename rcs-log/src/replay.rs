//! Replay: feed logged sensor channels back into a hierarchy as writes to its external
//! blackboard entries, at the logged hierarchy time, on the simulated executor; the
//! hierarchy recomputes everything downstream (record it again with
//! [`crate::observe::HierarchyRecorder`] to compare with [`crate::diff`]).
//!
//! A message logged at time `t` is written just before the step at `t` runs, so the
//! nodes of that step see it, as they saw the sensor in the recorded run.

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

use rcs_core::{Hierarchy, HierarchyTime, Level, SimExecutor, SimOutcome};
use serde::de::DeserializeOwned;

use crate::LogError;
use crate::tools::LogContents;

/// Writes one logged message (its bytes) into the hierarchy at a time.
pub type Feed = Box<dyn FnMut(HierarchyTime, &[u8]) -> Result<(), String> + Send>;
type MakeFeed =
    Arc<dyn Fn(&Hierarchy, &str, &ChannelMeta<'_>) -> Result<Feed, LogError> + Send + Sync>;

/// The logged channel a message comes from, for decoders that depend on its schema
/// (an image from a ROS 2 bag or from a Foxglove channel).
#[derive(Debug, Clone, Copy)]
pub struct ChannelMeta<'a> {
    /// Topic.
    pub topic: &'a str,
    /// Schema name (empty when the channel has none).
    pub schema_name: &'a str,
    /// Message encoding (`json`, `cdr`, ...).
    pub message_encoding: &'a str,
}

/// Decoders by the entry's value type: how logged bytes become blackboard values.
#[derive(Clone, Default)]
pub struct Decoders {
    by_name: HashMap<&'static str, MakeFeed>,
}

impl Decoders {
    /// No decoders.
    pub fn new() -> Self {
        Self::default()
    }

    /// JSON decoders for the types [`crate::observe::Encoders::with_builtins`] records.
    pub fn with_builtins() -> Self {
        let mut d = Self::new();
        d.json::<f64>()
            .json::<f32>()
            .json::<u64>()
            .json::<i64>()
            .json::<u32>()
            .json::<i32>()
            .json::<bool>()
            .json::<String>()
            .json::<[f64; 2]>()
            .json::<[f64; 3]>()
            .json::<[f64; 4]>()
            .json::<Vec<f64>>();
        d
    }

    /// Decode entries of type `T` from JSON.
    pub fn json<T: DeserializeOwned + Send + Sync + 'static>(&mut self) -> &mut Self {
        self.custom::<T>(|b| serde_json::from_slice(b).map_err(|e| e.to_string()))
    }

    /// Decode entries of type `T` with `decode` (bytes only).
    pub fn custom<T: Send + Sync + 'static>(
        &mut self,
        decode: fn(&[u8]) -> Result<T, String>,
    ) -> &mut Self {
        self.with_channel::<T>(move |_m, b| decode(b))
    }

    /// Decode entries of type `T` with `decode(channel, bytes)`, which may look at the
    /// channel's schema (e.g. a camera image from CDR or JSON with
    /// [`crate::ros::ImageDecoder`]).
    pub fn with_channel<T: Send + Sync + 'static>(
        &mut self,
        decode: impl Fn(&ChannelMeta<'_>, &[u8]) -> Result<T, String> + Send + Sync + 'static,
    ) -> &mut Self {
        let decode = Arc::new(decode);
        let make: MakeFeed = Arc::new(move |h: &Hierarchy, entry: &str, m: &ChannelMeta<'_>| {
            let mut w = h
                .external_writer::<T>(entry)
                .map_err(|e| LogError::Config(format!("replay into `{entry}`: {e}")))?;
            let decode = Arc::clone(&decode);
            let (topic, schema, enc) = (
                m.topic.to_string(),
                m.schema_name.to_string(),
                m.message_encoding.to_string(),
            );
            let feed: Feed = Box::new(move |t, bytes| {
                let meta = ChannelMeta {
                    topic: &topic,
                    schema_name: &schema,
                    message_encoding: &enc,
                };
                let v = decode(&meta, bytes)?;
                w.write(t, v);
                Ok(())
            });
            Ok(feed)
        });
        self.by_name.insert(std::any::type_name::<T>(), make);
        self
    }

    /// Whether values of the type named `type_name` can be decoded.
    pub fn knows(&self, type_name: &str) -> bool {
        self.by_name.contains_key(type_name)
    }
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReplayReport {
    /// Messages of the mapped channels read from the log.
    pub messages_read: u64,
    /// Messages written into the hierarchy.
    pub messages_fed: u64,
    /// Hierarchy time at the end (ns).
    pub sim_time_ns: u64,
    /// Wall time of the replay (s).
    pub wall_s: f64,
    /// Whether the hierarchy safe-stopped.
    pub safe_stopped: bool,
    /// The `(topic, entry)` pairs fed.
    pub fed: Vec<(String, String)>,
    /// Subtracted from log times to get hierarchy times (0 for rcs logs; the first fed
    /// message's log time for foreign logs).
    pub time_offset_ns: u64,
}

/// The level of the node that wrote `topic` in the recorded run (from the log's
/// [`crate::observe::ENTRY_WRITERS_METADATA`]), `None` for writes from outside the
/// hierarchy or a log without the record.
fn writer_level(
    writers: Option<&std::collections::BTreeMap<String, String>>,
    topic: &str,
) -> Option<Level> {
    let v: serde_json::Value = serde_json::from_str(writers?.get(topic)?).ok()?;
    let level = v.get("level")?.as_str()?;
    Level::from_name(level).or_else(|| {
        serde_json::from_value::<Level>(serde_json::Value::String(level.to_string())).ok()
    })
}

/// Replay `log` into the hierarchy of `sim` as fast as possible; see [`replay_paced`].
///
/// # Errors
/// As [`replay_paced`].
pub fn replay(
    log: &LogContents,
    sim: &mut SimExecutor,
    map: &[(String, String)],
    decoders: &Decoders,
) -> Result<ReplayReport, LogError> {
    replay_paced(log, sim, map, decoders, None)
}

/// The `(topic, entry)` pairs a replay feeds: each pair of `map` (the log's `topic` into
/// external entry `entry`), and every other external entry `e` whose type has a decoder
/// from topic `/e` when the log has it (entries written by nodes the hierarchy does not
/// run).
pub fn feed_pairs(
    log: &LogContents,
    hierarchy: &Hierarchy,
    map: &[(String, String)],
    decoders: &Decoders,
) -> Vec<(String, String, bool)> {
    let mut pairs: Vec<(String, String, bool)> = map
        .iter()
        .map(|(t, e)| (t.clone(), e.clone(), true))
        .collect();
    for e in hierarchy.blackboard().entries() {
        let topic = format!("/{}", e.name);
        if decoders.knows(e.type_name)
            && !map.iter().any(|(_, entry)| entry == &e.name)
            && log.channel(&topic).is_some()
        {
            pairs.push((topic, e.name.clone(), false));
        }
    }
    pairs
}

/// Replay `log` into the hierarchy of `sim` (see [`feed_pairs`] for what is fed): each
/// message is written stamped with its log time `t`, just before the step at `t` runs
/// (as an external sensor wrote it) or, when the log says a node of a level lower than
/// every level of the replayed hierarchy wrote it, just after that step (in the
/// recorded run the levels above the writer ran before it at `t`, levels run from the
/// highest down), so the replayed nodes see each value in the cycle they saw it when
/// recorded. The run ends one nanosecond after the last message. With `speed = Some(x)` the replay keeps
/// hierarchy time at `x` times wall time (sleeping between messages); `None` runs as
/// fast as possible.
///
/// # Errors
/// When a mapped topic is absent, a mapped entry is not external or has no decoder, or
/// a message does not decode (the error names the topic and the time).
pub fn replay_paced(
    log: &LogContents,
    sim: &mut SimExecutor,
    map: &[(String, String)],
    decoders: &Decoders,
    speed: Option<f64>,
) -> Result<ReplayReport, LogError> {
    let t0 = Instant::now();
    let entries = sim.hierarchy().blackboard().entries();
    let pairs = feed_pairs(log, sim.hierarchy(), map, decoders);
    let mut feeds: HashMap<u16, (String, Feed, bool)> = HashMap::new();
    let mut fed_pairs = Vec::new();
    let writers = log.metadata(crate::observe::ENTRY_WRITERS_METADATA);
    let levels = sim.hierarchy().levels();
    for (topic, entry, explicit) in &pairs {
        let ch = log
            .channel(topic)
            .ok_or_else(|| LogError::Config(format!("replay: the log has no topic {topic}")))?;
        let info = entries
            .iter()
            .find(|e| &e.name == entry)
            .ok_or_else(|| LogError::Config(format!("replay: no entry `{entry}`")))?;
        let make = decoders.by_name.get(info.type_name).ok_or_else(|| {
            LogError::Config(format!(
                "replay: no decoder for `{entry}` of type {}",
                info.type_name
            ))
        })?;
        let meta = ChannelMeta {
            topic,
            schema_name: log.schema_of(ch.id).map_or("", |s| s.name.as_str()),
            message_encoding: &ch.message_encoding,
        };
        match make(sim.hierarchy(), entry, &meta) {
            Ok(feed) => {
                let late = writer_level(writers, topic)
                    .is_some_and(|w| !levels.is_empty() && levels.iter().all(|l| *l > w));
                feeds.insert(ch.id, (topic.clone(), feed, late));
                fed_pairs.push((topic.clone(), entry.clone()));
            }
            // Entries found by default that are not external are outputs: skip.
            Err(_) if !explicit => {}
            Err(e) => return Err(e),
        }
    }
    let mut msgs: Vec<_> = log
        .messages
        .iter()
        .filter(|m| feeds.contains_key(&m.channel_id))
        .collect();
    // Stable: messages of equal time keep their file order, those fed before the step
    // first.
    let late_ids: std::collections::HashSet<u16> = feeds
        .iter()
        .filter(|(_, f)| f.2)
        .map(|(id, _)| *id)
        .collect();
    msgs.sort_by_key(|m| (m.log_time, late_ids.contains(&m.channel_id)));
    // A foreign log (no rcs run metadata) keeps its own clock (Unix time, say): shift it
    // so its first fed message is at hierarchy time 0.
    let offset = if log.metadata(crate::recorder::RUN_METADATA).is_some() {
        0
    } else {
        msgs.first().map_or(0, |m| m.log_time)
    };
    let mut fed = 0u64;
    let mut safe_stopped = false;
    let mut last = None;
    let start_ns = sim.now().as_nanos();
    let pace = speed.filter(|s| s.is_finite() && *s > 0.0);
    for m in &msgs {
        let t = m.log_time - offset;
        if let Some(x) = pace {
            let due = t.saturating_sub(start_ns) as f64 / 1e9 / x;
            let now = t0.elapsed().as_secs_f64();
            if due > now {
                std::thread::sleep(std::time::Duration::from_secs_f64(due - now));
            }
        }
        let late = late_ids.contains(&m.channel_id);
        let until = if late {
            HierarchyTime(t).plus_nanos(1)
        } else {
            HierarchyTime(t)
        };
        if sim.run_until(until) == SimOutcome::SafeStopped {
            safe_stopped = true;
            break;
        }
        if let Some((topic, feed, _)) = feeds.get_mut(&m.channel_id) {
            feed(HierarchyTime(t), &m.data)
                .map_err(|e| LogError::decode(format!("{topic} at {} ns", m.log_time), e))?;
            fed += 1;
            last = Some(t);
        }
    }
    if let (false, Some(t)) = (safe_stopped, last) {
        // Run the step that sees the last input.
        safe_stopped = sim.run_until(HierarchyTime(t).plus_nanos(1)) == SimOutcome::SafeStopped;
    }
    Ok(ReplayReport {
        messages_read: msgs.len() as u64,
        messages_fed: fed,
        sim_time_ns: sim.now().as_nanos(),
        wall_s: t0.elapsed().as_secs_f64(),
        safe_stopped,
        fed: fed_pairs,
        time_offset_ns: offset,
    })
}
