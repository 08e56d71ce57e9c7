//! The real-time executor: one thread per level, absolute deadlines.
//!
//! Level L's k-th cycle has the deadline `t0 + k * period` (absolute, so there is no
//! drift). A level thread sleeps until `spin` before the deadline, then busy-waits to
//! it (the operating system's sleep is coarse: ~50-100 us late; the spin phase makes
//! the start precise at the cost of that much CPU per cycle). The hierarchy time given
//! to nodes is the nominal deadline `k * period`, exactly as in simulation.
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
//! allocation), and everything else (diagnostics, events) is read after the run.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::config::OverrunPolicy;
use crate::diag::Diagnostics;
use crate::error::Error;
use crate::hierarchy::{Hierarchy, LevelRt, Shared, SystemEvent, SystemEventKind};
use crate::time::HierarchyTime;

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
}

/// Runs a [`Hierarchy`] in real time. See the [module docs](self).
pub struct RealTimeExecutor {
    h: Hierarchy,
    stop: StopHandle,
}

impl RealTimeExecutor {
    /// An executor for `hierarchy`.
    pub fn new(hierarchy: Hierarchy) -> Self {
        RealTimeExecutor {
            h: hierarchy,
            stop: StopHandle::default(),
        }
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
        // all levels share one origin, a little in the future so threads start aligned
        let t0 = Instant::now() + Duration::from_millis(2);
        let wall = Instant::now();
        let mut spawn_err = None;
        std::thread::scope(|s| {
            let mut handles = Vec::new();
            for level in h.levels.iter_mut() {
                let shared = &*shared;
                let stop = &stop;
                let name = format!("rcs-{}", level.level.name());
                let lv = level.level;
                match std::thread::Builder::new()
                    .name(name)
                    .spawn_scoped(s, move || {
                        run_level(level, t0, start_ns, end_ns, shared, stop)
                    }) {
                    Ok(jh) => handles.push(jh),
                    Err(source) => {
                        stop.stop();
                        spawn_err = Some(Error::Thread { level: lv, source });
                    }
                }
            }
            for jh in handles {
                let _ = jh.join();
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
        })
    }

    /// Gives the hierarchy back.
    pub fn into_hierarchy(self) -> Hierarchy {
        self.h
    }
}

fn sleep_until(deadline: Instant, spin: Duration) {
    let now = Instant::now();
    if deadline > now + spin {
        std::thread::sleep(deadline - now - spin);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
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

fn run_level(
    level: &mut LevelRt,
    t0: Instant,
    start_ns: u64,
    end_ns: u64,
    shared: &Shared,
    stop: &StopHandle,
) {
    level.realtime.clear();
    if let Some(cpu) = level.thread.cpu {
        level.realtime.push(crate::realtime::pin_to_cpu(cpu));
    }
    if let Some(p) = level.thread.rt_priority {
        level.realtime.push(crate::realtime::set_fifo_priority(p));
    }
    let period = level.period.as_nanos();
    // first cycle index at or after the start time, and at or after the end
    let mut k = start_ns.div_ceil(period);
    let end_k = end_ns.div_ceil(period);
    loop {
        if stop.is_stopped() || shared.safe_stop.load(Ordering::Acquire) || level.halted {
            break;
        }
        if k >= end_k {
            break;
        }
        let nominal = k * period;
        let deadline = t0 + Duration::from_nanos(nominal - start_ns);
        sleep_until(deadline, level.spin);
        let started = Instant::now();
        let late = started.saturating_duration_since(deadline);
        level.cycle(k, HierarchyTime(nominal), shared);
        let done = Instant::now();
        level.stats.late_start_ns.record(late.as_nanos() as u64);
        level
            .stats
            .exec_ns
            .record((done - started).as_nanos() as u64);
        let next_deadline = deadline + Duration::from_nanos(period);
        if done <= next_deadline {
            k += 1;
            continue;
        }
        level.stats.overruns += 1;
        let done_ns = start_ns.saturating_add(done.saturating_duration_since(t0).as_nanos() as u64);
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
