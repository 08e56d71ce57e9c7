//! A built hierarchy and the cycle engine both executors share.

use std::any::Any;
use std::collections::BTreeMap;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::Serialize;

use crate::blackboard::{Blackboard, Writer};
use crate::command::{CommandCell, CommandOutput, ErasedCommandCell, EventQueue};
use crate::config::{FaultPolicy, OverrunPolicy};
pub use crate::diag::NodeState;
use crate::diag::{Diagnostics, LevelDiag, LevelStats, LinkDiag, NodeDiag};
use crate::error::Error;
use crate::node::{Context, DynNode, NodeError, NodeId, Role};
use crate::observe::{Observer, ObserverSlot};
use crate::time::{HierarchyTime, Level, Period};

/// What happened to the hierarchy (queued on [`Hierarchy::events`]).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct SystemEvent {
    /// When.
    pub time: HierarchyTime,
    /// Which node (or level name for level events).
    pub node: Arc<str>,
    /// What.
    pub kind: SystemEventKind,
}

/// Kinds of [`SystemEvent`].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub enum SystemEventKind {
    /// A node returned an error or panicked.
    Fault {
        /// Why.
        reason: String,
    },
    /// A node was restarted.
    Restarted,
    /// A level was halted.
    LevelHalted,
    /// The hierarchy went to a safe stop.
    SafeStop,
    /// A real-time level overran (policy `Fault`).
    Overrun,
}

pub(crate) struct NodeRt {
    pub(crate) id: NodeId,
    pub(crate) name: Arc<str>,
    pub(crate) kind: String,
    pub(crate) role: Role,
    pub(crate) every: u64,
    pub(crate) node: Box<dyn DynNode>,
    pub(crate) state: NodeState,
    pub(crate) policy: FaultPolicy,
    pub(crate) cycles: u64,
    pub(crate) faults: u64,
    pub(crate) restarts: u64,
    pub(crate) last_error: Option<String>,
    pub(crate) command_in: Option<Arc<dyn ErasedCommandCell>>,
    pub(crate) seed: u64,
}

pub(crate) struct LevelRt {
    pub(crate) level: Level,
    pub(crate) period: Period,
    pub(crate) overrun: OverrunPolicy,
    pub(crate) spin: Duration,
    pub(crate) thread: crate::config::ThreadOptions,
    /// Outcomes of the real-time thread set-up of the last real-time run.
    pub(crate) realtime: Vec<crate::realtime::RtOutcome>,
    pub(crate) nodes: Vec<NodeRt>,
    pub(crate) halted: bool,
    pub(crate) stats: LevelStats,
}

pub(crate) struct LinkRt {
    pub(crate) superior: String,
    pub(crate) port: String,
    pub(crate) subordinate: String,
    pub(crate) cell: Arc<dyn ErasedCommandCell>,
}

/// State shared by all levels' threads.
pub(crate) struct Shared {
    pub(crate) events: EventQueue<SystemEvent>,
    pub(crate) safe_stop: AtomicBool,
}

pub(crate) fn panic_message(p: &Box<dyn Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        format!("panic: {s}")
    } else if let Some(s) = p.downcast_ref::<String>() {
        format!("panic: {s}")
    } else {
        "panic".to_string()
    }
}

fn guarded(f: impl FnOnce() -> Result<(), NodeError>) -> Result<(), String> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(e.reason.into_owned()),
        Err(p) => Err(panic_message(&p)),
    }
}

macro_rules! node_ctx {
    ($level:expr, $period:expr, $n:expr, $now:expr) => {
        Context {
            now: $now,
            cycle: $n.cycles,
            level: $level,
            period: $period.times($n.every),
            node: $n.id,
            name: &$n.name,
            seed: $n.seed,
        }
    };
}

impl LevelRt {
    pub(crate) fn new(
        level: Level,
        period: Period,
        overrun: OverrunPolicy,
        spin: Duration,
    ) -> Self {
        LevelRt {
            level,
            period,
            overrun,
            spin,
            thread: crate::config::ThreadOptions::default(),
            realtime: Vec::new(),
            nodes: Vec::new(),
            halted: false,
            stats: LevelStats::default(),
        }
    }

    /// Starts every node (before the first cycle).
    pub(crate) fn start_all(&mut self, now: HierarchyTime, shared: &Shared) {
        for i in 0..self.nodes.len() {
            let (level, period) = (self.level, self.period);
            let n = &mut self.nodes[i];
            let mut ctx = node_ctx!(level, period, n, now);
            match guarded(|| n.node.start(&mut ctx)) {
                Ok(()) => n.state = NodeState::Running,
                Err(reason) => self.fault(i, now, reason, shared),
            }
        }
    }

    /// Stops every node that is not stopped yet.
    pub(crate) fn stop_all(&mut self, now: HierarchyTime) {
        for i in 0..self.nodes.len() {
            let (level, period) = (self.level, self.period);
            let n = &mut self.nodes[i];
            let mut ctx = node_ctx!(level, period, n, now);
            if n.state == NodeState::Stopped {
                continue;
            }
            if let Err(reason) = guarded(|| n.node.stop(&mut ctx)) {
                n.last_error = Some(reason);
            }
            n.state = NodeState::Stopped;
        }
    }

    /// Runs one cycle of this level: every due node, SP then WM then BG, in order.
    pub(crate) fn cycle(&mut self, level_cycle: u64, now: HierarchyTime, shared: &Shared) {
        if self.halted {
            return;
        }
        let _span =
            tracing::trace_span!("cycle", level = self.level.name(), n = level_cycle).entered();
        self.stats.cycles += 1;
        for i in 0..self.nodes.len() {
            if self.halted {
                break;
            }
            let every = self.nodes[i].every;
            if every != 1 && !level_cycle.is_multiple_of(every) {
                continue;
            }
            match self.nodes[i].state {
                NodeState::Running => {}
                NodeState::Faulted if self.nodes[i].policy == FaultPolicy::RestartNode => {
                    self.restart(i, now, shared);
                    continue;
                }
                _ => continue,
            }
            let (level, period) = (self.level, self.period);
            let n = &mut self.nodes[i];
            let mut ctx = node_ctx!(level, period, n, now);
            let res = catch_unwind(AssertUnwindSafe(|| n.node.cycle(&mut ctx)));
            n.cycles += 1;
            match res {
                Ok(Ok(())) => {}
                Ok(Err(e)) => self.fault(i, now, e.reason.into_owned(), shared),
                Err(p) => self.fault(i, now, panic_message(&p), shared),
            }
        }
    }

    fn restart(&mut self, i: usize, now: HierarchyTime, shared: &Shared) {
        let (level, period) = (self.level, self.period);
        let n = &mut self.nodes[i];
        let mut ctx = node_ctx!(level, period, n, now);
        let _ = guarded(|| n.node.stop(&mut ctx));
        match guarded(|| n.node.start(&mut ctx)) {
            Ok(()) => {
                n.state = NodeState::Running;
                n.restarts += 1;
                let _ = shared.events.push(SystemEvent {
                    time: now,
                    node: n.name.clone(),
                    kind: SystemEventKind::Restarted,
                });
            }
            Err(reason) => {
                n.faults += 1;
                n.last_error = Some(reason);
            }
        }
    }

    #[cold]
    fn fault(&mut self, i: usize, now: HierarchyTime, reason: String, shared: &Shared) {
        let n = &mut self.nodes[i];
        tracing::warn!(node = &*n.name, %reason, "node faulted");
        n.state = NodeState::Faulted;
        n.faults += 1;
        if let Some(cell) = &n.command_in {
            cell.report_fault(now, n.id, &reason);
        }
        let _ = shared.events.push(SystemEvent {
            time: now,
            node: n.name.clone(),
            kind: SystemEventKind::Fault {
                reason: reason.clone(),
            },
        });
        n.last_error = Some(reason);
        match n.policy {
            FaultPolicy::RestartNode => {}
            FaultPolicy::HaltLevel => {
                self.halted = true;
                let _ = shared.events.push(SystemEvent {
                    time: now,
                    node: self.level.name().into(),
                    kind: SystemEventKind::LevelHalted,
                });
            }
            FaultPolicy::SafeStop => {
                if !shared.safe_stop.swap(true, Ordering::AcqRel) {
                    let _ = shared.events.push(SystemEvent {
                        time: now,
                        node: n.name.clone(),
                        kind: SystemEventKind::SafeStop,
                    });
                }
            }
        }
    }

    pub(crate) fn diag(&self) -> LevelDiag {
        LevelDiag {
            level: self.level,
            period_ms: self.period.as_secs_f64() * 1e3,
            cycles: self.stats.cycles,
            overruns: self.stats.overruns,
            skipped: self.stats.skipped,
            late_start_us: self.stats.late_start_ns.summary_us(),
            exec_us: self.stats.exec_ns.summary_us(),
            halted: self.halted,
            nodes: self.nodes.len(),
            realtime: self.realtime.clone(),
        }
    }
}

/// A validated, wired hierarchy, ready to run on an executor
/// ([`SimExecutor`](crate::SimExecutor) or [`RealTimeExecutor`](crate::RealTimeExecutor)).
pub struct Hierarchy {
    pub(crate) name: String,
    pub(crate) seed: u64,
    pub(crate) levels: Vec<LevelRt>,
    pub(crate) blackboard: Blackboard,
    pub(crate) observer: ObserverSlot,
    pub(crate) shared: Arc<Shared>,
    pub(crate) links: Vec<LinkRt>,
    pub(crate) external_cmd: BTreeMap<String, Arc<dyn ErasedCommandCell>>,
    pub(crate) text: Option<Arc<str>>,
    pub(crate) external_entries: std::sync::Mutex<std::collections::BTreeSet<String>>,
    pub(crate) now: HierarchyTime,
    pub(crate) started: bool,
    pub(crate) stopped: bool,
    /// `mlockall` when a real-time run starts.
    pub(crate) lock_memory: bool,
    /// Where real-time runs place the deadlines.
    pub(crate) cycle_phase: crate::config::CyclePhase,
    pub(crate) record_rates: BTreeMap<String, crate::config::RecordRate>,
}

impl Hierarchy {
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn assemble(
        name: String,
        seed: u64,
        levels: Vec<LevelRt>,
        blackboard: Blackboard,
        observer: ObserverSlot,
        event_capacity: usize,
        links: Vec<LinkRt>,
        external_cmd: BTreeMap<String, Arc<dyn ErasedCommandCell>>,
        text: Option<Arc<str>>,
    ) -> Self {
        Hierarchy {
            name,
            seed,
            levels,
            blackboard,
            observer,
            shared: Arc::new(Shared {
                events: EventQueue::new(event_capacity),
                safe_stop: AtomicBool::new(false),
            }),
            links,
            external_cmd,
            text,
            external_entries: Default::default(),
            lock_memory: false,
            cycle_phase: crate::config::CyclePhase::AvoidTick,
            record_rates: BTreeMap::new(),
            now: HierarchyTime::ZERO,
            started: false,
            stopped: false,
        }
    }

    /// How the hierarchy file asks recorders to thin `entry`'s channel (its
    /// `record_every` / `record_max_hz`), if it does.
    pub fn record_rate(&self, entry: &str) -> Option<crate::config::RecordRate> {
        self.record_rates.get(entry).copied()
    }

    /// The hierarchy's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The hierarchy file's text, when it came from a file.
    pub fn source_text(&self) -> Option<&str> {
        self.text.as_deref()
    }

    /// The declared levels, lowest first.
    pub fn levels(&self) -> Vec<Level> {
        self.levels.iter().map(|l| l.level).collect()
    }

    /// The period of `level` (None if not declared).
    pub fn period(&self, level: Level) -> Option<Period> {
        self.levels
            .iter()
            .find(|l| l.level == level)
            .map(|l| l.period)
    }

    /// The lowest level's period: the simulated executor's step.
    pub fn base_period(&self) -> Option<Period> {
        self.levels.first().map(|l| l.period)
    }

    /// The blackboard, to read entries from outside (tests, simulators, tools).
    pub fn blackboard(&self) -> &Blackboard {
        &self.blackboard
    }

    /// Hierarchy time reached so far.
    pub fn now(&self) -> HierarchyTime {
        self.now
    }

    /// Installs the observer (once, before running). See [`observe`](crate::observe).
    ///
    /// # Errors
    /// [`Error::ObserverAlreadySet`] when one is installed.
    pub fn set_observer(&self, observer: Arc<dyn Observer>) -> Result<(), Error> {
        self.observer
            .set(observer)
            .map_err(|_| Error::ObserverAlreadySet)
    }

    /// A command sender to node `node` from outside the hierarchy (for a top BG that has
    /// no superior in the file: an operator, a test).
    ///
    /// # Errors
    /// When the node does not exist, has a superior, or accepts another type.
    pub fn command_sender<C: Send + Sync + 'static>(
        &self,
        node: &str,
    ) -> Result<CommandOutput<C>, Error> {
        let cell = self.external_cmd.get(node).ok_or_else(|| {
            if self.node_names().any(|n| n == node) {
                Error::NotCommandable {
                    name: node.into(),
                    requested: std::any::type_name::<C>(),
                }
            } else {
                Error::UnknownNode { name: node.into() }
            }
        })?;
        let typed = cell
            .clone()
            .as_any()
            .downcast::<CommandCell<C>>()
            .map_err(|_| Error::NotCommandable {
                name: node.into(),
                requested: std::any::type_name::<C>(),
            })?;
        Ok(CommandOutput::new(
            typed,
            NodeId::EXTERNAL,
            "<external>".into(),
            "external",
            self.observer.clone(),
        ))
    }

    /// The writer of an entry declared `external: true` (replay, tests). There is one
    /// writer per entry: a second call for the same entry fails.
    ///
    /// # Errors
    /// [`Error::NotExternal`] when the entry is not external, was taken already, or has
    /// another type.
    pub fn external_writer<T: Send + Sync + 'static>(
        &self,
        name: &str,
    ) -> Result<Writer<T>, Error> {
        let untaken = match self.external_entries.lock() {
            Ok(mut set) => set.remove(name),
            Err(_) => false,
        };
        if !untaken {
            return Err(Error::NotExternal { name: name.into() });
        }
        let e = self
            .blackboard
            .entries
            .get(name)
            .ok_or_else(|| Error::NotExternal { name: name.into() })?;
        let typed = e
            .typed::<T>()
            .ok_or_else(|| Error::NotExternal { name: name.into() })?;
        Writer::new(
            typed,
            NodeId::EXTERNAL,
            "<external>".into(),
            self.observer.clone(),
        )
    }

    /// Names of all nodes in execution order.
    pub fn node_names(&self) -> impl Iterator<Item = &str> {
        self.levels
            .iter()
            .flat_map(|l| l.nodes.iter().map(|n| &*n.name))
    }

    /// Number of nodes.
    pub fn node_count(&self) -> usize {
        self.levels.iter().map(|l| l.nodes.len()).sum()
    }

    /// The system event queue (faults, restarts, halts, safe stop).
    pub fn events(&self) -> &EventQueue<SystemEvent> {
        &self.shared.events
    }

    /// `true` after a safe stop was triggered.
    pub fn is_safe_stopped(&self) -> bool {
        self.shared.safe_stop.load(Ordering::Acquire)
    }

    /// `level`'s cycle statistics with their full histograms (late start, execution
    /// time), for pooling runs or quantiles other than those in [`Self::diagnostics`];
    /// None when the hierarchy has no such level.
    pub fn level_stats(&self, level: Level) -> Option<&crate::diag::LevelStats> {
        self.levels
            .iter()
            .find(|l| l.level == level)
            .map(|l| &l.stats)
    }

    /// A diagnostics snapshot.
    pub fn diagnostics(&self) -> Diagnostics {
        let nodes = self
            .levels
            .iter()
            .flat_map(|l| {
                l.nodes.iter().map(move |n| NodeDiag {
                    name: n.name.to_string(),
                    kind: n.kind.clone(),
                    role: n.role,
                    level: l.level,
                    every: n.every,
                    state: n.state,
                    cycles: n.cycles,
                    faults: n.faults,
                    restarts: n.restarts,
                    last_error: n.last_error.clone(),
                    last_status: n.command_in.as_ref().and_then(|c| c.last_status()),
                })
            })
            .collect();
        Diagnostics {
            name: self.name.clone(),
            time_s: self.now.as_secs_f64(),
            levels: self.levels.iter().map(LevelRt::diag).collect(),
            nodes,
            links: self
                .links
                .iter()
                .map(|l| LinkDiag {
                    superior: l.superior.clone(),
                    port: l.port.clone(),
                    subordinate: l.subordinate.clone(),
                    sent: l.cell.sent(),
                    overwritten: l.cell.overwritten(),
                })
                .collect(),
            entries: self.blackboard.entries(),
            events: self.shared.events.pushed(),
            events_dropped: self.shared.events.dropped(),
            safe_stopped: self.is_safe_stopped(),
        }
    }

    pub(crate) fn start_all(&mut self) {
        if self.started {
            return;
        }
        self.started = true;
        let now = self.now;
        for l in &mut self.levels {
            l.start_all(now, &self.shared);
        }
    }

    /// Calls every node's `stop` hook (idempotent). Executors call it at the end of a
    /// run; call it yourself after stepping a [`SimExecutor`](crate::SimExecutor).
    pub fn stop_all(&mut self) {
        if self.stopped {
            return;
        }
        self.stopped = true;
        let now = self.now;
        for l in self.levels.iter_mut().rev() {
            l.stop_all(now);
        }
    }
}
