//! Behaviour tests of the independent-motion detector on sequences with known motion.

use rcs_vision::image::Image;
use rcs_vision::imo::{
    DetectionScore, ImoDetections, ImoDetector, ImoParams, PixelBox, match_boxes,
};
use rcs_vision::synthetic::{Affine2, Texture};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

/// Counts allocations of the thread that set `COUNTING` while it is set (the
/// node-cycle test; other tests run on other threads meanwhile).
struct Counting;

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

fn set_counting(on: bool) {
    COUNTING.with(|c| c.set(on));
}

#[allow(unsafe_code)]
// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

const W: usize = 192;
const H: usize = 160;

/// A camera approaching a textured wall (pure expansion about `foe`), optionally with a
/// textured square of side 28 moving left by 1.2 px per frame.
fn frame(k: usize, with_object: bool) -> (Image<u8>, PixelBox) {
    let wall = Texture::new(3, 16, 0.02, 0.08);
    let obj = Texture::new(9, 16, 0.03, 0.1);
    let zoom = Affine2::zoom_about(1.006, 90.0, 70.0)
        .power(k as i64)
        .and_then(|m| m.inverse())
        .unwrap();
    let (ox, oy) = (120.0 - 1.2 * k as f64, 60.0);
    let bbox = PixelBox {
        x0: ox as usize,
        y0: oy as usize,
        x1: ox as usize + 27,
        y1: oy as usize + 27,
    };
    let img = Image::from_fn(W, H, |x, y| {
        let (xf, yf) = (x as f64, y as f64);
        let v = if with_object && xf >= ox && xf < ox + 28.0 && yf >= oy && yf < oy + 28.0 {
            70.0 + 0.8 * (obj.sample(xf - ox, yf - oy) - 128.0)
        } else {
            let (u, w) = zoom.apply(xf, yf);
            wall.sample(u, w)
        };
        v.round().clamp(0.0, 255.0) as u8
    });
    (img, bbox)
}

fn params() -> ImoParams {
    ImoParams {
        compensate_rotation: false,
        ..Default::default()
    }
}

#[test]
fn nothing_moves_on_a_static_scene_seen_by_a_moving_camera() {
    let mut det = ImoDetector::new(params()).unwrap();
    let mut out = ImoDetections::new();
    let mut reported = 0;
    for k in 0..10 {
        det.process(&frame(k, false).0.view(), &mut out).unwrap();
        reported += out.objects.len();
    }
    assert_eq!(reported, 0, "objects reported on a static scene");
}

#[test]
fn finds_the_moving_object() {
    let mut det = ImoDetector::new(params()).unwrap();
    let mut out = ImoDetections::new();
    let mut score = DetectionScore::default();
    for k in 0..10 {
        let (f, bbox) = frame(k, true);
        det.process(&f.view(), &mut out).unwrap();
        if k >= 3 {
            let boxes: Vec<PixelBox> = out.objects.iter().map(|o| o.bbox).collect();
            score.add(&boxes, &[bbox], 0.3);
        }
    }
    assert!(score.recall() >= 0.8, "{score:?}");
    assert!(score.precision() >= 0.8, "{score:?}");
}

/// A static textured wall seen by a still camera, with two textured squares of side 28
/// side by side, both moving right, the left one at 1.2 and the right one at 2.6 px per
/// frame: they touch in the first frames and stay within `merge_gap` for several.
fn two_squares(k: usize) -> (Image<u8>, [PixelBox; 2]) {
    let wall = Texture::new(3, 16, 0.02, 0.08);
    let tex = Texture::new(9, 16, 0.03, 0.1);
    let xs = [100.0 + 1.2 * k as f64, 128.0 + 2.6 * k as f64];
    let oy = 60.0;
    let boxes = xs.map(|ox| PixelBox {
        x0: ox as usize,
        y0: oy as usize,
        x1: ox as usize + 27,
        y1: oy as usize + 27,
    });
    let img = Image::from_fn(W, H, |x, y| {
        let (xf, yf) = (x as f64, y as f64);
        let mut v = wall.sample(xf, yf);
        for ox in xs {
            if xf >= ox && xf < ox + 28.0 && yf >= oy && yf < oy + 28.0 {
                v = 70.0 + 0.8 * (tex.sample(xf - ox, yf - oy) - 128.0);
            }
        }
        v.round().clamp(0.0, 255.0) as u8
    });
    (img, boxes)
}

#[test]
fn touching_objects_moving_differently_are_split() {
    // The squares are smaller than most outdoor vehicles: a lower F threshold.
    let run = |split_motion_px: f32| {
        let mut det = ImoDetector::new(ImoParams {
            split_motion_px,
            split_f: 40.0,
            ..params()
        })
        .unwrap();
        let mut out = ImoDetections::new();
        let mut score = DetectionScore::default();
        for k in 0..8 {
            let (f, boxes) = two_squares(k);
            det.process(&f.view(), &mut out).unwrap();
            if k >= 3 {
                let found: Vec<PixelBox> = out.objects.iter().map(|o| o.bbox).collect();
                score.add(&found, &boxes, 0.5);
            }
        }
        score
    };
    let (split, merged) = (run(0.3), run(0.0));
    assert!(
        split.true_positives >= merged.true_positives + 4,
        "split {split:?}, not split {merged:?}"
    );
}

#[test]
fn box_matching_counts() {
    let a = PixelBox {
        x0: 0,
        y0: 0,
        x1: 9,
        y1: 9,
    };
    let b = PixelBox {
        x0: 5,
        y0: 0,
        x1: 14,
        y1: 9,
    };
    assert!((a.iou(&b) - 50.0 / 150.0).abs() < 1e-12);
    assert_eq!(match_boxes(&[a, b], &[a], 0.5), 1);
    let mut s = DetectionScore::default();
    s.add(&[a, b], &[a], 0.5);
    assert_eq!(
        (s.true_positives, s.false_positives, s.false_negatives),
        (1, 1, 0)
    );
    assert!((s.f1() - 2.0 / 3.0).abs() < 1e-12);
}

#[test]
fn bad_input_is_a_clear_error() {
    let mut det = ImoDetector::new(params()).unwrap();
    let mut out = ImoDetections::new();
    det.process(&Image::<u8>::new(96, 96).view(), &mut out)
        .unwrap();
    let e = det
        .process(&Image::<u8>::new(96, 80).view(), &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("frame 1"), "{e}");
    let mut p = ImoParams::default();
    assert!(p.set("blocks", "0").is_err());
    assert!(p.set("nope", "1").is_err());
    for key in ["split_motion_px", "split_f", "max_aspect"] {
        let e = ImoParams::default().set(key, "-1").unwrap_err().to_string();
        assert!(e.contains(key), "{e}");
    }
    // a value that parses but fails validation is not kept
    let mut p = ImoParams::default();
    assert!(p.set("split_f", "-1").is_err());
    assert_eq!(p.split_f, ImoParams::default().split_f);
}

/// Smallest truth vehicle scored, pixels.
const MIN_TRUTH_AREA: usize = 60;

/// The box vehicle `id` of frame `k` would cover if nothing hid it (its 3-D box's
/// corners projected, clipped to the frame); `None` when it is out of view.
fn unoccluded_box(
    scene: &rcs_vision::outdoor::OutdoorScene,
    k: usize,
    id: usize,
) -> Option<PixelBox> {
    let v = scene.vehicles(k).nth(id)?;
    let cam = scene.camera(k);
    let (w, h) = scene.size();
    let (c, s) = (v.heading_rad.cos(), v.heading_rad.sin());
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for (a, b, z) in [
        (0.5, 0.5, 0.0),
        (0.5, -0.5, 0.0),
        (-0.5, 0.5, 0.0),
        (-0.5, -0.5, 0.0),
        (0.5, 0.5, 1.0),
        (0.5, -0.5, 1.0),
        (-0.5, 0.5, 1.0),
        (-0.5, -0.5, 1.0),
    ] {
        let (l, wd) = (a * v.size_m[0], b * v.size_m[1]);
        let p = [
            v.position[0] + c * l - s * wd,
            v.position[1] + s * l + c * wd,
            z * v.size_m[2],
        ];
        let (u, q) = cam.project(&p)?;
        (x0, y0, x1, y1) = (x0.min(u), y0.min(q), x1.max(u), y1.max(q));
    }
    let clip = |v: f64, n: usize| v.round().clamp(0.0, n as f64 - 1.0) as usize;
    (x1 >= 0.0 && y1 >= 0.0 && x0 <= (w - 1) as f64 && y0 <= (h - 1) as f64).then(|| PixelBox {
        x0: clip(x0, w),
        y0: clip(y0, h),
        x1: clip(x1, w),
        y1: clip(y1, h),
    })
}

/// The truth of one outdoor frame: boxes that are scored, and boxes that count
/// neither way (vehicles under `MIN_TRUTH_AREA` pixels; with `ignore_occluded`
/// also vehicles whose visible box is less than half the box they would cover
/// unhidden, within the frame).
fn outdoor_truth(
    scene: &rcs_vision::outdoor::OutdoorScene,
    k: usize,
    labels: &Image<u8>,
    ignore_occluded: bool,
) -> (Vec<PixelBox>, Vec<PixelBox>) {
    let (mut scored, mut ignored) = (Vec::new(), Vec::new());
    for o in scene.truth_objects(&labels.view()) {
        let b = PixelBox {
            x0: o.x0,
            y0: o.y0,
            x1: o.x1,
            y1: o.y1,
        };
        let hidden = ignore_occluded
            && unoccluded_box(scene, k, o.id).is_some_and(|u| 2 * b.area() < u.area());
        if o.area < MIN_TRUTH_AREA || hidden {
            ignored.push(b);
        } else {
            scored.push(b);
        }
    }
    (scored, ignored)
}

/// The boxes of the detections that do not match an ignored truth vehicle.
fn scored_detections(out: &ImoDetections, ignored: &[PixelBox]) -> Vec<PixelBox> {
    out.objects
        .iter()
        .map(|o| o.bbox)
        .filter(|b| !ignored.iter().any(|s| s.iou(b) >= 0.5))
        .collect()
}

/// The outdoor scene of a seed (1 to 3 vehicles).
fn outdoor_scene(seed: u64) -> rcs_vision::outdoor::OutdoorScene {
    use rcs_vision::outdoor::{OutdoorParams, OutdoorScene};
    OutdoorScene::new(OutdoorParams {
        seed,
        vehicles: 1 + (seed % 3) as usize,
        ..Default::default()
    })
    .unwrap()
}

/// Object-level counts of the detector on one generated outdoor sequence: detections
/// against the scored truth boxes ([`outdoor_truth`]), matched at IoU >= 0.5, on
/// frames `WARM_UP..frames`; a detection matching an ignored truth vehicle counts
/// neither way. Returns the strict score and the score with heavily occluded
/// vehicles ignored.
fn outdoor_score(seed: u64, frames: usize, params: &ImoParams) -> [DetectionScore; 2] {
    const WARM_UP: usize = 4;
    let scene = outdoor_scene(seed);
    let mut det = ImoDetector::new(params.clone()).unwrap();
    let mut out = ImoDetections::new();
    let mut score = [DetectionScore::default(); 2];
    for k in 0..frames {
        let (f, labels) = scene.render(k);
        det.process(&f.view(), &mut out).unwrap();
        if k < WARM_UP {
            continue;
        }
        for (i, sc) in score.iter_mut().enumerate() {
            let (scored, ignored) = outdoor_truth(&scene, k, &labels, i == 1);
            sc.add(&scored_detections(&out, &ignored), &scored, 0.5);
        }
    }
    score
}

/// Parameters from `RCS_IMO_SET="key=value,key=value"` over the defaults.
fn params_from_env() -> ImoParams {
    let mut p = ImoParams::default();
    if let Ok(s) = std::env::var("RCS_IMO_SET") {
        for kv in s.split(',').filter(|kv| !kv.is_empty()) {
            let (k, v) = kv.split_once('=').expect("key=value");
            p.set(k, v).unwrap();
        }
    }
    p
}

/// The F1 table over 20 seeds: odd seeds were used for tuning, even seeds were not.
/// `cargo test -p rcs-vision --test imo -- --ignored --nocapture outdoor_f1_table`
/// (`RCS_IMO_SET` overrides parameters, `RCS_IMO_FRAMES` the frames per seed).
#[test]
#[ignore = "about 60 s: the full table"]
fn outdoor_f1_table() {
    let params = params_from_env();
    let frames: usize = std::env::var("RCS_IMO_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(30);
    // [strict, occluded ignored] x [tuned, held out]
    let mut halves = [[DetectionScore::default(); 2]; 2];
    println!("seed  half    tp  fp  fn  precision recall f1   (occluded ignored: f1)");
    let only_odd = std::env::var("RCS_IMO_SEEDS").is_ok_and(|v| v == "odd");
    for seed in (1..=20u64).filter(|s| !only_odd || s % 2 == 1) {
        let both = outdoor_score(seed, frames, &params);
        let half = (seed % 2 == 0) as usize;
        for (m, s) in both.iter().enumerate() {
            let hs = &mut halves[m][half];
            hs.true_positives += s.true_positives;
            hs.false_positives += s.false_positives;
            hs.false_negatives += s.false_negatives;
        }
        let s = both[0];
        println!(
            "{seed:4}  {}  {:4} {:3} {:3}  {:.3}     {:.3}  {:.3}  ({:.3})",
            ["tuned", "held "][half],
            s.true_positives,
            s.false_positives,
            s.false_negatives,
            s.precision(),
            s.recall(),
            s.f1(),
            both[1].f1()
        );
    }
    let fp: usize = (1..=20)
        .map(|seed| outdoor_static_reports(seed, frames, &params))
        .sum();
    println!("scenes without vehicles, seeds 1-20: {fp} objects reported");
    for (m, metric) in ["strict", "heavily occluded vehicles ignored"]
        .iter()
        .enumerate()
    {
        for (name, s) in ["tuned (odd seeds)", "held out (even seeds)"]
            .iter()
            .zip(&halves[m])
        {
            println!(
                "{metric}, {name}: precision {:.3} recall {:.3} f1 {:.3} ({s:?})",
                s.precision(),
                s.recall(),
                s.f1()
            );
        }
    }
}

mod node {
    use super::*;
    use rcs_core::*;
    use rcs_vision::nodes::imo::{ImoNode, ImoNodeParams};

    /// Writes frame `cycle % 12` of the approach-with-a-moving-square sequence.
    struct Source {
        frames: Vec<Image<u8>>,
        out: Option<Writer<Image<u8>>>,
    }

    impl SensoryProcessing for Source {
        fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
            self.out = Some(ports.writer("out")?);
            Ok(())
        }
        fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
            let f = self.frames[ctx.cycle() as usize % self.frames.len()].clone();
            if let Some(w) = &mut self.out {
                w.write(ctx.now(), f);
            }
            Ok(())
        }
    }

    fn source() -> NodeDecl {
        let frames = (0..12).map(|k| frame(k, true).0).collect();
        NodeDecl::sp(Source { frames, out: None }).writes::<Image<u8>>("out")
    }

    fn levels() -> HierarchyConfig {
        HierarchyConfig::new("imo").level(Level::Prim, PeriodSpec::Millis(50.0))
    }

    #[test]
    fn imo_node_writes_detections_of_the_moving_square() {
        let mut registry = Registry::with_builtins();
        rcs_vision::nodes::imo::register(&mut registry).unwrap();
        let h = levels()
            .node(NodeConfig::decl("camera", source(), Level::Prim).wire("out", "frame"))
            .node(
                NodeConfig::kind("imo", "imo_detector", Level::Prim)
                    .params(Params::ron("(imo: (compensate_rotation: false))"))
                    .wire("image", "frame")
                    .wire("detections", "movers"),
            )
            .build(&registry)
            .unwrap();
        let mut sim = SimExecutor::new(h);
        sim.run_for(Duration::from_millis(50 * 10));
        let d = sim
            .blackboard()
            .latest::<Arc<ImoDetections>>("movers")
            .unwrap()
            .unwrap();
        assert_eq!(d.value.frame_index, 9);
        assert_eq!(d.value.mask.size(), (W, H));
        let truth = frame(9, true).1;
        let best = d
            .value
            .objects
            .iter()
            .map(|o| o.bbox.iou(&truth))
            .fold(0.0, f64::max);
        assert!(best >= 0.3, "{:?}", d.value.objects);
        let o = &d.value.objects[0];
        assert!(o.confidence > 0.0 && o.confidence <= 1.0 && o.mean_residual_px > 0.0);
        let (cx, cy) = o.centroid;
        assert!(cx >= o.bbox.x0 as f64 && cx <= o.bbox.x1 as f64 && cy >= o.bbox.y0 as f64);
    }

    #[test]
    fn imo_node_bad_params_name_the_field() {
        let mut registry = Registry::with_builtins();
        rcs_vision::nodes::imo::register(&mut registry).unwrap();
        let err = levels()
            .node(
                NodeConfig::kind("imo", "imo_detector", Level::Prim)
                    .params(Params::ron("(imo: (persistence: 2.0))"))
                    .wire("image", "frame"),
            )
            .external("frame")
            .build(&registry)
            .err()
            .expect("an out-of-range value is an error");
        assert!(err.to_string().contains("persistence"), "{err}");
    }

    /// Runs `inner`, counting its allocations after 20 cycles.
    struct Counted<N>(N);

    impl<N: SensoryProcessing> SensoryProcessing for Counted<N> {
        fn configure(&mut self, ports: &mut Ports<'_>) -> Result<(), NodeError> {
            self.0.configure(ports)
        }
        fn start(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
            self.0.start(ctx)
        }
        fn cycle(&mut self, ctx: &mut Context<'_>) -> Result<(), NodeError> {
            set_counting(ctx.cycle() >= 20);
            let r = self.0.cycle(ctx);
            set_counting(false);
            r
        }
    }

    #[test]
    fn warmed_up_imo_node_cycles_do_not_allocate() {
        // The counter sees an allocation while counting.
        set_counting(true);
        let probe = std::hint::black_box(vec![1u8; 16]);
        set_counting(false);
        assert!(ALLOCS.swap(0, Ordering::Relaxed) >= 1);
        drop(probe);
        let node = ImoNode::new(ImoNodeParams {
            width: W,
            height: H,
            ..Default::default()
        })
        .unwrap();
        let h = levels()
            .node(NodeConfig::decl("camera", source(), Level::Prim).wire("out", "frame"))
            .node(
                NodeConfig::decl(
                    "imo",
                    NodeDecl::sp(Counted(node))
                        .reads::<Image<u8>>("image")
                        .writes::<Arc<ImoDetections>>("detections"),
                    Level::Prim,
                )
                .wire("image", "frame"),
            )
            .build(&Registry::new())
            .unwrap();
        let mut sim = SimExecutor::new(h);
        sim.run_for(Duration::from_millis(50 * 36));
        let d = sim
            .blackboard()
            .latest::<Arc<ImoDetections>>("detections")
            .unwrap()
            .unwrap();
        assert_eq!(d.value.frame_index, 35);
        assert_eq!(
            ALLOCS.load(Ordering::Relaxed),
            0,
            "allocations in warm cycles"
        );
    }
}

/// Objects reported on frames `4..frames` of an outdoor sequence without vehicles.
fn outdoor_static_reports(seed: u64, frames: usize, params: &ImoParams) -> usize {
    use rcs_vision::outdoor::{OutdoorParams, OutdoorScene};
    let scene = OutdoorScene::new(OutdoorParams {
        seed,
        vehicles: 0,
        ..Default::default()
    })
    .unwrap();
    let mut det = ImoDetector::new(params.clone()).unwrap();
    let mut out = ImoDetections::new();
    let mut reported = 0;
    for k in 0..frames {
        det.process(&scene.render(k).0.view(), &mut out).unwrap();
        if k >= 4 {
            reported += out.objects.len();
            if std::env::var("RCS_IMO_VERBOSE").is_ok() && !out.objects.is_empty() {
                // The horizon row of the unshaken camera (pitched down 4 degrees).
                let cam = scene.camera(k);
                let hor = cam.intrinsics.cy - cam.intrinsics.focal_px * 4f64.to_radians().tan();
                let boxes: Vec<PixelBox> = out.objects.iter().map(|o| o.bbox).collect();
                println!("static seed {seed} frame {k}: horizon {hor:.0}, {boxes:?}");
            }
        }
    }
    reported
}

#[test]
fn outdoor_static_scene_seen_from_a_moving_camera() {
    for seed in [2u64, 3] {
        let n = outdoor_static_reports(seed, 16, &ImoParams::default());
        assert_eq!(n, 0, "seed {seed}: objects on a scene without vehicles");
    }
}

#[test]
fn outdoor_vehicles_are_found() {
    // Seed 7 is one of the tuning seeds (one vehicle crossing the view).
    let s = outdoor_score(7, 20, &ImoParams::default())[0];
    assert!(s.f1() >= 0.6, "{s:?}");
}

/// Error classes of the detector on the tuned (odd) seeds: each missed truth vehicle
/// and each false detection by its cause.
/// `cargo test -p rcs-vision --release --test imo -- --ignored --nocapture outdoor_error_classes`
#[test]
#[ignore = "diagnostic, about 10 s"]
fn outdoor_error_classes() {
    let params = params_from_env();
    let ignore_occluded = std::env::var("RCS_IMO_OCCLUDED").is_ok_and(|v| v == "ignore");
    // `RCS_IMO_SEEDS`: `even`, `odd` (the default) or a list such as `5,11`.
    let seeds: Vec<u64> = match std::env::var("RCS_IMO_SEEDS").as_deref() {
        Ok("even") => (2..=20).step_by(2).collect(),
        Ok(list) if list.split(',').all(|s| s.parse::<u64>().is_ok()) => {
            list.split(',').filter_map(|s| s.parse().ok()).collect()
        }
        _ => (1..=20).step_by(2).collect(),
    };
    // Misses: not detected, fragment (overlapping detections all smaller than half
    // the truth), too big (the overlapping detection holds the truth but IoU < 0.5),
    // merged (a detection overlapping two truth vehicles), other (misplaced, wrong
    // shape). False detections: on no vehicle (above / below the horizon row), on a
    // vehicle but not matched.
    let mut miss = [0usize; 5];
    let mut fals = [0usize; 3];
    let mut tp = 0;
    let mut truth_overlap = 0;
    let mut ratios: Vec<(f64, f64)> = Vec::new();
    for seed in seeds {
        let scene = outdoor_scene(seed);
        let mut det = ImoDetector::new(params.clone()).unwrap();
        let mut out = ImoDetections::new();
        for k in 0..30 {
            let (f, labels) = scene.render(k);
            det.process(&f.view(), &mut out).unwrap();
            if k < 4 {
                continue;
            }
            let (big, small) = outdoor_truth(&scene, k, &labels, ignore_occluded);
            let dets = scored_detections(&out, &small);
            // The horizon row of the unshaken camera (pitched down 4 degrees).
            let cam = scene.camera(k);
            let hor = cam.intrinsics.cy - cam.intrinsics.focal_px * 4f64.to_radians().tan();
            let matched_t: Vec<bool> = big
                .iter()
                .map(|t| dets.iter().any(|d| d.iou(t) >= 0.5))
                .collect();
            tp += matched_t.iter().filter(|&&m| m).count();
            for (i, a) in big.iter().enumerate() {
                for b in &big[i + 1..] {
                    if a.iou(b) > 0.0 {
                        truth_overlap += 1;
                    }
                }
            }
            if std::env::var("RCS_IMO_DUMP").is_ok_and(|v| v == format!("{seed}:{k}")) {
                dump_pgm("/tmp/imo3_frame.pgm", f.width(), f.height(), f.as_slice());
                let ev = det.evidence();
                let (w, h) = ev.size();
                let px: Vec<u8> = (0..h)
                    .flat_map(|y| {
                        ev.row(y)
                            .iter()
                            .map(|&e| (e * 400.0).min(255.0) as u8)
                            .collect::<Vec<_>>()
                    })
                    .collect();
                dump_pgm("/tmp/imo3_ev.pgm", w, h, &px);
                dump_pgm(
                    "/tmp/imo3_mask.pgm",
                    f.width(),
                    f.height(),
                    out.mask.as_slice(),
                );
                let lab: Vec<u8> = labels.as_slice().iter().map(|&l| l * 80).collect();
                dump_pgm("/tmp/imo3_truth.pgm", f.width(), f.height(), &lab);
            }
            if std::env::var("RCS_IMO_VERBOSE").is_ok() {
                println!("seed {seed} frame {k}: truth {big:?}\n   dets {dets:?}");
            }
            for (t, &m) in big.iter().zip(&matched_t) {
                let over: Vec<&PixelBox> = dets.iter().filter(|d| d.iou(t) > 0.0).collect();
                for d in &over {
                    let dh = (d.y1 + 1 - d.y0) as f64 / (t.y1 + 1 - t.y0) as f64;
                    let dw = (d.x1 + 1 - d.x0) as f64 / (t.x1 + 1 - t.x0) as f64;
                    ratios.push((dw, dh));
                }
                if m {
                    continue;
                }
                let class = if over.is_empty() {
                    0
                } else if over
                    .iter()
                    .any(|d| big.iter().filter(|t2| d.iou(t2) > 0.0).count() > 1)
                {
                    3
                } else if over.iter().all(|d| d.area() * 2 < t.area()) {
                    1
                } else if over.iter().any(|d| d.area() > t.area()) {
                    2
                } else {
                    4
                };
                miss[class] += 1;
            }
            for d in &dets {
                if big.iter().any(|t| d.iou(t) >= 0.5) {
                    continue;
                }
                if big.iter().any(|t| d.iou(t) > 0.0) {
                    fals[2] += 1;
                } else if (d.y0 as f64) < hor + 12.0 {
                    fals[0] += 1;
                } else {
                    fals[1] += 1;
                }
            }
        }
    }
    println!(
        "tp {tp}; misses: not detected {}, fragment {}, too big {}, merged {}, other {}",
        miss[0], miss[1], miss[2], miss[3], miss[4]
    );
    println!("pairs of truth boxes that overlap: {truth_overlap}");
    println!(
        "false: near/above horizon {}, ground {}, on a vehicle unmatched {}",
        fals[0], fals[1], fals[2]
    );
    let mut ws: Vec<f64> = ratios.iter().map(|r| r.0).collect();
    let mut hs: Vec<f64> = ratios.iter().map(|r| r.1).collect();
    ws.sort_by(f64::total_cmp);
    hs.sort_by(f64::total_cmp);
    let q = |v: &[f64], f: f64| v.get((v.len() as f64 * f) as usize).copied().unwrap_or(0.0);
    println!(
        "overlapping detection / truth: width q25 {:.2} q50 {:.2} q75 {:.2}; height q25 {:.2} q50 {:.2} q75 {:.2}",
        q(&ws, 0.25),
        q(&ws, 0.5),
        q(&ws, 0.75),
        q(&hs, 0.25),
        q(&hs, 0.5),
        q(&hs, 0.75)
    );
}

fn dump_pgm(path: &str, w: usize, h: usize, px: &[u8]) {
    let mut b = format!("P5\n{w} {h}\n255\n").into_bytes();
    b.extend_from_slice(px);
    std::fs::write(path, b).unwrap();
}
