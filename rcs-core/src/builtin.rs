//! Built-in node kinds, so hierarchy files can be written without other crates.
//!
//! | kind | role | ports | params |
//! |---|---|---|---|
//! | `counter` | SP | writes `out: u64` | `start: u64 = 0`, `step: u64 = 1`: writes `start + step * (cycle + 1)` each cycle |
//! | `constant_f64` | SP | writes `out: f64` | `value: f64 = 0` each cycle |
//! | `relay_u64`, `relay_f64` | SP | reads `in`, writes `out` | copies each new value |
//! | `fault_injector` | SP | none | `at_cycle: u64 = 10`, `panic: bool = false`: fails at that cycle |
//! | `command_source_f64` | BG | command port `out: f64` | `value: f64 = 1`, `resend_every: u64 = 0` (0: once) |
//! | `passthrough_f64` | BG | accepts `f64`, command port `out: f64` | forwards each new command; mirrors the subordinate's status |
//! | `actuator_f64` | BG | accepts `f64`, writes `state: f64` | `rate_per_s: f64 = 1`: moves toward the commanded setpoint, `Done` on arrival |

use serde::Deserialize;

use crate::blackboard::{Reader, Writer};
use crate::command::{CommandInput, CommandOutput, StatusState};
use crate::node::{BehaviorGeneration, Context, NodeDecl, NodeError, Ports, SensoryProcessing};
use crate::registry::{Params, Registry};

fn missing() -> NodeError {
    NodeError::new("port not configured")
}

/// Parameters of `counter`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CounterParams {
    /// Value before the first cycle.
    pub start: u64,
    /// Increment per cycle (default 1).
    pub step: Option<u64>,
}

struct Counter {
    value: u64,
    step: u64,
    start: u64,
    out: Option<Writer<u64>>,
}

impl SensoryProcessing for Counter {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.out = Some(ports.writer("out")?);
        Ok(())
    }
    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.value = self.start;
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.value = self.value.wrapping_add(self.step);
        self.out
            .as_mut()
            .ok_or_else(missing)?
            .write(ctx.now(), self.value);
        Ok(())
    }
}

/// Parameters of `constant_f64`.
#[derive(Clone, Debug, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ConstantParams {
    /// The value written each cycle.
    pub value: f64,
}

struct Constant {
    value: f64,
    out: Option<Writer<f64>>,
}

impl SensoryProcessing for Constant {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.out = Some(ports.writer("out")?);
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.out
            .as_mut()
            .ok_or_else(missing)?
            .write(ctx.now(), self.value);
        Ok(())
    }
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct NoParams {}

struct Relay<T: Send + Sync + Clone + 'static> {
    input: Option<Reader<T>>,
    out: Option<Writer<T>>,
}

/// The `relay_*` kinds: no parameters, reads `in`, writes `out`.
fn relay<T: Send + Sync + Clone + 'static>(p: &Params) -> Result<NodeDecl, NodeError> {
    let _: NoParams = p.parse()?;
    Ok(NodeDecl::sp(Relay::<T> {
        input: None,
        out: None,
    })
    .reads::<T>("in")
    .writes::<T>("out"))
}

impl<T: Send + Sync + Clone + 'static> SensoryProcessing for Relay<T> {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.reader("in")?);
        self.out = Some(ports.writer("out")?);
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let (Some(i), Some(o)) = (&mut self.input, &mut self.out) else {
            return Err(missing());
        };
        if let Some(v) = i.read_changed().map(|s| s.value.clone()) {
            o.write(ctx.now(), v);
        }
        Ok(())
    }
}

/// Parameters of `fault_injector`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FaultParams {
    /// The cycle (0-based) at which it fails.
    pub at_cycle: u64,
    /// Panic instead of returning an error.
    pub panic: bool,
}

impl Default for FaultParams {
    fn default() -> Self {
        FaultParams {
            at_cycle: 10,
            panic: false,
        }
    }
}

struct FaultInjector {
    p: FaultParams,
}

impl SensoryProcessing for FaultInjector {
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        if ctx.cycle() == self.p.at_cycle {
            if self.p.panic {
                panic!("fault_injector: injected panic at cycle {}", ctx.cycle());
            }
            return Err(NodeError::new("fault_injector: injected error"));
        }
        Ok(())
    }
}

/// Parameters of `command_source_f64`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SourceParams {
    /// The command value.
    pub value: f64,
    /// Resend every n cycles (0: only once).
    pub resend_every: u64,
}

impl Default for SourceParams {
    fn default() -> Self {
        SourceParams {
            value: 1.0,
            resend_every: 0,
        }
    }
}

struct CommandSource {
    p: SourceParams,
    out: Option<CommandOutput<f64>>,
}

impl BehaviorGeneration for CommandSource {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.out = Some(ports.command_output("out")?);
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let out = self.out.as_mut().ok_or_else(missing)?;
        let due = ctx.cycle() == 0
            || (self.p.resend_every > 0 && ctx.cycle().is_multiple_of(self.p.resend_every));
        if due {
            out.send(ctx.now(), self.p.value);
        }
        Ok(())
    }
}

struct Passthrough {
    input: Option<CommandInput<f64>>,
    out: Option<CommandOutput<f64>>,
    sent_for: u64,
    sub_serial: u64,
}

impl BehaviorGeneration for Passthrough {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.out = Some(ports.command_output("out")?);
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let (Some(input), Some(out)) = (&mut self.input, &mut self.out) else {
            return Err(missing());
        };
        if let Some(cmd) = input.read_new().map(|c| c.value) {
            self.sub_serial = out.send(ctx.now(), cmd);
            self.sent_for = input.current_serial();
            input.report(ctx.now(), StatusState::Received, 0.0);
            return Ok(());
        }
        if self.sent_for == 0 {
            return Ok(());
        }
        let mirrored = out.status().and_then(|s| {
            (s.value.serial == self.sub_serial).then(|| (s.value.state.clone(), s.value.progress))
        });
        if let Some((state, progress)) = mirrored {
            input.report(ctx.now(), state, progress);
        }
        Ok(())
    }
}

/// Parameters of `actuator_f64`.
#[derive(Clone, Debug, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ActuatorParams {
    /// Speed toward the setpoint, units per second.
    pub rate_per_s: f64,
    /// Starting state.
    pub initial: f64,
}

impl Default for ActuatorParams {
    fn default() -> Self {
        ActuatorParams {
            rate_per_s: 1.0,
            initial: 0.0,
        }
    }
}

struct Actuator {
    p: ActuatorParams,
    state: f64,
    target: Option<f64>,
    input: Option<CommandInput<f64>>,
    out: Option<Writer<f64>>,
}

impl BehaviorGeneration for Actuator {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.input = Some(ports.command_input()?);
        self.out = Some(ports.writer("state")?);
        Ok(())
    }
    fn start(&mut self, _ctx: &mut Context<'_>) -> Result<(), NodeError> {
        self.state = self.p.initial;
        self.target = None;
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let (Some(input), Some(out)) = (&mut self.input, &mut self.out) else {
            return Err(missing());
        };
        if let Some(t) = input.read_new().map(|c| c.value) {
            if !t.is_finite() {
                input.report(
                    ctx.now(),
                    StatusState::Error("setpoint not finite".into()),
                    0.0,
                );
                self.target = None;
            } else {
                self.target = Some(t);
            }
        }
        if let Some(t) = self.target {
            let step = self.p.rate_per_s * ctx.dt_s();
            let d = t - self.state;
            if d.abs() <= step {
                self.state = t;
                self.target = None;
                input.report(ctx.now(), StatusState::Done, 1.0);
            } else {
                self.state += step * d.signum();
                input.report(ctx.now(), StatusState::Executing, 0.0);
            }
        }
        out.write(ctx.now(), self.state);
        Ok(())
    }
}

/// Registers every built-in kind into `r` (kinds already present are left alone).
pub fn register_builtins(r: &mut Registry) {
    let _ = r.register("counter", |p: &Params| {
        let c: CounterParams = p.parse()?;
        Ok(NodeDecl::sp(Counter {
            value: c.start,
            start: c.start,
            step: c.step.unwrap_or(1),
            out: None,
        })
        .writes::<u64>("out"))
    });
    let _ = r.register("constant_f64", |p: &Params| {
        let c: ConstantParams = p.parse()?;
        if !c.value.is_finite() {
            return Err(NodeError::new("value must be finite"));
        }
        Ok(NodeDecl::sp(Constant {
            value: c.value,
            out: None,
        })
        .writes::<f64>("out"))
    });
    let _ = r.register("relay_u64", relay::<u64>);
    let _ = r.register("relay_f64", relay::<f64>);
    let _ = r.register("fault_injector", |p: &Params| {
        Ok(NodeDecl::sp(FaultInjector { p: p.parse()? }))
    });
    let _ = r.register("command_source_f64", |p: &Params| {
        Ok(NodeDecl::bg(CommandSource {
            p: p.parse()?,
            out: None,
        })
        .commands::<f64>("out"))
    });
    let _ = r.register("passthrough_f64", |p: &Params| {
        let _: NoParams = p.parse()?;
        Ok(NodeDecl::bg(Passthrough {
            input: None,
            out: None,
            sent_for: 0,
            sub_serial: 0,
        })
        .accepts::<f64>()
        .commands::<f64>("out"))
    });
    let _ = r.register("actuator_f64", |p: &Params| {
        let a: ActuatorParams = p.parse()?;
        if !(a.rate_per_s.is_finite() && a.rate_per_s > 0.0) {
            return Err(NodeError::new(format!(
                "rate_per_s must be positive and finite, got {}",
                a.rate_per_s
            )));
        }
        Ok(NodeDecl::bg(Actuator {
            state: a.initial,
            p: a,
            target: None,
            input: None,
            out: None,
        })
        .accepts::<f64>()
        .writes::<f64>("state"))
    });
}
