//! The real-time executor: one thread per level, absolute deadlines.
//!
//! Level L's k-th cycle has the deadline `t0 + k * period` (absolute, so there is no
//! drift; `CLOCK_MONOTONIC`). A level thread sleeps until `spin` before the deadline
//! (`clock_nanosleep` with `TIMER_ABSTIME`), then busy-waits to it (the operating
//! system's wake-up is late by ~5-100 us; the spin phase makes the start precise at the
//! cost of that much CPU per cycle; [`crate::probe`] measures the wake-up latency a spin
//! must cover). The hierarchy time given
//! to nodes is the nominal deadline `k * period`, exactly as in simulation. A
//! `SCHED_FIFO` level whose spin reaches the kernel's real-time throttling budget (95% of
//! the time by default) would be stopped for ~50 ms every second: the run reports that
//! spin as refused in the level's `realtime` outcomes
//! ([`check_spin_budget`](crate::realtime::check_spin_budget)).
//!
//! The origin `t0` is placed on the clock by the hierarchy's [`CyclePhase`]: by default
//! every deadline falls halfway between two whole milliseconds of `CLOCK_MONOTONIC`,
//! where the kernel's periodic tick (at whole multiples of 1, 4 or 10 ms) cannot
//! interrupt the last microseconds of a spin ([`origin_ns`]; the offset used is
//! [`RunReport::deadline_phase_us`]).
//!
//! When a cycle ends after the next deadline the level overran; its
//! [`OverrunPolicy`] decides: `Skip` jumps to the next future deadline (time stays on
//! the grid, the missed cycles are counted as skipped), `CatchUp` runs the missed
//! cycles back to back, `Fault` halts the level and queues an `Overrun` event.
//!
//! Node code is the same as in the simulated executor. Levels run concurrently; entries
//! and command buffers are lock-free, so no level waits for another.
//!
//! Optional real-time set-up (see [`crate::realtime`]): a level's thread can ask for a
//! `SCHED_FIFO` priority and a CPU (level options `rt_priority`, `cpu`), the hierarchy
//! for `mlockall` (`lock_memory`). Each is tried when the run starts and reported in
//! [`RunReport::memory_lock`] and the levels' diagnostics (`realtime`); a refusal is
//! reported, never a failure.
//!
//! The level thread's loop does nothing but wait, run the level's nodes and record two
//! histogram samples: statistics are plain counters in the level (no atomics, locks or
//! allocation), and everything else (diagnostics, events) is read after the run. Its
//! stack and histograms are touched before the first cycle (no first-touch page faults).
//! When a level is probed ([`RealTimeExecutor::probe`]), every level also publishes when
//! its cycles start and end (two relaxed stores per cycle), so an overrun record says
//! what the other levels were doing. A traced level ([`RealTimeExecutor::trace`]) also
//! stores every cycle's deadline, late start and execution time in a buffer sized and
//! touched before the run ([`CycleTrace`]), for splitting a run by what happened when.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use crate::config::{CyclePhase, OverrunPolicy};
use crate::diag::Diagnostics;
use crate::error::Error;
use crate::hierarchy::{Hierarchy, LevelRt, Shared, SystemEvent, SystemEventKind};
use crate::probe::{ActivityCell, CycleTimes, Probe, ProbeReport, mono_ns};
use crate::time::{HierarchyTime, Level};

/// Stops a running real-time executor from another thread.
#[derive(Clone, Default)]
pub struct StopHandle(Arc<AtomicBool>);

impl StopHandle {
    /// Asks every level to stop after its current cycle.
    pub fn stop(&self) {
        self.0.store(true, Ordering::Release);
    }
    fn is_stopped(&self) -> bool {
        self.0.load(Ordering::Acquire)
    }
}

/// The result of a real-time run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RunReport {
    /// Hierarchy time reached, s.
    pub sim_time_s: f64,
    /// Wall time of the run, s.
    pub wall_time_s: f64,
    /// `true` when a safe stop ended the run.
    pub safe_stopped: bool,
    /// The outcome of `lock_memory` (None: not asked for).
    pub memory_lock: Option<crate::realtime::RtOutcome>,
    /// Diagnostics at the end (per-level stats, per-node state).
    pub diagnostics: Diagnostics,
    /// The reports of the levels probed ([`RealTimeExecutor::probe`]), lowest first.
    pub probes: Vec<ProbeReport>,
    /// Where hierarchy time 0 fell on the clock: this many microseconds after a whole
    /// millisecond of `CLOCK_MONOTONIC` (set by the hierarchy's [`CyclePhase`]). Every
    /// deadline is this plus a whole number of its level's periods: for periods that are
    /// whole milliseconds, every deadline's own offset.
    pub deadline_phase_us: f64,
    /// The per-cycle traces of the levels traced ([`RealTimeExecutor::trace`]), lowest
    /// first.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub traces: Vec<CycleTrace>,
}

/// Every cycle of one level in a run, in order ([`RealTimeExecutor::trace`]): three
/// parallel columns, one row per cycle run (skipped cycles have no row).
#[derive(Clone, Debug, serde::Serialize)]
pub struct CycleTrace {
    /// The level.
    pub level: Level,
    /// `CLOCK_MONOTONIC` of each cycle's deadline, ns (the clock of
    /// [`crate::probe::mono_ns`]).
    pub deadline_mono_ns: Vec<u64>,
    /// How late each cycle started after its deadline, ns.
    pub late_ns: Vec<u64>,
    /// Each cycle's execution time, ns.
    pub exec_ns: Vec<u64>,
    /// Cycles run after the buffer was full, not in the columns.
    pub untraced: u64,
}

impl CycleTrace {
    /// An empty trace with room for `capacity` cycles, its pages touched (so that
    /// recording a row never faults).
    fn with_capacity(level: Level, capacity: usize) -> Self {
        let column = || {
            let mut v = vec![0u64; capacity];
            v.clear();
            v
        };
        CycleTrace {
            level,
            deadline_mono_ns: column(),
            late_ns: column(),
            exec_ns: column(),
            untraced: 0,
        }
    }

    /// Appends one cycle, or counts it as untraced when full (never allocates).
    #[inline]
    fn record(&mut self, deadline: u64, late: u64, exec: u64) {
        if self.late_ns.len() < self.late_ns.capacity() {
            self.deadline_mono_ns.push(deadline);
            self.late_ns.push(late);
            self.exec_ns.push(exec);
        } else {
            self.untraced += 1;
        }
    }

    /// Cycles in the columns.
    pub fn len(&self) -> usize {
        self.late_ns.len()
    }

    /// `true` when no cycle was traced.
    pub fn is_empty(&self) -> bool {
        self.late_ns.is_empty()
    }
}

/// Runs a [`Hierarchy`] in real time. See the [module docs](self).
pub struct RealTimeExecutor {
    h: Hierarchy,
    stop: StopHandle,
    /// Levels to probe, with the number of overrun records to keep.
    probes: Vec<(Level, usize)>,
    /// Levels to trace, with the number of cycles to keep.
    traces: Vec<(Level, usize)>,
}

impl RealTimeExecutor {
    /// An executor for `hierarchy`.
    pub fn new(hierarchy: Hierarchy) -> Self {
        RealTimeExecutor {
            h: hierarchy,
            stop: StopHandle::default(),
            probes: Vec::new(),
            traces: Vec::new(),
        }
    }

    /// Probes `level`'s thread in the next runs: every cycle samples its wake-up
    /// latency, run delay, CPU and lost time, page faults and context switches, and each
    /// overrun is recorded (the first `max_records` of them, with what the other levels
    /// were doing); see [`crate::probe`]. Costs the level a few syscalls per cycle,
    /// outside its measured execution time. The report is in [`RunReport::probes`].
    pub fn probe(&mut self, level: Level, max_records: usize) -> &mut Self {
        self.probes.retain(|p| p.0 != level);
        self.probes.push((level, max_records));
        self
    }

    /// Traces `level` in the next runs: its first `max_cycles` cycles' deadlines, late
    /// starts and execution times go into [`RunReport::traces`] (a buffer of 24 bytes
    /// per cycle, allocated and touched before the first cycle; cycles beyond it are
    /// only counted). Costs three stores per cycle.
    pub fn trace(&mut self, level: Level, max_cycles: usize) -> &mut Self {
        self.traces.retain(|t| t.0 != level);
        self.traces.push((level, max_cycles));
        self
    }

    /// Places the next runs' deadlines on the clock (default: the hierarchy file's
    /// `cycle_phase`, else [`CyclePhase::AvoidTick`]).
    pub fn cycle_phase(&mut self, phase: CyclePhase) -> &mut Self {
        self.h.cycle_phase = phase;
        self
    }

    /// A handle to stop the run from another thread.
    pub fn stop_handle(&self) -> StopHandle {
        self.stop.clone()
    }

    /// The hierarchy (its blackboard can be read from any thread while running, through
    /// a clone of [`Hierarchy::blackboard`] taken before).
    pub fn hierarchy(&self) -> &Hierarchy {
        &self.h
    }

    /// Runs every level on its own thread for `duration` of wall time (or until stopped
    /// or safely stopped), then stops the nodes. Blocks.
    ///
    /// # Errors
    /// [`Error::Thread`] when a level thread cannot be spawned.
    pub fn run_for(&mut self, duration: Duration) -> Result<RunReport, Error> {
        let h = &mut self.h;
        let memory_lock = h.lock_memory.then(crate::realtime::lock_memory);
        h.start_all();
        let end_ns = h.now.as_nanos().saturating_add(duration.as_nanos() as u64);
        let start_ns = h.now.as_nanos();
        let shared = h.shared.clone();
        let stop = self.stop.clone();
        let level_ids: Vec<Level> = h.levels.iter().map(|l| l.level).collect();
        let activity: Vec<ActivityCell> = level_ids.iter().map(|_| Default::default()).collect();
        let any_probe = !self.probes.is_empty();
        // All levels share one origin, set once every thread is set up (pinned, at its
        // priority, stack touched), a little in the future so that they start aligned:
        // on a loaded machine, setting up can take longer than any fixed margin.
        let periods: Vec<u64> = h.levels.iter().map(|l| l.period.as_nanos()).collect();
        let start = StartLine {
            start_ns,
            offset_ns: phase_offset_ns(h.cycle_phase, &periods),
            ..StartLine::default()
        };
        let wall = Instant::now();
        let mut spawn_err = None;
        let mut probes = Vec::new();
        let mut traces = Vec::new();
        std::thread::scope(|s| {
            let mut handles = Vec::new();
            for (index, level) in h.levels.iter_mut().enumerate() {
                let shared = &*shared;
                let stop = &stop;
                let name = format!("rcs-{}", level.level.name());
                let lv = level.level;
                let run = LevelRun {
                    start: &start,
                    start_ns,
                    end_ns,
                    index,
                    activity: &activity,
                    publish: any_probe,
                    probe: self.probes.iter().find(|p| p.0 == lv).map(|p| p.1),
                    trace: self.traces.iter().find(|t| t.0 == lv).map(|t| t.1),
                };
                match std::thread::Builder::new()
                    .name(name)
                    .spawn_scoped(s, move || run_level(level, &run, shared, stop))
                {
                    Ok(jh) => handles.push(jh),
                    Err(source) => {
                        stop.stop();
                        spawn_err = Some(Error::Thread { level: lv, source });
                    }
                }
            }
            start.release(handles.len(), &stop);
            for jh in handles {
                if let Ok((p, t)) = jh.join() {
                    probes.extend(p.map(|p| p.report(&level_ids)));
                    traces.extend(t);
                }
            }
        });
        let wall_time_s = wall.elapsed().as_secs_f64();
        if let Some(e) = spawn_err {
            h.stop_all();
            return Err(e);
        }
        let reached = if h.is_safe_stopped() || self.stop.is_stopped() {
            start_ns + (wall_time_s * 1e9) as u64
        } else {
            end_ns
        };
        h.now = HierarchyTime(reached.min(end_ns));
        h.stop_all();
        Ok(RunReport {
            sim_time_s: h.now.as_secs_f64(),
            wall_time_s,
            safe_stopped: h.is_safe_stopped(),
            memory_lock,
            diagnostics: h.diagnostics(),
            probes,
            deadline_phase_us: (start.t0.load(Ordering::Acquire).wrapping_sub(start_ns)
                % PHASE_GRID_NS) as f64
                / 1e3,
            traces,
        })
    }

    /// Gives the hierarchy back.
    pub fn into_hierarchy(self) -> Hierarchy {
        self.h
    }
}

/// Sleeps until `target` (`CLOCK_MONOTONIC` ns): an absolute sleep, so a preemption
/// between reading the clock and sleeping costs nothing.
#[cfg(target_os = "linux")]
fn sleep_until_ns(target: u64) {
    use rustix::thread::{ClockId, Timespec, clock_nanosleep_absolute};
    let ts = Timespec {
        tv_sec: (target / 1_000_000_000) as _,
        tv_nsec: (target % 1_000_000_000) as _,
    };
    while let Err(rustix::io::Errno::INTR) = clock_nanosleep_absolute(ClockId::Monotonic, &ts) {}
}

#[cfg(not(target_os = "linux"))]
fn sleep_until_ns(target: u64) {
    let now = mono_ns();
    if target > now {
        std::thread::sleep(Duration::from_nanos(target - now));
    }
}

/// Sleeps until `spin` before `deadline`, then busy-waits to it (all `mono_ns`).
#[inline]
fn spin_until(deadline: u64) {
    while mono_ns() < deadline {
        std::hint::spin_loop();
    }
}

/// Wake-ups measured by [`calibrate_spin`]: one per period, for about 100 ms.
const CALIBRATION_SPAN_NS: u64 = 100_000_000;

/// Sizes a level's final spin from its thread's measured wake-up latency: sleeps
/// (absolute, as the cycles do) once per `period` for about 100 ms (16 to 256 wake-ups)
/// and returns [`auto_spin`] of the lateness with an outcome that reports it. Runs on
/// the level's thread after its pinning and priority, before the start line.
fn calibrate_spin(period: Duration) -> (Duration, crate::realtime::RtOutcome) {
    let p = (period.as_nanos() as u64).max(1);
    let n = (CALIBRATION_SPAN_NS / p).clamp(16, 256) as usize;
    let mut late = Vec::with_capacity(n);
    let mut target = mono_ns() + p;
    for _ in 0..n {
        sleep_until_ns(target);
        late.push(mono_ns().saturating_sub(target));
        target += p;
    }
    let spin = auto_spin(&mut late, period);
    let pct = |q: f64| nearest_rank(&late, q);
    let outcome = crate::realtime::RtOutcome {
        request: format!(
            "auto spin: {} wake-ups late p50 {:.1} us, p99 {:.1} us, max {:.1} us -> spin {} us",
            late.len(),
            pct(0.5) as f64 / 1e3,
            pct(0.99) as f64 / 1e3,
            pct(1.0) as f64 / 1e3,
            spin.as_micros()
        ),
        granted: true,
        reason: String::new(),
    };
    (spin, outcome)
}

/// The spin that covers measured wake-up lateness `late_ns` (sorted in place): twice
/// its 99th percentile plus 20 us, at least 20 us and at most a quarter of `period`
/// (a wake-up later than that is a stall no spin should pay for every cycle; the
/// probe counts those).
pub fn auto_spin(late_ns: &mut [u64], period: Duration) -> Duration {
    const FLOOR_NS: u64 = 20_000;
    let cap = (period.as_nanos() as u64 / 4).max(FLOOR_NS);
    late_ns.sort_unstable();
    let p99 = nearest_rank(late_ns, 0.99);
    Duration::from_nanos(p99.saturating_mul(2).saturating_add(FLOOR_NS).min(cap))
}

/// The `q`-quantile (nearest rank) of `sorted`, 0 when it is empty.
fn nearest_rank(sorted: &[u64], q: f64) -> u64 {
    match sorted.len() {
        0 => 0,
        n => sorted[((n as f64 * q).ceil() as usize).clamp(1, n) - 1],
    }
}

/// Touches `STACK_PREFAULT` bytes of the calling thread's stack, so that its cycles do
/// not take first-touch page faults (without `mlockall`, or before it applies).
#[inline(never)]
fn prefault_stack() {
    const STACK_PREFAULT: usize = 256 * 1024;
    let mut buf = [0u8; STACK_PREFAULT];
    for b in buf.iter_mut().step_by(4096) {
        *b = std::hint::black_box(1);
    }
    std::hint::black_box(&mut buf);
}

/// Where a level goes after cycle `k` overran, ending at hierarchy time `done_ns`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct AfterOverrun {
    /// The next cycle to run.
    next: u64,
    /// Deadlines passed over (counted in [`LevelStats::skipped`](crate::diag::LevelStats)).
    skipped: u64,
    /// The level halts.
    halt: bool,
}

/// The overrun accounting, as a pure function of the policy, the overrun cycle `k`, the
/// hierarchy time the cycle ended (`done_ns`), the `period` and `end_k`, the first cycle
/// at or after the end of the run.
///
/// Invariant: with `Skip`, `cycles + skipped` counts every deadline of the run exactly
/// once (only deadlines before the end are skipped: a slow last cycle skips none beyond
/// the end); with `CatchUp`, nothing is skipped.
fn after_overrun(
    policy: OverrunPolicy,
    k: u64,
    done_ns: u64,
    period: u64,
    end_k: u64,
) -> AfterOverrun {
    match policy {
        OverrunPolicy::CatchUp => AfterOverrun {
            next: k + 1,
            skipped: 0,
            halt: false,
        },
        OverrunPolicy::Skip => {
            // The first deadline still ahead, but none past the end of the run.
            let next = done_ns.div_ceil(period).max(k + 1).min(end_k.max(k + 1));
            AfterOverrun {
                next,
                skipped: next - k - 1,
                halt: false,
            }
        }
        OverrunPolicy::Fault => AfterOverrun {
            next: k + 1,
            skipped: 0,
            halt: true,
        },
    }
}

/// The start of a run: level threads check in when set up, then wait for the origin.
#[derive(Default)]
struct StartLine {
    ready: AtomicUsize,
    /// `mono_ns` of the run's origin (0: not yet).
    t0: AtomicU64,
    /// Hierarchy time at the origin, ns.
    start_ns: u64,
    /// Deadlines this long after each whole [`PHASE_GRID_NS`] (None: anywhere).
    offset_ns: Option<u64>,
}

/// Margin between the last thread's check-in and the first deadline.
const START_MARGIN_NS: u64 = 2_000_000;

/// The grid the kernel's periodic tick lies on, for `HZ` 100, 250 and 1000.
const PHASE_GRID_NS: u64 = 1_000_000;

fn gcd(mut a: u64, mut b: u64) -> u64 {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// The offset after each whole millisecond at which `phase` puts the deadlines of levels
/// with these periods (ns); None for [`CyclePhase::Free`].
///
/// Deadlines are `origin + k * period`: modulo 1 ms they take the values `offset + j *
/// g` with `g` the greatest common divisor of 1 ms and the periods, so an offset of `g /
/// 2` keeps every one of them at least `g / 2` from a whole millisecond.
pub fn phase_offset_ns(phase: CyclePhase, periods: &[u64]) -> Option<u64> {
    match phase {
        CyclePhase::Free => None,
        CyclePhase::Offset(d) => Some(d.as_nanos() as u64 % PHASE_GRID_NS),
        CyclePhase::AvoidTick => {
            let g = periods.iter().fold(PHASE_GRID_NS, |g, &p| gcd(g, p));
            Some(g / 2)
        }
    }
}

/// The origin (`mono_ns` of hierarchy time `start_ns`): the first instant at or after
/// `earliest` at which hierarchy time 0 would fall `offset_ns` after a whole millisecond
/// (`earliest` itself for None).
pub fn origin_ns(earliest: u64, start_ns: u64, offset_ns: Option<u64>) -> u64 {
    let Some(offset) = offset_ns else {
        return earliest;
    };
    let g = PHASE_GRID_NS;
    // origin - start_ns = offset (mod g)
    let want = (start_ns % g + offset % g) % g;
    earliest + (want + g - earliest % g) % g
}

impl StartLine {
    /// Called by the spawning thread: waits until `threads` level threads checked in (or
    /// the run is stopped), then sets the origin.
    fn release(&self, threads: usize, stop: &StopHandle) {
        while self.ready.load(Ordering::Acquire) < threads && !stop.is_stopped() {
            std::thread::sleep(Duration::from_micros(200));
        }
        let earliest = mono_ns() + START_MARGIN_NS;
        self.t0.store(
            origin_ns(earliest, self.start_ns, self.offset_ns),
            Ordering::Release,
        );
    }

    /// Called by a level thread when set up; returns the origin.
    fn check_in(&self) -> u64 {
        self.ready.fetch_add(1, Ordering::AcqRel);
        loop {
            let t0 = self.t0.load(Ordering::Acquire);
            if t0 != 0 {
                return t0;
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    }
}

/// What a level thread needs to know about the run.
struct LevelRun<'a> {
    /// Where the origin (`mono_ns` of hierarchy time `start_ns`) comes from.
    start: &'a StartLine,
    start_ns: u64,
    end_ns: u64,
    /// This level's index in `activity`.
    index: usize,
    activity: &'a [ActivityCell],
    /// Publish this level's activity (some level is probed).
    publish: bool,
    /// Probe this level, keeping this many overrun records.
    probe: Option<usize>,
    /// Trace this level, keeping this many cycles.
    trace: Option<usize>,
}

fn run_level(
    level: &mut LevelRt,
    run: &LevelRun<'_>,
    shared: &Shared,
    stop: &StopHandle,
) -> (Option<Probe>, Option<CycleTrace>) {
    level.realtime.clear();
    if let Some(cpu) = level.thread.cpu {
        level.realtime.push(crate::realtime::pin_to_cpu(cpu));
    }
    let mut fifo = false;
    if let Some(p) = level.thread.rt_priority {
        let outcome = crate::realtime::set_fifo_priority(p);
        fifo = outcome.granted;
        level.realtime.push(outcome);
    }
    prefault_stack();
    level.stats.late_start_ns.prefault();
    level.stats.exec_ns.prefault();
    let period = level.period.as_nanos();
    if level.thread.auto_spin {
        let (spin, outcome) = calibrate_spin(level.period.as_duration());
        level.spin = spin;
        level.realtime.push(outcome);
    }
    if fifo
        && let Some(o) = crate::realtime::check_spin_budget(
            level.spin,
            level.period.as_duration(),
            crate::realtime::rt_throttling(),
        )
    {
        level.realtime.push(o);
    }
    let spin = level.spin.as_nanos() as u64;
    let mut probe = run
        .probe
        .map(|n| Probe::new(level.level, run.index, spin, n));
    let mut trace = run.trace.map(|n| CycleTrace::with_capacity(level.level, n));
    let me = &run.activity[run.index];
    let start_ns = run.start_ns;
    let t0 = run.start.check_in();
    // first cycle index at or after the start time, and at or after the end
    let mut k = start_ns.div_ceil(period);
    let end_k = run.end_ns.div_ceil(period);
    loop {
        if stop.is_stopped() || shared.safe_stop.load(Ordering::Acquire) || level.halted {
            break;
        }
        if k >= end_k {
            break;
        }
        let nominal = k * period;
        let deadline = t0 + (nominal - start_ns);
        let target = deadline.saturating_sub(spin);
        if mono_ns() < target {
            sleep_until_ns(target);
        }
        if let Some(p) = probe.as_mut() {
            p.woke(target);
        }
        spin_until(deadline);
        let started = mono_ns();
        if run.publish {
            me.start(started);
        }
        level.cycle(k, HierarchyTime(nominal), shared);
        let done = mono_ns();
        if run.publish {
            me.end(done);
        }
        level.stats.late_start_ns.record(started - deadline);
        level.stats.exec_ns.record(done - started);
        if let Some(t) = trace.as_mut() {
            t.record(deadline, started - deadline, done - started);
        }
        let next_deadline = deadline + period;
        let overran = done > next_deadline;
        if let Some(p) = probe.as_mut() {
            let times = CycleTimes {
                cycle: k,
                time_ns: nominal,
                deadline,
                started,
                done,
                overran,
            };
            p.end(&times, run.activity);
        }
        if !overran {
            k += 1;
            continue;
        }
        level.stats.overruns += 1;
        let done_ns = start_ns.saturating_add(done.saturating_sub(t0));
        let after = after_overrun(level.overrun, k, done_ns, period, end_k);
        level.stats.skipped += after.skipped;
        k = after.next;
        if after.halt {
            level.halted = true;
            let _ = shared.events.push(SystemEvent {
                time: HierarchyTime(nominal),
                node: level.level.name().into(),
                kind: SystemEventKind::Overrun,
            });
        }
    }
    (probe, trace)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{
        Context, HierarchyConfig, Level, LevelConfig, NodeConfig, NodeDecl, NodeError, PeriodSpec,
        Registry, SensoryProcessing,
    };

    const MS: u64 = 1_000_000;

    #[test]
    fn avoid_tick_puts_deadlines_halfway_between_whole_milliseconds() {
        let ms = |x: f64| (x * MS as f64) as u64;
        // 1 ms servo with slower levels: 0.5 ms after each millisecond
        let phase = |p: &[u64]| phase_offset_ns(CyclePhase::AvoidTick, p);
        assert_eq!(phase(&[ms(1.0), ms(10.0), ms(100.0)]), Some(ms(0.5)));
        // 0.5 ms: deadlines at 0.25 and 0.75; 1.5 ms: at odd multiples of 0.25
        assert_eq!(phase(&[ms(0.5), ms(5.0)]), Some(ms(0.25)));
        assert_eq!(phase(&[ms(1.5), ms(15.0)]), Some(ms(0.25)));
        assert_eq!(phase(&[]), Some(ms(0.5)));
        assert_eq!(phase_offset_ns(CyclePhase::Free, &[MS]), None);
        let offset = CyclePhase::Offset(Duration::from_micros(250));
        assert_eq!(phase_offset_ns(offset, &[MS]), Some(ms(0.25)));
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig { cases: 256, ..Default::default() })]

        /// The origin is within a millisecond after the earliest instant, and every
        /// deadline `origin + k * period - start` lies `offset` after a whole millisecond.
        #[test]
        fn origin_is_the_next_instant_on_the_phase(
            earliest in 0u64..1u64 << 50,
            start in 0u64..1u64 << 50,
            offset in 0u64..MS,
            k in 0u64..10_000,
        ) {
            let o = origin_ns(earliest, start, Some(offset));
            proptest::prop_assert!(o >= earliest && o < earliest + MS);
            let nominal = start.div_ceil(MS) * MS + k * MS;
            proptest::prop_assert_eq!((o + (nominal - start)) % MS, offset);
            proptest::prop_assert_eq!(origin_ns(earliest, start, None), earliest);
        }
    }

    #[test]
    fn auto_spin_covers_the_99th_percentile_within_bounds() {
        let ms = Duration::from_millis(1);
        // 100 wake-ups, 1..=100 us late: p99 is 99 us -> 2 * 99 + 20 = 218, capped at 250
        let mut late: Vec<u64> = (1..=100).rev().map(|us| us * 1000).collect();
        assert_eq!(auto_spin(&mut late, ms), Duration::from_micros(218));
        assert!(late.windows(2).all(|w| w[0] <= w[1]), "sorted in place");
        // one stall of 5 ms among quick wake-ups does not set the spin
        let mut late = vec![5_000u64; 199];
        late.push(5_000_000);
        assert_eq!(auto_spin(&mut late, ms), Duration::from_micros(30));
        // slow wake-ups: capped at a quarter of the period
        let mut late = vec![900_000u64; 64];
        assert_eq!(auto_spin(&mut late, ms), Duration::from_micros(250));
        // nothing measured, or a tiny period: the floor
        assert_eq!(auto_spin(&mut [], ms), Duration::from_micros(20));
        let mut late = vec![1_000_000u64; 16];
        assert_eq!(
            auto_spin(&mut late, Duration::from_micros(10)),
            Duration::from_micros(20)
        );
    }

    #[test]
    fn an_auto_spin_level_reports_the_spin_it_measured() {
        let h = HierarchyConfig::new("auto")
            .level_config(LevelConfig {
                level: Level::Servo,
                period: PeriodSpec::Millis(1.0),
                overrun: OverrunPolicy::Skip,
                spin: None,
                thread: crate::config::ThreadOptions {
                    auto_spin: true,
                    ..Default::default()
                },
                loc: None,
            })
            .node(NodeConfig::kind("c", "counter", Level::Servo).wire("out", "n"))
            .build(&Registry::with_builtins())
            .unwrap();
        let mut ex = RealTimeExecutor::new(h);
        let report = ex.run_for(Duration::from_millis(20)).unwrap();
        let rt = &report.diagnostics.levels[0].realtime;
        let auto = rt
            .iter()
            .find(|o| o.request.starts_with("auto spin"))
            .expect("reported");
        assert!(auto.granted, "{auto}");
        let us: u64 = auto
            .request
            .rsplit("spin ")
            .next()
            .and_then(|t| t.trim_end_matches(" us").parse().ok())
            .expect("the chosen spin in us");
        assert!((20..=250).contains(&us), "{auto}");
        assert!(report.diagnostics.levels[0].cycles > 0);
    }

    #[test]
    fn skip_counts_only_deadlines_before_the_end() {
        // Cycle 98 of 100 (1 ms) ends at 104.5 ms: only deadline 99 is skipped.
        let a = after_overrun(OverrunPolicy::Skip, 98, 104 * MS + MS / 2, MS, 100);
        assert_eq!((a.next, a.skipped, a.halt), (100, 1, false));
        // Mid-run: cycle 10 ends at 13.2 ms: 11, 12 and 13 are skipped, 14 runs.
        let a = after_overrun(OverrunPolicy::Skip, 10, 13 * MS + MS / 5, MS, 100);
        assert_eq!((a.next, a.skipped), (14, 3));
        // Ending exactly on a deadline: that deadline is still ahead (runs, late).
        let a = after_overrun(OverrunPolicy::Skip, 10, 12 * MS, MS, 100);
        assert_eq!((a.next, a.skipped), (12, 1));
        // The last cycle overruns: nothing beyond the end is skipped.
        let a = after_overrun(OverrunPolicy::Skip, 99, 150 * MS, MS, 100);
        assert_eq!((a.next, a.skipped), (100, 0));
        // CatchUp runs everything; Fault halts.
        let a = after_overrun(OverrunPolicy::CatchUp, 10, 13 * MS, MS, 100);
        assert_eq!((a.next, a.skipped, a.halt), (11, 0, false));
        assert!(after_overrun(OverrunPolicy::Fault, 10, 13 * MS, MS, 100).halt);
    }

    /// Busy-waits `slow` of wall time in the first cycle at or after each hierarchy time
    /// listed (ms, ascending; a deadline skipped on a loaded machine does not lose the
    /// slow cycle). Wall clock: test only.
    struct SlowAt {
        at_ms: Vec<u64>,
        slow: Duration,
    }

    impl SensoryProcessing for SlowAt {
        fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
            if self
                .at_ms
                .first()
                .is_some_and(|&at| ctx.now().as_nanos() >= at * MS)
            {
                self.at_ms.remove(0);
                let t = Instant::now();
                while t.elapsed() < self.slow {
                    std::hint::spin_loop();
                }
            }
            Ok(())
        }
    }

    fn slow_run(policy: OverrunPolicy, at_ms: Vec<u64>) -> crate::diag::Diagnostics {
        let mut r = Registry::new();
        r.register("slow", move |_p: &crate::Params| {
            Ok(NodeDecl::sp(SlowAt {
                at_ms: at_ms.clone(),
                slow: Duration::from_millis(6),
            }))
        })
        .unwrap();
        let h = HierarchyConfig::new("slow")
            .level_config(LevelConfig {
                level: Level::Servo,
                period: PeriodSpec::Millis(1.0),
                overrun: policy,
                spin: None,
                thread: crate::ThreadOptions::default(),
                loc: None,
            })
            .node(NodeConfig::kind("slow", "slow", Level::Servo))
            .build(&r)
            .unwrap();
        let mut rt = RealTimeExecutor::new(h);
        rt.run_for(Duration::from_millis(40)).unwrap().diagnostics
    }

    #[test]
    fn an_injected_slow_cycle_is_accounted_for_under_each_policy() {
        // A 6 ms cycle in the middle and one two cycles before the end of 40 x 1 ms.
        let d = slow_run(OverrunPolicy::Skip, vec![10, 37]);
        let l = &d.levels[0];
        assert!(l.overruns >= 2, "{l:?}");
        assert_eq!(l.cycles + l.skipped, 40, "{l:?}");
        assert!(l.skipped >= 5, "{l:?}");
        let d = slow_run(OverrunPolicy::CatchUp, vec![10, 37]);
        let l = &d.levels[0];
        assert_eq!((l.cycles, l.skipped), (40, 0), "{l:?}");
    }

    #[test]
    fn a_traced_level_has_one_row_per_cycle_run_up_to_its_capacity() {
        let build = || {
            let mut r = Registry::new();
            r.register("slow", |_p: &crate::Params| {
                Ok(NodeDecl::sp(SlowAt {
                    at_ms: vec![10],
                    slow: Duration::from_millis(6),
                }))
            })
            .unwrap();
            HierarchyConfig::new("traced")
                .level(Level::Servo, PeriodSpec::Millis(1.0))
                .level(Level::Prim, PeriodSpec::Millis(10.0))
                .node(NodeConfig::kind("slow", "slow", Level::Servo))
                .build(&r)
                .unwrap()
        };
        let mut rt = RealTimeExecutor::new(build());
        rt.trace(Level::Servo, 1000);
        let rep = rt.run_for(Duration::from_millis(40)).unwrap();
        assert_eq!(rep.traces.len(), 1, "only the traced level");
        let t = &rep.traces[0];
        let l = &rep.diagnostics.levels[0];
        assert_eq!(t.level, Level::Servo);
        assert_eq!((t.len() as u64, t.untraced), (l.cycles, 0));
        assert_eq!(t.late_ns.len(), t.exec_ns.len());
        // deadlines on the 1 ms grid, increasing; the skipped ones have no row
        for w in t.deadline_mono_ns.windows(2) {
            let d = w[1] - w[0];
            assert!(d > 0 && d % 1_000_000 == 0, "{d}");
        }
        assert!(t.exec_ns.iter().any(|&e| e >= 6_000_000), "the slow cycle");
        // the same late starts as the level's histogram
        let mut h = crate::diag::Histogram::default();
        for &x in &t.late_ns {
            h.record(x);
        }
        let stats = rt.hierarchy().level_stats(Level::Servo).unwrap();
        assert_eq!(h.quantile(0.5), stats.late_start_ns.quantile(0.5));
        assert_eq!(h.quantile(0.99), stats.late_start_ns.quantile(0.99));

        // a full buffer counts the rest
        let mut rt = RealTimeExecutor::new(build());
        rt.trace(Level::Servo, 5);
        let rep = rt.run_for(Duration::from_millis(20)).unwrap();
        let t = &rep.traces[0];
        assert_eq!(t.len(), 5);
        assert_eq!(
            t.len() as u64 + t.untraced,
            rep.diagnostics.levels[0].cycles
        );
    }
}
