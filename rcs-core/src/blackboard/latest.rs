//! A single-writer, many-reader latest-value cell of `Arc<T>` with recycled slots.
//!
//! Every blackboard entry has exactly one writer (checked when the hierarchy is built), so
//! the writer can own a small pool of slots and publish one of them with a single atomic
//! store. Each slot holds an `Arc<T>` and a reference count: one reference for the cell
//! (which owns every slot it ever made) plus one per *pin* (a reader looking at the slot).
//!
//! - **Read** (wait-free unless a write lands in the few nanoseconds between two loads;
//!   then it retries): load the published slot, pin it (`fetch_add`), check that it is
//!   still the published one (else unpin and retry), then use the value; unpin when done.
//! - **Write** (wait-free; never waits for a reader): take any slot that is neither the
//!   published one nor pinned (plain loads), overwrite its value in place (through
//!   [`Arc::get_mut`] when no clone of the `Arc` is held elsewhere) or replace it, then
//!   publish it with one `SeqCst` store. When every slot is in use (readers are holding
//!   values), the writer allocates one more slot instead of waiting. With a reader that
//!   does not hold values across writes, two slots alternate. A free slot whose `Arc`
//!   is still cloned elsewhere (an observer queued it for a recorder) is passed over
//!   for one nobody holds, and the writer adds slots (up to eight) to find one, so a
//!   recorder that lets go of values within a few writes costs no allocation.
//!
//! Why it is correct (every access to `latest` and to a slot's count is `SeqCst`, so they
//! are in one total order S): the writer checks a slot's count (`L`) after its last
//! publish (`P`, which made another slot the published one) and only then writes the
//! slot. A reader that pins the slot (`I`) after `L` in S validates (`V`) after `P`, so
//! it sees `P`'s store or a later one: either another slot (it backs off without touching
//! the value) or a later publish of this slot, made after the write was complete (and
//! released by that store). A reader that pinned before `L` makes `L` see a count above
//! one, so the writer leaves the slot alone. A reader's unpin is a `Release` decrement,
//! so the writer that later reads the count 1 sees every read of the value finished.
//!
//! Slots are freed only when their count reaches zero: the cell gives up its references
//! when it is dropped, a pin keeps its slot alive on its own (a [`Pinned`] may outlive
//! the cell), and whoever takes the count to zero frees the slot. Slots are never freed
//! while the cell lives, so a reader can always pin what it loaded from `latest`.
//!
//! Cost (the reason for this module): a write is one `Arc::get_mut` (one locked
//! compare-exchange) plus one locked store; a read is two locked increments. The
//! `arc-swap` cell it replaces cost about eight locked operations per write+read.

use std::cell::UnsafeCell;
use std::ptr::{self, NonNull};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicPtr, AtomicUsize, Ordering, fence};

/// Most slots a writer adds to find a value nobody else holds (see
/// [`CellWriter::free_slot`]): enough for an observer that keeps each value for a few
/// cycles, small enough that a value kept forever costs little memory.
const MAX_RECYCLED_SLOTS: usize = 8;

/// Pins above this count abort, like `Arc`'s own overflow check (only reachable by
/// leaking pins with `mem::forget` in a loop).
const MAX_REFS: usize = isize::MAX as usize;

struct Slot<T> {
    /// One reference held by the cell plus one per pin.
    refs: AtomicUsize,
    /// Written only by the writer, and only while the slot is neither published nor
    /// pinned; read only by pin holders.
    value: UnsafeCell<Arc<T>>,
    /// The next slot in the cell's list; set before the slot joins the list, then fixed.
    next: *mut Slot<T>,
}

/// The cell: the published slot and the list of all slots (for the drop and for a later
/// writer).
pub(crate) struct LatestCell<T> {
    latest: AtomicPtr<Slot<T>>,
    slots: AtomicPtr<Slot<T>>,
    writer_alive: AtomicBool,
}

// SAFETY: the cell hands out `&T` to many threads (needs `T: Sync`) and values are
// cloned, replaced and dropped on any thread (needs `T: Send`); everything shared is
// either atomic or guarded by the slot protocol described in the module docs.
#[allow(unsafe_code)]
unsafe impl<T: Send + Sync> Send for LatestCell<T> {}
// SAFETY: as above.
#[allow(unsafe_code)]
unsafe impl<T: Send + Sync> Sync for LatestCell<T> {}

impl<T> LatestCell<T> {
    /// An empty cell.
    pub(crate) fn new() -> Self {
        LatestCell {
            latest: AtomicPtr::new(ptr::null_mut()),
            slots: AtomicPtr::new(ptr::null_mut()),
            writer_alive: AtomicBool::new(false),
        }
    }

    /// Pins the published value (None before the first write).
    #[allow(unsafe_code)]
    #[inline]
    pub(crate) fn load(&self) -> Option<Pinned<T>> {
        loop {
            let p = self.latest.load(Ordering::SeqCst);
            let slot = NonNull::new(p)?;
            // SAFETY: a slot loaded from `latest` is in the cell's list, and the cell
            // (alive for `&self`) holds a reference to every slot in its list, so it is
            // not freed.
            let refs = unsafe { &slot.as_ref().refs };
            if refs.fetch_add(1, Ordering::SeqCst) > MAX_REFS {
                std::process::abort();
            }
            if self.latest.load(Ordering::SeqCst) == p {
                return Some(Pinned { slot });
            }
            // A write published another slot in between: this one may be rewritten.
            // Cannot reach zero: the cell still holds its reference.
            refs.fetch_sub(1, Ordering::Release);
        }
    }

    /// A clone of the published `Arc` (None before the first write).
    pub(crate) fn load_full(&self) -> Option<Arc<T>> {
        self.load().map(|p| p.arc().clone())
    }
}

#[allow(unsafe_code)]
impl<T> Drop for LatestCell<T> {
    fn drop(&mut self) {
        let mut p = *self.slots.get_mut();
        while !p.is_null() {
            // SAFETY: the cell's reference keeps `p` alive until the decrement below;
            // `next` is read before it.
            let (next, last) = unsafe {
                let next = (*p).next;
                (next, (*p).refs.fetch_sub(1, Ordering::Release) == 1)
            };
            if last {
                fence(Ordering::Acquire);
                // SAFETY: the count reached zero, so nobody else refers to the slot; it
                // was made by `Box::leak` in `CellWriter::new_slot`.
                drop(unsafe { Box::from_raw(p) });
            }
            p = next;
        }
    }
}

/// A pinned slot: its value cannot be rewritten while this lives (it may outlive the
/// cell; the last of the cell and the pins frees the slot).
pub(crate) struct Pinned<T> {
    slot: NonNull<Slot<T>>,
}

// SAFETY: a pin gives `&T` (needs `T: Sync`) and may drop the slot, and so the last
// `Arc<T>`, on its thread (needs `T: Send`).
#[allow(unsafe_code)]
unsafe impl<T: Send + Sync> Send for Pinned<T> {}
// SAFETY: as above; `&Pinned` only gives `&T`.
#[allow(unsafe_code)]
unsafe impl<T: Send + Sync> Sync for Pinned<T> {}

impl<T> Pinned<T> {
    /// The pinned value's `Arc`.
    #[allow(unsafe_code)]
    #[inline]
    pub(crate) fn arc(&self) -> &Arc<T> {
        // SAFETY: the pin keeps the slot alive, and the writer does not touch the value of
        // a pinned slot (module docs), so a shared reference is valid while `self` is.
        unsafe { &*self.slot.as_ref().value.get() }
    }
}

#[allow(unsafe_code)]
impl<T> Drop for Pinned<T> {
    #[inline]
    fn drop(&mut self) {
        // SAFETY: the pin holds a reference, so the slot is alive until the decrement.
        let last = unsafe { self.slot.as_ref() }
            .refs
            .fetch_sub(1, Ordering::Release)
            == 1;
        if last {
            fence(Ordering::Acquire);
            // SAFETY: the cell is gone and this was the last pin: nobody else refers to
            // the slot; it was made by `Box::leak` in `CellWriter::new_slot`.
            drop(unsafe { Box::from_raw(self.slot.as_ptr()) });
        }
    }
}

/// The write end of a cell. At most one exists per cell at a time.
pub(crate) struct CellWriter<T> {
    cell: Arc<LatestCell<T>>,
    /// Every slot of the cell (the writer's own copy of the list).
    slots: Vec<NonNull<Slot<T>>>,
    /// The slot this writer published last (null: none).
    published: *mut Slot<T>,
}

// SAFETY: the raw pointers are the cell's slots, which the `Arc` keeps alive; the writer
// is used from one thread at a time (`&mut self`), and `&CellWriter` gives no access.
#[allow(unsafe_code)]
unsafe impl<T: Send + Sync> Send for CellWriter<T> {}
// SAFETY: as above.
#[allow(unsafe_code)]
unsafe impl<T: Send + Sync> Sync for CellWriter<T> {}

impl<T> CellWriter<T> {
    /// A new, empty cell and its writer (infallible: nobody else has the cell yet).
    pub(crate) fn with_new_cell() -> (Arc<LatestCell<T>>, Self) {
        let cell = Arc::new(LatestCell::new());
        cell.writer_alive.store(true, Ordering::Release);
        let writer = CellWriter {
            cell: Arc::clone(&cell),
            slots: Vec::with_capacity(4),
            published: ptr::null_mut(),
        };
        (cell, writer)
    }

    /// The writer of `cell`; None while another writer of it is alive.
    #[allow(unsafe_code)]
    pub(crate) fn new(cell: Arc<LatestCell<T>>) -> Option<Self> {
        if cell.writer_alive.swap(true, Ordering::AcqRel) {
            return None;
        }
        let mut slots = Vec::with_capacity(4);
        let mut p = cell.slots.load(Ordering::Acquire);
        while let Some(s) = NonNull::new(p) {
            slots.push(s);
            // SAFETY: slots in the list live as long as the cell; `next` is fixed.
            p = unsafe { s.as_ref().next };
        }
        let published = cell.latest.load(Ordering::SeqCst);
        Some(CellWriter {
            cell,
            slots,
            published,
        })
    }

    /// A slot that is neither published nor pinned, preferring one whose `Arc` nobody
    /// else holds (so the value can be overwritten in place). When every free slot's
    /// value is still held (an observer such as a recorder, or a reader's
    /// `latest_arc`, keeps clones for a while), None makes the writer add a slot, up to
    /// [`MAX_RECYCLED_SLOTS`]; beyond that a held slot is given (its value is replaced:
    /// an allocation per write, as when recycling is impossible).
    #[allow(unsafe_code)]
    #[inline]
    fn free_slot(&self) -> Option<NonNull<Slot<T>>> {
        let mut held = None;
        for &s in &self.slots {
            // SAFETY: the cell keeps its slots alive.
            let slot = unsafe { s.as_ref() };
            if s.as_ptr() == self.published || slot.refs.load(Ordering::SeqCst) != 1 {
                continue;
            }
            // SAFETY: the slot is neither published nor pinned, so only this writer
            // accesses its value (module docs); this only reads the count of its `Arc`.
            let value = unsafe { &*slot.value.get() };
            if Arc::strong_count(value) == 1 {
                return Some(s);
            }
            held.get_or_insert(s);
        }
        if self.slots.len() < MAX_RECYCLED_SLOTS {
            None
        } else {
            held
        }
    }

    /// Publishes a new value and returns its `Arc`.
    ///
    /// `write` gets the `Arc` of a free slot (neither published nor read; a clone may
    /// still be held elsewhere, so go through [`Arc::get_mut`]) to overwrite in place
    /// (return None) or to replace (return Some). It gets None when every slot is in use;
    /// it must return Some then (a new slot is made for it), else nothing is published
    /// and None is returned.
    #[allow(unsafe_code)]
    #[inline]
    pub(crate) fn publish(
        &mut self,
        write: impl FnOnce(Option<&mut Arc<T>>) -> Option<Arc<T>>,
    ) -> Option<&Arc<T>> {
        let slot = match self.free_slot() {
            Some(s) => {
                // SAFETY: the slot is not published and not pinned (its count was 1
                // after this writer's last publish, module docs), and this is the only
                // writer, so nobody else accesses its value now.
                let value = unsafe { &mut *s.as_ref().value.get() };
                if let Some(fresh) = write(Some(value)) {
                    *value = fresh;
                }
                s
            }
            None => self.new_slot(write(None)?),
        };
        self.cell.latest.store(slot.as_ptr(), Ordering::SeqCst);
        self.published = slot.as_ptr();
        // SAFETY: the writer never rewrites the published slot, and `&mut self` is held
        // for the returned borrow, so the value stays as it is while the borrow lives.
        Some(unsafe { &*slot.as_ref().value.get() })
    }

    /// A new slot holding `value`, added to the cell's list.
    #[cold]
    fn new_slot(&mut self, value: Arc<T>) -> NonNull<Slot<T>> {
        let slot = NonNull::from(Box::leak(Box::new(Slot {
            refs: AtomicUsize::new(1),
            value: UnsafeCell::new(value),
            next: self.cell.slots.load(Ordering::Acquire),
        })));
        // Only this writer adds slots, so the head has not moved since the load above.
        self.cell.slots.store(slot.as_ptr(), Ordering::Release);
        self.slots.push(slot);
        slot
    }
}

impl<T> Drop for CellWriter<T> {
    fn drop(&mut self) {
        self.cell.writer_alive.store(false, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn put(w: &mut CellWriter<u64>, v: u64) {
        w.publish(|slot| match slot {
            Some(a) => match Arc::get_mut(a) {
                Some(x) => {
                    *x = v;
                    None
                }
                None => Some(Arc::new(v)),
            },
            None => Some(Arc::new(v)),
        });
    }

    #[test]
    fn two_slots_alternate_and_held_pins_add_slots() {
        let cell = Arc::new(LatestCell::new());
        let mut w = CellWriter::new(Arc::clone(&cell)).expect("first writer");
        assert!(cell.load().is_none());
        for v in 1..=10 {
            put(&mut w, v);
            assert_eq!(**cell.load().expect("written").arc(), v);
        }
        assert_eq!(w.slots.len(), 2);
        // Three pins held across writes: the writer adds slots, never waits.
        let held: Vec<Pinned<u64>> = (0..3)
            .map(|k| {
                put(&mut w, 100 + k);
                cell.load().expect("written")
            })
            .collect();
        put(&mut w, 200);
        assert_eq!(w.slots.len(), 4, "three pinned and one published");
        let vals: Vec<u64> = held.iter().map(|p| **p.arc()).collect();
        assert_eq!(vals, [100, 101, 102]);
        drop(held);
        for v in 300..310 {
            put(&mut w, v);
        }
        assert_eq!(w.slots.len(), 4, "freed slots are reused");
    }

    /// Like `put`, counting the writes that had to allocate a new `Arc`.
    fn put_counting(w: &mut CellWriter<u64>, v: u64, allocs: &mut u32) {
        w.publish(|slot| match slot.and_then(Arc::get_mut) {
            Some(x) => {
                *x = v;
                None
            }
            None => {
                *allocs += 1;
                Some(Arc::new(v))
            }
        });
    }

    #[test]
    fn values_held_for_a_few_writes_are_recycled_without_allocating() {
        let cell = Arc::new(LatestCell::new());
        let mut w = CellWriter::new(Arc::clone(&cell)).expect("writer");
        // An observer keeps a clone of each published value for three writes.
        let mut queue = std::collections::VecDeque::new();
        let mut allocs = 0;
        for v in 0..200 {
            put_counting(&mut w, v, &mut allocs);
            queue.push_back(Arc::clone(cell.load().expect("written").arc()));
            if queue.len() > 3 {
                queue.pop_front();
            }
        }
        assert!(w.slots.len() <= 5, "{} slots", w.slots.len());
        assert_eq!(
            allocs,
            w.slots.len() as u32,
            "one allocation per slot, then none"
        );
        // Values kept forever: the writer stops adding slots and replaces values.
        let mut kept = Vec::new();
        for v in 0..50 {
            put_counting(&mut w, v, &mut allocs);
            kept.push(Arc::clone(cell.load().expect("written").arc()));
        }
        assert_eq!(w.slots.len(), MAX_RECYCLED_SLOTS);
        let vals: Vec<u64> = kept.iter().map(|a| **a).collect();
        assert_eq!(
            vals,
            (0..50).collect::<Vec<_>>(),
            "held values are never overwritten"
        );
    }

    #[test]
    fn one_writer_at_a_time_and_a_later_writer_takes_over() {
        let cell = Arc::new(LatestCell::new());
        let mut w = CellWriter::new(Arc::clone(&cell)).expect("first writer");
        assert!(CellWriter::new(Arc::clone(&cell)).is_none());
        put(&mut w, 1);
        put(&mut w, 2);
        drop(w);
        let mut w2 = CellWriter::new(Arc::clone(&cell)).expect("after the first is gone");
        assert_eq!(w2.slots.len(), 2);
        put(&mut w2, 3);
        assert_eq!(**cell.load().expect("written").arc(), 3);
        assert_eq!(w2.slots.len(), 2, "the old slots are reused");
    }

    #[test]
    fn pins_outlive_the_cell() {
        let cell = Arc::new(LatestCell::new());
        let mut w = CellWriter::new(Arc::clone(&cell)).expect("writer");
        put(&mut w, 7);
        let pin = cell.load().expect("written");
        drop(w);
        drop(cell);
        assert_eq!(**pin.arc(), 7);
    }
}
