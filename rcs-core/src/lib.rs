//! # rcs-core
//!
//! The Real-time Control System runtime: hierarchical levels at their own cycle rates,
//! sensory processing (SP), world modeling (WM) and behavior generation (BG) nodes, a
//! typed world-model blackboard, single-buffered latest-value commands, real-time and
//! simulated executors, and hierarchies described in RON files.
//!
//! ## Embedding: a custom node kind in a RON hierarchy
//!
//! A user crate defines a node, registers its kind by name, loads a hierarchy file that
//! uses it alongside built-in kinds, and runs it simulated, then in real time (the same
//! as `examples/embed_custom_node.rs`):
//!
//! ```
//! use std::time::Duration;
//! use rcs_core::*;
//!
//! #[derive(serde::Deserialize, Default)]
//! #[serde(default, deny_unknown_fields)]
//! struct GainParams { gain: f64 }
//!
//! struct Gain { gain: f64, input: Option<Reader<f64>>, output: Option<Writer<f64>> }
//!
//! impl SensoryProcessing for Gain {
//!     fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
//!         self.input = Some(ports.reader("in")?); // typed handles, resolved once
//!         self.output = Some(ports.writer("out")?);
//!         Ok(())
//!     }
//!     fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
//!         let (Some(i), Some(o)) = (&mut self.input, &mut self.output) else {
//!             return Err(NodeError::new("not configured"));
//!         };
//!         if let Some(v) = i.read_changed().map(|s| s.value) {
//!             o.write(ctx.now(), self.gain * v); // stamped with hierarchy time
//!         }
//!         Ok(())
//!     }
//! }
//!
//! let mut registry = Registry::with_builtins();
//! registry.register("gain", |params: &Params| {
//!     let p: GainParams = params.parse()?;
//!     Ok(NodeDecl::sp(Gain { gain: p.gain, input: None, output: None })
//!         .reads::<f64>("in")
//!         .writes::<f64>("out"))
//! })?;
//!
//! let file = r#"Hierarchy(
//!     name: "embedded",
//!     levels: [(level: Servo, period_ms: 1), (level: Prim, period_ms: 10)],
//!     nodes: [
//!         (name: "source", kind: "constant_f64", level: Servo,
//!          params: (value: 2.5), wires: {"out": "raw"}),
//!         (name: "scale", kind: "gain", level: Prim,
//!          params: (gain: 4.0), wires: {"in": "raw", "out": "scaled"}),
//!     ],
//! )"#;
//!
//! let mut sim = SimExecutor::new(load_str(file, Some("embedded.ron"), &registry)?);
//! sim.run_for(Duration::from_secs(1));
//! let scaled = sim.blackboard().latest::<f64>("scaled")?.unwrap();
//! assert_eq!(scaled.value, 10.0);
//! assert_eq!(scaled.time.as_nanos(), 990_000_000); // the Prim level's last cycle
//!
//! let mut rt = RealTimeExecutor::new(load_str(file, Some("embedded.ron"), &registry)?);
//! let report = rt.run_for(Duration::from_millis(50))?;
//! assert!(report.diagnostics.levels[0].cycles > 0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! ## Module guide
//! - [`time`]: [`Level`], [`Period`] (validated, integer ns), [`HierarchyTime`].
//! - [`node`]: the traits [`SensoryProcessing`], [`WorldModel`], [`BehaviorGeneration`],
//!   the lifecycle, [`Context`], [`NodeDecl`] (a node plus its typed ports), [`Ports`].
//! - [`blackboard`]: [`Writer`], [`Reader`], [`Stamped`], [`Blackboard`], [`Topic`].
//! - [`command`]: [`CommandOutput`], [`CommandInput`], [`Status`], [`EventQueue`].
//! - [`registry`]: [`Registry`] of node kinds, [`Params`].
//! - [`config`]: [`HierarchyConfig`] (builder API and raw file contents), [`build`].
//! - [`sim`]: [`SimExecutor`], deterministic; [`rt`]: [`RealTimeExecutor`], one thread
//!   per level. [`observe`]: the recorder hook. [`file`](mod@file): RON hierarchy files.
//! - [`realtime`]: optional `SCHED_FIFO`, CPU affinity and `mlockall` for the real-time
//!   executor's threads (level options `rt_priority`, `cpu`; `lock_memory`), reported.
//! - [`transport`]: the boundary a later network transport plugs into.
//! - [`diag`]: [`Diagnostics`] snapshots and statistics. [`builtin`]: built-in kinds.
#![cfg_attr(not(test), warn(clippy::unwrap_used, clippy::expect_used))]

pub mod blackboard;
pub mod builtin;
pub mod command;
pub mod config;
pub mod diag;
mod error;
pub mod file;
pub mod hierarchy;
pub mod node;
pub mod observe;
pub mod probe;
pub mod realtime;
pub mod registry;
pub mod rt;
pub mod sim;
pub mod time;
pub mod transport;

pub use blackboard::{Blackboard, ReadGuard, Reader, Stamped, Topic, Writer};
pub use command::{CommandInput, CommandOutput, EventQueue, Snapshot, Status, StatusState};
pub use config::{
    CyclePhase, EntryConfig, FaultPolicy, HierarchyConfig, LevelConfig, LinkConfig, NodeConfig,
    NodeSource, OverrunPolicy, PeriodSpec, RecordRate, ThreadOptions, build,
};
pub use diag::{Diagnostics, NodeState, Percentiles};
pub use error::{ConfigError, ConfigErrors, Error, Loc};
pub use file::{load_file, load_str, parse_config};
pub use hierarchy::{Hierarchy, SystemEvent, SystemEventKind};
pub use node::{
    BehaviorGeneration, Context, NodeDecl, NodeError, NodeId, PortDecl, PortKind, Ports, Role,
    SensoryProcessing, WorldModel,
};
pub use observe::{CommandEvent, Observer, StatusEvent, WriteEvent};
pub use realtime::RtOutcome;
pub use registry::{Params, Registry};
pub use rt::{CycleTrace, RealTimeExecutor, RunReport, StopHandle};
pub use sim::{SimExecutor, SimOutcome};
pub use time::{HierarchyTime, Level, Period, parse_duration};
