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
//! what the other levels were doing.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use crate::config::OverrunPolicy;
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
}

/// Runs a [`Hierarchy`] in real time. See the [module docs](self).
pub struct RealTimeExecutor {
    h: Hierarchy,
    stop: StopHandle,
    /// Levels to probe, with the number of overrun records to keep.
    probes: Vec<(Level, usize)>,
}

impl RealTimeExecutor {
    /// An executor for `hierarchy`.
    pub fn new(hierarchy: Hierarchy) -> Self {
        RealTimeExecutor {
            h: hierarchy,
            stop: StopHandle::default(),
            probes: Vec::new(),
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
        let start = StartLine::default();
        let wall = Instant::now();
        let mut spawn_err = None;
        let mut probes = Vec::new();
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
                if let Ok(Some(p)) = jh.join() {
                    probes.push(p.report(&level_ids));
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
}

/// Margin between the last thread's check-in and the first deadline.
const START_MARGIN_NS: u64 = 2_000_000;

impl StartLine {
    /// Called by the spawning thread: waits until `threads` level threads checked in (or
    /// the run is stopped), then sets the origin.
    fn release(&self, threads: usize, stop: &StopHandle) {
        while self.ready.load(Ordering::Acquire) < threads && !stop.is_stopped() {
            std::thread::sleep(Duration::from_micros(200));
        }
        self.t0
            .store(mono_ns() + START_MARGIN_NS, Ordering::Release);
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
}

fn run_level(
    level: &mut LevelRt,
    run: &LevelRun<'_>,
    shared: &Shared,
    stop: &StopHandle,
) -> Option<Probe> {
    level.realtime.clear();
    if let Some(cpu) = level.thread.cpu {
        level.realtime.push(crate::realtime::pin_to_cpu(cpu));
    }
    if let Some(p) = level.thread.rt_priority {
        let fifo = crate::realtime::set_fifo_priority(p);
        let granted = fifo.granted;
        level.realtime.push(fifo);
        if granted
            && let Some(o) = crate::realtime::check_spin_budget(
                level.spin,
                level.period.as_duration(),
                crate::realtime::rt_throttling(),
            )
        {
            level.realtime.push(o);
        }
    }
    prefault_stack();
    level.stats.late_start_ns.prefault();
    level.stats.exec_ns.prefault();
    let period = level.period.as_nanos();
    let spin = level.spin.as_nanos() as u64;
    let mut probe = run
        .probe
        .map(|n| Probe::new(level.level, run.index, spin, n));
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
    probe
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
}
