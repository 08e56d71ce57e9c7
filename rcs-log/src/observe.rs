//! The adapter from the runtime's observation hook ([`rcs_core::Observer`]) to the
//! [`Recorder`]: every blackboard entry with a registered encoder becomes a channel, and
//! every node gets a `/command/<node>` and a `/status/<node>` channel.
//!
//! ```no_run
//! # fn demo(h: &rcs_core::Hierarchy) -> Result<(), rcs_log::LogError> {
//! use rcs_log::observe::{Encoders, HierarchyRecorder};
//! let mut enc = Encoders::with_builtins();
//! enc.json::<[f64; 3]>("rcs.Vec3");
//! let rec = HierarchyRecorder::start(h, "run.mcap", Default::default(), &enc, &Default::default())?;
//! // ... run the hierarchy ...
//! let report = rec.finish()?;
//! # Ok(()) }
//! ```
//!
//! On the cycle thread the observer does a hash lookup and clones two `Arc`s per write
//! (the value and its encoder); a status report allocates one small `Arc`. Encoding,
//! compression and I/O happen on the recorder's thread.

use std::any::{Any, TypeId};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::{Arc, OnceLock};

use rcs_core::{CommandEvent, Hierarchy, Observer, Stamped, StatusEvent, StatusState, WriteEvent};
use serde::Serialize;

use crate::ChannelSpec;
use crate::LogError;
use crate::recorder::{
    ChannelId, Decimation, PauseSwitch, Producer, RecordReport, Recorder, RecorderConfig,
};
use crate::schema::{ChannelKind, ErasedEncoder, ImageEncoding, Payload};

/// Name of the metadata record written at the end of a hierarchy recording: for each
/// entry's channel, `{"level": .., "node": ..}` of the node that wrote it (`<external>`
/// for writes from outside; empty when never written).
pub const ENTRY_WRITERS_METADATA: &str = "rcs.entry_writers";

#[derive(Clone)]
struct Codec {
    kind: ChannelKind,
    value: ErasedEncoder,
    command: ErasedEncoder,
}

/// A further channel recorded from every entry of one type (`/<entry>/<suffix>`).
#[derive(Clone)]
struct Extra {
    suffix: String,
    kind: ChannelKind,
    value: ErasedEncoder,
}

/// Encoders by value type: which blackboard entries and commands get recorded, and how.
#[derive(Clone, Default)]
pub struct Encoders {
    by_id: HashMap<TypeId, Codec>,
    extras: HashMap<TypeId, Vec<Extra>>,
    by_name: HashMap<&'static str, TypeId>,
}

fn stamped<T: 'static>(v: &(dyn Any + Send + Sync)) -> Result<&Stamped<T>, String> {
    v.downcast_ref::<Stamped<T>>()
        .ok_or_else(|| format!("value is not a {}", std::any::type_name::<T>()))
}

impl Encoders {
    /// No encoders.
    pub fn new() -> Self {
        Self::default()
    }

    /// JSON encoders for the plain types: `f64`, `f32`, `u64`, `i64`, `u32`, `i32`,
    /// `bool`, `String`, `[f64; 2..=4]`, `Vec<f64>`.
    pub fn with_builtins() -> Self {
        let mut e = Self::new();
        e.json::<f64>("rcs.f64")
            .json::<f32>("rcs.f32")
            .json::<u64>("rcs.u64")
            .json::<i64>("rcs.i64")
            .json::<u32>("rcs.u32")
            .json::<i32>("rcs.i32")
            .json::<bool>("rcs.bool")
            .json::<String>("rcs.String")
            .json::<[f64; 2]>("rcs.Vec2")
            .json::<[f64; 3]>("rcs.Vec3")
            .json::<[f64; 4]>("rcs.Vec4")
            .json::<Vec<f64>>("rcs.VecF64");
        e
    }

    /// Record values of type `T` as JSON with a permissive schema named `schema_name`.
    pub fn json<T: Serialize + Send + Sync + 'static>(&mut self, schema_name: &str) -> &mut Self {
        let value: ErasedEncoder = Arc::new(|v, _t, _i, out| {
            serde_json::to_writer(out, &stamped::<T>(v)?.value).map_err(|e| e.to_string())
        });
        let command: ErasedEncoder = Arc::new(|v, _t, _i, out| {
            let s = stamped::<T>(v)?;
            out.extend_from_slice(format!(r#"{{"serial":{},"value":"#, s.seq).as_bytes());
            serde_json::to_writer(&mut *out, &s.value).map_err(|e| e.to_string())?;
            out.push(b'}');
            Ok(())
        });
        self.insert::<T>(Codec {
            kind: ChannelKind::json(schema_name),
            value,
            command,
        });
        self
    }

    /// Record values of type `T` on channels of `kind`, encoded by `encode(value,
    /// log_time_ns, image_encoding, out)` on the writer thread (for images, call
    /// [`crate::schema::encode_image_parts`]).
    pub fn custom<T: Send + Sync + 'static>(
        &mut self,
        kind: ChannelKind,
        encode: fn(&T, u64, ImageEncoding, &mut Vec<u8>) -> Result<(), String>,
    ) -> &mut Self {
        let f: ErasedEncoder =
            Arc::new(move |v, t, i, out| encode(&stamped::<T>(v)?.value, t, i, out));
        self.insert::<T>(Codec {
            kind,
            value: Arc::clone(&f),
            command: f,
        });
        self
    }

    /// Also record every entry of type `T` on a second channel `/<entry>/<suffix>` of
    /// `kind` (e.g. a flow field as a colour picture beside its numbers).
    pub fn also<T: Send + Sync + 'static>(
        &mut self,
        suffix: &str,
        kind: ChannelKind,
        encode: fn(&T, u64, ImageEncoding, &mut Vec<u8>) -> Result<(), String>,
    ) -> &mut Self {
        let value: ErasedEncoder =
            Arc::new(move |v, t, i, out| encode(&stamped::<T>(v)?.value, t, i, out));
        self.extras
            .entry(TypeId::of::<T>())
            .or_default()
            .push(Extra {
                suffix: suffix.trim_matches('/').to_string(),
                kind,
                value,
            });
        self.by_name
            .insert(std::any::type_name::<T>(), TypeId::of::<T>());
        self
    }

    fn insert<T: 'static>(&mut self, c: Codec) {
        self.by_id.insert(TypeId::of::<T>(), c);
        self.by_name
            .insert(std::any::type_name::<T>(), TypeId::of::<T>());
    }
}

/// What to record beyond the defaults.
#[derive(Debug, Clone, Default)]
pub struct RecordOptions {
    /// Decimation by entry name (or `/command/<node>`, `/status/<node>` topic).
    pub decimation: BTreeMap<String, Decimation>,
    /// Clock mode written into the metadata (`simulated`, `real_time`, `replay`).
    pub clock_mode: String,
    /// Leave out the command and status channels.
    pub skip_links: bool,
}

struct Route {
    channel: ChannelId,
    encode: ErasedEncoder,
}

struct RecordingObserver {
    producer: Producer,
    /// Per entry: its channels, and the index of its slot in `writers`.
    writes: HashMap<String, (Vec<Route>, usize)>,
    /// The writing node of each recorded entry, set at its first write.
    writers: Arc<Vec<OnceLock<String>>>,
    commands: HashMap<String, ChannelId>,
    statuses: HashMap<String, ChannelId>,
    command_codecs: HashMap<TypeId, ErasedEncoder>,
    null_command: ErasedEncoder,
}

#[derive(Serialize)]
struct StatusMsg {
    serial: u64,
    state: StatusState,
    progress: f32,
}

impl Observer for RecordingObserver {
    fn on_write(&self, e: &WriteEvent<'_>) {
        if self.producer.is_paused() {
            return;
        }
        if let Some((routes, slot)) = self.writes.get(e.entry) {
            if let Some(w) = self.writers.get(*slot) {
                // Allocates once per entry, at its first write.
                w.get_or_init(|| e.writer_name.to_string());
            }
            for r in routes {
                self.producer.push(
                    r.channel,
                    e.time.as_nanos(),
                    Payload::Erased {
                        value: Arc::clone(e.value),
                        encode: Arc::clone(&r.encode),
                    },
                );
            }
        }
    }
    fn on_command(&self, e: &CommandEvent<'_>) {
        if self.producer.is_paused() {
            return;
        }
        if let Some(&ch) = self.commands.get(e.subordinate) {
            let encode = self
                .command_codecs
                .get(&e.type_id)
                .unwrap_or(&self.null_command);
            self.producer.push(
                ch,
                e.time.as_nanos(),
                Payload::Erased {
                    value: Arc::clone(e.value),
                    encode: Arc::clone(encode),
                },
            );
        }
    }
    fn on_status(&self, e: &StatusEvent<'_>) {
        if self.producer.is_paused() {
            return;
        }
        if let Some(&ch) = self.statuses.get(e.node) {
            self.producer.push(
                ch,
                e.time.as_nanos(),
                Payload::Json(Arc::new(StatusMsg {
                    serial: e.serial,
                    state: e.state.clone(),
                    progress: e.progress,
                })),
            );
        }
    }
}

/// A recording of a hierarchy: the recorder plus the observer installed on it.
pub struct HierarchyRecorder {
    recorder: Recorder,
    /// `(entry, topics)` of the recorded entries, in the order of `writers`.
    entry_topics: Vec<(String, Vec<String>)>,
    writers: Arc<Vec<OnceLock<String>>>,
    node_levels: HashMap<String, String>,
    /// Entries left out because no encoder knows their type: `(entry, type name)`.
    pub unrecorded: Vec<(String, &'static str)>,
}

impl HierarchyRecorder {
    /// Declare the channels of `hierarchy` (entries with an encoder, command and status
    /// of every node), store its text, seed and clock mode in the log, start the
    /// recorder on `path` and install the observer. Channels added to `config` by hand
    /// are kept (push to them through [`HierarchyRecorder::producer`]).
    ///
    /// # Errors
    /// When the recorder cannot start or an observer is already installed.
    pub fn start(
        hierarchy: &Hierarchy,
        path: impl AsRef<Path>,
        mut config: RecorderConfig,
        encoders: &Encoders,
        options: &RecordOptions,
    ) -> Result<HierarchyRecorder, LogError> {
        if config.run.hierarchy.is_empty() {
            config.run.hierarchy = hierarchy.source_text().unwrap_or_default().to_string();
        }
        config.run.seed.get_or_insert(hierarchy.seed());
        if config.run.clock_mode.is_empty() {
            config.run.clock_mode = options.clock_mode.clone();
        }
        config
            .run
            .extra
            .insert("hierarchy_name".into(), hierarchy.name().to_string());
        let diag = hierarchy.diagnostics();
        let dec = |topic: &str| options.decimation.get(topic).copied().unwrap_or_default();
        let mut writes: HashMap<String, (Vec<Route>, usize)> = HashMap::new();
        let mut entry_topics = Vec::new();
        let mut unrecorded = Vec::new();
        for e in hierarchy.blackboard().entries() {
            let id = encoders.by_name.get(e.type_name);
            let codec = id.and_then(|id| encoders.by_id.get(id));
            let extras = id.and_then(|id| encoders.extras.get(id));
            if codec.is_none() && extras.is_none() {
                unrecorded.push((e.name.clone(), e.type_name));
                continue;
            }
            let topic = format!("/{}", e.name);
            // The command line's table first (by entry name, then topic), then the
            // hierarchy file's `record_every` / `record_max_hz`.
            let decimation = options
                .decimation
                .get(&e.name)
                .or_else(|| options.decimation.get(&topic))
                .copied()
                .or_else(|| {
                    hierarchy.record_rate(&e.name).map(|r| match r {
                        rcs_core::RecordRate::EveryNth(n) => Decimation::EveryNth(n),
                        rcs_core::RecordRate::MaxHz(f) => Decimation::MaxHz(f),
                    })
                })
                .unwrap_or_default();
            let mut routes = Vec::new();
            let mut topics = Vec::new();
            if let Some(codec) = codec {
                let channel = config.add_channel(
                    ChannelSpec::new(&topic, codec.kind.clone()).decimated(decimation),
                );
                routes.push(Route {
                    channel,
                    encode: Arc::clone(&codec.value),
                });
                topics.push(topic.clone());
            }
            for x in extras.into_iter().flatten() {
                let t = format!("{topic}/{}", x.suffix);
                let d = options.decimation.get(&t).copied().unwrap_or(decimation);
                let channel = config.add_channel(ChannelSpec::new(&t, x.kind.clone()).decimated(d));
                routes.push(Route {
                    channel,
                    encode: Arc::clone(&x.value),
                });
                topics.push(t);
            }
            writes.insert(e.name.clone(), (routes, entry_topics.len()));
            entry_topics.push((e.name.clone(), topics));
        }
        let writers: Arc<Vec<OnceLock<String>>> =
            Arc::new(entry_topics.iter().map(|_| OnceLock::new()).collect());
        let mut commands = HashMap::new();
        let mut statuses = HashMap::new();
        if !options.skip_links {
            for n in &diag.nodes {
                let level = n.level.name();
                let ct = format!("/command/{}", n.name);
                let st = format!("/status/{}", n.name);
                let c = config.add_channel(
                    ChannelSpec::new(&ct, ChannelKind::json("rcs.Command"))
                        .produced_by(level, "")
                        .decimated(dec(&ct)),
                );
                let s = config.add_channel(
                    ChannelSpec::new(&st, ChannelKind::json("rcs.Status"))
                        .produced_by(level, n.name.clone())
                        .decimated(dec(&st)),
                );
                commands.insert(n.name.clone(), c);
                statuses.insert(n.name.clone(), s);
            }
        }
        let recorder = Recorder::start(path, config)?;
        let null_command: ErasedEncoder = Arc::new(|_v, _t, _i, out| {
            out.extend_from_slice(br#"{"value":null}"#);
            Ok(())
        });
        let observer = RecordingObserver {
            producer: recorder.producer(),
            writes,
            writers: Arc::clone(&writers),
            commands,
            statuses,
            command_codecs: encoders
                .by_id
                .iter()
                .map(|(k, c)| (*k, Arc::clone(&c.command)))
                .collect(),
            null_command,
        };
        hierarchy
            .set_observer(Arc::new(observer))
            .map_err(|e| LogError::Config(format!("installing the observer: {e}")))?;
        Ok(HierarchyRecorder {
            recorder,
            entry_topics,
            writers,
            node_levels: diag
                .nodes
                .iter()
                .map(|n| (n.name.clone(), n.level.name().to_string()))
                .collect(),
            unrecorded,
        })
    }

    /// A producer for channels added to the config by hand.
    pub fn producer(&self) -> Producer {
        self.recorder.producer()
    }

    /// A switch that pauses and resumes the recording from any thread (see
    /// [`PauseSwitch`]); while paused the observer returns before looking anything up.
    pub fn pause_switch(&self) -> PauseSwitch {
        self.recorder.pause_switch()
    }

    /// Finish the log (see [`Recorder::finish`]). Pushes that arrive afterwards (the
    /// hierarchy still running) are rejected and counted.
    ///
    /// # Errors
    /// As [`Recorder::finish`].
    pub fn finish(self) -> Result<RecordReport, LogError> {
        let mut map = BTreeMap::new();
        for ((_, topics), w) in self.entry_topics.iter().zip(self.writers.iter()) {
            let node = w.get().map_or("", String::as_str);
            let level = self.node_levels.get(node).map_or("", String::as_str);
            for t in topics {
                map.insert(
                    t.clone(),
                    serde_json::json!({"level": level, "node": node}).to_string(),
                );
            }
        }
        self.recorder
            .finish_with(vec![(ENTRY_WRITERS_METADATA.to_string(), map)])
    }
}
