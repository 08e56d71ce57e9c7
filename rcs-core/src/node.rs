//! The three node traits (SP, WM, BG), their lifecycle, the cycle context and ports.
//!
//! # Lifecycle
//! 1. **Construct** from validated parameters: a kind's constructor (registered in a
//!    [`Registry`](crate::Registry)) parses the node's RON `params` and returns a
//!    [`NodeDecl`]: the node plus its declared ports with their Rust types.
//! 2. **`configure(&mut self, ports)`**, once, after the hierarchy is wired: take typed
//!    handles ([`Writer`], [`Reader`], [`CommandInput`], [`CommandOutput`], event
//!    queues) from [`Ports`] and pre-size every buffer. Not on the critical path.
//! 3. **`start(&mut self, ctx)`**, before the first cycle (and again after a restart:
//!    reset state here). Not on the critical path.
//! 4. **`cycle(&mut self, ctx)`**, at each due tick: one cycle's work. On the critical
//!    path: no allocation, blocking, I/O, sleeping or wall clock.
//! 5. **`stop(&mut self, ctx)`**, once at the end (or before a restart, or on a safe
//!    stop: leave hardware safe). Not on the critical path.
//!
//! All hooks but `cycle` default to doing nothing. A hook returns `Err(NodeError)` on
//! failure; a panic is caught too. Either way the node is marked faulted, its superior
//! sees `Error` status, and the fault policy applies.

use std::any::{Any, TypeId};
use std::borrow::Cow;
use std::fmt;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::blackboard::{ErasedEntry, Reader, Writer};
use crate::command::{CommandCell, CommandInput, CommandOutput, ErasedCommandCell, EventQueue};
use crate::observe::ObserverSlot;
use crate::time::{HierarchyTime, Level, Period};

/// A node's index in its hierarchy (stable for the hierarchy's life).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct NodeId(pub u32);

impl NodeId {
    /// The id used for writes and commands from outside the hierarchy.
    pub const EXTERNAL: NodeId = NodeId(u32::MAX);
}

/// The RCS role of a node.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Role {
    /// Sensory processing: reads inputs, writes estimates.
    SP,
    /// World modeling: maintains entries it owns, predicts.
    WM,
    /// Behavior generation: takes commands, commands subordinates, reports status.
    BG,
}

impl Role {
    /// The name used in hierarchy files.
    pub fn name(self) -> &'static str {
        match self {
            Role::SP => "SP",
            Role::WM => "WM",
            Role::BG => "BG",
        }
    }
    /// Parses `SP`, `WM` or `BG`.
    pub fn from_name(s: &str) -> Option<Role> {
        match s {
            "SP" => Some(Role::SP),
            "WM" => Some(Role::WM),
            "BG" => Some(Role::BG),
            _ => None,
        }
    }
}

impl fmt::Display for Role {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The error a node hook returns. Carry a short reason; it becomes the `Error(reason)`
/// status the superior sees.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct NodeError {
    /// What went wrong.
    pub reason: Cow<'static, str>,
    /// Where in the hierarchy file, for errors in parameters.
    pub loc: Option<crate::error::Loc>,
}

impl NodeError {
    /// An error with `reason`.
    pub fn new(reason: impl Into<Cow<'static, str>>) -> Self {
        NodeError {
            reason: reason.into(),
            loc: None,
        }
    }
}

impl fmt::Display for NodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.reason)
    }
}

impl std::error::Error for NodeError {}

impl From<&'static str> for NodeError {
    fn from(s: &'static str) -> Self {
        NodeError::new(s)
    }
}

impl From<String> for NodeError {
    fn from(s: String) -> Self {
        NodeError::new(s)
    }
}

impl From<crate::Error> for NodeError {
    fn from(e: crate::Error) -> Self {
        NodeError::new(e.to_string())
    }
}

/// What a node sees each cycle: the hierarchy clock, its cycle number, who it is.
#[derive(Clone, Copy, Debug)]
pub struct Context<'a> {
    pub(crate) now: HierarchyTime,
    pub(crate) cycle: u64,
    pub(crate) level: Level,
    pub(crate) period: Period,
    pub(crate) node: NodeId,
    pub(crate) name: &'a str,
    pub(crate) seed: u64,
}

impl<'a> Context<'a> {
    /// A context for calling a node's hooks directly (unit tests of one node).
    pub fn for_test(now: HierarchyTime, cycle: u64, period: Period) -> Context<'static> {
        Context {
            now,
            cycle,
            level: Level::Servo,
            period,
            node: NodeId(0),
            name: "test",
            seed: 0,
        }
    }
    /// Hierarchy time of this cycle's tick (ns since the hierarchy started). In real
    /// time this is the nominal deadline, so it is the same as in simulation.
    pub fn now(&self) -> HierarchyTime {
        self.now
    }
    /// This node's cycle number: 0 for its first cycle.
    pub fn cycle(&self) -> u64 {
        self.cycle
    }
    /// The node's level.
    pub fn level(&self) -> Level {
        self.level
    }
    /// The node's own period (its level's period times its `every`).
    pub fn period(&self) -> Period {
        self.period
    }
    /// The node's period in seconds (the integration step of a plant, say).
    pub fn dt_s(&self) -> f64 {
        self.period.as_secs_f64()
    }
    /// The node's id.
    pub fn node(&self) -> NodeId {
        self.node
    }
    /// The node's name.
    pub fn name(&self) -> &'a str {
        self.name
    }
    /// A seed for this node's random numbers: derived from the hierarchy's seed and the
    /// node's name, so runs are reproducible.
    pub fn seed(&self) -> u64 {
        self.seed
    }
}

macro_rules! node_trait {
    ($(#[$m:meta])* $name:ident) => {
        $(#[$m])*
        pub trait $name: Send + 'static {
            /// Takes typed handles from `ports` and pre-sizes buffers. Called once after
            /// wiring. Not on the critical path.
            ///
            /// # Errors
            /// A [`NodeError`] makes building the hierarchy fail.
            fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
                let _ = ports;
                Ok(())
            }
            /// Called before the first cycle and after a restart (reset state here).
            /// Not on the critical path.
            ///
            /// # Errors
            /// A [`NodeError`] faults the node.
            fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
                let _ = ctx;
                Ok(())
            }
            /// One cycle's work. **Critical path**: no allocation, blocking, I/O or
            /// wall clock.
            ///
            /// # Errors
            /// A [`NodeError`] faults the node.
            fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError>;
            /// Called at the end, before a restart and on a safe stop. Not on the
            /// critical path.
            ///
            /// # Errors
            /// A [`NodeError`] is recorded in diagnostics.
            fn stop(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
                let _ = ctx;
                Ok(())
            }
        }
    };
}

node_trait!(
    /// A sensory processing (SP) node: reads inputs, writes estimates to the blackboard.
    SensoryProcessing
);
node_trait!(
    /// A world modeling (WM) node: maintains the entries it owns (filters, predictions).
    WorldModel
);
node_trait!(
    /// A behavior generation (BG) node: reads its command ([`CommandInput`]), commands
    /// its subordinates ([`CommandOutput`]) and reports status up.
    BehaviorGeneration
);

/// The executor's object-safe view of any node.
pub(crate) trait DynNode: Send {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError>;
    fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError>;
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError>;
    fn stop(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError>;
}

macro_rules! adapter {
    ($adapter:ident, $tr:ident) => {
        pub(crate) struct $adapter<N>(pub(crate) N);
        impl<N: $tr> DynNode for $adapter<N> {
            fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
                self.0.configure(ports)
            }
            fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
                self.0.start(ctx)
            }
            #[inline]
            fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
                self.0.cycle(ctx)
            }
            fn stop(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
                self.0.stop(ctx)
            }
        }
    };
}
adapter!(SpAdapter, SensoryProcessing);
adapter!(WmAdapter, WorldModel);
adapter!(BgAdapter, BehaviorGeneration);

/// What a declared port is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PortKind {
    /// Writes a blackboard entry; `history` values are kept (0: latest only).
    Write {
        /// History depth requested.
        history: usize,
    },
    /// Reads a blackboard entry; needs at least `history` values kept.
    Read {
        /// History depth needed.
        history: usize,
    },
    /// The command input from the superior (at most one per node; BG only).
    CommandIn,
    /// A command output to a subordinate (BG only).
    CommandOut,
    /// Sends events to a queue.
    EventOut,
    /// Receives events from a queue of `capacity`.
    EventIn {
        /// Queue capacity.
        capacity: usize,
    },
}

#[derive(Clone, Copy)]
pub(crate) enum Maker {
    Entry(fn(&str, usize) -> ErasedEntry),
    Cell(fn(&str) -> Arc<dyn ErasedCommandCell>),
    Queue(fn(usize) -> Arc<dyn Any + Send + Sync>),
}

/// One declared port: its local name, kind and Rust type.
#[derive(Clone)]
pub struct PortDecl {
    /// The port's local name (what `wires` in the hierarchy file maps to an entry).
    pub name: String,
    /// Its kind.
    pub kind: PortKind,
    /// `TypeId` of the value, command or event type.
    pub type_id: TypeId,
    /// `std::any::type_name` of that type.
    pub type_name: &'static str,
    pub(crate) maker: Maker,
}

impl fmt::Debug for PortDecl {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PortDecl")
            .field("name", &self.name)
            .field("kind", &self.kind)
            .field("type_name", &self.type_name)
            .finish()
    }
}

fn make_entry<T: Send + Sync + 'static>(name: &str, history: usize) -> ErasedEntry {
    ErasedEntry::new::<T>(name, history)
}
fn make_cell<C: Send + Sync + 'static>(sub: &str) -> Arc<dyn ErasedCommandCell> {
    Arc::new(CommandCell::<C>::new(sub))
}
fn make_queue<E: Send + 'static>(cap: usize) -> Arc<dyn Any + Send + Sync> {
    Arc::new(EventQueue::<E>::new(cap))
}

/// A constructed node with its declared ports: what a kind's constructor returns, and
/// what the builder takes for nodes made in code.
///
/// ```
/// # use rcs_core::*;
/// struct Doubler { input: Option<Reader<f64>>, output: Option<Writer<f64>> }
/// impl SensoryProcessing for Doubler {
///     fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
///         self.input = Some(ports.reader("in")?);
///         self.output = Some(ports.writer("out")?);
///         Ok(())
///     }
///     fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
///         let (Some(i), Some(o)) = (&mut self.input, &mut self.output) else { return Ok(()) };
///         if let Some(v) = i.read_changed().map(|s| s.value) {
///             o.write(ctx.now(), 2.0 * v);
///         }
///         Ok(())
///     }
/// }
/// let decl = NodeDecl::sp(Doubler { input: None, output: None })
///     .reads::<f64>("in")
///     .writes::<f64>("out");
/// assert_eq!(decl.role(), Role::SP);
/// ```
pub struct NodeDecl {
    pub(crate) role: Role,
    pub(crate) node: Box<dyn DynNode>,
    pub(crate) ports: Vec<PortDecl>,
}

impl NodeDecl {
    /// A sensory processing node.
    pub fn sp(node: impl SensoryProcessing) -> Self {
        Self::with(Role::SP, Box::new(SpAdapter(node)))
    }
    /// A world modeling node.
    pub fn wm(node: impl WorldModel) -> Self {
        Self::with(Role::WM, Box::new(WmAdapter(node)))
    }
    /// A behavior generation node.
    pub fn bg(node: impl BehaviorGeneration) -> Self {
        Self::with(Role::BG, Box::new(BgAdapter(node)))
    }
    fn with(role: Role, node: Box<dyn DynNode>) -> Self {
        NodeDecl {
            role,
            node,
            ports: Vec::new(),
        }
    }
    /// The node's role.
    pub fn role(&self) -> Role {
        self.role
    }
    /// The declared ports.
    pub fn ports(&self) -> &[PortDecl] {
        &self.ports
    }
    fn port<T: 'static>(mut self, name: &str, kind: PortKind, maker: Maker) -> Self {
        self.ports.push(PortDecl {
            name: name.into(),
            kind,
            type_id: TypeId::of::<T>(),
            type_name: std::any::type_name::<T>(),
            maker,
        });
        self
    }
    /// Declares that the node writes entry port `port` of type `T`.
    pub fn writes<T: Send + Sync + 'static>(self, port: &str) -> Self {
        self.writes_with_history::<T>(port, 0)
    }
    /// Declares a write port whose entry keeps the last `history` values.
    pub fn writes_with_history<T: Send + Sync + 'static>(self, port: &str, history: usize) -> Self {
        self.port::<T>(
            port,
            PortKind::Write { history },
            Maker::Entry(make_entry::<T>),
        )
    }
    /// Declares that the node reads entry port `port` of type `T`.
    pub fn reads<T: Send + Sync + 'static>(self, port: &str) -> Self {
        self.reads_with_history::<T>(port, 0)
    }
    /// Declares a read port that needs the last `history` values kept.
    pub fn reads_with_history<T: Send + Sync + 'static>(self, port: &str, history: usize) -> Self {
        self.port::<T>(
            port,
            PortKind::Read { history },
            Maker::Entry(make_entry::<T>),
        )
    }
    /// Declares that the node accepts commands of type `C` from a superior (BG only).
    pub fn accepts<C: Send + Sync + 'static>(self) -> Self {
        self.port::<C>("command", PortKind::CommandIn, Maker::Cell(make_cell::<C>))
    }
    /// Declares a command output `port` of type `C` to a subordinate (BG only).
    pub fn commands<C: Send + Sync + 'static>(self, port: &str) -> Self {
        self.port::<C>(port, PortKind::CommandOut, Maker::Cell(make_cell::<C>))
    }
    /// Declares that the node sends events of type `E` to queue port `port`.
    pub fn sends<E: Send + 'static>(self, port: &str) -> Self {
        self.port::<E>(port, PortKind::EventOut, Maker::Queue(make_queue::<E>))
    }
    /// Declares that the node receives events of type `E` from queue port `port`
    /// holding at most `capacity` events.
    pub fn receives<E: Send + 'static>(self, port: &str, capacity: usize) -> Self {
        self.port::<E>(
            port,
            PortKind::EventIn { capacity },
            Maker::Queue(make_queue::<E>),
        )
    }
}

/// What a port was bound to when the hierarchy was wired.
#[derive(Clone)]
pub(crate) enum Bound {
    Entry(ErasedEntry),
    Cell(Arc<dyn ErasedCommandCell>),
    Queue(Arc<dyn Any + Send + Sync>),
}

/// The wired ports of one node, given to its `configure` hook.
pub struct Ports<'a> {
    pub(crate) node: NodeId,
    pub(crate) period: Period,
    pub(crate) node_name: Arc<str>,
    pub(crate) decls: &'a [PortDecl],
    pub(crate) bound: &'a [Bound],
    pub(crate) targets: &'a [String],
    pub(crate) observer: &'a ObserverSlot,
    pub(crate) seed: u64,
    pub(crate) writers_taken: Vec<bool>,
}

impl Ports<'_> {
    fn find(&self, port: &str, want: &str) -> Result<usize, NodeError> {
        self.decls
            .iter()
            .position(|d| d.name == port && want_matches(d.kind, want))
            .ok_or_else(|| {
                NodeError::new(format!(
                    "node `{}` has no declared {want} port `{port}`",
                    self.node_name
                ))
            })
    }

    fn check_type<T: 'static>(&self, i: usize) -> Result<(), NodeError> {
        let d = &self.decls[i];
        if d.type_id != TypeId::of::<T>() {
            return Err(NodeError::new(format!(
                "port `{}` of node `{}` is declared as {} but taken as {}",
                d.name,
                self.node_name,
                d.type_name,
                std::any::type_name::<T>()
            )));
        }
        Ok(())
    }

    /// The writer of the entry wired to write port `port`. Can be taken once.
    ///
    /// # Errors
    /// When no write port `port` of type `T` was declared, or it was taken already.
    pub fn writer<T: Send + Sync + 'static>(&mut self, port: &str) -> Result<Writer<T>, NodeError> {
        let i = self.find(port, "write")?;
        self.check_type::<T>(i)?;
        if std::mem::replace(&mut self.writers_taken[i], true) {
            return Err(NodeError::new(format!("writer `{port}` taken twice")));
        }
        match &self.bound[i] {
            Bound::Entry(e) => {
                let inner = e.typed::<T>().ok_or_else(|| {
                    NodeError::new(format!("entry for `{port}` has another type"))
                })?;
                Writer::new(
                    inner,
                    self.node,
                    self.node_name.clone(),
                    self.observer.clone(),
                )
                .map_err(|e| NodeError::new(format!("write port `{port}`: {e}")))
            }
            _ => Err(NodeError::new(format!("port `{port}` is not an entry"))),
        }
    }

    /// A reader of the entry wired to read port `port`.
    ///
    /// # Errors
    /// When no read port `port` of type `T` was declared.
    pub fn reader<T: Send + Sync + 'static>(&mut self, port: &str) -> Result<Reader<T>, NodeError> {
        let i = self.find(port, "read")?;
        self.check_type::<T>(i)?;
        match &self.bound[i] {
            Bound::Entry(e) => e
                .typed::<T>()
                .map(Reader::new)
                .ok_or_else(|| NodeError::new(format!("entry for `{port}` has another type"))),
            _ => Err(NodeError::new(format!("port `{port}` is not an entry"))),
        }
    }

    fn cell<C: Send + Sync + 'static>(&self, i: usize) -> Result<Arc<CommandCell<C>>, NodeError> {
        match &self.bound[i] {
            Bound::Cell(c) => c
                .clone()
                .as_any()
                .downcast::<CommandCell<C>>()
                .map_err(|_| NodeError::new("command cell of another type")),
            _ => Err(NodeError::new("port is not a command port")),
        }
    }

    /// The command input from this node's superior (declared with
    /// [`NodeDecl::accepts`]). Without a superior, commands can come from outside
    /// ([`Hierarchy::command_sender`](crate::Hierarchy::command_sender)).
    ///
    /// # Errors
    /// When the node declared no command input of type `C`.
    pub fn command_input<C: Send + Sync + 'static>(
        &mut self,
    ) -> Result<CommandInput<C>, NodeError> {
        let i = self.find("command", "command input")?;
        self.check_type::<C>(i)?;
        Ok(CommandInput::new(
            self.cell::<C>(i)?,
            self.node,
            self.observer.clone(),
        ))
    }

    /// The command output `port` to a subordinate (declared with
    /// [`NodeDecl::commands`]). An unlinked port sends into a buffer nobody reads.
    ///
    /// # Errors
    /// When the node declared no command output `port` of type `C`.
    pub fn command_output<C: Send + Sync + 'static>(
        &mut self,
        port: &str,
    ) -> Result<CommandOutput<C>, NodeError> {
        let i = self.find(port, "command output")?;
        self.check_type::<C>(i)?;
        Ok(CommandOutput::new(
            self.cell::<C>(i)?,
            self.node,
            self.node_name.clone(),
            port,
            self.observer.clone(),
        ))
    }

    /// The event queue of event port `port` (send or receive side).
    ///
    /// # Errors
    /// When the node declared no event port `port` of type `E`.
    pub fn events<E: Send + 'static>(
        &mut self,
        port: &str,
    ) -> Result<Arc<EventQueue<E>>, NodeError> {
        let i = self.find(port, "event")?;
        self.check_type::<E>(i)?;
        match &self.bound[i] {
            Bound::Queue(q) => q
                .clone()
                .downcast::<EventQueue<E>>()
                .map_err(|_| NodeError::new("queue of another type")),
            _ => Err(NodeError::new(format!(
                "port `{port}` is not an event port"
            ))),
        }
    }

    /// The entry, subordinate or queue name port `port` is wired to.
    pub fn target(&self, port: &str) -> Option<&str> {
        let i = self.decls.iter().position(|d| d.name == port)?;
        self.targets.get(i).map(String::as_str)
    }

    /// The node's seed (see [`Context::seed`]).
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The node's name.
    pub fn node_name(&self) -> &str {
        &self.node_name
    }

    /// The node's cycle period: its level's period times its `every` (what
    /// [`Context::period`] will say in every cycle), for nodes that check or pre-compute
    /// with it at configure time.
    pub fn period(&self) -> Period {
        self.period
    }
}

fn want_matches(kind: PortKind, want: &str) -> bool {
    matches!(
        (kind, want),
        (PortKind::Write { .. }, "write")
            | (PortKind::Read { .. }, "read")
            | (PortKind::CommandIn, "command input")
            | (PortKind::CommandOut, "command output")
            | (PortKind::EventOut | PortKind::EventIn { .. }, "event")
    )
}
