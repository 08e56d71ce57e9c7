//! Diagnostics: per-level statistics, per-node state, counters; serde-serializable.

use serde::Serialize;

use crate::command::Status;
use crate::node::Role;
use crate::time::Level;

/// A histogram of nanosecond values with fixed memory and ~3% resolution: 32
/// sub-buckets per power of two. Recording never allocates.
#[derive(Clone)]
pub struct Histogram {
    counts: Box<[u64; Histogram::BUCKETS]>,
    total: u64,
    max: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Histogram {
            counts: Box::new([0; Histogram::BUCKETS]),
            total: 0,
            max: 0,
        }
    }
}

impl Histogram {
    const SUB: u32 = 5; // 2^5 sub-buckets per octave
    const BUCKETS: usize = 64 << Self::SUB;

    fn index(v: u64) -> usize {
        if v < (1 << Self::SUB) {
            return v as usize;
        }
        let e = 63 - v.leading_zeros(); // >= SUB
        let shift = e - Self::SUB;
        let mant = (v >> shift) as usize & ((1 << Self::SUB) - 1);
        (((shift + 1) as usize) << Self::SUB) | mant
    }

    fn upper(i: usize) -> u64 {
        let sub = 1usize << Self::SUB;
        if i < sub {
            return i as u64;
        }
        let shift = (i >> Self::SUB) as u32 - 1;
        let mant = (i & (sub - 1)) as u64 | (1 << Self::SUB);
        ((mant + 1) << shift) - 1
    }

    /// Records one value.
    #[inline]
    pub fn record(&mut self, v: u64) {
        self.counts[Self::index(v)] += 1;
        self.total += 1;
        self.max = self.max.max(v);
    }

    /// Touches every page of the counts, so that a first [`record`](Self::record) into
    /// a bucket never takes a page fault (on a real-time thread without `mlockall`).
    pub fn prefault(&mut self) {
        for c in self.counts.iter_mut().step_by(512) {
            *c = std::hint::black_box(*c);
        }
    }

    /// Adds every value recorded in `other` (for pooling runs).
    pub fn merge(&mut self, other: &Histogram) {
        for (c, o) in self.counts.iter_mut().zip(other.counts.iter()) {
            *c += o;
        }
        self.total += other.total;
        self.max = self.max.max(other.max);
    }

    /// Number of values recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The largest value recorded (exact).
    pub fn max(&self) -> u64 {
        self.max
    }

    /// The value at quantile `q` in `[0, 1]` (upper edge of its bucket, at most `max`).
    pub fn quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        let rank = ((q.clamp(0.0, 1.0) * self.total as f64).ceil() as u64).max(1);
        let mut seen = 0;
        for (i, &c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Self::upper(i).min(self.max);
            }
        }
        self.max
    }

    /// p50, p99 and max in microseconds.
    pub fn summary_us(&self) -> Percentiles {
        Percentiles {
            p50: self.quantile(0.5) as f64 * 1e-3,
            p99: self.quantile(0.99) as f64 * 1e-3,
            max: self.max as f64 * 1e-3,
        }
    }
}

/// p50 / p99 / max of a quantity, in microseconds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Maximum.
    pub max: f64,
}

/// Per-level cycle statistics.
#[derive(Clone, Default)]
pub struct LevelStats {
    /// Cycles run.
    pub cycles: u64,
    /// Cycles that ended after the next deadline (real time only).
    pub overruns: u64,
    /// Deadlines skipped after overruns (policy `Skip`).
    pub skipped: u64,
    /// Late start after the deadline, ns (real time; 0 in simulation).
    pub late_start_ns: Histogram,
    /// Execution time of the level's cycle, ns (wall clock).
    pub exec_ns: Histogram,
}

/// One level in a diagnostics snapshot.
#[derive(Clone, Debug, Serialize)]
pub struct LevelDiag {
    /// Level.
    pub level: Level,
    /// Period in ms.
    pub period_ms: f64,
    /// Cycles run.
    pub cycles: u64,
    /// Overruns.
    pub overruns: u64,
    /// Skipped deadlines.
    pub skipped: u64,
    /// Late start (us).
    pub late_start_us: Percentiles,
    /// Execution time (us).
    pub exec_us: Percentiles,
    /// `true` when halted by a fault.
    pub halted: bool,
    /// Nodes at this level.
    pub nodes: usize,
    /// Real-time thread set-up requested for this level and what the operating system
    /// said (real-time runs only; empty when none was asked for).
    pub realtime: Vec<crate::realtime::RtOutcome>,
}

/// A node's lifecycle state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub enum NodeState {
    /// Built and configured, not started.
    Configured,
    /// Cycling.
    Running,
    /// Faulted (error or panic); see the policy.
    Faulted,
    /// Stopped.
    Stopped,
}

/// One node in a diagnostics snapshot.
#[derive(Clone, Debug, Serialize)]
pub struct NodeDiag {
    /// Name.
    pub name: String,
    /// Kind (`<code>` for nodes built in code).
    pub kind: String,
    /// Role.
    pub role: Role,
    /// Level.
    pub level: Level,
    /// Runs every n-th level cycle.
    pub every: u64,
    /// State.
    pub state: NodeState,
    /// Cycles run.
    pub cycles: u64,
    /// Faults.
    pub faults: u64,
    /// Restarts.
    pub restarts: u64,
    /// Last error.
    pub last_error: Option<String>,
    /// Last status it reported to its superior (BG with a command input).
    pub last_status: Option<Status>,
}

/// One command link in a diagnostics snapshot.
#[derive(Clone, Debug, Serialize)]
pub struct LinkDiag {
    /// Superior.
    pub superior: String,
    /// Its port.
    pub port: String,
    /// Subordinate.
    pub subordinate: String,
    /// Commands sent.
    pub sent: u64,
    /// Commands overwritten unread.
    pub overwritten: u64,
}

/// A snapshot of a hierarchy's health.
#[derive(Clone, Debug, Serialize)]
pub struct Diagnostics {
    /// Hierarchy name.
    pub name: String,
    /// Hierarchy time, s.
    pub time_s: f64,
    /// Levels, lowest first.
    pub levels: Vec<LevelDiag>,
    /// Nodes in execution order.
    pub nodes: Vec<NodeDiag>,
    /// Command links.
    pub links: Vec<LinkDiag>,
    /// Entries.
    pub entries: Vec<crate::blackboard::EntryInfo>,
    /// System events queued so far.
    pub events: u64,
    /// System events dropped (queue full).
    pub events_dropped: u64,
    /// `true` after a safe stop.
    pub safe_stopped: bool,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn histogram_quantiles_are_close() {
        let mut h = Histogram::default();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        let p50 = h.quantile(0.5) as f64;
        assert!((p50 / 5_000_000.0 - 1.0).abs() < 0.04, "{p50}");
        let p99 = h.quantile(0.99) as f64;
        assert!((p99 / 9_900_000.0 - 1.0).abs() < 0.04, "{p99}");
        assert_eq!(h.max(), 10_000_000);
        assert_eq!(h.count(), 10_000);
        let mut small = Histogram::default();
        small.record(3);
        assert_eq!(small.quantile(0.5), 3);
    }

    #[test]
    fn merged_histograms_equal_one_fed_both() {
        let (mut a, mut b, mut both) = (
            Histogram::default(),
            Histogram::default(),
            Histogram::default(),
        );
        for v in 0..5_000u64 {
            let x = v * v % 1_000_003;
            if v % 3 == 0 {
                a.record(x)
            } else {
                b.record(x * 7)
            }
            both.record(if v % 3 == 0 { x } else { x * 7 });
        }
        a.merge(&b);
        assert_eq!(a.count(), both.count());
        assert_eq!(a.max(), both.max());
        for q in [0.0, 0.1, 0.5, 0.9, 0.99, 0.999, 1.0] {
            assert_eq!(a.quantile(q), both.quantile(q), "q {q}");
        }
    }
}
