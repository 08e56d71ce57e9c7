//! Recording costs the cycle thread no allocation per write: with a hierarchy recorder
//! installed, a level of 20 small writers and one 256x256 image writer allocates at most
//! the one-time growth of each entry's buffer pool (the observer's hand-off is two `Arc`
//! clones and a push onto a bounded queue; the blackboard recycles the buffers the
//! recorder lets go of). Without a recorder it allocates nothing at all.
#![allow(unsafe_code)] // a counting global allocator

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use rcs_core::blackboard::Writer;
use rcs_core::{
    Context, HierarchyConfig, Level, NodeConfig, NodeDecl, NodeError, Ports, Registry,
    SensoryProcessing, SimExecutor,
};
use rcs_log::observe::{Encoders, HierarchyRecorder, RecordOptions};
use rcs_log::schema::encode_image_parts;
use rcs_log::{ChannelKind, ImageEncoding, PixelFormat, RecorderConfig};

struct Counting;
static ALLOCS: AtomicU64 = AtomicU64::new(0);
thread_local!(static WATCH: Cell<bool> = const { Cell::new(false) });

fn count() {
    if WATCH.with(Cell::get) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator, only counting calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(l) }
    }
    unsafe fn alloc_zeroed(&self, l: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(p, l, n) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static A: Counting = Counting;

struct Frame(Vec<u8>);

fn encode(f: &Frame, t: u64, i: ImageEncoding, out: &mut Vec<u8>) -> Result<(), String> {
    encode_image_parts(256, 256, PixelFormat::Mono8, "camera", &f.0, t, i, out)
}

struct Camera(Option<Writer<Frame>>);

impl SensoryProcessing for Camera {
    fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
        self.0 = Some(ports.writer("image")?);
        Ok(())
    }
    fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
        let v = ctx.cycle() as u8;
        if let Some(w) = &mut self.0 {
            w.write_reusing(ctx.now(), || Frame(vec![0; 256 * 256]), |f| f.0.fill(v));
        }
        Ok(())
    }
}

/// Allocations on this thread over 300 simulated 1 ms steps after 100 of warm-up, with
/// the writer given 2 ms of wall time per step.
fn allocations(record: bool) -> anyhow::Result<u64> {
    let mut r = Registry::with_builtins();
    r.register("camera", |_p| {
        Ok(NodeDecl::sp(Camera(None)).writes::<Frame>("image"))
    })?;
    let mut cfg = HierarchyConfig::new("alloc")
        .level(Level::Servo, rcs_core::PeriodSpec::Millis(1.0))
        .node(NodeConfig::kind("camera", "camera", Level::Servo).wire("image", "camera"));
    for k in 0..20 {
        cfg = cfg.node(
            NodeConfig::kind(&format!("axis{k}"), "counter", Level::Servo)
                .wire("out", &format!("axis{k}")),
        );
    }
    let h = cfg.build(&r)?;
    let dir = tempfile::tempdir()?;
    let mut enc = Encoders::with_builtins();
    enc.custom::<Frame>(ChannelKind::RawImage, encode);
    let rec = if record {
        Some(HierarchyRecorder::start(
            &h,
            dir.path().join("a.mcap"),
            RecorderConfig {
                compression: rcs_log::Compression::None,
                ..RecorderConfig::default()
            },
            &enc,
            &RecordOptions {
                skip_links: true,
                ..RecordOptions::default()
            },
        )?)
    } else {
        None
    };
    let mut sim = SimExecutor::new(h);
    let step = |sim: &mut SimExecutor| {
        sim.run_for(Duration::from_millis(1));
        std::thread::sleep(Duration::from_millis(2));
    };
    for _ in 0..100 {
        step(&mut sim);
    }
    let before = ALLOCS.load(Ordering::Relaxed);
    WATCH.with(|w| w.set(true));
    for _ in 0..300 {
        step(&mut sim);
    }
    WATCH.with(|w| w.set(false));
    let n = ALLOCS.load(Ordering::Relaxed) - before;
    if let Some(rec) = rec {
        let report = rec.finish()?;
        assert!(report.total_written() >= 400 * 21, "{report:?}");
    }
    Ok(n)
}

#[test]
fn recording_does_not_allocate_on_the_cycle_thread() -> anyhow::Result<()> {
    let alone = allocations(false)?;
    let recording = allocations(true)?;
    println!("allocations in 300 cycles of 21 writes: alone {alone}, recording {recording}");
    assert_eq!(alone, 0);
    // At most the one-time growth of 21 pools to 8 slots (a slot, its `Arc`, the list),
    // far below one allocation per write (6,300).
    assert!(recording <= 21 * 8 * 3, "{recording} allocations");
    Ok(())
}
