//! Hierarchy descriptions: the raw configuration (from a RON file or the builder API)
//! and its validation into a runnable [`Hierarchy`].
//!
//! A [`HierarchyConfig`] is what a file says, unchecked, with locations. [`build`]
//! checks it against a [`Registry`] and reports **every** problem at once
//! ([`ConfigErrors`], each with file:line:column and what was expected), or returns a
//! [`Hierarchy`] that is valid by construction.
//!
//! The builder API produces the same configuration in code:
//!
//! ```
//! use rcs_core::*;
//! let registry = Registry::with_builtins();
//! let h = HierarchyConfig::new("demo")
//!     .level(Level::Servo, PeriodSpec::Hz(1000.0))
//!     .level(Level::Prim, PeriodSpec::Millis(50.0))
//!     .node(NodeConfig::kind("ticks", "counter", Level::Servo).wire("out", "count"))
//!     .node(NodeConfig::kind("copy", "relay_u64", Level::Prim).wire("in", "count").wire("out", "copy"))
//!     .build(&registry)
//!     .unwrap();
//! assert_eq!(h.levels(), vec![Level::Servo, Level::Prim]);
//! ```

use std::collections::{BTreeMap, BTreeSet};
use std::sync::Arc;
use std::time::Duration;

use serde::{Deserialize, Serialize};

use crate::blackboard::{Blackboard, ErasedEntry};
use crate::command::ErasedCommandCell;
use crate::error::{ConfigError, ConfigErrors, Loc};
use crate::hierarchy::{Hierarchy, LevelRt, NodeRt, NodeState};
use crate::node::{Bound, Maker, NodeDecl, PortKind, Ports, Role};
use crate::observe::ObserverSlot;
use crate::registry::{Params, Registry};
use crate::time::{Level, Period};

/// What happens when a node faults (returns an error or panics).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum FaultPolicy {
    /// The node's level stops cycling; other levels go on.
    HaltLevel,
    /// The node is stopped and started again at its next due cycle.
    RestartNode,
    /// Every node is stopped (their `stop` hooks leave things safe) and the run ends.
    SafeStop,
}

/// What a real-time level does when a cycle ends after the next deadline.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum OverrunPolicy {
    /// Skip the missed deadlines and wait for the next future one (time stays on the
    /// grid; the missed cycles are counted as skipped).
    Skip,
    /// Run the missed cycles back to back until caught up (every cycle runs, late).
    CatchUp,
    /// Treat the overrun as a fault of the level (halt it; queue a fault event).
    Fault,
}

/// Where a real-time run places its cycles' deadlines on the clock (file field
/// `cycle_phase`).
///
/// Linux's periodic tick interrupt fires at whole multiples of its period (1, 4 or 10 ms
/// for `HZ` 1000, 250 or 100) of `CLOCK_MONOTONIC`; on a CPU that is not `nohz_full`
/// it also interrupts a level thread spinning to its deadline, and one landing in the
/// last microseconds before a deadline makes that cycle start late by the tick's cost
/// (~10 us in a virtual machine). With a 1 ms servo and a 4 ms tick that is every fourth
/// cycle, for the whole run, when the start happens to fall on that phase.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize)]
pub enum CyclePhase {
    /// Deadlines halfway between whole milliseconds (half the greatest common divisor
    /// of 1 ms and the levels' periods after each millisecond), as far as they can be
    /// from the tick. File: `cycle_phase: avoid_tick`.
    #[default]
    AvoidTick,
    /// Deadlines wherever the start line falls (when the last level thread is set up).
    /// File: `cycle_phase: free`.
    Free,
    /// Deadlines this long after each whole millisecond (below 1 ms). File:
    /// `cycle_phase: 250` (microseconds).
    Offset(Duration),
}

/// A period as written, before validation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PeriodSpec {
    /// Milliseconds (`period_ms`).
    Millis(f64),
    /// A rate (`rate_hz`).
    Hz(f64),
    /// Nanoseconds.
    Nanos(u64),
    /// The level's default period.
    Default,
}

/// One level as written.
#[derive(Clone, Debug)]
pub struct LevelConfig {
    /// The level.
    pub level: Level,
    /// Its period.
    pub period: PeriodSpec,
    /// Overrun policy in real time (default `Skip`).
    pub overrun: OverrunPolicy,
    /// Final busy-wait before each real-time deadline (default 100 us for servo, 0
    /// above; sized at run time when `thread.auto_spin`).
    pub spin: Option<Duration>,
    /// Real-time thread set-up of this level (see [`crate::realtime`]).
    pub thread: ThreadOptions,
    /// Where it is written.
    pub loc: Option<Loc>,
}

/// Real-time set-up of one level's thread in the real-time executor, each tried and
/// reported (granted or refused), never a failure. None by default.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ThreadOptions {
    /// `SCHED_FIFO` at this priority (1..=99; file field `rt_priority`).
    pub rt_priority: Option<u8>,
    /// Pin the thread to this CPU (0-based; file field `cpu`).
    pub cpu: Option<usize>,
    /// Size the level's final spin from its thread's measured wake-up latency at the
    /// start of each real-time run, instead of the configured `spin` (file:
    /// `spin_us: auto`; see [`crate::rt::auto_spin`]).
    pub auto_spin: bool,
}

/// One blackboard entry's options as written (entries need not be listed: every wired
/// port makes its entry).
#[derive(Clone, Debug, Default)]
pub struct EntryConfig {
    /// Name.
    pub name: String,
    /// Values of history to keep (at least what readers ask for).
    pub history: usize,
    /// Written from outside the hierarchy (a test, replay), not by a node.
    pub external: bool,
    /// How a recorder should thin this entry's channel (`record_every` /
    /// `record_max_hz` in the file); `None` records every write. The runtime itself
    /// ignores it; recorders read it through [`Hierarchy::record_rate`].
    pub record: Option<RecordRate>,
    /// Where it is written.
    pub loc: Option<Loc>,
}

/// How a recorder thins one entry's channel (see [`EntryConfig::record`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum RecordRate {
    /// Record every Nth write (N >= 1).
    EveryNth(u32),
    /// Record at most this many writes per second of hierarchy time (> 0).
    MaxHz(f64),
}

impl RecordRate {
    /// Checks the rate: N >= 1, or a finite frequency > 0.
    ///
    /// # Errors
    /// A message naming the bad value.
    pub fn validate(&self) -> Result<(), String> {
        match *self {
            RecordRate::EveryNth(0) => Err("`record_every` 0: expected 1 or more".into()),
            RecordRate::MaxHz(f) if !(f.is_finite() && f > 0.0) => Err(format!(
                "`record_max_hz` {f}: expected a finite frequency > 0"
            )),
            _ => Ok(()),
        }
    }
}

/// Where a node comes from.
pub enum NodeSource {
    /// A registered kind and its parameters.
    Kind {
        /// The kind name.
        kind: String,
        /// Its parameters.
        params: Params,
    },
    /// A node constructed in code.
    Decl(Box<NodeDecl>),
}

/// One node as written.
pub struct NodeConfig {
    /// Unique name.
    pub name: String,
    /// Kind or instance.
    pub source: NodeSource,
    /// Level.
    pub level: Level,
    /// Runs every `every`-th cycle of its level (default 1).
    pub every: u64,
    /// Role, if written (checked against the kind's).
    pub role: Option<Role>,
    /// Port name to entry/queue name (unwired ports use the port name).
    pub wires: Vec<(String, String, Option<Loc>)>,
    /// Overrides the hierarchy's fault policy.
    pub fault_policy: Option<FaultPolicy>,
    /// Where the node starts.
    pub loc: Option<Loc>,
    /// Where its `kind` is.
    pub kind_loc: Option<Loc>,
    /// Where its `level` is.
    pub level_loc: Option<Loc>,
    /// Where its `every` is.
    pub every_loc: Option<Loc>,
    /// Where its `params` are.
    pub params_loc: Option<Loc>,
    /// Where its `role` is.
    pub role_loc: Option<Loc>,
}

impl NodeConfig {
    /// A node of registered kind `kind` at `level` (no params: defaults).
    pub fn kind(name: &str, kind: &str, level: Level) -> Self {
        Self::with(
            name,
            NodeSource::Kind {
                kind: kind.into(),
                params: Params::none(),
            },
            level,
        )
    }
    /// A node constructed in code.
    pub fn decl(name: &str, decl: NodeDecl, level: Level) -> Self {
        Self::with(name, NodeSource::Decl(Box::new(decl)), level)
    }
    fn with(name: &str, source: NodeSource, level: Level) -> Self {
        NodeConfig {
            name: name.into(),
            source,
            level,
            every: 1,
            role: None,
            wires: Vec::new(),
            fault_policy: None,
            loc: None,
            kind_loc: None,
            level_loc: None,
            every_loc: None,
            params_loc: None,
            role_loc: None,
        }
    }
    /// Sets the parameters (kind nodes only).
    pub fn params(mut self, params: Params) -> Self {
        if let NodeSource::Kind { params: p, .. } = &mut self.source {
            *p = params;
        }
        self
    }
    /// Wires port `port` to entry (or queue) `entry`.
    pub fn wire(mut self, port: &str, entry: &str) -> Self {
        self.wires.push((port.into(), entry.into(), None));
        self
    }
    /// Runs every `n`-th cycle of the level.
    pub fn every(mut self, n: u64) -> Self {
        self.every = n;
        self
    }
    /// Sets this node's fault policy.
    pub fn fault_policy(mut self, p: FaultPolicy) -> Self {
        self.fault_policy = Some(p);
        self
    }
}

/// One command link as written: superior's port to subordinate.
#[derive(Clone, Debug)]
pub struct LinkConfig {
    /// The superior BG.
    pub superior: String,
    /// Its command port (None: its only one).
    pub port: Option<String>,
    /// The subordinate.
    pub subordinate: String,
    /// Where it is written.
    pub loc: Option<Loc>,
}

/// A whole hierarchy as written, before validation.
pub struct HierarchyConfig {
    /// Name.
    pub name: String,
    /// Seed for nodes' random numbers.
    pub seed: u64,
    /// Default fault policy (default `SafeStop`).
    pub fault_policy: FaultPolicy,
    /// Levels (none: the levels the nodes use, at their default periods).
    pub levels: Vec<LevelConfig>,
    /// Entry options.
    pub entries: Vec<EntryConfig>,
    /// Nodes.
    pub nodes: Vec<NodeConfig>,
    /// Command links.
    pub links: Vec<LinkConfig>,
    /// Capacity of the system event queue (faults, restarts).
    pub event_capacity: usize,
    /// Lock the process's memory (`mlockall`) when a real-time run starts (tried and
    /// reported, see [`crate::realtime`]; file field `lock_memory`).
    pub lock_memory: bool,
    /// Where real-time runs place the deadlines (file field `cycle_phase`).
    pub cycle_phase: CyclePhase,
    /// The file it came from.
    pub file: Option<Arc<str>>,
    /// The file's text (kept for recorders' metadata).
    pub text: Option<Arc<str>>,
    /// Nodes the file parser dropped because of errors (links to them are not
    /// reported again as dangling).
    pub ignored_nodes: Vec<String>,
    /// Errors found while parsing the file; [`build`] reports them with its own.
    pub parse_errors: Vec<ConfigError>,
    /// Some nodes could not be read: `build` then does not report missing writers or
    /// dangling links, which would only be consequences.
    pub incomplete: bool,
}

impl HierarchyConfig {
    /// An empty hierarchy.
    pub fn new(name: &str) -> Self {
        HierarchyConfig {
            name: name.into(),
            seed: 0,
            fault_policy: FaultPolicy::SafeStop,
            levels: Vec::new(),
            entries: Vec::new(),
            nodes: Vec::new(),
            links: Vec::new(),
            event_capacity: 256,
            lock_memory: false,
            cycle_phase: CyclePhase::AvoidTick,
            file: None,
            text: None,
            ignored_nodes: Vec::new(),
            parse_errors: Vec::new(),
            incomplete: false,
        }
    }
    /// Adds a level.
    pub fn level(mut self, level: Level, period: PeriodSpec) -> Self {
        self.levels.push(LevelConfig {
            level,
            period,
            overrun: OverrunPolicy::Skip,
            spin: None,
            thread: ThreadOptions::default(),
            loc: None,
        });
        self
    }
    /// Adds a level with all options.
    pub fn level_config(mut self, level: LevelConfig) -> Self {
        self.levels.push(level);
        self
    }
    /// Adds a node.
    pub fn node(mut self, node: NodeConfig) -> Self {
        self.nodes.push(node);
        self
    }
    /// Adds a command link from `superior`'s `port` to `subordinate`.
    pub fn link(mut self, superior: &str, port: &str, subordinate: &str) -> Self {
        self.links.push(LinkConfig {
            superior: superior.into(),
            port: Some(port.into()),
            subordinate: subordinate.into(),
            loc: None,
        });
        self
    }
    /// Sets an entry's history depth.
    pub fn history(mut self, entry: &str, depth: usize) -> Self {
        self.entries.push(EntryConfig {
            name: entry.into(),
            history: depth,
            ..EntryConfig::default()
        });
        self
    }
    /// Asks recorders to thin an entry's channel.
    pub fn record_rate(mut self, entry: &str, rate: RecordRate) -> Self {
        self.entries.push(EntryConfig {
            name: entry.into(),
            record: Some(rate),
            ..EntryConfig::default()
        });
        self
    }
    /// Declares an entry written from outside the hierarchy.
    pub fn external(mut self, entry: &str) -> Self {
        self.entries.push(EntryConfig {
            name: entry.into(),
            external: true,
            ..EntryConfig::default()
        });
        self
    }
    /// Sets the seed.
    pub fn seed(mut self, seed: u64) -> Self {
        self.seed = seed;
        self
    }
    /// Sets the default fault policy.
    pub fn fault_policy(mut self, p: FaultPolicy) -> Self {
        self.fault_policy = p;
        self
    }
    /// Validates and builds (see [`build`]).
    ///
    /// # Errors
    /// Every problem found, located.
    pub fn build(self, registry: &Registry) -> Result<Hierarchy, ConfigErrors> {
        build(self, registry)
    }
}

struct Errs {
    file: Option<Arc<str>>,
    list: Vec<ConfigError>,
}

impl Errs {
    fn push(&mut self, loc: Option<Loc>, code: &'static str, message: String) {
        self.list.push(ConfigError {
            file: self.file.clone(),
            loc,
            code,
            message,
        });
    }
}

struct Built {
    name: String,
    level: Level,
    every: u64,
    decl: NodeDecl,
    kind: String,
    targets: Vec<String>,
    policy: FaultPolicy,
    loc: Option<Loc>,
}

fn period_of(spec: PeriodSpec, level: Level) -> Result<Period, crate::Error> {
    match spec {
        PeriodSpec::Millis(ms) => Period::from_millis_f64(ms),
        PeriodSpec::Hz(hz) => Period::from_hz(hz),
        PeriodSpec::Nanos(ns) => Period::from_nanos(ns),
        PeriodSpec::Default => Ok(level.default_period()),
    }
}

/// FNV-1a of a name, mixed with the seed (stable across platforms and versions).
pub(crate) fn node_seed(seed: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    let mut z = h ^ seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Validates `config` against `registry` and builds the hierarchy: constructs every
/// node, wires entries, command links and queues, and calls each node's `configure`.
///
/// # Errors
/// Every problem found, each located (when the config came from a file) and saying what
/// was expected: unknown kind, bad params, duplicate name, undeclared level, bad or
/// misordered periods, periods not whole multiples of the lowest level's, two writers of
/// an entry, no writer, type mismatch, unknown port, dangling or upward link, a BG with
/// two superiors, cycles in command links, a configure hook that failed.
pub fn build(config: HierarchyConfig, registry: &Registry) -> Result<Hierarchy, ConfigErrors> {
    let mut errs = Errs {
        file: config.file.clone(),
        list: config.parse_errors,
    };

    // ---- levels
    let mut level_cfgs = config.levels;
    if level_cfgs.is_empty() {
        let used: BTreeSet<Level> = config.nodes.iter().map(|n| n.level).collect();
        level_cfgs = used
            .into_iter()
            .map(|level| LevelConfig {
                level,
                period: PeriodSpec::Default,
                overrun: OverrunPolicy::Skip,
                spin: None,
                thread: ThreadOptions::default(),
                loc: None,
            })
            .collect();
    }
    let mut levels: BTreeMap<Level, (Period, &LevelConfig)> = BTreeMap::new();
    for lc in &level_cfgs {
        if levels.contains_key(&lc.level) {
            errs.push(
                lc.loc,
                "duplicate-level",
                format!(
                    "level {} is declared twice; expected each level once",
                    lc.level
                ),
            );
            continue;
        }
        if let Some(p) = lc.thread.rt_priority
            && !(1..=crate::realtime::MAX_RT_PRIORITY).contains(&p)
        {
            errs.push(
                lc.loc,
                "bad-rt-priority",
                format!(
                    "level {}: `rt_priority` {p} is not a SCHED_FIFO priority; expected 1..=99",
                    lc.level
                ),
            );
        }
        match period_of(lc.period, lc.level) {
            Ok(p) => {
                levels.insert(lc.level, (p, lc));
            }
            Err(e) => errs.push(lc.loc, "bad-period", format!("level {}: {e}", lc.level)),
        }
    }
    let base = levels.values().next().map(|(p, _)| *p);
    let mut below: Option<(Level, Period)> = None;
    for (level, (p, lc)) in &levels {
        if let Some((bl, bp)) = below
            && p < &bp
        {
            errs.push(
                lc.loc,
                "level-faster-than-below",
                format!(
                    "level {level} has period {p}, shorter than level {bl} below it ({bp}); expected a period of at least {bp}"
                ),
            );
        }
        if let Some(b) = base
            && p.as_nanos() % b.as_nanos() != 0
        {
            errs.push(
                lc.loc,
                "period-not-multiple",
                format!(
                    "level {level} has period {} ns, not a whole multiple of the lowest level's period ({} ns)",
                    p.as_nanos(),
                    b.as_nanos()
                ),
            );
        }
        below = Some((*level, *p));
    }

    let mut incomplete = config.incomplete;
    // ---- nodes
    let mut built: Vec<Built> = Vec::new();
    let mut names: BTreeMap<String, Option<Loc>> = BTreeMap::new();
    for nc in config.nodes {
        if let Some(prev) = names.get(&nc.name) {
            let at = prev.map(|l| format!(" (first at {l})")).unwrap_or_default();
            errs.push(
                nc.loc,
                "duplicate-node",
                format!(
                    "node name `{}` is used twice{at}; expected unique names",
                    nc.name
                ),
            );
            continue;
        }
        names.insert(nc.name.clone(), nc.loc);
        if !levels.contains_key(&nc.level) && !level_cfgs.iter().any(|l| l.level == nc.level) {
            let declared: Vec<&str> = level_cfgs.iter().map(|l| l.level.name()).collect();
            errs.push(
                nc.level_loc.or(nc.loc),
                "undeclared-level",
                format!(
                    "node `{}` is at level {}, which is not declared; declared levels: {}",
                    nc.name,
                    nc.level,
                    declared.join(", ")
                ),
            );
        }
        if nc.every == 0 {
            errs.push(
                nc.every_loc.or(nc.loc),
                "bad-every",
                format!(
                    "node `{}` has every: 0; expected a whole number >= 1",
                    nc.name
                ),
            );
        }
        let (decl, kind) = match nc.source {
            NodeSource::Decl(d) => (*d, "<code>".to_string()),
            NodeSource::Kind { kind, params } => match registry.construct(&kind, &params) {
                None => {
                    incomplete = true;
                    let known: Vec<&str> = registry.kinds().collect();
                    errs.push(
                        nc.kind_loc.or(nc.loc),
                        "unknown-kind",
                        format!(
                            "unknown node kind `{kind}` for node `{}`; registered kinds: {}",
                            nc.name,
                            known.join(", ")
                        ),
                    );
                    continue;
                }
                Some(Err(e)) => {
                    incomplete = true;
                    errs.push(
                        e.loc.or(nc.params_loc).or(nc.loc),
                        "bad-params",
                        format!("node `{}` (kind `{kind}`): {}", nc.name, e.reason),
                    );
                    continue;
                }
                Some(Ok(d)) => (d, kind),
            },
        };
        if let Some(r) = nc.role
            && r != decl.role
        {
            errs.push(
                nc.role_loc.or(nc.loc),
                "role-mismatch",
                format!(
                    "node `{}` is written as {r} but kind `{kind}` is {}",
                    nc.name, decl.role
                ),
            );
        }
        // ports of the declaration itself
        let mut seen = BTreeSet::new();
        for p in &decl.ports {
            if !seen.insert(p.name.clone()) {
                errs.push(
                    nc.loc,
                    "duplicate-port",
                    format!("node `{}` declares port `{}` twice", nc.name, p.name),
                );
            }
            if matches!(p.kind, PortKind::CommandIn | PortKind::CommandOut) && decl.role != Role::BG
            {
                errs.push(
                    nc.loc,
                    "command-port-not-bg",
                    format!(
                        "node `{}` is {} but declares command port `{}`; only BG nodes take or give commands",
                        nc.name, decl.role, p.name
                    ),
                );
            }
        }
        let mut targets: Vec<String> = decl.ports.iter().map(|p| p.name.clone()).collect();
        let mut wired = BTreeSet::new();
        for (port, entry, loc) in &nc.wires {
            if !wired.insert(port.clone()) {
                errs.push(
                    loc.or(nc.loc),
                    "duplicate-wire",
                    format!("node `{}` wires port `{port}` twice", nc.name),
                );
                continue;
            }
            match decl.ports.iter().position(|p| &p.name == port) {
                Some(i)
                    if !matches!(
                        decl.ports[i].kind,
                        PortKind::CommandIn | PortKind::CommandOut
                    ) =>
                {
                    targets[i] = entry.clone()
                }
                Some(_) => errs.push(
                    loc.or(nc.loc),
                    "wire-command-port",
                    format!(
                        "node `{}`: `{port}` is a command port; connect it in `links`, not `wires`",
                        nc.name
                    ),
                ),
                None => {
                    incomplete = true;
                    let ports: Vec<&str> = decl
                        .ports
                        .iter()
                        .filter(|p| !matches!(p.kind, PortKind::CommandIn | PortKind::CommandOut))
                        .map(|p| p.name.as_str())
                        .collect();
                    errs.push(
                        loc.or(nc.loc),
                        "unknown-port",
                        format!(
                            "node `{}` (kind `{kind}`) has no port `{port}`; its ports: {}",
                            nc.name,
                            if ports.is_empty() {
                                "none".into()
                            } else {
                                ports.join(", ")
                            }
                        ),
                    );
                }
            }
        }
        built.push(Built {
            name: nc.name,
            level: nc.level,
            every: nc.every.max(1),
            decl,
            kind,
            targets,
            policy: nc.fault_policy.unwrap_or(config.fault_policy),
            loc: nc.loc,
        });
    }

    // ---- entries and queues
    struct Use {
        node: usize,
        port: usize,
    }
    let mut writers: BTreeMap<String, Vec<Use>> = BTreeMap::new();
    let mut readers: BTreeMap<String, Vec<Use>> = BTreeMap::new();
    let mut senders: BTreeMap<String, Vec<Use>> = BTreeMap::new();
    let mut receivers: BTreeMap<String, Vec<Use>> = BTreeMap::new();
    for (ni, b) in built.iter().enumerate() {
        for (pi, p) in b.decl.ports.iter().enumerate() {
            let name = b.targets[pi].clone();
            let u = Use { node: ni, port: pi };
            match p.kind {
                PortKind::Write { .. } => writers.entry(name).or_default().push(u),
                PortKind::Read { .. } => readers.entry(name).or_default().push(u),
                PortKind::EventOut => senders.entry(name).or_default().push(u),
                PortKind::EventIn { .. } => receivers.entry(name).or_default().push(u),
                _ => {}
            }
        }
    }
    let port_of = |u: &Use| &built[u.node].decl.ports[u.port];
    let mut entry_cfg: BTreeMap<String, &EntryConfig> = BTreeMap::new();
    let mut record_rates: BTreeMap<String, RecordRate> = BTreeMap::new();
    for ec in &config.entries {
        if let Some(rate) = ec.record {
            match rate.validate() {
                Ok(()) => {
                    record_rates.insert(ec.name.clone(), rate);
                }
                Err(m) => errs.push(
                    ec.loc,
                    "bad-record-rate",
                    format!("entry `{}`: {m}", ec.name),
                ),
            }
        }
        if let Some(prev) = entry_cfg.get(&ec.name) {
            // builder calls `history` and `external` separately: merge those
            if ec.loc.is_some() && prev.loc.is_some() {
                errs.push(
                    ec.loc,
                    "duplicate-entry",
                    format!("entry `{}` is listed twice in `entries`", ec.name),
                );
            }
            continue;
        }
        entry_cfg.insert(ec.name.clone(), ec);
        if !writers.contains_key(&ec.name) && !readers.contains_key(&ec.name) {
            errs.push(
                ec.loc,
                "unused-entry",
                format!(
                    "entry `{}` is listed but no node writes or reads it; expected a name wired to some port",
                    ec.name
                ),
            );
        }
    }
    let is_external = |name: &str| config.entries.iter().any(|e| e.name == name && e.external);
    let mut entries: BTreeMap<String, ErasedEntry> = BTreeMap::new();
    for (name, ws) in &writers {
        if ws.len() > 1 {
            let who: Vec<String> = ws
                .iter()
                .map(|u| format!("`{}`", built[u.node].name))
                .collect();
            for u in &ws[1..] {
                errs.push(
                    built[u.node].loc,
                    "two-writers",
                    format!(
                        "entry `{name}` has more than one writer ({}); expected exactly one writer per entry",
                        who.join(", ")
                    ),
                );
            }
        }
        if is_external(name) {
            errs.push(
                entry_cfg.get(name).and_then(|e| e.loc),
                "external-with-writer",
                format!(
                    "entry `{name}` is external but node `{}` writes it; expected no writer inside the hierarchy",
                    built[ws[0].node].name
                ),
            );
        }
    }
    for (name, rs) in &readers {
        let source = writers.get(name).and_then(|w| w.first());
        match source {
            Some(w) => {
                let wp = port_of(w);
                for r in rs {
                    let rp = port_of(r);
                    if rp.type_id != wp.type_id {
                        errs.push(
                            built[r.node].loc,
                            "type-mismatch",
                            format!(
                                "node `{}` reads entry `{name}` as {} but node `{}` writes it as {}",
                                built[r.node].name, rp.type_name, built[w.node].name, wp.type_name
                            ),
                        );
                    }
                }
            }
            None if is_external(name) => {
                let first = port_of(&rs[0]);
                for r in &rs[1..] {
                    let rp = port_of(r);
                    if rp.type_id != first.type_id {
                        errs.push(
                            built[r.node].loc,
                            "type-mismatch",
                            format!(
                                "node `{}` reads external entry `{name}` as {} but node `{}` reads it as {}",
                                built[r.node].name, rp.type_name, built[rs[0].node].name, first.type_name
                            ),
                        );
                    }
                }
            }
            None if incomplete => {}
            None => {
                for r in rs {
                    errs.push(
                        built[r.node].loc,
                        "no-writer",
                        format!(
                            "node `{}` reads entry `{name}` but no node writes it; expected a writer (or `external: true` in `entries`)",
                            built[r.node].name
                        ),
                    );
                }
            }
        }
    }
    for (name, rs) in &receivers {
        if rs.len() > 1 {
            errs.push(
                built[rs[1].node].loc,
                "two-receivers",
                format!("event queue `{name}` has more than one receiver; expected one"),
            );
        }
        if writers.contains_key(name) || readers.contains_key(name) {
            errs.push(
                built[rs[0].node].loc,
                "queue-entry-clash",
                format!("`{name}` is used both as an entry and as an event queue"),
            );
        }
        for s in senders.get(name).map(Vec::as_slice).unwrap_or_default() {
            let (sp, rp) = (port_of(s), port_of(&rs[0]));
            if sp.type_id != rp.type_id {
                errs.push(
                    built[s.node].loc,
                    "type-mismatch",
                    format!(
                        "node `{}` sends {} to queue `{name}` but node `{}` receives {}",
                        built[s.node].name, sp.type_name, built[rs[0].node].name, rp.type_name
                    ),
                );
            }
        }
    }
    for (name, ss) in &senders {
        if !receivers.contains_key(name) {
            errs.push(
                built[ss[0].node].loc,
                "no-receiver",
                format!(
                    "node `{}` sends events to queue `{name}` but no node receives them",
                    built[ss[0].node].name
                ),
            );
        }
    }

    // ---- links
    let index: BTreeMap<&str, usize> = built
        .iter()
        .enumerate()
        .map(|(i, b)| (b.name.as_str(), i))
        .collect();
    let mut sub_of: BTreeMap<usize, (usize, Option<Loc>)> = BTreeMap::new();
    let mut port_used: BTreeMap<(usize, usize), Option<Loc>> = BTreeMap::new();
    let mut edges: Vec<(usize, usize, usize, Option<Loc>)> = Vec::new(); // sup, port, sub
    for l in &config.links {
        let sup = index.get(l.superior.as_str()).copied();
        let sub = index.get(l.subordinate.as_str()).copied();
        let known = |n: &str| {
            incomplete || names.contains_key(n) || config.ignored_nodes.iter().any(|i| i == n)
        };
        if sup.is_none() && !known(&l.superior) {
            errs.push(
                l.loc,
                "dangling-link",
                format!(
                    "link from unknown node `{}`; expected the name of a BG node",
                    l.superior
                ),
            );
        }
        if sub.is_none() && !known(&l.subordinate) {
            errs.push(
                l.loc,
                "dangling-link",
                format!(
                    "link to unknown node `{}`; expected the name of a BG node",
                    l.subordinate
                ),
            );
        }
        let (Some(sup), Some(sub)) = (sup, sub) else {
            continue;
        };
        let sd = &built[sup];
        let outs: Vec<usize> = sd
            .decl
            .ports
            .iter()
            .enumerate()
            .filter(|(_, p)| p.kind == PortKind::CommandOut)
            .map(|(i, _)| i)
            .collect();
        let out_names = || {
            let v: Vec<&str> = outs
                .iter()
                .map(|&i| sd.decl.ports[i].name.as_str())
                .collect();
            if v.is_empty() {
                "none".to_string()
            } else {
                v.join(", ")
            }
        };
        let port = match &l.port {
            Some(p) => match outs.iter().copied().find(|&i| &sd.decl.ports[i].name == p) {
                Some(i) => i,
                None => {
                    errs.push(
                        l.loc,
                        "unknown-command-port",
                        format!(
                            "node `{}` has no command port `{p}`; its command ports: {}",
                            sd.name,
                            out_names()
                        ),
                    );
                    continue;
                }
            },
            None => match outs.as_slice() {
                [one] => *one,
                _ => {
                    errs.push(
                        l.loc,
                        "ambiguous-command-port",
                        format!(
                            "link from `{}` names no port, but it has {} command ports ({}); expected `from: \"{}.PORT\"`",
                            sd.name,
                            outs.len(),
                            out_names(),
                            sd.name
                        ),
                    );
                    continue;
                }
            },
        };
        let db = &built[sub];
        let Some(cin) = db
            .decl
            .ports
            .iter()
            .position(|p| p.kind == PortKind::CommandIn)
        else {
            errs.push(
                l.loc,
                "not-commandable",
                format!(
                    "node `{}` ({}, kind `{}`) accepts no commands; expected a BG node that declares a command input",
                    db.name, db.decl.role, db.kind
                ),
            );
            continue;
        };
        if sup == sub {
            errs.push(
                l.loc,
                "self-link",
                format!("node `{}` commands itself", sd.name),
            );
            continue;
        }
        let (op, ip) = (&sd.decl.ports[port], &db.decl.ports[cin]);
        if op.type_id != ip.type_id {
            errs.push(
                l.loc,
                "type-mismatch",
                format!(
                    "`{}.{}` sends {} but `{}` accepts {}",
                    sd.name, op.name, op.type_name, db.name, ip.type_name
                ),
            );
            continue;
        }
        if db.level > sd.level {
            errs.push(
                l.loc,
                "command-goes-up",
                format!(
                    "`{}` at level {} commands `{}` at level {}; commands go down, expected a subordinate at level {} or below",
                    sd.name, sd.level, db.name, db.level, sd.level
                ),
            );
        }
        if let Some((prev, _)) = sub_of.get(&sub) {
            errs.push(
                l.loc,
                "two-superiors",
                format!(
                    "node `{}` has two superiors (`{}` and `{}`); expected at most one",
                    db.name, built[*prev].name, sd.name
                ),
            );
            continue;
        }
        if port_used.contains_key(&(sup, port)) {
            errs.push(
                l.loc,
                "port-linked-twice",
                format!(
                    "command port `{}.{}` is linked twice; a command port has one subordinate",
                    sd.name, op.name
                ),
            );
            continue;
        }
        sub_of.insert(sub, (sup, l.loc));
        port_used.insert((sup, port), l.loc);
        edges.push((sup, port, sub, l.loc));
    }
    // cycles: every node has at most one superior, so follow superiors upward
    let mut reported = BTreeSet::new();
    for &start in sub_of.keys() {
        let mut path = vec![start];
        let mut cur = start;
        while let Some((sup, _)) = sub_of.get(&cur) {
            if *sup == start {
                let mut members = path.clone();
                members.sort_unstable();
                if reported.insert(members) {
                    let names: Vec<&str> =
                        path.iter().rev().map(|&i| built[i].name.as_str()).collect();
                    errs.push(
                        sub_of.get(&start).and_then(|s| s.1),
                        "command-cycle",
                        format!(
                            "command links form a cycle: {} -> {}; expected a tree from superiors down",
                            names.join(" -> "),
                            names[0]
                        ),
                    );
                }
                break;
            }
            if path.contains(sup) {
                break;
            }
            path.push(*sup);
            cur = *sup;
        }
    }

    if !errs.list.is_empty() {
        errs.list.sort_by_key(|e| e.loc);
        return Err(ConfigErrors(errs.list));
    }

    // ---- instantiate
    for (name, ws) in &writers {
        let w = &ws[0];
        let p = port_of(w);
        let mut hist = entry_cfg.get(name).map_or(0, |e| e.history);
        if let PortKind::Write { history } = p.kind {
            hist = hist.max(history);
        }
        for r in readers.get(name).map(Vec::as_slice).unwrap_or_default() {
            if let PortKind::Read { history } = port_of(r).kind {
                hist = hist.max(history);
            }
        }
        if let Maker::Entry(make) = p.maker {
            entries.insert(name.clone(), make(name, hist));
        }
    }
    for (name, rs) in &readers {
        if entries.contains_key(name) {
            continue;
        }
        let mut hist = entry_cfg.get(name).map_or(0, |e| e.history);
        for r in rs {
            if let PortKind::Read { history } = port_of(r).kind {
                hist = hist.max(history);
            }
        }
        if let Maker::Entry(make) = port_of(&rs[0]).maker {
            entries.insert(name.clone(), make(name, hist));
        }
    }
    let mut queues: BTreeMap<String, Arc<dyn std::any::Any + Send + Sync>> = BTreeMap::new();
    for (name, rs) in &receivers {
        let p = port_of(&rs[0]);
        if let (Maker::Queue(make), PortKind::EventIn { capacity }) = (p.maker, p.kind) {
            queues.insert(name.clone(), make(capacity));
        }
    }
    // command cells: one per subordinate's command input
    let mut cells_in: BTreeMap<usize, Arc<dyn ErasedCommandCell>> = BTreeMap::new();
    for (ni, b) in built.iter().enumerate() {
        if let Some(p) = b.decl.ports.iter().find(|p| p.kind == PortKind::CommandIn)
            && let Maker::Cell(make) = p.maker
        {
            cells_in.insert(ni, make(&b.name));
        }
    }
    let mut cells_out: BTreeMap<(usize, usize), Arc<dyn ErasedCommandCell>> = BTreeMap::new();
    let mut links = Vec::new();
    for &(sup, port, sub, _) in &edges {
        if let Some(c) = cells_in.get(&sub) {
            cells_out.insert((sup, port), c.clone());
            links.push(crate::hierarchy::LinkRt {
                superior: built[sup].name.clone(),
                port: built[sup].decl.ports[port].name.clone(),
                subordinate: built[sub].name.clone(),
                cell: c.clone(),
            });
        }
    }
    let observer = ObserverSlot::default();
    let blackboard = Blackboard::from_map(entries);
    let mut external_cmd = BTreeMap::new();
    for (&ni, c) in &cells_in {
        if !sub_of.contains_key(&ni) {
            external_cmd.insert(built[ni].name.clone(), c.clone());
        }
    }
    let mut levels_rt: BTreeMap<Level, LevelRt> = levels
        .iter()
        .map(|(&level, (period, lc))| {
            let spin = lc.spin.unwrap_or(if level == Level::Servo {
                Duration::from_micros(100)
            } else {
                Duration::ZERO
            });
            let mut l = LevelRt::new(level, *period, lc.overrun, spin);
            l.thread = lc.thread;
            (level, l)
        })
        .collect();
    let mut order: Vec<usize> = (0..built.len()).collect();
    let role_rank = |r: Role| match r {
        Role::SP => 0,
        Role::WM => 1,
        Role::BG => 2,
    };
    order.sort_by_key(|&i| (built[i].level, role_rank(built[i].decl.role), i));
    let mut slots: Vec<Option<Built>> = built.into_iter().map(Some).collect();
    for (id, ni) in order.into_iter().enumerate() {
        let Some(mut b) = slots[ni].take() else {
            continue;
        };
        let bound: Vec<Bound> = b
            .decl
            .ports
            .iter()
            .enumerate()
            .map(|(pi, p)| match p.kind {
                PortKind::Write { .. } | PortKind::Read { .. } => blackboard
                    .entries
                    .get(&b.targets[pi])
                    .cloned()
                    .map_or_else(|| dangling(p.maker, &b.name), Bound::Entry),
                PortKind::CommandIn => cells_in
                    .get(&ni)
                    .cloned()
                    .map_or_else(|| dangling(p.maker, &b.name), Bound::Cell),
                PortKind::CommandOut => cells_out
                    .get(&(ni, pi))
                    .cloned()
                    .map_or_else(|| dangling(p.maker, "<unlinked>"), Bound::Cell),
                PortKind::EventOut | PortKind::EventIn { .. } => queues
                    .get(&b.targets[pi])
                    .cloned()
                    .map_or_else(|| dangling(p.maker, &b.name), Bound::Queue),
            })
            .collect();
        let node_id = crate::node::NodeId(id as u32);
        let name: Arc<str> = b.name.as_str().into();
        let seed = node_seed(config.seed, &b.name);
        let node_period = levels_rt
            .get(&b.level)
            .map_or_else(|| b.level.default_period(), |l| l.period)
            .times(b.every);
        let mut ports = Ports {
            node: node_id,
            period: node_period,
            node_name: name.clone(),
            decls: &b.decl.ports,
            bound: &bound,
            targets: &b.targets,
            observer: &observer,
            seed,
            writers_taken: vec![false; bound.len()],
        };
        let res = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            b.decl.node.configure(&mut ports)
        }));
        let failure = match res {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(e.reason.to_string()),
            Err(p) => Some(crate::hierarchy::panic_message(&p)),
        };
        if let Some(reason) = failure {
            errs.push(
                b.loc,
                "configure-failed",
                format!(
                    "node `{}` (kind `{}`) failed to configure: {reason}",
                    b.name, b.kind
                ),
            );
            continue;
        }
        let command_in = cells_in.get(&ni).cloned();
        if let Some(l) = levels_rt.get_mut(&b.level) {
            l.nodes.push(NodeRt {
                id: node_id,
                name,
                kind: b.kind,
                role: b.decl.role,
                every: b.every,
                node: b.decl.node,
                state: NodeState::Configured,
                policy: b.policy,
                cycles: 0,
                faults: 0,
                restarts: 0,
                last_error: None,
                command_in,
                seed,
            });
        }
    }
    if !errs.list.is_empty() {
        return Err(ConfigErrors(errs.list));
    }
    let external: BTreeSet<String> = readers
        .keys()
        .filter(|n| !writers.contains_key(*n))
        .cloned()
        .collect();
    let h = Hierarchy::assemble(
        config.name,
        config.seed,
        levels_rt.into_values().collect(),
        blackboard,
        observer,
        config.event_capacity,
        links,
        external_cmd,
        config.text,
    );
    let mut h = h;
    h.lock_memory = config.lock_memory;
    h.cycle_phase = config.cycle_phase;
    h.record_rates = record_rates;
    if let Ok(mut set) = h.external_entries.lock() {
        *set = external;
    }
    Ok(h)
}

fn dangling(maker: Maker, name: &str) -> Bound {
    match maker {
        Maker::Entry(m) => Bound::Entry(m(name, 0)),
        Maker::Cell(m) => Bound::Cell(m(name)),
        Maker::Queue(m) => Bound::Queue(m(1)),
    }
}
