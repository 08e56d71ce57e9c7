//! Latest-value semantics of the blackboard's slot scheme, sequentially against a model
//! and under concurrency (one writer, several reader threads).
//!
//! Every value written carries its own sequence number in every word (or byte), so a
//! reader can tell a torn value (a slot rewritten while it looked) from a whole one.
//! `RCS_BB_STRESS_MS=2000 cargo test -p rcs-core --test blackboard_concurrency` runs the
//! stress tests longer (default 300 ms each).

use proptest::prelude::*;
use rcs_core::HierarchyTime;
use rcs_core::blackboard::{ReadGuard, Reader, Stamped, standalone_entry};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// A value whose words all equal the sequence number it was written with.
type Words = [u64; 8];

fn words(seq: u64) -> Words {
    [seq; 8]
}

fn whole(s: &Stamped<Words>) -> bool {
    s.value.iter().all(|&w| w == s.seq) && s.time == HierarchyTime(s.seq * 10)
}

fn stress_time() -> Duration {
    let ms = std::env::var("RCS_BB_STRESS_MS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    Duration::from_millis(ms)
}

/// What one reader thread saw.
#[derive(Debug, Default)]
struct Seen {
    reads: u64,
    distinct: u64,
}

/// Reads until `stop`, checking every value is whole and sequence numbers never go back.
/// `style` picks the read call and how long values are held: 0 read, 1 read_changed,
/// 2 latest_arc kept over 3 reads, 3 guards kept over 2 reads, 4 peek + history.
fn reader_loop(mut r: Reader<Words>, stop: &AtomicBool, style: usize) -> Seen {
    let mut seen = Seen::default();
    let mut last = 0u64;
    let mut kept_arcs: Vec<Arc<Stamped<Words>>> = Vec::with_capacity(4);
    let mut kept_guards: Vec<ReadGuard<Words>> = Vec::with_capacity(4);
    let mut hist = Vec::with_capacity(4);
    let check = |s: &Stamped<Words>, last: &mut u64, seen: &mut Seen| {
        assert!(whole(s), "torn value: seq {} value {:?}", s.seq, s.value);
        assert!(s.seq >= *last, "went back: {} after {}", s.seq, *last);
        if s.seq > *last {
            seen.distinct += 1;
        }
        *last = s.seq;
        seen.reads += 1;
    };
    while !stop.load(Ordering::Relaxed) {
        match style {
            0 => {
                if let Some(g) = r.read() {
                    check(&g, &mut last, &mut seen);
                }
            }
            1 => {
                if let Some(g) = r.read_changed() {
                    assert!(g.seq > last, "read_changed gave an old value");
                    check(&g, &mut last, &mut seen);
                }
            }
            2 => {
                if let Some(a) = r.latest_arc() {
                    check(&a, &mut last, &mut seen);
                    kept_arcs.push(a);
                    if kept_arcs.len() > 3 {
                        // A value kept across writes is never rewritten.
                        let old = kept_arcs.remove(0);
                        assert!(whole(&old), "a kept Arc changed");
                    }
                }
            }
            3 => {
                if let Some(g) = r.read() {
                    check(&g, &mut last, &mut seen);
                    kept_guards.push(g);
                    if kept_guards.len() > 2 {
                        let old = kept_guards.remove(0);
                        assert!(whole(&old), "a kept guard changed");
                    }
                }
            }
            _ => {
                if let Some(g) = r.peek() {
                    check(&g, &mut last, &mut seen);
                }
                r.history(4, &mut hist);
                let mut prev = u64::MAX;
                for h in &hist {
                    assert!(whole(h), "torn history value");
                    assert!(h.seq < prev, "history not strictly newest first");
                    prev = h.seq;
                }
            }
        }
    }
    for a in &kept_arcs {
        assert!(whole(a));
    }
    for g in &kept_guards {
        assert!(whole(g));
    }
    seen
}

fn stress(history: usize, readers: usize, reusing: bool) {
    let (mut w, r) = standalone_entry::<Words>("stress", history);
    let stop = Arc::new(AtomicBool::new(false));
    let handles: Vec<_> = (0..readers)
        .map(|k| {
            let (r, stop) = (r.clone(), Arc::clone(&stop));
            std::thread::spawn(move || reader_loop(r, &stop, k % 5))
        })
        .collect();
    let t0 = Instant::now();
    let mut seq = 0;
    while t0.elapsed() < stress_time() {
        for _ in 0..64 {
            let next = seq + 1;
            seq = if reusing {
                w.write_reusing(HierarchyTime(next * 10), || [0; 8], |v| *v = words(next))
            } else {
                w.write(HierarchyTime(next * 10), words(next))
            };
            assert_eq!(seq, next);
        }
        if seq % 4096 == 0 {
            std::thread::yield_now();
        }
    }
    stop.store(true, Ordering::Relaxed);
    let seen: Vec<Seen> = handles
        .into_iter()
        .map(|h| h.join().expect("reader thread"))
        .collect();
    // After the writer stopped, every reader sees the last value.
    let mut r = r;
    let g = r.read().expect("written");
    assert_eq!(g.seq, seq);
    assert!(whole(&g));
    assert!(seq > 1000, "the writer made progress ({seq} writes)");
    for s in &seen {
        assert!(s.reads > 0, "every reader read something: {seen:?}");
    }
}

#[test]
fn one_writer_and_five_readers_see_whole_values_in_order() {
    stress(0, 5, false);
}

#[test]
fn write_reusing_under_readers_never_tears_a_value() {
    stress(0, 5, true);
}

#[test]
fn history_under_readers_is_whole_and_newest_first() {
    stress(4, 3, false);
}

/// One thread: any interleaving of writes and reads, with guards and `Arc`s kept for a
/// while, against a model of the latest value.
#[derive(Debug, Clone)]
enum Op {
    Write,
    WriteReusing,
    Read(usize),
    ReadChanged(usize),
    KeepGuard(usize),
    KeepArc(usize),
    Release(usize),
}

fn op() -> impl Strategy<Value = Op> {
    prop_oneof![
        3 => Just(Op::Write),
        2 => Just(Op::WriteReusing),
        2 => (0usize..3).prop_map(Op::Read),
        1 => (0usize..3).prop_map(Op::ReadChanged),
        1 => (0usize..3).prop_map(Op::KeepGuard),
        1 => (0usize..3).prop_map(Op::KeepArc),
        1 => (0usize..8).prop_map(Op::Release),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

    #[test]
    fn reads_give_the_latest_value_and_kept_values_never_change(
        ops in prop::collection::vec(op(), 1..300),
    ) {
        let (mut w, r0) = standalone_entry::<Words>("model", 0);
        let mut readers = vec![r0.clone(), r0.clone(), r0];
        let mut written = 0u64;
        let mut guards: Vec<ReadGuard<Words>> = Vec::new();
        let mut arcs: Vec<Arc<Stamped<Words>>> = Vec::new();
        for op in ops {
            match op {
                Op::Write => {
                    written += 1;
                    prop_assert_eq!(w.write(HierarchyTime(written * 10), words(written)), written);
                }
                Op::WriteReusing => {
                    written += 1;
                    let n = written;
                    prop_assert_eq!(
                        w.write_reusing(HierarchyTime(n * 10), || [0; 8], |v| *v = words(n)),
                        n
                    );
                }
                Op::Read(k) => {
                    let r = &mut readers[k];
                    prop_assert_eq!(r.has_changed(), written > r.last_seq());
                    match r.read() {
                        Some(g) => {
                            prop_assert_eq!(g.seq, written);
                            prop_assert!(whole(&g));
                        }
                        None => prop_assert_eq!(written, 0),
                    }
                }
                Op::ReadChanged(k) => {
                    let r = &mut readers[k];
                    let before = r.last_seq();
                    match r.read_changed() {
                        Some(g) => {
                            prop_assert!(written > before);
                            prop_assert_eq!(g.seq, written);
                        }
                        None => prop_assert_eq!(written, before),
                    }
                }
                Op::KeepGuard(k) => {
                    if let Some(g) = readers[k].read() {
                        guards.push(g);
                    }
                }
                Op::KeepArc(k) => {
                    if let Some(a) = readers[k].latest_arc() {
                        arcs.push(a);
                    }
                }
                Op::Release(i) => {
                    if i % 2 == 0 && !guards.is_empty() {
                        let g = guards.remove(i / 2 % guards.len());
                        prop_assert!(whole(&g));
                    } else if !arcs.is_empty() {
                        let a = arcs.remove(i / 2 % arcs.len());
                        prop_assert!(whole(&a));
                    }
                }
            }
            for g in &guards {
                prop_assert!(whole(g), "a kept guard changed");
            }
            for a in &arcs {
                prop_assert!(whole(a), "a kept Arc changed");
            }
        }
        // Guards may outlive every handle of the entry.
        drop(w);
        drop(readers);
        for g in &guards {
            prop_assert!(whole(g));
        }
    }
}

#[test]
fn guards_and_arcs_outlive_the_entry() {
    let (mut w, mut r) = standalone_entry::<String>("s", 0);
    w.write(HierarchyTime(1), "one".into());
    let g = r.read().expect("written");
    w.write(HierarchyTime(2), "two".into());
    let a = r.latest_arc().expect("written");
    drop((w, r));
    assert_eq!(g.value, "one");
    assert_eq!(a.value, "two");
}
