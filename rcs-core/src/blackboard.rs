//! The world-model blackboard: typed, stamped latest values with one writer each.
//!
//! An entry holds the latest [`Stamped`] value (hierarchy time, sequence number, writing
//! node) in an `Arc`, published by its single writer in one of a few recycled slots
//! (the private `latest` module has the protocol): a read pins the published slot
//! without locking, so **reads never block the writer, and the writer never waits for a
//! reader**; a large value (a camera frame) is shared, never copied. Each [`Reader`] keeps the sequence number it
//! last read, so it can ask [`Reader::has_changed`] ("changed since my last read"), as
//! with `tokio::sync::watch`. An entry can keep a bounded history of its last N values
//! ([`Reader::history`]) for nodes that filter over time.
//!
//! The [`Writer`] recycles the buffer of a value no reader still looks at (or holds an
//! `Arc` of), so a steady writer does not allocate per write: with readers that drop
//! their [`ReadGuard`]s within their cycle, two buffers alternate. A reader that holds
//! a guard across writes makes the writer add a slot (an allocation, once) rather than
//! wait; slots are kept, with their last value, until the entry is dropped.
//!
//! Handles are made by the hierarchy when it is built (one writer per entry is checked
//! there), and taken by nodes in their `configure` hook through
//! [`Ports`](crate::Ports). From outside the hierarchy (tests, a simulator front end),
//! use [`Blackboard::reader`] or [`Blackboard::latest`].

mod latest;

use arc_swap::ArcSwapOption;
use latest::{CellWriter, LatestCell, Pinned};
use std::any::{Any, TypeId};
use std::collections::BTreeMap;
use std::ops::Deref;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::Error;
use crate::node::NodeId;
use crate::observe::{AnyValue, ObserverSlot, WriteEvent};
use crate::time::HierarchyTime;

/// A value with its stamp.
#[derive(Clone, Debug, PartialEq)]
pub struct Stamped<T> {
    /// The value.
    pub value: T,
    /// Hierarchy time the writer stamped it with.
    pub time: HierarchyTime,
    /// The entry's sequence number of this write: 1, 2, 3, ... (0 is never used).
    pub seq: u64,
    /// The node that wrote it.
    pub writer: NodeId,
}

pub(crate) struct EntryInner<T> {
    name: Arc<str>,
    latest: Arc<LatestCell<Stamped<T>>>,
    seq: AtomicU64,
    history: Box<[ArcSwapOption<Stamped<T>>]>,
}

impl<T: Send + Sync + 'static> EntryInner<T> {
    pub(crate) fn new(name: &str, history: usize) -> Self {
        Self::with_cell(name, history, Arc::new(LatestCell::new()))
    }

    fn with_cell(name: &str, history: usize, latest: Arc<LatestCell<Stamped<T>>>) -> Self {
        EntryInner {
            name: name.into(),
            latest,
            seq: AtomicU64::new(0),
            history: (0..history).map(|_| ArcSwapOption::empty()).collect(),
        }
    }
}

/// A type-erased entry (the blackboard's table holds these).
#[derive(Clone)]
pub(crate) struct ErasedEntry {
    pub(crate) type_name: &'static str,
    pub(crate) history: usize,
    pub(crate) inner: Arc<dyn Any + Send + Sync>,
    seq: fn(&(dyn Any + Send + Sync)) -> u64,
}

fn erased_seq<T: Send + Sync + 'static>(inner: &(dyn Any + Send + Sync)) -> u64 {
    inner
        .downcast_ref::<EntryInner<T>>()
        .map_or(0, |e| e.seq.load(Ordering::Acquire))
}

impl ErasedEntry {
    pub(crate) fn new<T: Send + Sync + 'static>(name: &str, history: usize) -> Self {
        ErasedEntry {
            type_name: std::any::type_name::<T>(),
            history,
            inner: Arc::new(EntryInner::<T>::new(name, history)),
            seq: erased_seq::<T>,
        }
    }

    pub(crate) fn typed<T: Send + Sync + 'static>(&self) -> Option<Arc<EntryInner<T>>> {
        self.inner.clone().downcast::<EntryInner<T>>().ok()
    }

    pub(crate) fn seq(&self) -> u64 {
        (self.seq)(&*self.inner)
    }
}

/// The write end of one entry. There is exactly one per entry.
pub struct Writer<T: Send + Sync + 'static> {
    entry: Arc<EntryInner<T>>,
    node: NodeId,
    node_name: Arc<str>,
    cell: CellWriter<Stamped<T>>,
    observer: ObserverSlot,
}

impl<T: Send + Sync + 'static> Writer<T> {
    /// The writer of `entry`.
    ///
    /// # Errors
    /// [`Error::SecondWriter`] while another writer of `entry` is alive (the hierarchy
    /// hands out one writer per entry, checked when it is built, so this is a guard:
    /// two live writers would break the single-writer slot protocol).
    pub(crate) fn new(
        entry: Arc<EntryInner<T>>,
        node: NodeId,
        node_name: Arc<str>,
        observer: ObserverSlot,
    ) -> Result<Self, Error> {
        let Some(cell) = CellWriter::new(entry.latest.clone()) else {
            return Err(Error::SecondWriter {
                name: entry.name.to_string(),
            });
        };
        Ok(Writer {
            entry,
            node,
            node_name,
            cell,
            observer,
        })
    }

    /// The entry's name.
    pub fn name(&self) -> &str {
        &self.entry.name
    }

    /// Writes `value` stamped with `time` (normally `ctx.now()`); returns its sequence
    /// number. Lock-free and wait-free; allocates only when readers, an observer or the
    /// history still look at or hold every spare buffer (the writer first adds up to
    /// eight buffers, once, so a recorder that lets go of values within a few writes
    /// costs no allocation in steady state).
    pub fn write(&mut self, time: HierarchyTime, value: T) -> u64 {
        let seq = self.entry.seq.load(Ordering::Relaxed) + 1;
        let writer = self.node;
        let wants_arc = self.wants_arc();
        let stamped = Stamped {
            value,
            time,
            seq,
            writer,
        };
        let published = self.cell.publish(|slot| match slot {
            Some(arc) => match Arc::get_mut(arc) {
                Some(s) => {
                    *s = stamped;
                    None
                }
                None => Some(Arc::new(stamped)),
            },
            None => Some(Arc::new(stamped)),
        });
        let Some(published) = published else {
            return seq; // unreachable: the closure returns Some when given no slot
        };
        let fresh = wants_arc.then(|| published.clone());
        self.after_publish(time, seq, fresh)
    }

    /// `true` when the history or an observer takes a clone of each value.
    #[inline]
    fn wants_arc(&self) -> bool {
        !self.entry.history.is_empty() || self.observer.get().is_some()
    }

    /// History, sequence number and observer after a value is published (`fresh`: the
    /// published value, when [`Self::wants_arc`]).
    fn after_publish(&self, time: HierarchyTime, seq: u64, fresh: Option<Arc<Stamped<T>>>) -> u64 {
        let hist = &self.entry.history;
        if let (Some(v), false) = (&fresh, hist.is_empty()) {
            hist[(seq % hist.len() as u64) as usize].store(Some(v.clone()));
        }
        self.entry.seq.store(seq, Ordering::Release);
        if let (Some(obs), Some(v)) = (self.observer.get(), fresh) {
            let value: AnyValue = v;
            obs.on_write(&WriteEvent {
                entry: &self.entry.name,
                type_name: std::any::type_name::<T>(),
                type_id: TypeId::of::<T>(),
                time,
                seq,
                writer: self.node,
                writer_name: &self.node_name,
                value: &value,
            });
        }
        seq
    }

    /// Writes a value built in place: when a spare buffer is free (no reader, observer
    /// or history looks at or holds it), `fill` overwrites that value (an image keeps
    /// its allocation); otherwise `make` builds a fresh one first. `fill` must set the
    /// whole value. Returns the sequence number. This is how large values (camera
    /// frames) are written every cycle without allocating.
    pub fn write_reusing(
        &mut self,
        time: HierarchyTime,
        make: impl FnOnce() -> T,
        fill: impl FnOnce(&mut T),
    ) -> u64 {
        let seq = self.entry.seq.load(Ordering::Relaxed) + 1;
        let writer = self.node;
        let wants_arc = self.wants_arc();
        let published = self.cell.publish(|slot| {
            if let Some(s) = slot.and_then(|arc| Arc::get_mut(arc)) {
                fill(&mut s.value);
                s.time = time;
                s.seq = seq;
                s.writer = writer;
                return None;
            }
            let mut value = make();
            fill(&mut value);
            Some(Arc::new(Stamped {
                value,
                time,
                seq,
                writer,
            }))
        });
        let Some(published) = published else {
            return seq; // unreachable: the closure returns Some when given no slot
        };
        let fresh = wants_arc.then(|| published.clone());
        self.after_publish(time, seq, fresh)
    }

    /// Sequence number of the last write (0 before the first).
    pub fn seq(&self) -> u64 {
        self.entry.seq.load(Ordering::Relaxed)
    }
}

/// A borrowed snapshot of an entry's latest value (cheap, lock-free). While it lives,
/// the writer does not reuse its buffer (it takes or adds another one, never waits), so
/// do not hold it across cycles; use [`Reader::latest_arc`] to keep a value.
pub struct ReadGuard<T> {
    pin: Pinned<Stamped<T>>,
}

impl<T> Deref for ReadGuard<T> {
    type Target = Stamped<T>;
    #[inline]
    fn deref(&self) -> &Stamped<T> {
        self.pin.arc()
    }
}

/// A read handle of one entry; any number per entry. Keeps the sequence number it last
/// read.
pub struct Reader<T: Send + Sync + 'static> {
    entry: Arc<EntryInner<T>>,
    last_seq: u64,
}

impl<T: Send + Sync + 'static> Clone for Reader<T> {
    fn clone(&self) -> Self {
        Reader {
            entry: self.entry.clone(),
            last_seq: self.last_seq,
        }
    }
}

impl<T: Send + Sync + 'static> Reader<T> {
    pub(crate) fn new(entry: Arc<EntryInner<T>>) -> Self {
        Reader { entry, last_seq: 0 }
    }

    /// The entry's name.
    pub fn name(&self) -> &str {
        &self.entry.name
    }

    #[inline]
    fn snapshot(&self) -> Option<ReadGuard<T>> {
        self.entry.latest.load().map(|pin| ReadGuard { pin })
    }

    /// `true` when a value newer than the one this reader last read has been written.
    pub fn has_changed(&self) -> bool {
        self.entry.seq.load(Ordering::Acquire) > self.last_seq
    }

    /// The latest value (None before the first write), marking it read.
    pub fn read(&mut self) -> Option<ReadGuard<T>> {
        let g = self.snapshot()?;
        self.last_seq = self.last_seq.max(g.seq);
        Some(g)
    }

    /// The latest value only if it changed since this reader's last read; marks it read.
    pub fn read_changed(&mut self) -> Option<ReadGuard<T>> {
        if !self.has_changed() {
            return None;
        }
        let g = self.snapshot()?;
        if g.seq <= self.last_seq {
            return None;
        }
        self.last_seq = g.seq;
        Some(g)
    }

    /// The latest value without marking it read.
    pub fn peek(&self) -> Option<ReadGuard<T>> {
        self.snapshot()
    }

    /// The latest value as an owned `Arc` (to keep across cycles), marking it read.
    pub fn latest_arc(&mut self) -> Option<Arc<Stamped<T>>> {
        let v = self.entry.latest.load_full()?;
        self.last_seq = self.last_seq.max(v.seq);
        Some(v)
    }

    /// Sequence number this reader last read (0: nothing read yet).
    pub fn last_seq(&self) -> u64 {
        self.last_seq
    }

    /// Sequence number of the entry's latest write (0: never written).
    pub fn seq(&self) -> u64 {
        self.entry.seq.load(Ordering::Acquire)
    }

    /// Depth of the entry's history (0: no history kept).
    pub fn history_depth(&self) -> usize {
        self.entry.history.len()
    }

    /// Up to `n` most recent values, newest first, in `out` (cleared first; does not
    /// allocate when `out` has capacity `n`). Values overwritten while reading are
    /// skipped, so the sequence numbers in `out` are strictly decreasing.
    pub fn history(&self, n: usize, out: &mut Vec<Arc<Stamped<T>>>) {
        out.clear();
        let hist = &self.entry.history;
        if hist.is_empty() {
            return;
        }
        let newest = self.entry.seq.load(Ordering::Acquire);
        let n = n.min(hist.len()) as u64;
        let mut prev = u64::MAX;
        for k in 0..n {
            let Some(want) = newest.checked_sub(k) else {
                break;
            };
            if want == 0 {
                break;
            }
            if let Some(v) = hist[(want % hist.len() as u64) as usize].load_full()
                && v.seq == want
                && v.seq < prev
            {
                prev = v.seq;
                out.push(v);
            }
        }
    }
}

/// A typed entry name, for naming entries once as constants:
/// `const POSE: Topic<Pose> = Topic::new("pose");` then
/// `hierarchy.blackboard().latest_of(POSE)`.
pub struct Topic<T> {
    name: &'static str,
    _type: std::marker::PhantomData<fn() -> T>,
}

impl<T> Clone for Topic<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Topic<T> {}

impl<T> Topic<T> {
    /// A topic named `name`.
    pub const fn new(name: &'static str) -> Self {
        Topic {
            name,
            _type: std::marker::PhantomData,
        }
    }
    /// The entry name.
    pub const fn name(&self) -> &'static str {
        self.name
    }
}

/// The hierarchy's table of entries, shared by all levels' threads.
#[derive(Clone, Default)]
pub struct Blackboard {
    pub(crate) entries: Arc<BTreeMap<String, ErasedEntry>>,
}

/// One entry's description, for diagnostics and tools.
#[derive(Clone, Debug, serde::Serialize)]
pub struct EntryInfo {
    /// Name.
    pub name: String,
    /// Value type.
    pub type_name: &'static str,
    /// History depth (0: none).
    pub history: usize,
    /// Sequence number of the latest write (0: never written).
    pub seq: u64,
}

impl Blackboard {
    pub(crate) fn from_map(map: BTreeMap<String, ErasedEntry>) -> Self {
        Blackboard {
            entries: Arc::new(map),
        }
    }

    fn typed<T: Send + Sync + 'static>(&self, name: &str) -> Result<Arc<EntryInner<T>>, Error> {
        let e = self
            .entries
            .get(name)
            .ok_or_else(|| Error::UnknownEntry { name: name.into() })?;
        e.typed::<T>().ok_or_else(|| Error::EntryType {
            name: name.into(),
            expected: e.type_name,
            requested: std::any::type_name::<T>(),
        })
    }

    /// A reader of entry `name` (for use outside nodes: tests, simulators, tools).
    ///
    /// # Errors
    /// [`Error::UnknownEntry`] or [`Error::EntryType`] when the name or type is wrong.
    pub fn reader<T: Send + Sync + 'static>(&self, name: &str) -> Result<Reader<T>, Error> {
        Ok(Reader::new(self.typed::<T>(name)?))
    }

    /// The latest value of entry `name` (None before the first write).
    ///
    /// # Errors
    /// [`Error::UnknownEntry`] or [`Error::EntryType`] when the name or type is wrong.
    pub fn latest<T: Send + Sync + 'static>(
        &self,
        name: &str,
    ) -> Result<Option<Arc<Stamped<T>>>, Error> {
        Ok(self.typed::<T>(name)?.latest.load_full())
    }

    /// A reader of `topic` (see [`Blackboard::reader`]).
    ///
    /// # Errors
    /// [`Error::UnknownEntry`] or [`Error::EntryType`].
    pub fn reader_of<T: Send + Sync + 'static>(&self, topic: Topic<T>) -> Result<Reader<T>, Error> {
        self.reader(topic.name)
    }

    /// The latest value of `topic` (see [`Blackboard::latest`]).
    ///
    /// # Errors
    /// [`Error::UnknownEntry`] or [`Error::EntryType`].
    pub fn latest_of<T: Send + Sync + 'static>(
        &self,
        topic: Topic<T>,
    ) -> Result<Option<Arc<Stamped<T>>>, Error> {
        self.latest(topic.name)
    }

    /// Names, types and sequence numbers of all entries, sorted by name.
    pub fn entries(&self) -> Vec<EntryInfo> {
        self.entries
            .iter()
            .map(|(name, e)| EntryInfo {
                name: name.clone(),
                type_name: e.type_name,
                history: e.history,
                seq: e.seq(),
            })
            .collect()
    }
}

/// A stand-alone entry with its writer and a reader, outside any hierarchy (for
/// benchmarks and unit tests of nodes' logic).
pub fn standalone_entry<T: Send + Sync + 'static>(
    name: &str,
    history: usize,
) -> (Writer<T>, Reader<T>) {
    let (latest, cell) = CellWriter::with_new_cell();
    let inner = Arc::new(EntryInner::<T>::with_cell(name, history, latest));
    (
        Writer {
            entry: inner.clone(),
            node: NodeId::EXTERNAL,
            node_name: "<external>".into(),
            cell,
            observer: ObserverSlot::default(),
        },
        Reader::new(inner),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_live_writer_is_a_typed_error() {
        let inner = Arc::new(EntryInner::<u32>::new("pose", 0));
        let writer = |inner: &Arc<EntryInner<u32>>| {
            Writer::new(
                inner.clone(),
                NodeId::EXTERNAL,
                "<external>".into(),
                ObserverSlot::default(),
            )
        };
        let mut first = writer(&inner).unwrap();
        first.write(HierarchyTime(1), 7);
        match writer(&inner) {
            Err(e @ Error::SecondWriter { .. }) => {
                assert!(e.to_string().contains("`pose`"), "{e}");
            }
            Err(e) => panic!("wrong error {e}"),
            Ok(_) => panic!("a second live writer was handed out"),
        }
        // The first writer is unaffected; once it is gone another may take over.
        assert_eq!(first.write(HierarchyTime(2), 8), 2);
        drop(first);
        let mut second = writer(&inner).unwrap();
        assert_eq!(second.write(HierarchyTime(3), 9), 3);
        let mut r = Reader::new(inner);
        assert_eq!(r.read().map(|s| (s.value, s.seq)), Some((9, 3)));
    }

    #[test]
    fn latest_value_and_changed() {
        let (mut w, mut r) = standalone_entry::<[u64; 2]>("x", 0);
        assert!(r.read().is_none());
        assert!(!r.has_changed());
        assert_eq!(w.write(HierarchyTime(5), [1, 2]), 1);
        assert!(r.has_changed());
        let v = r.read().unwrap();
        assert_eq!((v.value, v.seq, v.time), ([1, 2], 1, HierarchyTime(5)));
        drop(v);
        assert!(!r.has_changed());
        assert!(r.read_changed().is_none());
        w.write(HierarchyTime(6), [3, 4]);
        w.write(HierarchyTime(7), [5, 6]);
        let v = r.read_changed().unwrap();
        assert_eq!(v.seq, 3);
        assert_eq!(v.value, [5, 6]);
    }

    #[test]
    fn held_values_are_not_recycled() {
        let (mut w, mut r) = standalone_entry::<String>("s", 0);
        w.write(HierarchyTime(0), "a".into());
        let kept = r.latest_arc().unwrap();
        w.write(HierarchyTime(1), "b".into());
        w.write(HierarchyTime(2), "c".into());
        w.write(HierarchyTime(3), "d".into());
        assert_eq!(kept.value, "a");
        assert_eq!(r.read().unwrap().value, "d");
    }

    #[test]
    fn write_reusing_keeps_the_buffer() {
        let (mut w, mut r) = standalone_entry::<Vec<u8>>("img", 0);
        let mut makes = 0;
        for i in 0..10u8 {
            w.write_reusing(
                HierarchyTime(u64::from(i)),
                || {
                    makes += 1;
                    vec![0; 64]
                },
                |buf| buf.fill(i),
            );
            let v = r.read().unwrap();
            assert_eq!(
                (v.value[63], v.seq, v.time.0),
                (i, u64::from(i) + 1, u64::from(i))
            );
        }
        assert_eq!(makes, 2, "two buffers alternate once warm");
        let kept = r.latest_arc().unwrap();
        w.write_reusing(HierarchyTime(10), || vec![0; 64], |b| b.fill(10));
        w.write_reusing(HierarchyTime(11), || vec![0; 64], |b| b.fill(11));
        assert_eq!(kept.value[0], 9, "a held value is never overwritten");
        assert_eq!(r.read().unwrap().value[0], 11);
    }

    #[test]
    fn history_is_newest_first() {
        let (mut w, r) = standalone_entry::<u32>("h", 4);
        let mut out = Vec::with_capacity(4);
        r.history(4, &mut out);
        assert!(out.is_empty());
        for i in 1..=6 {
            w.write(HierarchyTime(i), i as u32);
        }
        r.history(10, &mut out);
        let vals: Vec<u32> = out.iter().map(|s| s.value).collect();
        assert_eq!(vals, vec![6, 5, 4, 3]);
        r.history(2, &mut out);
        assert_eq!(out.len(), 2);
    }
}
