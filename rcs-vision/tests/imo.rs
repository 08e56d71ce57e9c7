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
    let mut p = ImoParams::default();
    p.set("far_prior", "true").unwrap();
    assert!(p.far_prior);
    let e = p.set("far_prior", "maybe").unwrap_err().to_string();
    assert!(e.contains("far_prior"), "{e}");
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
        .filter(|s| !only_odd || s % 2 == 1)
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
        let (f, labels) = scene.render(k);
        det.process(&f.view(), &mut out).unwrap();
        if std::env::var("RCS_IMO_DUMP").is_ok_and(|v| v == format!("static {seed}:{k}")) {
            dump_frame(&f, &labels, &det, &out);
        }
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
    let far_prior = ImoParams {
        far_prior: true,
        ..Default::default()
    };
    for seed in [2u64, 3] {
        for p in [&ImoParams::default(), &far_prior] {
            let n = outdoor_static_reports(seed, 16, p);
            assert_eq!(n, 0, "seed {seed}: objects on a scene without vehicles");
        }
    }
}

#[test]
fn outdoor_vehicles_are_found() {
    // Seed 7 is one of the tuning seeds (one vehicle crossing the view).
    let s = outdoor_score(7, 20, &ImoParams::default())[0];
    assert!(s.f1() >= 0.6, "{s:?}");
}

/// The image motion (full-resolution pixels per frame) vehicle `id` makes in frame
/// `k` by its own motion: its centre now against where it was a frame ago, both seen by
/// the current camera.
fn own_motion_px(scene: &rcs_vision::outdoor::OutdoorScene, k: usize, id: usize) -> f64 {
    let (Some(now), Some(before)) = (
        scene.vehicles(k).nth(id),
        scene.vehicles(k.saturating_sub(1)).nth(id),
    ) else {
        return 0.0;
    };
    let cam = scene.camera(k);
    let z = now.size_m[2] / 2.0;
    match (
        cam.project(&[now.position[0], now.position[1], z]),
        cam.project(&[before.position[0], before.position[1], z]),
    ) {
        (Some(a), Some(b)) => (a.0 - b.0).hypot(a.1 - b.1),
        _ => 0.0,
    }
}

/// Greedy one-to-one matching at IoU >= 0.5 as [`match_boxes`] does: which detections
/// and which truth boxes are matched.
fn one_to_one(dets: &[PixelBox], truth: &[PixelBox]) -> (Vec<bool>, Vec<bool>) {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, d) in dets.iter().enumerate() {
        for (j, t) in truth.iter().enumerate() {
            if d.iou(t) >= 0.5 {
                pairs.push((d.iou(t), i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let (mut md, mut mt) = (vec![false; dets.len()], vec![false; truth.len()]);
    for (_, i, j) in pairs {
        if !md[i] && !mt[j] {
            md[i] = true;
            mt[j] = true;
        }
    }
    assert_eq!(
        md.iter().filter(|&&m| m).count(),
        match_boxes(dets, truth, 0.5)
    );
    (md, mt)
}

/// The classes of errors of [`outdoor_error_classes`].
const MISS_CLASSES: [&str; 7] = [
    "not detected (no overlapping detection)",
    "merged, hidden behind the other (occluded)",
    "merged, both visible (not occluded)",
    "box too big, IoU 0.3-0.5",
    "box too small, IoU 0.3-0.5",
    "fragment (best IoU < 0.3, smaller)",
    "other (IoU < 0.3, larger or misplaced)",
];
const FALSE_CLASSES: [&str; 3] = [
    "near the horizon, on no vehicle",
    "below the horizon, on no vehicle",
    "second detection on a found vehicle",
];

/// Error classes of the detector on generated outdoor sequences, with the F1 each class
/// costs: every missed truth vehicle by what the detections near it do, each false
/// detection that overlaps a missed vehicle charged to that vehicle's class, the others
/// by where they are; the misses also by occlusion (visible box under half the box the
/// vehicle would cover unhidden, and under 40 visible pixels) and by own motion (under
/// 0.5 px per frame). "F1 if fixed" is the half's F1 with the class's misses found and
/// its false detections gone.
/// `cargo test -p rcs-vision --release --test imo -- --ignored --nocapture outdoor_error_classes`
/// (`RCS_IMO_SEEDS`: `even`, `odd`, `all`, the default, or a list such as `5,11`).
#[test]
#[ignore = "diagnostic, about 60 s"]
fn outdoor_error_classes() {
    let params = params_from_env();
    let ignore_occluded = std::env::var("RCS_IMO_OCCLUDED").is_ok_and(|v| v == "ignore");
    let seeds: Vec<u64> = match std::env::var("RCS_IMO_SEEDS").as_deref() {
        Ok("even") => (2..=20).step_by(2).collect(),
        Ok("odd") => (1..=20).step_by(2).collect(),
        Ok(list) if list.split(',').all(|s| s.parse::<u64>().is_ok()) => {
            list.split(',').filter_map(|s| s.parse().ok()).collect()
        }
        _ => (1..=20).collect(),
    };
    // Per half (odd: tuned, even: held out).
    #[derive(Default, Clone, Copy)]
    struct Table {
        tp: usize,
        fp: usize,
        miss: [usize; 7],
        miss_fp: [usize; 7],
        occluded: [usize; 7],
        sliver: [usize; 7],
        slow: [usize; 7],
        fals: [usize; 3],
        iou_hist: [usize; 5],
    }
    let mut tables = [Table::default(); 2];
    for seed in seeds {
        let t = &mut tables[(seed % 2 == 0) as usize];
        let scene = outdoor_scene(seed);
        let mut det = ImoDetector::new(params.clone()).unwrap();
        let mut out = ImoDetections::new();
        for k in 0..30 {
            let (f, labels) = scene.render(k);
            det.process(&f.view(), &mut out).unwrap();
            if k < 4 {
                continue;
            }
            let objs: Vec<_> = scene
                .truth_objects(&labels.view())
                .into_iter()
                .filter(|o| o.area >= MIN_TRUTH_AREA)
                .collect();
            let (big, small) = outdoor_truth(&scene, k, &labels, ignore_occluded);
            let dets = scored_detections(&out, &small);
            // The truth objects behind `big`, in the same order.
            let info: Vec<_> = big
                .iter()
                .map(|b| {
                    objs.iter()
                        .find(|o| (o.x0, o.y0, o.x1, o.y1) == (b.x0, b.y0, b.x1, b.y1))
                        .copied()
                })
                .collect();
            // The horizon row of the unshaken camera (pitched down 4 degrees).
            let cam = scene.camera(k);
            let hor = cam.intrinsics.cy - cam.intrinsics.focal_px * 4f64.to_radians().tan();
            let (matched_d, matched_t) = one_to_one(&dets, &big);
            t.tp += matched_t.iter().filter(|&&m| m).count();
            if std::env::var("RCS_IMO_DUMP").is_ok_and(|v| v == format!("{seed}:{k}")) {
                dump_frame(&f, &labels, &det, &out);
            }
            if std::env::var("RCS_IMO_VERBOSE").is_ok() {
                let own: Vec<String> = info
                    .iter()
                    .map(|o| {
                        o.map_or("?".into(), |o| {
                            let u = unoccluded_box(&scene, k, o.id).map_or(0, |u| u.area());
                            format!(
                                "id {} area {} unhidden {u} own {:.2}",
                                o.id,
                                o.area,
                                own_motion_px(&scene, k, o.id)
                            )
                        })
                    })
                    .collect();
                println!("seed {seed} frame {k}: truth {big:?} {own:?}\n   dets {dets:?}");
            }
            let mut class_of = vec![usize::MAX; big.len()];
            for (ti, (tb, &m)) in big.iter().zip(&matched_t).enumerate() {
                if m {
                    continue;
                }
                let over: Vec<&PixelBox> = dets.iter().filter(|d| d.iou(tb) > 0.0).collect();
                let best = over.iter().map(|d| d.iou(tb)).fold(0.0, f64::max);
                let covers_other = |d: &PixelBox| {
                    big.iter().enumerate().any(|(j, o)| {
                        j != ti && {
                            let x0 = d.x0.max(o.x0);
                            let x1 = d.x1.min(o.x1);
                            let y0 = d.y0.max(o.y0);
                            let y1 = d.y1.min(o.y1);
                            x1 >= x0 && y1 >= y0 && 5 * (x1 + 1 - x0) * (y1 + 1 - y0) > o.area()
                        }
                    })
                };
                let best_d = over
                    .iter()
                    .copied()
                    .max_by(|a, b| a.iou(tb).total_cmp(&b.iou(tb)));
                let o = info[ti];
                let unhidden = o.and_then(|o| unoccluded_box(&scene, k, o.id));
                let hidden = unhidden.is_some_and(|u| 2 * tb.area() < u.area());
                let class = match best_d {
                    None => 0,
                    Some(d) if covers_other(d) && hidden => 1,
                    Some(d) if covers_other(d) => 2,
                    Some(d) if best >= 0.3 && d.area() > tb.area() => 3,
                    Some(_) if best >= 0.3 => 4,
                    Some(_) if over.iter().all(|d| d.area() < tb.area()) => 5,
                    Some(_) => 6,
                };
                t.iou_hist[((best * 10.0) as usize).min(4)] += 1;
                class_of[ti] = class;
                t.miss[class] += 1;
                if hidden {
                    t.occluded[class] += 1;
                }
                if o.is_some_and(|o| o.area < 40 + MIN_TRUTH_AREA) {
                    t.sliver[class] += 1;
                }
                if o.is_some_and(|o| own_motion_px(&scene, k, o.id) < 0.5) {
                    t.slow[class] += 1;
                }
            }
            for (d, _) in dets.iter().zip(&matched_d).filter(|(_, m)| !**m) {
                t.fp += 1;
                let missed = big
                    .iter()
                    .enumerate()
                    .filter(|&(i, tb)| !matched_t[i] && d.iou(tb) > 0.0)
                    .max_by(|a, b| d.iou(a.1).total_cmp(&d.iou(b.1)));
                if let Some((i, _)) = missed {
                    t.miss_fp[class_of[i]] += 1;
                } else if big.iter().any(|tb| d.iou(tb) > 0.0) {
                    t.fals[2] += 1;
                } else if (d.y0 as f64) < hor + 12.0 {
                    t.fals[0] += 1;
                } else {
                    t.fals[1] += 1;
                }
            }
        }
    }
    let f1 = |tp: usize, fp: usize, fnn: usize| 2.0 * tp as f64 / (2 * tp + fp + fnn).max(1) as f64;
    for (half, t) in ["tuned (odd seeds)", "held out (even seeds)"]
        .iter()
        .zip(&tables)
    {
        let fnn: usize = t.miss.iter().sum();
        if t.tp + t.fp + fnn == 0 {
            continue;
        }
        println!(
            "{half}: tp {} fp {} fn {fnn}, f1 {:.3}; best IoU of the misses by tenths {:?}",
            t.tp,
            t.fp,
            f1(t.tp, t.fp, fnn),
            t.iou_hist
        );
        println!(
            "  misses                                              n  (occl sliver slow)  its fp  f1 if fixed"
        );
        for (c, name) in MISS_CLASSES.iter().enumerate() {
            println!(
                "  {name:50} {:4}  ({:4} {:4} {:4})  {:4}   {:.3}",
                t.miss[c],
                t.occluded[c],
                t.sliver[c],
                t.slow[c],
                t.miss_fp[c],
                f1(t.tp + t.miss[c], t.fp - t.miss_fp[c], fnn - t.miss[c])
            );
        }
        for (c, name) in FALSE_CLASSES.iter().enumerate() {
            println!(
                "  false: {name:43} {:4}                            {:.3}",
                t.fals[c],
                f1(t.tp, t.fp - t.fals[c], fnn)
            );
        }
    }
}

/// Writes the frame, the evidence, the mask and the truth labels as PGM files
/// `/tmp/imo_{frame,ev,mask,truth}.pgm`.
fn dump_frame(f: &Image<u8>, labels: &Image<u8>, det: &ImoDetector, out: &ImoDetections) {
    dump_pgm("/tmp/imo_frame.pgm", f.width(), f.height(), f.as_slice());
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
    dump_pgm("/tmp/imo_ev.pgm", w, h, &px);
    dump_pgm(
        "/tmp/imo_mask.pgm",
        f.width(),
        f.height(),
        out.mask.as_slice(),
    );
    let lab: Vec<u8> = labels.as_slice().iter().map(|&l| l * 80).collect();
    dump_pgm("/tmp/imo_truth.pgm", f.width(), f.height(), &lab);
}

fn dump_pgm(path: &str, w: usize, h: usize, px: &[u8]) {
    let mut b = format!("P5\n{w} {h}\n255\n").into_bytes();
    b.extend_from_slice(px);
    std::fs::write(path, b).unwrap();
}
