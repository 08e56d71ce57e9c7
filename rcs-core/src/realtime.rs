//! Optional real-time set-up of the real-time executor's level threads: a `SCHED_FIFO`
//! priority, pinning to a CPU, and locking the process's memory (`mlockall`).
//!
//! Each is tried only when the hierarchy asks for it (level options `rt_priority` and
//! `cpu`, hierarchy option `lock_memory`) and its outcome is reported
//! ([`RtOutcome`], in [`LevelDiag::realtime`](crate::diag::LevelDiag) and
//! [`RunReport::memory_lock`](crate::RunReport)): granted, or refused with the
//! operating system's reason. A refusal is never a failure: the run goes on without it.
//! `SCHED_FIFO` needs `CAP_SYS_NICE` (or an `RLIMIT_RTPRIO`) and, in a container, a
//! real-time budget for its cgroup; `mlockall` needs `CAP_IPC_LOCK` or a large enough
//! `RLIMIT_MEMLOCK`. Only Linux is supported; elsewhere every request is refused.

use serde::Serialize;

/// What was asked for and what the operating system said.
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct RtOutcome {
    /// The request, e.g. `"SCHED_FIFO 80"`, `"cpu 1"`, `"mlockall"`.
    pub request: String,
    /// `true` when granted.
    pub granted: bool,
    /// Why it was refused (empty when granted).
    pub reason: String,
}

impl RtOutcome {
    fn of(request: String, result: Result<(), String>) -> Self {
        match result {
            Ok(()) => RtOutcome {
                request,
                granted: true,
                reason: String::new(),
            },
            Err(reason) => RtOutcome {
                request,
                granted: false,
                reason,
            },
        }
    }
}

impl std::fmt::Display for RtOutcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.granted {
            write!(f, "{}: granted", self.request)
        } else {
            write!(f, "{}: refused ({})", self.request, self.reason)
        }
    }
}

/// Highest `SCHED_FIFO` priority accepted in a hierarchy file.
pub const MAX_RT_PRIORITY: u8 = 99;

/// Sets the calling thread's scheduling to `SCHED_FIFO` at `priority` (1..=99).
pub fn set_fifo_priority(priority: u8) -> RtOutcome {
    RtOutcome::of(format!("SCHED_FIFO {priority}"), fifo(priority))
}

/// Pins the calling thread to CPU `cpu` (0-based).
pub fn pin_to_cpu(cpu: usize) -> RtOutcome {
    RtOutcome::of(format!("cpu {cpu}"), pin(cpu))
}

/// Locks the process's current and future memory into RAM (no page faults to disk on
/// a cycle path).
pub fn lock_memory() -> RtOutcome {
    RtOutcome::of("mlockall".into(), mlock())
}

/// The kernel's real-time throttling budget: `sched_rt_runtime_us` of every
/// `sched_rt_period_us` (Linux defaults 950,000 of 1,000,000), or `None` when it is off
/// (`-1`) or unreadable.
pub fn rt_throttling() -> Option<(u64, u64)> {
    let read = |name: &str| -> Option<i64> {
        std::fs::read_to_string(format!("/proc/sys/kernel/{name}"))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    let runtime = read("sched_rt_runtime_us")?;
    let period = read("sched_rt_period_us")?;
    if runtime < 0 || period <= 0 || runtime >= period {
        return None;
    }
    Some((runtime as u64, period as u64))
}

/// Checks a `SCHED_FIFO` level's spin against the kernel's real-time throttling.
///
/// A level that spins through `spin` of every `period` is on the CPU at least that
/// share of the time. When the share reaches the throttling budget
/// (`budget = Some((runtime_us, period_us))`, from [`rt_throttling`]), the kernel stops
/// every `SCHED_FIFO` thread of the CPU for the rest of each throttling period: at the
/// defaults, about 50 ms once a second, which a 1 kHz level sees as 50 overruns in a
/// row. Returns a refused outcome naming the budget then, `None` when the spin fits.
pub fn check_spin_budget(
    spin: std::time::Duration,
    period: std::time::Duration,
    budget: Option<(u64, u64)>,
) -> Option<RtOutcome> {
    let (runtime_us, rt_period_us) = budget?;
    let period_ns = period.as_nanos();
    if period_ns == 0 {
        return None;
    }
    // spin / period >= runtime / rt_period, in integers
    let spin_ns = spin.as_nanos();
    if spin_ns * u128::from(rt_period_us) < u128::from(runtime_us) * period_ns {
        return None;
    }
    Some(RtOutcome {
        request: format!(
            "an uninterrupted spin of {} us in every {} us period under SCHED_FIFO",
            spin.as_micros(),
            period.as_micros()
        ),
        granted: false,
        reason: format!(
            "the kernel throttles SCHED_FIFO threads that run more than {runtime_us} us of every \
             {rt_period_us} us (sched_rt_runtime_us, sched_rt_period_us): this level would be \
             stopped for {} ms each {} ms; expected a spin below {:.0}% of the period (minus the cycle's \
             own time), or sched_rt_runtime_us set to -1",
            (rt_period_us - runtime_us) / 1000,
            rt_period_us / 1000,
            100.0 * runtime_us as f64 / rt_period_us as f64,
        ),
    })
}

#[cfg(target_os = "linux")]
fn fifo(priority: u8) -> Result<(), String> {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadPriorityValue, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    if !(1..=MAX_RT_PRIORITY).contains(&priority) {
        return Err(format!("priority must be 1..={MAX_RT_PRIORITY}"));
    }
    let value = ThreadPriorityValue::try_from(priority).map_err(|e| e.to_string())?;
    set_thread_priority_and_policy(
        thread_native_id(),
        ThreadPriority::Crossplatform(value),
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    )
    .map_err(|e| match e {
        thread_priority::Error::OS(code) => std::io::Error::from_raw_os_error(code).to_string(),
        other => format!("{other:?}"),
    })
}

#[cfg(target_os = "linux")]
fn pin(cpu: usize) -> Result<(), String> {
    use rustix::thread::{CpuSet, sched_setaffinity};
    if cpu >= CpuSet::MAX_CPU {
        return Err(format!("cpu must be below {}", CpuSet::MAX_CPU));
    }
    let mut set = CpuSet::new();
    set.set(cpu);
    sched_setaffinity(None, &set).map_err(|e| std::io::Error::from(e).to_string())
}

#[cfg(target_os = "linux")]
fn mlock() -> Result<(), String> {
    use rustix::mm::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::CURRENT | MlockAllFlags::FUTURE)
        .map_err(|e| std::io::Error::from(e).to_string())
}

#[cfg(not(target_os = "linux"))]
fn fifo(_priority: u8) -> Result<(), String> {
    Err("only supported on Linux".into())
}

#[cfg(not(target_os = "linux"))]
fn pin(_cpu: usize) -> Result<(), String> {
    Err("only supported on Linux".into())
}

#[cfg(not(target_os = "linux"))]
fn mlock() -> Result<(), String> {
    Err("only supported on Linux".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spin_past_the_throttling_budget_is_reported() {
        use std::time::Duration;
        let budget = Some((950_000, 1_000_000));
        let ms = Duration::from_millis(1);
        // the whole period (never sleeps), and just at the budget
        for spin in [ms, Duration::from_micros(950)] {
            let o = check_spin_budget(spin, ms, budget).expect("reported");
            assert!(!o.granted);
            assert!(
                o.reason.contains("950000") && o.reason.contains("50 ms"),
                "{o}"
            );
            assert!(o.request.contains(&spin.as_micros().to_string()), "{o}");
        }
        assert_eq!(
            check_spin_budget(Duration::from_micros(900), ms, budget),
            None
        );
        assert_eq!(
            check_spin_budget(Duration::from_micros(100), ms, budget),
            None
        );
        // throttling off, or a zero period: nothing to report
        assert_eq!(check_spin_budget(ms, ms, None), None);
        assert_eq!(check_spin_budget(ms, Duration::ZERO, budget), None);
    }

    #[test]
    fn requests_are_reported_never_failed() {
        // Whatever this machine allows, the outcome names the request and, when refused,
        // a reason. Done on a scratch thread so the test runner's threads are untouched.
        std::thread::spawn(|| {
            for o in [pin_to_cpu(0), set_fifo_priority(1)] {
                assert!(!o.request.is_empty());
                assert_eq!(o.granted, o.reason.is_empty(), "{o}");
            }
            let bad = set_fifo_priority(0);
            assert!(!bad.granted && bad.reason.contains("1..=99"), "{bad}");
            let bad = pin_to_cpu(usize::MAX);
            assert!(!bad.granted, "{bad}");
        })
        .join()
        .unwrap();
    }
}
