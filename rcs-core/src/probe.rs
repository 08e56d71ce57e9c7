//! A per-cycle probe of a real-time level thread: what happened around each overrun.
//!
//! Asked for with [`RealTimeExecutor::probe`](crate::RealTimeExecutor::probe), reported
//! in [`RunReport::probes`](crate::RunReport). It tells a machine limit from a bug of the
//! hierarchy by splitting every cycle's wall time into what the guest operating system
//! can account for and what it cannot. Each cycle, the probed level's thread samples its
//! own counters at three points: the end of the previous cycle (`E0`), the return from
//! its sleep (`W`) and the end of the cycle (`E1`):
//!
//! - **wake-up latency** `W - (deadline - spin)`: how late the sleep returned. Its
//!   histogram is what a spin phase must cover;
//! - **run delay** (Linux `schedstat`): time the thread was runnable but waiting for its
//!   CPU (another task held it: a higher priority, or a kernel section that cannot be
//!   preempted, which is every kernel section on a `preempt=none` kernel);
//! - **lost time** in `[W, E1]`: wall time minus the thread's CPU time
//!   (`CLOCK_THREAD_CPUTIME_ID`, which excludes hypervisor steal on a paravirtualized
//!   guest) minus run delay. With no involuntary switch, this is time the virtual CPU
//!   was not running at all: hypervisor steal;
//! - **wake lost**: the wake-up latency minus the run delay of the wake-up: time between
//!   the timer's expiry and the thread being queued (the virtual CPU not running, or
//!   interrupts off);
//! - page faults (minor, major) and voluntary / involuntary context switches
//!   (`getrusage(RUSAGE_THREAD)`);
//! - what the other levels were doing at `E1` (their cycle, busy or idle, since when).
//!
//! The samples are syscalls (about 1-3 us per cycle in all), taken outside the measured
//! execution time, with no allocation: records go to a vector sized before the run.
//! Everything but the activity of other levels needs Linux; elsewhere the counters read
//! zero.

use serde::Serialize;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::diag::{Histogram, Percentiles};
use crate::time::Level;

/// `CLOCK_MONOTONIC` in ns (the clock the real-time executor's deadlines are on, so an
/// outside sampler can put its samples on the same time line as [`OverrunRecord::mono_ns`]).
#[cfg(target_os = "linux")]
#[inline]
pub fn mono_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

/// `CLOCK_MONOTONIC` in ns (elsewhere: ns since the first call in this process).
#[cfg(not(target_os = "linux"))]
pub fn mono_ns() -> u64 {
    static BASE: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
    BASE.get_or_init(std::time::Instant::now)
        .elapsed()
        .as_nanos() as u64
}

/// The calling thread's CPU time in ns (0 where unsupported).
#[cfg(target_os = "linux")]
#[inline]
fn thread_cpu_ns() -> u64 {
    let t = rustix::time::clock_gettime(rustix::time::ClockId::ThreadCPUTime);
    t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64
}

#[cfg(not(target_os = "linux"))]
fn thread_cpu_ns() -> u64 {
    0
}

/// The calling thread's page faults and context switches so far.
#[derive(Clone, Copy, Default)]
struct Usage {
    minflt: u64,
    majflt: u64,
    nvcsw: u64,
    nivcsw: u64,
}

#[cfg(target_os = "linux")]
#[allow(unsafe_code)]
fn usage() -> Usage {
    // SAFETY: `getrusage` writes one `rusage` into the zeroed struct we own; a failure
    // leaves it zeroed.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut ru) };
    if rc != 0 {
        return Usage::default();
    }
    Usage {
        minflt: ru.ru_minflt as u64,
        majflt: ru.ru_majflt as u64,
        nvcsw: ru.ru_nvcsw as u64,
        nivcsw: ru.ru_nivcsw as u64,
    }
}

#[cfg(not(target_os = "linux"))]
fn usage() -> Usage {
    Usage::default()
}

/// Reads the calling thread's run delay (ns waiting on a run queue) from
/// `/proc/thread-self/schedstat`, opened once by the thread itself.
struct SchedStat {
    #[cfg(target_os = "linux")]
    file: Option<std::fs::File>,
    buf: [u8; 96],
}

impl SchedStat {
    fn open() -> Self {
        SchedStat {
            #[cfg(target_os = "linux")]
            file: std::fs::File::open("/proc/thread-self/schedstat").ok(),
            buf: [0; 96],
        }
    }

    /// Run delay so far, ns (0 when unavailable).
    fn run_delay_ns(&mut self) -> u64 {
        #[cfg(target_os = "linux")]
        {
            use std::os::unix::fs::FileExt;
            let Some(f) = &self.file else { return 0 };
            let Ok(n) = f.read_at(&mut self.buf, 0) else {
                return 0;
            };
            // "runtime run_delay timeslices\n"
            parse_second_field(&self.buf[..n])
        }
        #[cfg(not(target_os = "linux"))]
        {
            let _ = &self.buf;
            0
        }
    }
}

/// The second whitespace-separated decimal field of `s` (0 when absent).
fn parse_second_field(s: &[u8]) -> u64 {
    let mut fields = s
        .split(|b| b.is_ascii_whitespace())
        .filter(|f| !f.is_empty());
    let _ = fields.next();
    fields.next().map_or(0, |f| {
        f.iter()
            .take_while(|b| b.is_ascii_digit())
            .fold(0u64, |a, &b| {
                a.wrapping_mul(10).wrapping_add(u64::from(b - b'0'))
            })
    })
}

/// One level's activity, published by its thread while a probe runs (relaxed stores,
/// one cache line per level).
#[repr(align(64))]
#[derive(Default)]
pub(crate) struct ActivityCell {
    cycles: AtomicU64,
    /// `mono_ns` of the start of the current or last cycle.
    started: AtomicU64,
    /// `mono_ns` of the end of the last cycle.
    ended: AtomicU64,
}

impl ActivityCell {
    #[inline]
    pub(crate) fn start(&self, now: u64) {
        self.started.store(now, Ordering::Relaxed);
    }
    #[inline]
    pub(crate) fn end(&self, now: u64) {
        self.ended.store(now, Ordering::Relaxed);
        self.cycles.fetch_add(1, Ordering::Relaxed);
    }
}

/// The most levels a hierarchy can have (Servo to Tribe).
const MAX_LEVELS: usize = 6;

#[derive(Clone, Copy, Default)]
struct Snap {
    cycles: u64,
    started: u64,
    ended: u64,
}

/// What another level was doing when the probed level's overrun ended.
#[derive(Clone, Debug, Serialize)]
pub struct LevelActivity {
    /// The level.
    pub level: Level,
    /// Cycles it had completed.
    pub cycles: u64,
    /// `true` when it was inside a cycle.
    pub busy: bool,
    /// How long before the end of the overrun its current (busy) or last cycle started, us.
    pub started_us_before: f64,
    /// Its last cycle's execution time, us (when idle; the time so far when busy).
    pub exec_us: f64,
}

/// One overrun of the probed level, with everything sampled around it.
#[derive(Clone, Debug, Serialize)]
pub struct OverrunRecord {
    /// Level cycle index.
    pub cycle: u64,
    /// Hierarchy time of its deadline, s.
    pub time_s: f64,
    /// `CLOCK_MONOTONIC` of its deadline, ns (see [`mono_ns`]).
    pub mono_ns: u64,
    /// Late start after the deadline, us.
    pub late_us: f64,
    /// Execution time (start to end of the cycle), us.
    pub exec_us: f64,
    /// How late the sleep returned after its target (deadline minus spin), us.
    pub wake_late_us: f64,
    /// Run delay from the end of the previous cycle to the end of this one, us.
    pub run_delay_us: f64,
    /// Of which while waking up (before the sleep returned), us.
    pub wake_run_delay_us: f64,
    /// Wake-up latency the guest cannot account for (`wake_late - wake_run_delay`), us.
    pub wake_lost_us: f64,
    /// Wall time minus CPU time minus run delay from the wake-up to the end, us: the
    /// virtual CPU not running (steal) when `nivcsw` is 0.
    pub awake_lost_us: f64,
    /// The thread's CPU time from the wake-up to the end, us.
    pub awake_cpu_us: f64,
    /// Minor page faults in the cycle.
    pub minflt: u64,
    /// Major page faults in the cycle.
    pub majflt: u64,
    /// Voluntary context switches in the cycle (1 per sleep is normal).
    pub nvcsw: u64,
    /// Involuntary context switches in the cycle (preempted).
    pub nivcsw: u64,
    /// The largest share of the overrun:
    /// - `"timer_late"`: wake lost, the thread was woken late without waiting in a run
    ///   queue (the virtual CPU was not running: hypervisor steal; or interrupts off);
    /// - `"queued"`: run delay, the thread was runnable but another task held the CPU (a
    ///   higher priority, or a kernel section that cannot be preempted);
    /// - `"spin_interrupted"`: the start was late although the wake-up was not, so time
    ///   was lost while spinning on the CPU (interrupts, or steal the guest charged to
    ///   the thread: see `awake_lost_us` and `awake_cpu_us`);
    /// - `"exec"`: the cycle itself ran long (its nodes, or interrupted: `awake_lost_us`);
    /// - `"page_faults"`, `"preempted"` (involuntary switches).
    pub cause: &'static str,
    /// The other levels at the end of the overrun.
    pub others: Vec<LevelActivity>,
}

/// Everything the probe of one level measured in a run.
#[derive(Clone, Debug, Serialize)]
pub struct ProbeReport {
    /// The probed level.
    pub level: Level,
    /// Cycles probed.
    pub cycles: u64,
    /// The spin phase, us.
    pub spin_us: f64,
    /// Wake-up latency (sleep return after its target), us.
    pub wake_late_us: Percentiles,
    /// Its 99.9th percentile, us.
    pub wake_late_p999_us: f64,
    /// Cycles whose wake-up latency exceeded the spin phase (started late).
    pub wake_past_spin: u64,
    /// Totals over the run: run delay, ms.
    pub run_delay_ms: f64,
    /// Wake lost (see [`OverrunRecord::wake_lost_us`]), ms.
    pub wake_lost_ms: f64,
    /// Awake lost (see [`OverrunRecord::awake_lost_us`]), ms.
    pub awake_lost_ms: f64,
    /// Minor page faults.
    pub minflt: u64,
    /// Major page faults.
    pub majflt: u64,
    /// Voluntary context switches.
    pub nvcsw: u64,
    /// Involuntary context switches.
    pub nivcsw: u64,
    /// Cycles with at least one page fault.
    pub cycles_with_faults: u64,
    /// Cycles with at least one involuntary switch.
    pub cycles_preempted: u64,
    /// Overruns seen (records are kept for the first `max_records`).
    pub overruns: u64,
    /// The overrun records.
    pub records: Vec<OverrunRecord>,
}

#[derive(Clone, Copy)]
struct Sample {
    mono: u64,
    cpu: u64,
    run_delay: u64,
    usage: Usage,
}

#[derive(Clone, Copy)]
struct RawRecord {
    cycle: u64,
    time_ns: u64,
    deadline: u64,
    late: u64,
    exec: u64,
    wake_late: u64,
    run_delay: u64,
    wake_run_delay: u64,
    wake_lost: u64,
    awake_lost: u64,
    awake_cpu: u64,
    usage: Usage,
    others: [Snap; MAX_LEVELS],
}

/// Times of one cycle given to [`Probe::end`], all `mono_ns`.
pub(crate) struct CycleTimes {
    /// Level cycle index.
    pub(crate) cycle: u64,
    /// Hierarchy time of the deadline, ns.
    pub(crate) time_ns: u64,
    /// The deadline.
    pub(crate) deadline: u64,
    /// The cycle's start.
    pub(crate) started: u64,
    /// The cycle's end.
    pub(crate) done: u64,
    /// It ended after the next deadline.
    pub(crate) overran: bool,
}

/// The probe's state on its level thread.
pub(crate) struct Probe {
    level: Level,
    index: usize,
    spin: u64,
    sched: SchedStat,
    last: Sample,
    woke: Sample,
    wake_late_now: u64,
    wake_late: Histogram,
    records: Vec<RawRecord>,
    overruns: u64,
    cycles: u64,
    run_delay: u64,
    wake_lost: u64,
    awake_lost: u64,
    usage: Usage,
    wake_past_spin: u64,
    cycles_with_faults: u64,
    cycles_preempted: u64,
}

fn sub(a: u64, b: u64) -> u64 {
    a.saturating_sub(b)
}

impl Usage {
    fn since(&self, b: &Usage) -> Usage {
        Usage {
            minflt: sub(self.minflt, b.minflt),
            majflt: sub(self.majflt, b.majflt),
            nvcsw: sub(self.nvcsw, b.nvcsw),
            nivcsw: sub(self.nivcsw, b.nivcsw),
        }
    }
    fn add(&mut self, d: &Usage) {
        self.minflt += d.minflt;
        self.majflt += d.majflt;
        self.nvcsw += d.nvcsw;
        self.nivcsw += d.nivcsw;
    }
}

impl Probe {
    /// A probe for the level at `index` (of the run's levels) with a spin phase of
    /// `spin_ns`, keeping up to `max_records` overrun records. Call on the level's
    /// thread, before its first cycle.
    pub(crate) fn new(level: Level, index: usize, spin_ns: u64, max_records: usize) -> Self {
        let mut sched = SchedStat::open();
        let last = Sample {
            mono: mono_ns(),
            cpu: thread_cpu_ns(),
            run_delay: sched.run_delay_ns(),
            usage: usage(),
        };
        let mut records = Vec::with_capacity(max_records);
        // touch the buffer so that keeping a record never faults
        records.resize(max_records, RawRecord::EMPTY);
        records.clear();
        let mut wake_late = Histogram::default();
        wake_late.prefault();
        Probe {
            level,
            index,
            spin: spin_ns,
            sched,
            woke: last,
            last,
            wake_late_now: 0,
            wake_late,
            records,
            overruns: 0,
            cycles: 0,
            run_delay: 0,
            wake_lost: 0,
            awake_lost: 0,
            usage: Usage::default(),
            wake_past_spin: 0,
            cycles_with_faults: 0,
            cycles_preempted: 0,
        }
    }

    /// Right after the sleep returned (or was not needed); `target` is the sleep's
    /// target (deadline minus spin).
    #[inline]
    pub(crate) fn woke(&mut self, target: u64) {
        let mono = mono_ns();
        self.woke = Sample {
            mono,
            cpu: thread_cpu_ns(),
            run_delay: self.sched.run_delay_ns(),
            usage: self.last.usage,
        };
        // no sleep when the previous cycle ended after the target
        self.wake_late_now = if target > self.last.mono {
            sub(mono, target)
        } else {
            0
        };
        self.wake_late.record(self.wake_late_now);
        if self.wake_late_now > self.spin {
            self.wake_past_spin += 1;
        }
    }

    /// After the cycle: accounts for it and keeps a record when it overran.
    #[inline]
    pub(crate) fn end(&mut self, t: &CycleTimes, activity: &[ActivityCell]) {
        let now = Sample {
            mono: mono_ns(),
            cpu: thread_cpu_ns(),
            run_delay: self.sched.run_delay_ns(),
            usage: usage(),
        };
        let (last, woke) = (&self.last, &self.woke);
        let wake_run_delay = sub(woke.run_delay, last.run_delay);
        let run_delay = sub(now.run_delay, last.run_delay);
        let wake_lost = sub(self.wake_late_now, wake_run_delay);
        let awake_cpu = sub(now.cpu, woke.cpu);
        let awake_lost = sub(
            sub(now.mono, woke.mono),
            awake_cpu + sub(now.run_delay, woke.run_delay),
        );
        let u = now.usage.since(&last.usage);
        self.cycles += 1;
        self.run_delay += run_delay;
        self.wake_lost += wake_lost;
        self.awake_lost += awake_lost;
        self.usage.add(&u);
        self.cycles_with_faults += u64::from(u.minflt + u.majflt > 0);
        self.cycles_preempted += u64::from(u.nivcsw > 0);
        if t.overran {
            self.overruns += 1;
            if self.records.len() < self.records.capacity() {
                let mut others = [Snap::default(); MAX_LEVELS];
                for (o, a) in others.iter_mut().zip(activity) {
                    *o = Snap {
                        cycles: a.cycles.load(Ordering::Relaxed),
                        started: a.started.load(Ordering::Relaxed),
                        ended: a.ended.load(Ordering::Relaxed),
                    };
                }
                self.records.push(RawRecord {
                    cycle: t.cycle,
                    time_ns: t.time_ns,
                    deadline: t.deadline,
                    late: sub(t.started, t.deadline),
                    exec: sub(t.done, t.started),
                    wake_late: self.wake_late_now,
                    run_delay,
                    wake_run_delay,
                    wake_lost,
                    awake_lost,
                    awake_cpu,
                    usage: u,
                    others,
                });
            }
        }
        self.last = now;
    }

    /// The report; `levels` are the run's levels in the order of the activity cells.
    pub(crate) fn report(&self, levels: &[Level]) -> ProbeReport {
        let ns_us = |v: u64| v as f64 * 1e-3;
        let ns_ms = |v: u64| v as f64 * 1e-6;
        let records = self
            .records
            .iter()
            .map(|r| {
                let end = r.deadline + r.late + r.exec;
                let others = r
                    .others
                    .iter()
                    .zip(levels)
                    .enumerate()
                    .filter(|&(i, _)| i != self.index)
                    .map(|(_, (s, &level))| {
                        let busy = s.started > s.ended;
                        LevelActivity {
                            level,
                            cycles: s.cycles,
                            busy,
                            started_us_before: ns_us(sub(end, s.started)),
                            exec_us: ns_us(if busy {
                                sub(end, s.started)
                            } else {
                                sub(s.ended, s.started)
                            }),
                        }
                    })
                    .collect();
                OverrunRecord {
                    cycle: r.cycle,
                    time_s: r.time_ns as f64 * 1e-9,
                    mono_ns: r.deadline,
                    late_us: ns_us(r.late),
                    exec_us: ns_us(r.exec),
                    wake_late_us: ns_us(r.wake_late),
                    run_delay_us: ns_us(r.run_delay),
                    wake_run_delay_us: ns_us(r.wake_run_delay),
                    wake_lost_us: ns_us(r.wake_lost),
                    awake_lost_us: ns_us(r.awake_lost),
                    awake_cpu_us: ns_us(r.awake_cpu),
                    minflt: r.usage.minflt,
                    majflt: r.usage.majflt,
                    nvcsw: r.usage.nvcsw,
                    nivcsw: r.usage.nivcsw,
                    cause: r.cause(self.spin),
                    others,
                }
            })
            .collect();
        ProbeReport {
            level: self.level,
            cycles: self.cycles,
            spin_us: ns_us(self.spin),
            wake_late_us: self.wake_late.summary_us(),
            wake_late_p999_us: ns_us(self.wake_late.quantile(0.999)),
            wake_past_spin: self.wake_past_spin,
            run_delay_ms: ns_ms(self.run_delay),
            wake_lost_ms: ns_ms(self.wake_lost),
            awake_lost_ms: ns_ms(self.awake_lost),
            minflt: self.usage.minflt,
            majflt: self.usage.majflt,
            nvcsw: self.usage.nvcsw,
            nivcsw: self.usage.nivcsw,
            cycles_with_faults: self.cycles_with_faults,
            cycles_preempted: self.cycles_preempted,
            overruns: self.overruns,
            records,
        }
    }
}

impl RawRecord {
    const EMPTY: RawRecord = RawRecord {
        cycle: 0,
        time_ns: 0,
        deadline: 0,
        late: 0,
        exec: 0,
        wake_late: 0,
        run_delay: 0,
        wake_run_delay: 0,
        wake_lost: 0,
        awake_lost: 0,
        awake_cpu: 0,
        usage: Usage {
            minflt: 0,
            majflt: 0,
            nvcsw: 0,
            nivcsw: 0,
        },
        others: [Snap {
            cycles: 0,
            started: 0,
            ended: 0,
        }; MAX_LEVELS],
    };

    /// The largest share of the time this cycle lost (see [`OverrunRecord::cause`]).
    fn cause(&self, spin: u64) -> &'static str {
        if self.usage.majflt > 0 {
            return "page_faults";
        }
        // late start not explained by a late wake-up: lost while spinning on the CPU
        let spin_lost = sub(self.late, sub(self.wake_late, spin));
        let candidates = [
            (self.wake_lost, "timer_late"),
            (self.run_delay, "queued"),
            (spin_lost, "spin_interrupted"),
            (self.exec, "exec"),
        ];
        let (best, name) = candidates
            .into_iter()
            .max_by_key(|c| c.0)
            .unwrap_or((0, "exec"));
        if self.usage.nivcsw > 0 && name == "queued" {
            return "preempted";
        }
        if self.usage.minflt > 0 && best < 50_000 {
            return "page_faults";
        }
        name
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedstat_fields_parse() {
        assert_eq!(parse_second_field(b"123 4567 8\n"), 4567);
        assert_eq!(parse_second_field(b"1"), 0);
        assert_eq!(parse_second_field(b""), 0);
    }

    #[test]
    fn a_probed_busy_wait_is_accounted_for() {
        std::thread::spawn(|| {
            let cells: Vec<ActivityCell> = (0..2).map(|_| ActivityCell::default()).collect();
            let mut p = Probe::new(Level::Servo, 0, 50_000, 4);
            for k in 0..3u64 {
                let target = mono_ns() + 200_000;
                while mono_ns() < target {
                    std::hint::spin_loop();
                }
                p.woke(target);
                let started = mono_ns();
                cells[1].start(started);
                let done = started + 10_000;
                while mono_ns() < done {
                    std::hint::spin_loop();
                }
                cells[1].end(mono_ns());
                let t = CycleTimes {
                    cycle: k,
                    time_ns: k * 1_000_000,
                    deadline: started,
                    started,
                    done,
                    overran: k == 1,
                };
                p.end(&t, &cells);
            }
            let r = p.report(&[Level::Servo, Level::Prim]);
            assert_eq!((r.cycles, r.overruns, r.records.len()), (3, 1, 1));
            let rec = &r.records[0];
            assert_eq!(rec.cycle, 1);
            assert_eq!(rec.others.len(), 1);
            assert_eq!(rec.others[0].level, Level::Prim);
            assert_eq!(rec.others[0].cycles, 2);
            assert!(!rec.others[0].busy);
            assert!(!rec.cause.is_empty());
            if cfg!(target_os = "linux") {
                // a busy wait is on-CPU time: mostly accounted for
                assert!(rec.awake_cpu_us > 0.0, "{rec:?}");
            }
        })
        .join()
        .unwrap();
    }
}
