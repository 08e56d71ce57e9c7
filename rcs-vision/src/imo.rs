//! Independent-motion detection from a moving camera (after Nelson's qualitative
//! method, the paper's section 4.1.2).
//!
//! A static world seen by a camera that translates and rotates over terrain moves in
//! the image as one smooth field: rotation plus the parallax of the ground plane
//! (a homography) and, above the horizon, rotation alone (the far field). Pixels whose
//! normal flow is inconsistent with that field over several frames are independently
//! moving. [`ImoDetector`] per frame:
//!
//! 1. removes the camera's dominant image motion (estimated with the stabilizer's
//!    [`MotionEstimator`] without scale, favouring the horizon) by warping the
//!    previous frame onto the current one, at the working pyramid level;
//! 2. computes normal flow from spatio-temporal gradients where the gradient is strong;
//! 3. fits the ego-motion of the ground: the 8-parameter planar flow (the instantaneous
//!    homography `u = a0 + a1 x + a2 y + a6 x^2 + a7 x y`, `v = a3 + a4 x + a5 y +
//!    a6 x y + a7 y^2`) to the normal-flow constraints by iteratively reweighted least
//!    squares (Tukey weights, scale from the median absolute residual); above a
//!    fitted split row a far-field layer (translation and shear along the band) takes
//!    the hills. With `registration_passes > 1` it then warps the previous frame by the
//!    fitted fields and refines them (Gauss-Newton registration steps; measured no
//!    better on the outdoor sequences, so off by default);
//! 4. scores each pixel by its residual normal flow (pixels per frame, the temporal
//!    residual divided by the gradient magnitude), the smaller of the residual to the
//!    ground model and to the far field (no motion left after step 1), and
//!    accumulates it over time in a leaky per-pixel evidence (Nelson's test of
//!    consistency over time: noise does not persist, a moving object does);
//! 5. thresholds the evidence with hysteresis (components of pixels above the low
//!    threshold that hold a pixel above the high one), joins pixels within
//!    `2 close_radius + 1` whose evidence vectors agree (`split_cos`: vehicles that
//!    touch in the image but move apart stay apart), merges agreeing components whose
//!    boxes come within `merge_gap`, or that lie one behind the other along their
//!    motion within `merge_gap_motion` (the leading and trailing edges of a vehicle
//!    with a plain body), splits a component in two along the column or row where
//!    the least-squares translations of its two sides' normal flow differ most
//!    (`split_motion_px`, `split_f`: vehicles that touch or follow one another at
//!    different speeds), and reports those large enough and seen for `min_age`
//!    frames ([`ImoDetections`]).
//!
//! Detection is qualitative: a vehicle driving straight along its line of sight at the
//! speed of the ground around it is indistinguishable from the ground.

use crate::error::{Result, VisionError};
use crate::image::{Image, ImageView, check_size};
use crate::stabilize::{
    MotionEstimator, Similarity, StabilizeParams, sample_u8_clamped, warp_similarity_into,
};

/// A box of pixels, inclusive bounds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PixelBox {
    /// Left column.
    pub x0: usize,
    /// Top row.
    pub y0: usize,
    /// Right column (inclusive).
    pub x1: usize,
    /// Bottom row (inclusive).
    pub y1: usize,
}

impl PixelBox {
    /// Number of pixels in the box.
    pub fn area(&self) -> usize {
        (self.x1 + 1 - self.x0) * (self.y1 + 1 - self.y0)
    }

    /// Intersection over union with another box.
    pub fn iou(&self, o: &Self) -> f64 {
        let x0 = self.x0.max(o.x0);
        let y0 = self.y0.max(o.y0);
        let x1 = self.x1.min(o.x1);
        let y1 = self.y1.min(o.y1);
        if x1 < x0 || y1 < y0 {
            return 0.0;
        }
        let inter = ((x1 + 1 - x0) * (y1 + 1 - y0)) as f64;
        inter / (self.area() as f64 + o.area() as f64 - inter)
    }

    fn union(&self, o: &Self) -> Self {
        Self {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }

    fn near(&self, o: &Self, gap: usize) -> bool {
        self.x0 <= o.x1 + gap
            && o.x0 <= self.x1 + gap
            && self.y0 <= o.y1 + gap
            && o.y0 <= self.y1 + gap
    }
}

/// One independently moving object.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ImoObject {
    /// Bounding box, full-resolution pixels.
    pub bbox: PixelBox,
    /// Centroid of its flagged pixels, full-resolution pixels.
    pub centroid: (f64, f64),
    /// Flagged pixels (full resolution, approximate).
    pub area: usize,
    /// Mean residual normal flow of its pixels with a usable gradient, full-resolution
    /// pixels per frame (how fast it moves against the ego-motion, along gradients).
    pub mean_residual_px: f32,
    /// Mean evidence of its pixels (higher: more frames, stronger violations).
    pub score: f32,
    /// Confidence in 0..=1: the score against twice the high threshold, times the age
    /// against twice `min_age`, each capped at 1.
    pub confidence: f32,
    /// Consecutive frames it has been seen.
    pub age: u32,
}

/// The detections of one frame: the blackboard entry the IMO node writes.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct ImoDetections {
    /// Index of the frame (0 for the first frame given).
    pub frame_index: u64,
    /// The focus of expansion of the fitted ground flow, full-resolution pixels (`None`
    /// before two frames, or when the fitted field has no zero near the image).
    pub foe: Option<(f64, f64)>,
    /// The camera motion removed (previous from current), when estimated.
    pub camera_motion: Option<Similarity>,
    /// Objects, strongest first.
    pub objects: Vec<ImoObject>,
    /// Full-resolution mask: 255 on pixels flagged as independently moving.
    #[serde(skip)]
    pub mask: Image<u8>,
}

impl ImoDetections {
    /// An empty detection record.
    pub fn new() -> Self {
        Self {
            frame_index: 0,
            foe: None,
            camera_motion: None,
            objects: Vec::with_capacity(MAX_OBJECTS),
            mask: Image::new(0, 0),
        }
    }
}

impl Default for ImoDetections {
    fn default() -> Self {
        Self::new()
    }
}

/// Most objects reported per frame.
pub const MAX_OBJECTS: usize = 32;

/// Parameters of [`ImoDetector`].
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImoParams {
    /// Pyramid level the detector works at (0 full resolution, 1 half).
    pub working_level: usize,
    /// Remove the camera's dominant motion with the feature tracker before the dense
    /// fit (true), or assume a stabilized input.
    pub compensate_rotation: bool,
    /// Smallest gradient magnitude with a usable normal flow, grey levels per pixel.
    pub min_gradient: f32,
    /// Fit the ground model on every `fit_stride`-th pixel of every `fit_stride`-th row.
    pub fit_stride: usize,
    /// Reweighting iterations of the robust fit.
    pub fit_iterations: usize,
    /// Reweighting iterations of the fits warm-started from the previous frame's fields
    /// (and from the first split round's, in the second); 0: every fit starts from no
    /// motion with `fit_iterations`.
    pub warm_iterations: usize,
    /// Registration passes of the ground model (1: fit once; 2: warp by the fit and
    /// refine).
    pub registration_passes: usize,
    /// Also accept the far field (no motion left after the feature-based compensation):
    /// a pixel's residual is the smaller of the two.
    pub far_field: bool,
    /// Slack on the residual normal flow, pixels per frame at the working level.
    pub violation_px: f32,
    /// Largest residual one frame adds to the evidence, pixels per frame at the
    /// working level.
    pub residual_cap_px: f32,
    /// Gradient magnitude (grey levels per pixel) above which a pixel's residual
    /// counts fully; weaker gradients count with `(g / gradient_ref)^2`.
    pub gradient_ref: f32,
    /// Radius of the window the per-frame violations are averaged over, pixels at the
    /// working level (0: none).
    pub pool_radius: usize,
    /// Evidence decay per frame (0: no memory, towards 1: long memory).
    pub persistence: f32,
    /// Evidence a component needs somewhere to be an object (hysteresis, high).
    pub evidence_high: f32,
    /// Evidence a pixel needs to belong to an object (hysteresis, low).
    pub evidence_low: f32,
    /// An object's box holds its pixels with at least this fraction of its peak
    /// evidence (0: every pixel above the low threshold).
    pub box_fraction: f32,
    /// Smallest object, pixels at the working level.
    pub min_area: usize,
    /// Frames an object must be seen before it is reported.
    pub min_age: u32,
    /// Radius of the dilation that joins flagged pixels, pixels at the working level.
    pub close_radius: usize,
    /// Components whose boxes come this close are merged, pixels at the working level.
    pub merge_gap: usize,
    /// Pixels (and components) join only when their evidence vectors (the summed
    /// residual normal flow) agree: cosine above this (-1: always).
    pub split_cos: f32,
    /// Components that agree in direction and lie one behind the other along it are
    /// merged across gaps up to this, pixels at the working level (the leading and
    /// trailing edges of a vehicle with a plain body).
    pub merge_gap_motion: usize,
    /// Extra decay of the evidence on pixels that show ground in the current frame (a
    /// usable gradient and a residual under `violation_px`): their memory is
    /// multiplied by `persistence * ground_decay` (1: no extra decay). Cuts the trail
    /// a vehicle's evidence leaves on the ground behind it, which joins vehicles that
    /// follow one another.
    pub ground_decay: f32,
    /// Splits a reported component in two along a column or a row where the two
    /// sides' image motions differ by at least this, pixels per frame at the working
    /// level (0: off). Each side's motion is the least-squares translation of its
    /// pixels' normal flow after the camera's motion is removed; the split must also
    /// cut the squared error enough (`split_f`) and leave both sides `min_area`
    /// pixels. Separates vehicles that touch in the image and move differently.
    pub split_motion_px: f32,
    /// The F statistic the best split must reach: the drop in squared error per
    /// added parameter against the error per remaining degree of freedom.
    pub split_f: f32,
    /// Objects whose box is wider than this many times its height are not reported
    /// (0: no limit): the thin strips the hills' parallax leaves along the horizon.
    pub max_aspect: f32,
    /// Fit the far field before it is compared with the ground (true): the first
    /// split of a frame is last frame's (or the horizon row the compensation assumes,
    /// 0.42 of the height) instead of the best split against a far field of no
    /// motion, which loses to the ground fit everywhere when the compensation left
    /// some rotation, so that the far field was never fitted and the hills' ridge was
    /// flagged. Measured: false objects on the scenes without vehicles 42 -> 17, but
    /// F1 0.585 -> 0.564 held out (0.600 -> 0.574 tuned), so off by default.
    pub far_prior: bool,
}

impl Default for ImoParams {
    fn default() -> Self {
        Self {
            working_level: 1,
            compensate_rotation: true,
            min_gradient: 3.0,
            fit_stride: 2,
            fit_iterations: 4,
            warm_iterations: 0,
            registration_passes: 1,
            far_field: true,
            violation_px: 0.2,
            residual_cap_px: 1.0,
            gradient_ref: 16.0,
            pool_radius: 1,
            persistence: 0.6,
            evidence_high: 0.25,
            evidence_low: 0.08,
            box_fraction: 0.4,
            min_area: 12,
            min_age: 2,
            close_radius: 1,
            merge_gap: 4,
            split_cos: 0.0,
            merge_gap_motion: 16,
            ground_decay: 0.0,
            split_motion_px: 0.3,
            split_f: 100.0,
            max_aspect: 0.0,
            far_prior: false,
        }
    }
}

impl ImoParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming the first bad parameter.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, v: String, reason: &'static str| {
            Err(VisionError::InvalidParameter {
                name,
                value: v,
                reason,
            })
        };
        if self.working_level > 3 {
            return bad(
                "working_level",
                self.working_level.to_string(),
                "must be 0..=3",
            );
        }
        if !(self.min_gradient.is_finite() && self.min_gradient > 0.0) {
            return bad("min_gradient", self.min_gradient.to_string(), "must be > 0");
        }
        if self.fit_stride == 0 || self.fit_stride > 8 {
            return bad("fit_stride", self.fit_stride.to_string(), "must be 1..=8");
        }
        if self.fit_iterations == 0 || self.fit_iterations > 20 {
            return bad(
                "fit_iterations",
                self.fit_iterations.to_string(),
                "must be 1..=20",
            );
        }
        if self.warm_iterations > 20 {
            return bad(
                "warm_iterations",
                self.warm_iterations.to_string(),
                "must be 0..=20",
            );
        }
        if self.registration_passes == 0 || self.registration_passes > 4 {
            return bad(
                "registration_passes",
                self.registration_passes.to_string(),
                "must be 1..=4",
            );
        }
        for (name, v) in [
            ("violation_px", self.violation_px),
            ("evidence_low", self.evidence_low),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v.to_string(), "must be >= 0");
            }
        }
        if !(self.residual_cap_px.is_finite() && self.residual_cap_px > 0.0) {
            return bad(
                "residual_cap_px",
                self.residual_cap_px.to_string(),
                "must be > 0",
            );
        }
        if !(self.gradient_ref.is_finite() && self.gradient_ref > 0.0) {
            return bad("gradient_ref", self.gradient_ref.to_string(), "must be > 0");
        }
        if self.pool_radius > 8 {
            return bad("pool_radius", self.pool_radius.to_string(), "must be 0..=8");
        }
        if !(0.0..1.0).contains(&self.persistence) {
            return bad(
                "persistence",
                self.persistence.to_string(),
                "must be in 0..1",
            );
        }
        if !(self.evidence_high.is_finite() && self.evidence_high > 0.0) {
            return bad(
                "evidence_high",
                self.evidence_high.to_string(),
                "must be > 0",
            );
        }
        if self.evidence_low > self.evidence_high {
            return bad(
                "evidence_low",
                self.evidence_low.to_string(),
                "must be <= evidence_high",
            );
        }
        if self.close_radius > 8 {
            return bad(
                "close_radius",
                self.close_radius.to_string(),
                "must be 0..=8",
            );
        }
        if !(0.0..=1.0).contains(&self.box_fraction) {
            return bad(
                "box_fraction",
                self.box_fraction.to_string(),
                "must be in 0..=1",
            );
        }
        if !(-1.0..=1.0).contains(&self.split_cos) {
            return bad("split_cos", self.split_cos.to_string(), "must be in -1..=1");
        }
        if !(0.0..=1.0).contains(&self.ground_decay) {
            return bad(
                "ground_decay",
                self.ground_decay.to_string(),
                "must be in 0..=1",
            );
        }
        if !(self.split_motion_px.is_finite() && self.split_motion_px >= 0.0) {
            return bad(
                "split_motion_px",
                self.split_motion_px.to_string(),
                "must be >= 0",
            );
        }
        if !(self.split_f.is_finite() && self.split_f >= 0.0) {
            return bad("split_f", self.split_f.to_string(), "must be >= 0");
        }
        if !(self.max_aspect.is_finite() && self.max_aspect >= 0.0) {
            return bad("max_aspect", self.max_aspect.to_string(), "must be >= 0");
        }
        if self.min_area == 0 {
            return bad("min_area", "0".into(), "must be at least 1");
        }
        Ok(())
    }

    /// Sets one parameter from text (`--set KEY=VALUE`), then validates; on an error
    /// `self` is left as it was.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] for an unknown key or a bad value.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        fn num<T: std::str::FromStr>(name: &'static str, v: &str) -> Result<T> {
            crate::error::parse_param(name, v, "not a valid value")
        }
        let mut next = self.clone();
        match key {
            "working_level" => next.working_level = num("working_level", value)?,
            "compensate_rotation" => next.compensate_rotation = num("compensate_rotation", value)?,
            "min_gradient" => next.min_gradient = num("min_gradient", value)?,
            "fit_stride" => next.fit_stride = num("fit_stride", value)?,
            "fit_iterations" => next.fit_iterations = num("fit_iterations", value)?,
            "warm_iterations" => next.warm_iterations = num("warm_iterations", value)?,
            "registration_passes" => next.registration_passes = num("registration_passes", value)?,
            "far_field" => next.far_field = num("far_field", value)?,
            "violation_px" => next.violation_px = num("violation_px", value)?,
            "residual_cap_px" => next.residual_cap_px = num("residual_cap_px", value)?,
            "gradient_ref" => next.gradient_ref = num("gradient_ref", value)?,
            "pool_radius" => next.pool_radius = num("pool_radius", value)?,
            "persistence" => next.persistence = num("persistence", value)?,
            "evidence_high" => next.evidence_high = num("evidence_high", value)?,
            "evidence_low" => next.evidence_low = num("evidence_low", value)?,
            "box_fraction" => next.box_fraction = num("box_fraction", value)?,
            "min_area" => next.min_area = num("min_area", value)?,
            "min_age" => next.min_age = num("min_age", value)?,
            "close_radius" => next.close_radius = num("close_radius", value)?,
            "merge_gap" => next.merge_gap = num("merge_gap", value)?,
            "split_cos" => next.split_cos = num("split_cos", value)?,
            "merge_gap_motion" => next.merge_gap_motion = num("merge_gap_motion", value)?,
            "ground_decay" => next.ground_decay = num("ground_decay", value)?,
            "split_motion_px" => next.split_motion_px = num("split_motion_px", value)?,
            "split_f" => next.split_f = num("split_f", value)?,
            "max_aspect" => next.max_aspect = num("max_aspect", value)?,
            "far_prior" => next.far_prior = num("far_prior", value)?,
            _ => {
                return Err(VisionError::InvalidParameter {
                    name: "key",
                    value: key.to_string(),
                    reason: "unknown independent-motion parameter",
                });
            }
        }
        next.validate()?;
        *self = next;
        Ok(())
    }
}

/// The instantaneous planar flow (8 parameters) in coordinates normalised about the
/// image centre: `xn = (x - cx) / half`, likewise `yn`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct PlanarFlow {
    a: [f64; 8],
}

impl PlanarFlow {
    #[inline]
    fn flow(&self, xn: f64, yn: f64) -> (f64, f64) {
        let a = &self.a;
        let q = a[6] * xn + a[7] * yn;
        (
            a[0] + a[1] * xn + a[2] * yn + q * xn,
            a[3] + a[4] * xn + a[5] * yn + q * yn,
        )
    }

    fn to_f32(self) -> [f32; 8] {
        std::array::from_fn(|k| self.a[k] as f32)
    }

    fn add(&mut self, d: &Self) {
        for (a, b) in self.a.iter_mut().zip(&d.a) {
            *a += b;
        }
    }

    /// The point where the flow vanishes (Newton from the centre), if it converges
    /// within `limit` (normalised units).
    fn zero(&self, limit: f64) -> Option<(f64, f64)> {
        let a = &self.a;
        let (mut x, mut y) = (0.0f64, 0.0f64);
        for _ in 0..12 {
            let (u, v) = self.flow(x, y);
            let (j11, j12) = (a[1] + 2.0 * a[6] * x + a[7] * y, a[2] + a[7] * x);
            let (j21, j22) = (a[4] + a[6] * y, a[5] + a[6] * x + 2.0 * a[7] * y);
            let det = j11 * j22 - j12 * j21;
            if det.abs() < 1e-12 {
                return None;
            }
            let dx = (j22 * u - j12 * v) / det;
            let dy = (j11 * v - j21 * u) / det;
            x -= dx;
            y -= dy;
            if !(x.abs() <= limit && y.abs() <= limit) {
                return None;
            }
            if dx.abs() + dy.abs() < 1e-6 {
                return Some((x, y));
            }
        }
        None
    }
}

/// One normal-flow constraint for the fit: normalised position, unit gradient and
/// normal speed.
#[derive(Clone, Copy, Debug)]
struct Sample {
    row: u32,
    xn: f32,
    yn: f32,
    nx: f32,
    ny: f32,
    s: f32,
}

impl Sample {
    #[inline]
    fn basis(&self) -> [f32; 8] {
        let (x, y, nx, ny) = (self.xn, self.yn, self.nx, self.ny);
        let r = nx * x + ny * y;
        [nx, nx * x, nx * y, ny, ny * x, ny * y, r * x, r * y]
    }

    #[inline]
    fn residual(&self, m: &[f32; 8]) -> f32 {
        let b = self.basis();
        let mut p = 0.0;
        for k in 0..8 {
            p += b[k] * m[k];
        }
        self.s - p
    }
}

/// The ground model uses every term of the planar flow.
const GROUND_TERMS: [bool; 8] = [true; 8];
/// The far field, a thin band above the ground, what is left of the rotation after the
/// compensation: a translation and a shear along the band (terms in `y` are poorly
/// constrained by a band a few rows high).
const FAR_TERMS: [bool; 8] = [true, true, false, true, true, false, false, false];

/// [`solve8`] with the coefficients not `free` pinned at 0 (their rows and columns
/// replaced by the identity's).
fn solve8_free(m: &mut [[f64; 8]; 8], b: &mut [f64; 8], free: &[bool; 8]) -> Option<[f64; 8]> {
    for k in 0..8 {
        if !free[k] {
            m[k] = [0.0; 8];
            for row in m.iter_mut() {
                row[k] = 0.0;
            }
            m[k][k] = 1.0;
            b[k] = 0.0;
        }
    }
    solve8(m, b)
}

/// Solves the symmetric system `m x = b` (upper triangle filled) by Gaussian
/// elimination with partial pivoting; `None` when singular.
#[allow(clippy::needless_range_loop)] // matrix code reads better indexed
fn solve8(m: &mut [[f64; 8]; 8], b: &mut [f64; 8]) -> Option<[f64; 8]> {
    for i in 0..8 {
        for j in 0..i {
            m[i][j] = m[j][i];
        }
    }
    let trace: f64 = (0..8).map(|i| m[i][i]).sum();
    if trace.is_nan() || trace <= 0.0 {
        return None;
    }
    for (i, row) in m.iter_mut().enumerate() {
        row[i] += 1e-9 * trace;
    }
    for c in 0..8 {
        let p = (c..8).max_by(|&i, &j| m[i][c].abs().total_cmp(&m[j][c].abs()))?;
        if m[p][c].abs() < 1e-12 * trace {
            return None;
        }
        m.swap(c, p);
        b.swap(c, p);
        for r in c + 1..8 {
            let f = m[r][c] / m[c][c];
            if f == 0.0 {
                continue;
            }
            for k in c..8 {
                m[r][k] -= f * m[c][k];
            }
            b[r] -= f * b[c];
        }
    }
    let mut x = [0.0f64; 8];
    for r in (0..8).rev() {
        let mut acc = b[r];
        for k in r + 1..8 {
            acc -= m[r][k] * x[k];
        }
        x[r] = acc / m[r][r];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

mod kernels;
use kernels::{MEDIAN_BINS, MEDIAN_BINS_PER_PX};

/// Scratch of [`fit_planar_loaded`].
#[derive(Debug, Default)]
struct FitScratch {
    res: Vec<f32>,
    /// The reference's sort keys.
    #[cfg(test)]
    keys: Vec<u32>,
    /// The samples' basis rows and normal speeds ([`FitScratch::load`]).
    phi: Vec<[f32; 8]>,
    speed: Vec<f32>,
    hist: Vec<u32>,
}

impl FitScratch {
    /// Makes the basis rows and speeds of `samples`, once for all the fits of a frame.
    fn load(&mut self, samples: &[Sample]) {
        self.phi.clear();
        self.speed.clear();
        for smp in samples {
            self.phi.push(smp.basis());
            self.speed.push(smp.s);
        }
    }
}

/// [`fit_planar_loaded`] over all of `samples`.
#[cfg(test)]
fn fit_planar(
    samples: &[Sample],
    free: &[bool; 8],
    init: &PlanarFlow,
    iterations: usize,
    scratch: &mut FitScratch,
) -> (PlanarFlow, f32) {
    scratch.load(samples);
    fit_planar_loaded(0..samples.len(), free, init, iterations, scratch)
}

/// Robust fit of the planar flow to the loaded samples `range` (IRLS with Tukey
/// weights, scale from the median absolute residual, starting from `init`'s free
/// terms; the others are zero). The per-frame path: the basis is made once per frame
/// ([`FitScratch::load`]), the median read from a histogram (to 1/256 px) and the
/// normal equations accumulated in `f32` blocks (AVX2 kernels where the CPU has them);
/// it agrees with [`fit_planar_reference`] to a few 1e-4 (tests).
#[allow(clippy::needless_range_loop)] // matrix code reads better indexed
fn fit_planar_loaded(
    range: std::ops::Range<usize>,
    free: &[bool; 8],
    init: &PlanarFlow,
    iterations: usize,
    scratch: &mut FitScratch,
) -> (PlanarFlow, f32) {
    let mut best = PlanarFlow::default();
    for k in 0..8 {
        if free[k] {
            best.a[k] = init.a[k];
        }
    }
    let mut model = best.to_f32();
    let mut sigma = f32::INFINITY;
    if range.len() < 16 {
        return (best, sigma);
    }
    let FitScratch {
        res,
        phi,
        speed,
        hist,
        ..
    } = scratch;
    let (phi, speed) = (&phi[range.clone()], &speed[range]);
    res.clear();
    res.resize(phi.len(), 0.0);
    hist.resize(MEDIAN_BINS, 0);
    for _ in 0..iterations {
        // Residuals, and the median of their magnitudes from a histogram.
        hist.fill(0);
        kernels::residuals_into(phi, speed, &model, res, hist);
        let mid = (res.len() / 2) as u32;
        let mut below = 0u32;
        let mut med = (MEDIAN_BINS as f32 - 0.5) / MEDIAN_BINS_PER_PX;
        for (bin, &n) in hist.iter().enumerate() {
            if below + n > mid {
                med = (bin as f32 + (mid - below) as f32 / n as f32) / MEDIAN_BINS_PER_PX;
                break;
            }
            below += n;
        }
        sigma = (1.4826 * med).max(0.02);
        let inv_c = 1.0 / (4.685 * sigma);
        let mut m = [[0.0f64; 8]; 8];
        let mut b = [0.0f64; 8];
        kernels::normal_equations(phi, speed, res, inv_c, &mut m, &mut b);
        match solve8_free(&mut m, &mut b, free) {
            Some(x) => {
                best.a = x;
                model = std::array::from_fn(|k| x[k] as f32);
            }
            None => break,
        }
    }
    (best, sigma)
}

/// The scalar reference of [`fit_planar`]: the exact median (a selection) and `f64`
/// accumulation of the upper triangle.
#[cfg(test)]
#[allow(clippy::needless_range_loop)] // matrix code reads better indexed
fn fit_planar_reference(
    samples: &[Sample],
    free: &[bool; 8],
    init: &PlanarFlow,
    iterations: usize,
    scratch: &mut FitScratch,
) -> (PlanarFlow, f32) {
    let mut best = PlanarFlow::default();
    for k in 0..8 {
        if free[k] {
            best.a[k] = init.a[k];
        }
    }
    let mut model = best.to_f32();
    let mut sigma = f32::INFINITY;
    if samples.len() < 16 {
        return (best, sigma);
    }
    for _ in 0..iterations {
        // Residuals, and the median of their magnitudes (as the bits of non-negative
        // floats, which order like the floats).
        scratch.res.clear();
        scratch.keys.clear();
        for smp in samples {
            let r = smp.residual(&model);
            scratch.res.push(r);
            scratch.keys.push(r.abs().to_bits());
        }
        let mid = scratch.keys.len() / 2;
        let (_, med, _) = scratch.keys.select_nth_unstable(mid);
        sigma = (1.4826 * f32::from_bits(*med)).max(0.02);
        let inv_c = 1.0 / (4.685 * sigma);
        let mut m = [[0.0f64; 8]; 8];
        let mut b = [0.0f64; 8];
        for (s, &r) in samples.iter().zip(&scratch.res) {
            let u = r * inv_c;
            if u.abs() >= 1.0 || u.is_nan() {
                continue;
            }
            let w = (1.0 - u * u) * (1.0 - u * u);
            let phi = s.basis();
            let mut row = [0.0f32; 8];
            for k in 0..8 {
                row[k] = w * phi[k];
            }
            for i in 0..8 {
                let ri = row[i] as f64;
                for j in i..8 {
                    m[i][j] += ri * phi[j] as f64;
                }
                b[i] += ri * s.s as f64;
            }
        }
        match solve8_free(&mut m, &mut b, free) {
            Some(x) => {
                best.a = x;
                for k in 0..8 {
                    model[k] = x[k] as f32;
                }
            }
            None => break,
        }
    }
    (best, sigma)
}

/// The row splitting the far field (above) from the ground (below) that minimises the
/// truncated squared residuals of the two models; `cost` is scratch.
fn best_split(
    samples: &[Sample],
    far: &[f32; 8],
    ground: &[f32; 8],
    c: f32,
    rows: usize,
    cost: &mut Vec<[f32; 2]>,
) -> usize {
    cost.clear();
    cost.resize(rows, [0.0; 2]);
    let c2 = c * c;
    for smp in samples {
        let (rf, rg) = (smp.residual(far), smp.residual(ground));
        let e = &mut cost[smp.row as usize];
        e[0] += (rf * rf).min(c2);
        e[1] += (rg * rg).min(c2);
    }
    // Total = sum of far costs above the split + ground costs from it on.
    let mut total: f32 = cost.iter().map(|e| e[1]).sum();
    let (mut best, mut best_total) = (0, total);
    for (y, e) in cost.iter().enumerate() {
        total += e[0] - e[1];
        if total < best_total {
            best_total = total;
            best = y + 1;
        }
    }
    best
}

/// Per-component statistics (working level).
#[derive(Clone, Copy, Debug, Default)]
struct Comp {
    bbox: PixelBox,
    area: usize,
    evidence: f32,
    sx: f64,
    sy: f64,
    residual: f32,
    residual_n: usize,
    strong: bool,
    peak: f32,
    vx: f32,
    vy: f32,
    tight: PixelBox,
    /// Set when the component was split by motion: its pixels belong to the parts.
    split: Option<MotionSplit>,
    /// Motion splits above this component.
    depth: u8,
}

/// A component split in two by motion ([`ImoParams::split_motion_px`]).
#[derive(Clone, Copy, Debug)]
struct MotionSplit {
    /// Along a column (true: `x < at` goes left) or a row (`y < at`).
    by_column: bool,
    at: usize,
    /// The parts' component indices.
    left: u32,
    right: u32,
}

/// A component with an empty box, ready to take pixels.
fn empty_comp(depth: u8) -> Comp {
    Comp {
        bbox: PixelBox {
            x0: usize::MAX,
            y0: usize::MAX,
            x1: 0,
            y1: 0,
        },
        depth,
        ..Comp::default()
    }
}

/// The leaf component holding pixel `(x, y)` of group `g` (through the motion splits).
#[inline]
fn resolve_split(comps: &[Comp], mut g: usize, x: usize, y: usize) -> usize {
    while let Some(s) = comps[g].split {
        let v = if s.by_column { x } else { y };
        g = if v < s.at { s.left } else { s.right } as usize;
    }
    g
}

/// Sums of one column's or row's normal-flow constraints for the motion split: the
/// normal equations of a translation (`axx, axy, ayy, bx, by`), the squared speed,
/// the constraints, the flagged pixels, those at or above the high threshold, and the
/// constraints' summed columns and rows.
type SplitSums = [f64; 11];

/// The squared error left by the least-squares translation of `a`'s constraints and
/// that translation; `None` when they do not fix one.
fn translation_fit(a: &SplitSums) -> Option<(f64, (f64, f64))> {
    // Both directions constrained: the smaller eigenvalue of the normal matrix at
    // least a tenth of the constraints (no aperture problem).
    let det = a[0] * a[2] - a[1] * a[1];
    let (tr, n) = (a[0] + a[2], a[6]);
    let lmin = 0.5 * (tr - (tr * tr - 4.0 * det).max(0.0).sqrt());
    if lmin.is_nan() || lmin < 0.1 * n || n < 16.0 {
        return None;
    }
    let dx = (a[2] * a[3] - a[1] * a[4]) / det;
    let dy = (a[0] * a[4] - a[1] * a[3]) / det;
    Some(((a[5] - dx * a[3] - dy * a[4]).max(0.0), (dx, dy)))
}

impl Comp {
    /// Adds one pixel at or above the low threshold.
    #[inline]
    fn add_pixel(&mut self, x: usize, y: usize, ev: f32, res: f32, hi: f32, v: (f32, f32)) {
        self.bbox.x0 = self.bbox.x0.min(x);
        self.bbox.y0 = self.bbox.y0.min(y);
        self.bbox.x1 = self.bbox.x1.max(x);
        self.bbox.y1 = self.bbox.y1.max(y);
        self.area += 1;
        self.evidence += ev;
        self.sx += x as f64;
        self.sy += y as f64;
        if !res.is_nan() {
            self.residual += res;
            self.residual_n += 1;
        }
        self.strong |= ev >= hi;
        self.peak = self.peak.max(ev);
        self.vx += v.0;
        self.vy += v.1;
    }

    fn absorb(&mut self, o: &Self) {
        self.bbox = self.bbox.union(&o.bbox);
        self.area += o.area;
        self.evidence += o.evidence;
        self.sx += o.sx;
        self.sy += o.sy;
        self.residual += o.residual;
        self.residual_n += o.residual_n;
        self.strong |= o.strong;
        self.peak = self.peak.max(o.peak);
        self.vx += o.vx;
        self.vy += o.vy;
    }

    /// Whether two components lie one behind the other along their (common) motion,
    /// within `gap`: the leading and trailing edges of one weakly textured vehicle.
    fn in_line(&self, o: &Self, gap: usize) -> bool {
        let (a, b) = (&self.bbox, &o.bbox);
        let (vx, vy) = (self.vx + o.vx, self.vy + o.vy);
        // Extents across the motion must overlap by half the smaller one's.
        let (across, along) = if vx.abs() >= vy.abs() {
            ((a.y0, a.y1, b.y0, b.y1), (a.x0, a.x1, b.x0, b.x1))
        } else {
            ((a.x0, a.x1, b.x0, b.x1), (a.y0, a.y1, b.y0, b.y1))
        };
        let overlap = across.1.min(across.3) as isize - across.0.max(across.2) as isize + 1;
        let smaller = (across.1 - across.0).min(across.3 - across.2) as isize + 1;
        let dist = along.0.max(along.2) as isize - along.1.min(along.3) as isize - 1;
        2 * overlap >= smaller && dist <= gap as isize
    }

    /// Whether the summed evidence vectors of two components agree (cosine above
    /// `cos_min`).
    fn agrees(&self, o: &Self, cos_min: f32) -> bool {
        let dot = self.vx * o.vx + self.vy * o.vy;
        dot > cos_min * self.vx.hypot(self.vy) * o.vx.hypot(o.vy)
    }
}

fn find(parent: &mut [u32], mut a: u32) -> u32 {
    while parent[a as usize] != a {
        parent[a as usize] = parent[parent[a as usize] as usize];
        a = parent[a as usize];
    }
    a
}

/// The row of the horizon as a fraction of the height, as the camera is mounted: the
/// feature tracker favours the rows above it, and the far field is first fitted above
/// it.
const HORIZON_FRACTION: f64 = 0.42;

/// The detector (module docs). One call of [`ImoDetector::process`] per frame; buffers
/// are made on the first frames and reused.
#[derive(Debug)]
pub struct ImoDetector {
    params: ImoParams,
    estimator: MotionEstimator,
    frame_index: u64,
    warped: Image<u8>,
    speed: Image<f32>,
    row_cost: Vec<[f32; 2]>,
    grad: Image<f32>,
    viol: Image<f32>,
    viol_y: Image<f32>,
    ev_x: Image<f32>,
    ev_y: Image<f32>,
    pool_tmp: Image<f32>,
    col_acc: Vec<f32>,
    nx: Image<f32>,
    ny: Image<f32>,
    residual: Image<f32>,
    evidence: Image<f32>,
    flags: Image<u8>,
    labels: Image<u32>,
    parent: Vec<u32>,
    remap: Vec<u32>,
    comps: Vec<Comp>,
    groups: Vec<u32>,
    reported: Vec<bool>,
    split_cols: Vec<SplitSums>,
    split_rows: Vec<SplitSums>,
    /// The rows holding labelled pixels in the last frame (working level).
    label_rows: std::ops::Range<usize>,
    samples: Vec<Sample>,
    scratch: FitScratch,
    prev_objects: Vec<ImoObject>,
    prev_ground: PlanarFlow,
    prev_far: PlanarFlow,
    /// The row splitting the far field from the ground in the last frame.
    prev_split: Option<usize>,
    /// The last frame's ground flow (after the similarity) and `(cx, cy, half)` of its
    /// normalised coordinates, for the motion split.
    last_ground: PlanarFlow,
    frame_geometry: (f64, f64, f64),
    have_prev_fit: bool,
}

impl ImoDetector {
    /// A new detector.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] when the parameters do not validate.
    pub fn new(params: ImoParams) -> Result<Self> {
        params.validate()?;
        // A rough alignment is enough: the dense fit refines it.
        let est = StabilizeParams {
            fit_scale: true,
            horizon_weight: 2.0,
            horizon_fraction: HORIZON_FRACTION,
            features_per_strip: 4,
            inlier_threshold_px: 1.0,
            min_inliers: 5,
            ..StabilizeParams::default()
        };
        Ok(Self {
            params,
            estimator: MotionEstimator::new(est)?,
            frame_index: 0,
            warped: Image::new(0, 0),
            speed: Image::new(0, 0),
            row_cost: Vec::new(),
            grad: Image::new(0, 0),
            viol: Image::new(0, 0),
            viol_y: Image::new(0, 0),
            ev_x: Image::new(0, 0),
            ev_y: Image::new(0, 0),
            pool_tmp: Image::new(0, 0),
            col_acc: Vec::new(),
            nx: Image::new(0, 0),
            ny: Image::new(0, 0),
            residual: Image::new(0, 0),
            evidence: Image::new(0, 0),
            flags: Image::new(0, 0),
            labels: Image::new(0, 0),
            parent: Vec::new(),
            remap: Vec::new(),
            comps: Vec::new(),
            groups: Vec::new(),
            reported: Vec::new(),
            split_cols: Vec::new(),
            split_rows: Vec::new(),
            label_rows: 0..0,
            samples: Vec::new(),
            scratch: FitScratch::default(),
            prev_objects: Vec::with_capacity(MAX_OBJECTS),
            prev_ground: PlanarFlow::default(),
            prev_far: PlanarFlow::default(),
            prev_split: None,
            last_ground: PlanarFlow::default(),
            frame_geometry: (0.0, 0.0, 1.0),
            have_prev_fit: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ImoParams {
        &self.params
    }

    /// The per-pixel evidence after the last frame, at the working level.
    pub fn evidence(&self) -> ImageView<'_, f32> {
        self.evidence.view()
    }

    /// The residual normal flow of the last frame (working-level pixels per frame, NaN
    /// where the gradient is too weak), at the working level.
    pub fn residual(&self) -> ImageView<'_, f32> {
        self.residual.view()
    }

    /// Starts a new sequence.
    pub fn reset(&mut self) {
        self.estimator.reset();
        self.frame_index = 0;
        self.prev_objects.clear();
        self.have_prev_fit = false;
        self.prev_split = None;
        self.evidence.fill(0.0);
        self.ev_x.fill(0.0);
        self.ev_y.fill(0.0);
    }

    /// Processes one frame into `out`. The first frame gives no objects.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when the frame's size changes;
    /// [`VisionError::InvalidParameter`] when it is too small.
    pub fn process(&mut self, frame: &ImageView<'_, u8>, out: &mut ImoDetections) -> Result<()> {
        let first = self.estimator.frame_size().is_none();
        let (w, h) = frame.size();
        if !first && self.estimator.frame_size() != Some((w, h)) {
            check_size(
                &format!("frame {}", self.frame_index),
                self.estimator.frame_size().unwrap_or((0, 0)),
                (w, h),
            )?;
        }
        let motion = self
            .estimator
            .advance(frame, self.params.compensate_rotation)?;
        out.frame_index = self.frame_index;
        self.frame_index += 1;
        out.objects.clear();
        out.foe = None;
        out.camera_motion = motion.map(|m| m.prev_from_cur);
        out.mask.resize(w, h);
        let levels = self.estimator.pyramids().0.len();
        let level = self.params.working_level.min(levels - 1);
        let (lw, lh) = self.estimator.pyramids().0[level].size();
        if first {
            for img in [
                &mut self.speed,
                &mut self.nx,
                &mut self.ny,
                &mut self.residual,
                &mut self.evidence,
                &mut self.grad,
                &mut self.viol,
                &mut self.viol_y,
                &mut self.ev_x,
                &mut self.ev_y,
                &mut self.pool_tmp,
            ] {
                img.resize(lw, lh);
                img.fill(0.0);
            }
            self.flags.resize(lw, lh);
            self.labels.resize(lw, lh);
            self.warped.resize(lw, lh);
            // Room for the worst case, so that later frames do not allocate.
            let st = self.params.fit_stride;
            let n_samples = lw.div_ceil(st) * lh.div_ceil(st);
            self.samples.reserve(n_samples);
            self.scratch.res.reserve(n_samples);
            self.scratch.phi.reserve(n_samples);
            self.scratch.speed.reserve(n_samples);
            self.scratch.hist.resize(MEDIAN_BINS, 0);
            self.row_cost.reserve(lh);
            self.col_acc.reserve(lw);
            self.split_cols.reserve(lw);
            self.split_rows.reserve(lh);
            let n_labels = lw * lh / 2 + 2 + 4 * MAX_OBJECTS;
            self.parent.reserve(n_labels);
            self.remap.reserve(n_labels);
            self.comps.reserve(n_labels);
            self.groups.reserve(n_labels);
            self.reported.reserve(n_labels);
            out.mask.fill(0);
            self.prev_objects.clear();
            return Ok(());
        }
        let mut s = motion.map_or(Similarity::IDENTITY, |m| m.prev_from_cur);
        for _ in 0..level {
            s = s.rescaled(0.5, -0.25);
        }
        let p = self.params.clone();
        let (cxc, cyc) = ((lw as f64 - 1.0) / 2.0, (lh as f64 - 1.0) / 2.0);
        let half = lw.max(lh) as f64 / 2.0;
        // 1.-3. Compensation, normal flow, robust ground fit; passes refine the warp.
        let mut model = PlanarFlow::default();
        let mut delta = PlanarFlow::default();
        let mut far = PlanarFlow::default();
        let mut far_total = PlanarFlow::default();
        let mut split = 0usize;
        for pass in 0..p.registration_passes {
            let border = {
                let (cur_pyr, prev_pyr) = self.estimator.pyramids();
                if pass == 0 {
                    warp_similarity_into(
                        &prev_pyr[level].view(),
                        &s,
                        &mut self.warped.view_mut(),
                        0,
                    );
                } else {
                    warp_planar_fast_into(
                        &prev_pyr[level].view(),
                        &cur_pyr[level].view(),
                        &s,
                        (&far_total, &model, split),
                        (cxc, cyc, half),
                        &mut self.warped,
                    );
                }
                displacement_border(&s, &model, lw, lh, (cxc, cyc, half))
            };
            let min_g2 = p.min_gradient * p.min_gradient;
            normal_flow_into(
                &self.estimator.pyramids().0[level].view(),
                &self.warped.view(),
                border,
                min_g2,
                NormalFlow {
                    speed: &mut self.speed,
                    nx: &mut self.nx,
                    ny: &mut self.ny,
                    grad: &mut self.grad,
                },
            );
            self.samples.clear();
            let st = p.fit_stride;
            let inv_half = 1.0 / half as f32;
            for y in (0..lh).step_by(st) {
                let (sp, nxr, nyr) = (self.speed.row(y), self.nx.row(y), self.ny.row(y));
                let yn = (y as f32 - cyc as f32) * inv_half;
                for x in (0..lw).step_by(st) {
                    if sp[x].is_nan() {
                        continue;
                    }
                    self.samples.push(Sample {
                        row: y as u32,
                        xn: (x as f32 - cxc as f32) * inv_half,
                        yn,
                        nx: nxr[x],
                        ny: nyr[x],
                        s: sp[x],
                    });
                }
            }
            // Warm: from the previous frame's fields with `warm_iterations`.
            let warm = p.warm_iterations > 0 && pass == 0 && self.have_prev_fit;
            let iters = if warm {
                p.warm_iterations
            } else {
                p.fit_iterations
            };
            let (g0, f0) = if warm {
                (self.prev_ground, self.prev_far)
            } else {
                (PlanarFlow::default(), PlanarFlow::default())
            };
            self.scratch.load(&self.samples);
            let (mut g, sigma) = fit_planar_loaded(
                0..self.samples.len(),
                &GROUND_TERMS,
                &g0,
                iters,
                &mut self.scratch,
            );
            if p.far_field && sigma.is_finite() {
                // Two layers split by a row: the far field above, the ground below.
                let mut f = f0;
                for round in 0..2 {
                    split = if round == 0 && !warm && p.far_prior {
                        // The far field is fitted before it is compared with the
                        // ground (a far field of no motion loses to the ground fit
                        // everywhere when the compensation left some rotation, and
                        // would never be fitted): first above last frame's split, or
                        // the horizon row the compensation assumes.
                        self.prev_split
                            .filter(|&r| r > 0 && r < lh)
                            .unwrap_or((HORIZON_FRACTION * lh as f64) as usize)
                    } else {
                        best_split(
                            &self.samples,
                            &f.to_f32(),
                            &g.to_f32(),
                            3.0 * sigma,
                            lh,
                            &mut self.row_cost,
                        )
                    };
                    let idx = self.samples.partition_point(|s| (s.row as usize) < split);
                    // Cold fits start from no motion; warm fits from the last estimates.
                    let (fi, gi) = if warm || round > 0 && p.warm_iterations > 0 {
                        (f, g)
                    } else {
                        (PlanarFlow::default(), PlanarFlow::default())
                    };
                    f = fit_planar_loaded(0..idx, &FAR_TERMS, &fi, iters, &mut self.scratch).0;
                    g = fit_planar_loaded(
                        idx..self.samples.len(),
                        &GROUND_TERMS,
                        &gi,
                        iters,
                        &mut self.scratch,
                    )
                    .0;
                }
                far = f;
                if pass == 0 {
                    self.prev_split = Some(split);
                }
            }
            delta = g;
            if pass == 0 && sigma.is_finite() {
                self.prev_ground = g;
                self.prev_far = far;
                self.have_prev_fit = true;
            }
            if pass + 1 < p.registration_passes {
                model.add(&delta);
                far_total.add(&far);
            }
        }
        let mut total = model;
        total.add(&delta);
        self.last_ground = total;
        self.frame_geometry = (cxc, cyc, half);
        let scale = (1usize << level) as f64;
        out.foe = total.zero(3.0).map(|(xn, yn)| {
            (
                (xn * half + cxc) * scale + 0.5 * (scale - 1.0),
                (yn * half + cyc) * scale + 0.5 * (scale - 1.0),
            )
        });
        // 4. Residual normal flow (weighted by the gradient's reliability), pooled over
        // a neighbourhood, into the leaky evidence.
        let (tau, cap, pers) = (p.violation_px, p.residual_cap_px, p.persistence);
        let d32 = delta.to_f32();
        let f32m = far.to_f32();
        let far_rows = if p.far_field { split + lh / 16 } else { 0 };
        let inv_half = 1.0 / half as f32;
        let inv_gref2 = 1.0 / (p.gradient_ref * p.gradient_ref);
        residual_rows_into(
            ResidualInputs {
                speed: &self.speed,
                nx: &self.nx,
                ny: &self.ny,
                grad: &self.grad,
            },
            ResidualModel {
                ground: d32,
                far: f32m,
                far_rows,
                centre: (cxc as f32, cyc as f32),
                inv_half,
                tau,
                cap,
                inv_gref2,
            },
            &mut self.residual,
            &mut self.viol,
            &mut self.viol_y,
        );
        // Pooled residual vectors: coherent motion adds up, the antisymmetric residue of
        // misregistered edges and noise cancel; then the leaky temporal sum.
        box_mean_in_place(
            &mut self.viol,
            &mut self.pool_tmp,
            &mut self.col_acc,
            p.pool_radius,
        );
        box_mean_in_place(
            &mut self.viol_y,
            &mut self.pool_tmp,
            &mut self.col_acc,
            p.pool_radius,
        );
        // The evidence so far follows the camera (the rounded shift at the centre).
        let (qx, qy) = s.apply(cxc, cyc);
        let shift = ((qx - cxc).round() as isize, (qy - cyc).round() as isize);
        shift_in_place(&mut self.ev_x, &mut self.pool_tmp, shift);
        shift_in_place(&mut self.ev_y, &mut self.pool_tmp, shift);
        let pers_ground = pers * p.ground_decay;
        for ((((e, ex), ey), (&vx, &vy)), &r) in self
            .evidence
            .as_mut_slice()
            .iter_mut()
            .zip(self.ev_x.as_mut_slice())
            .zip(self.ev_y.as_mut_slice())
            .zip(self.viol.as_slice().iter().zip(self.viol_y.as_slice()))
            .zip(self.residual.as_slice())
        {
            // NaN (no usable gradient) compares false: full memory.
            let k = if r < tau { pers_ground } else { pers };
            *ex = *ex * k + vx;
            *ey = *ey * k + vy;
            *e = (*ex * *ex + *ey * *ey).sqrt();
        }
        // 5. Hysteresis, joined components, objects.
        self.flag_and_label(lw, lh);
        self.group_components();
        let sc = 1usize << level;
        let mut objects = std::mem::take(&mut out.objects);
        self.reported.clear();
        self.reported.resize(self.comps.len(), false);
        for (gi, c) in self.comps.iter().enumerate() {
            if self.groups[gi] != gi as u32 || !c.strong || c.area < p.min_area {
                continue;
            }
            let (tw, th) = (c.tight.x1 + 1 - c.tight.x0, c.tight.y1 + 1 - c.tight.y0);
            if p.max_aspect > 0.0 && tw as f32 > p.max_aspect * th as f32 {
                continue;
            }
            let full = PixelBox {
                x0: c.tight.x0 * sc,
                y0: c.tight.y0 * sc,
                x1: ((c.tight.x1 + 1) * sc - 1).min(w - 1),
                y1: ((c.tight.y1 + 1) * sc - 1).min(h - 1),
            };
            let age = self
                .prev_objects
                .iter()
                .filter(|o| o.bbox.iou(&full) > 0.0)
                .map(|o| o.age)
                .max()
                .unwrap_or(0)
                + 1;
            if objects.len() < MAX_OBJECTS {
                let score = c.evidence / c.area as f32;
                let n = c.area as f64;
                objects.push(ImoObject {
                    bbox: full,
                    centroid: (
                        (c.sx / n) * scale + 0.5 * (scale - 1.0),
                        (c.sy / n) * scale + 0.5 * (scale - 1.0),
                    ),
                    area: c.area * sc * sc,
                    mean_residual_px: if c.residual_n > 0 {
                        c.residual / c.residual_n as f32 * sc as f32
                    } else {
                        0.0
                    },
                    score,
                    confidence: (score / (2.0 * p.evidence_high)).min(1.0)
                        * (age as f32 / (2 * p.min_age.max(1)) as f32).min(1.0),
                    age,
                });
                if age >= p.min_age {
                    self.reported[gi] = true;
                }
            }
        }
        self.prev_objects.clear();
        self.prev_objects.extend_from_slice(&objects);
        objects.retain(|o| o.age >= p.min_age);
        objects.sort_by(|a, b| b.score.total_cmp(&a.score));
        // Mask: the low-evidence pixels of reported objects, at full resolution.
        for y in 0..lh {
            let (lr, ev) = (self.labels.row(y), self.evidence.row(y));
            let fr = self.flags.row_mut(y);
            if !self.label_rows.contains(&y) {
                fr.fill(0);
                continue;
            }
            for x in 0..lw {
                let l = lr[x];
                fr[x] = if l != 0
                    && ev[x] >= p.evidence_low
                    && self.reported[resolve_split(
                        &self.comps,
                        self.groups[self.remap[l as usize] as usize] as usize,
                        x,
                        y,
                    )] {
                    255
                } else {
                    0
                };
            }
        }
        for y in 0..h {
            let ly = (y >> level).min(lh - 1);
            if y > 0 && ((y - 1) >> level).min(lh - 1) == ly {
                // The same working-level row as the row above: a copy.
                out.mask
                    .as_mut_slice()
                    .copy_within((y - 1) * w..y * w, y * w);
                continue;
            }
            let fr = self.flags.row(ly);
            let mrow = out.mask.row_mut(y);
            if !self.label_rows.contains(&ly) {
                mrow.fill(0);
                continue;
            }
            if level == 1 {
                // Each flag twice (the usual level), then the odd last column.
                let mut pairs = mrow.chunks_exact_mut(2);
                for (run, &f) in (&mut pairs).zip(fr) {
                    run[0] = f;
                    run[1] = f;
                }
                if let Some(last) = pairs.into_remainder().first_mut() {
                    *last = fr[((w - 1) >> 1).min(lw - 1)];
                }
                continue;
            }
            for (i, run) in mrow.chunks_mut(1 << level).enumerate() {
                run.fill(fr[i.min(lw - 1)]);
            }
        }
        out.objects = objects;
        Ok(())
    }

    /// Components of the pixels at or above the low threshold into `labels` (root
    /// indices via `remap` into `comps`): two such pixels join when they are within
    /// `2 close_radius + 1` of each other (what a dilation by `close_radius` would
    /// connect) and their evidence vectors agree (cosine above `split_cos`), so that
    /// vehicles that touch in the image but move differently stay apart.
    fn flag_and_label(&mut self, w: usize, h: usize) {
        let (lo, hi, cr) = (
            self.params.evidence_low,
            self.params.evidence_high,
            self.params.close_radius,
        );
        let cos_min = self.params.split_cos;
        let on = |e: f32| e >= lo && e > 0.0;
        let reach = 2 * cr + 1;
        self.parent.clear();
        self.parent.push(0);
        let mut rows = (h, h);
        for y in 0..h {
            for x in 0..w {
                let e = self.evidence.get(x, y);
                if !on(e) {
                    self.labels.set(x, y, 0);
                    continue;
                }
                let (ex, ey) = (self.ev_x.get(x, y), self.ev_y.get(x, y));
                let mut l = 0u32;
                // Earlier pixels within `reach`: the rows above, then the left of this one.
                let (xa, xb) = (x.saturating_sub(reach), (x + reach).min(w - 1));
                for yy in y.saturating_sub(reach)..=y {
                    let xe = if yy == y { x.saturating_sub(1) } else { xb };
                    if yy == y && x == 0 {
                        break;
                    }
                    let (lr, exr, eyr, evr) = (
                        &self.labels.row(yy)[xa..=xe],
                        &self.ev_x.row(yy)[xa..=xe],
                        &self.ev_y.row(yy)[xa..=xe],
                        &self.evidence.row(yy)[xa..=xe],
                    );
                    for (i, &n) in lr.iter().enumerate() {
                        if n == 0 {
                            continue;
                        }
                        let dot = ex * exr[i] + ey * eyr[i];
                        if dot <= cos_min * e * evr[i] {
                            continue;
                        }
                        if l == 0 {
                            l = n;
                        } else if n != l {
                            let (a, b) = (find(&mut self.parent, l), find(&mut self.parent, n));
                            if a != b {
                                self.parent[a.max(b) as usize] = a.min(b);
                            }
                        }
                    }
                }
                if l == 0 {
                    l = self.parent.len() as u32;
                    self.parent.push(l);
                }
                self.labels.set(x, y, l);
                rows = (rows.0.min(y), y + 1);
            }
        }
        self.label_rows = rows.0..rows.1;
        for i in 0..self.parent.len() {
            let r = find(&mut self.parent, i as u32);
            self.parent[i] = r;
        }
        // Labels to compact component indices: `remap[label]`.
        self.remap.clear();
        self.remap.resize(self.parent.len(), u32::MAX);
        self.comps.clear();
        for i in 1..self.parent.len() {
            let root = self.parent[i] as usize;
            if self.remap[root] == u32::MAX {
                self.remap[root] = self.comps.len() as u32;
                self.comps.push(empty_comp(0));
            }
            self.remap[i] = self.remap[root];
        }
        for y in self.label_rows.clone() {
            let (lr, ev, res) = (
                self.labels.row(y),
                self.evidence.row(y),
                self.residual.row(y),
            );
            for x in 0..w {
                let l = lr[x];
                if l == 0 || !on(ev[x]) {
                    continue;
                }
                let v = (self.ev_x.get(x, y), self.ev_y.get(x, y));
                self.comps[self.remap[l as usize] as usize].add_pixel(x, y, ev[x], res[x], hi, v);
            }
        }
    }

    /// Merges components whose boxes come within `merge_gap` (one vehicle's flagged
    /// parts are often several blobs): `groups[i]` is the index of the component that
    /// holds the merged statistics of `i`'s group (itself for a group's head).
    fn group_components(&mut self) {
        let n = self.comps.len();
        self.groups.clear();
        self.groups.extend(0..n as u32);
        let gap = self.params.merge_gap;
        let cos_min = self.params.split_cos;
        let gap_motion = self.params.merge_gap_motion;
        for i in 0..n {
            if self.comps[i].area == 0 {
                continue;
            }
            for j in i + 1..n {
                let (ci, cj) = (&self.comps[i], &self.comps[j]);
                if cj.area == 0
                    || !ci.agrees(cj, cos_min)
                    || !(ci.bbox.near(&cj.bbox, gap)
                        || (ci.agrees(cj, 0.7) && ci.in_line(cj, gap_motion)))
                {
                    continue;
                }
                let (a, b) = (
                    find(&mut self.groups, i as u32),
                    find(&mut self.groups, j as u32),
                );
                if a != b {
                    self.groups[a.max(b) as usize] = a.min(b);
                }
            }
        }
        for i in 0..n {
            let g = find(&mut self.groups, i as u32);
            self.groups[i] = g;
            if g as usize != i {
                let c = self.comps[i];
                self.comps[g as usize].absorb(&c);
                self.comps[i].area = 0;
            }
        }
        if self.params.split_motion_px > 0.0 {
            self.split_by_motion();
        }
        // Tight boxes: the pixels of a group with at least `box_fraction` of its peak.
        for c in &mut self.comps {
            c.tight = PixelBox {
                x0: usize::MAX,
                y0: usize::MAX,
                x1: 0,
                y1: 0,
            };
        }
        let frac = self.params.box_fraction;
        let lo = self.params.evidence_low;
        let w = self.labels.width();
        for y in self.label_rows.clone() {
            let (lr, ev) = (self.labels.row(y), self.evidence.row(y));
            for x in 0..w {
                let l = lr[x];
                if l == 0 {
                    continue;
                }
                let g = self.groups[self.remap[l as usize] as usize] as usize;
                let leaf = resolve_split(&self.comps, g, x, y);
                let c = &mut self.comps[leaf];
                if ev[x] >= lo.max(frac * c.peak) && ev[x] > 0.0 {
                    c.tight.x0 = c.tight.x0.min(x);
                    c.tight.y0 = c.tight.y0.min(y);
                    c.tight.x1 = c.tight.x1.max(x);
                    c.tight.y1 = c.tight.y1.max(y);
                }
            }
        }
        for c in &mut self.comps {
            if c.tight.x0 > c.tight.x1 {
                c.tight = c.bbox;
            }
        }
    }
}

impl ImoDetector {
    /// Splits groups whose two sides move differently ([`ImoParams::split_motion_px`]):
    /// each group large enough is tested, and so are the parts, up to two splits deep.
    fn split_by_motion(&mut self) {
        let (min_area, hi, lo) = (
            self.params.min_area,
            self.params.evidence_high,
            self.params.evidence_low,
        );
        let mut i = 0;
        while i < self.comps.len() {
            let c = self.comps[i];
            let head = self.groups[i] == i as u32;
            if !head || !c.strong || c.area < 2 * min_area || c.split.is_some() || c.depth >= 2 {
                i += 1;
                continue;
            }
            let Some((by_column, at)) = self.best_motion_split(i) else {
                i += 1;
                continue;
            };
            let (left, right) = (self.comps.len() as u32, self.comps.len() as u32 + 1);
            self.comps.push(empty_comp(c.depth + 1));
            self.comps.push(empty_comp(c.depth + 1));
            self.groups.push(left);
            self.groups.push(right);
            self.comps[i].split = Some(MotionSplit {
                by_column,
                at,
                left,
                right,
            });
            // The parts' statistics from their pixels.
            let b = c.bbox;
            for y in b.y0..=b.y1 {
                for x in b.x0..=b.x1 {
                    let Some((leaf, ev)) = self.leaf_at(x, y, lo) else {
                        continue;
                    };
                    if leaf == left as usize || leaf == right as usize {
                        let v = (self.ev_x.get(x, y), self.ev_y.get(x, y));
                        let r = self.residual.get(x, y);
                        self.comps[leaf].add_pixel(x, y, ev, r, hi, v);
                    }
                }
            }
            // The parent is no longer an object; its parts are tested in turn.
            self.comps[i].area = 0;
            i += 1;
        }
    }

    /// The leaf component of pixel `(x, y)` and its evidence, when it is labelled and
    /// at or above `lo`.
    #[inline]
    fn leaf_at(&self, x: usize, y: usize, lo: f32) -> Option<(usize, f32)> {
        let (l, ev) = (self.labels.get(x, y), self.evidence.get(x, y));
        if l == 0 || !(ev >= lo && ev > 0.0) {
            return None;
        }
        let g = self.groups[self.remap[l as usize] as usize] as usize;
        Some((resolve_split(&self.comps, g, x, y), ev))
    }

    /// The fitted ground flow of the last frame at the mean position of `a`'s
    /// constraints (working-level pixels per frame).
    fn ground_flow_at(&self, a: &SplitSums) -> (f64, f64) {
        let (cx, cy, half) = self.frame_geometry;
        let n = a[6].max(1.0);
        self.last_ground
            .flow((a[9] / n - cx) / half, (a[10] / n - cy) / half)
    }

    /// The best split of leaf component `i` in two by motion: along a column or a row,
    /// the one with the largest F statistic, if it reaches `split_f`, the two
    /// translations differ by `split_motion_px` and each side holds `min_area`
    /// flagged pixels.
    fn best_motion_split(&mut self, i: usize) -> Option<(bool, usize)> {
        let b = self.comps[i].bbox;
        let (bw, bh) = (b.x1 + 1 - b.x0, b.y1 + 1 - b.y0);
        let (lo, hi) = (self.params.evidence_low, self.params.evidence_high);
        self.split_cols.clear();
        self.split_cols.resize(bw, [0.0; 11]);
        self.split_rows.clear();
        self.split_rows.resize(bh, [0.0; 11]);
        // Normal flow after the camera's motion, clipped against occlusion edges.
        const CLIP_PX: f32 = 2.0;
        for y in b.y0..=b.y1 {
            for x in b.x0..=b.x1 {
                let Some((leaf, ev)) = self.leaf_at(x, y, lo) else {
                    continue;
                };
                if leaf != i {
                    continue;
                }
                let mut add = [0.0f64; 11];
                add[7] = 1.0;
                add[8] = (ev >= hi) as u8 as f64;
                let sp = self.speed.get(x, y);
                if !sp.is_nan() {
                    let (nx, ny) = (self.nx.get(x, y) as f64, self.ny.get(x, y) as f64);
                    let s = sp.clamp(-CLIP_PX, CLIP_PX) as f64;
                    add[..7].copy_from_slice(&[
                        nx * nx,
                        nx * ny,
                        ny * ny,
                        nx * s,
                        ny * s,
                        s * s,
                        1.0,
                    ]);
                    add[9] = x as f64;
                    add[10] = y as f64;
                }
                for dst in [
                    &mut self.split_cols[x - b.x0],
                    &mut self.split_rows[y - b.y0],
                ] {
                    for (d, a) in dst.iter_mut().zip(&add) {
                        *d += a;
                    }
                }
            }
        }
        let (min_area, min_px, f_min) = (
            self.params.min_area as f64,
            self.params.split_motion_px as f64,
            self.params.split_f as f64,
        );
        let mut best: Option<(f64, bool, usize)> = None;
        for (by_column, sums, start) in [
            (true, &self.split_cols, b.x0),
            (false, &self.split_rows, b.y0),
        ] {
            let mut total = [0.0f64; 11];
            for a in sums.iter() {
                for (t, v) in total.iter_mut().zip(a) {
                    *t += v;
                }
            }
            let Some((e_all, _)) = translation_fit(&total) else {
                continue;
            };
            let mut left = [0.0f64; 11];
            for (k, a) in sums.iter().enumerate().take(sums.len().saturating_sub(1)) {
                for (t, v) in left.iter_mut().zip(a) {
                    *t += v;
                }
                let right: SplitSums = std::array::from_fn(|j| total[j] - left[j]);
                // Each side an object: large enough and strong somewhere.
                if left[7] < min_area || right[7] < min_area || left[8] < 1.0 || right[8] < 1.0 {
                    continue;
                }
                let (Some((el, dl)), Some((er, dr))) =
                    (translation_fit(&left), translation_fit(&right))
                else {
                    continue;
                };
                // The sides move apart, and each against the ground around it.
                let (gl, gr) = (self.ground_flow_at(&left), self.ground_flow_at(&right));
                if (dl.0 - dr.0).hypot(dl.1 - dr.1) < min_px
                    || (dl.0 - gl.0).hypot(dl.1 - gl.1) < min_px
                    || (dr.0 - gr.0).hypot(dr.1 - gr.1) < min_px
                {
                    continue;
                }
                let n = total[6];
                let f = ((e_all - el - er) / 2.0) / ((el + er) / (n - 4.0)).max(1e-12);
                if f >= f_min && best.is_none_or(|(bf, _, _)| f > bf) {
                    best = Some((f, by_column, start + k + 1));
                }
            }
        }
        best.map(|(_, by_column, at)| (by_column, at))
    }
}

/// `img(p) = img(p + shift)` (zero where that falls outside); `tmp` is scratch of the
/// same size.
fn shift_in_place(img: &mut Image<f32>, tmp: &mut Image<f32>, (dx, dy): (isize, isize)) {
    if dx == 0 && dy == 0 {
        return;
    }
    let (w, h) = img.size();
    for y in 0..h {
        let out = tmp.row_mut(y);
        let sy = y as isize + dy;
        if sy < 0 || sy >= h as isize {
            out.fill(0.0);
            continue;
        }
        let src = img.row(sy as usize);
        // out[x] = src[x + dx] for x in lo..hi, 0 elsewhere.
        let lo = (-dx).clamp(0, w as isize) as usize;
        let hi = (w as isize - dx).clamp(lo as isize, w as isize) as usize;
        out[..lo].fill(0.0);
        out[hi..].fill(0.0);
        if lo < hi {
            let s0 = (lo as isize + dx) as usize;
            out[lo..hi].copy_from_slice(&src[s0..s0 + (hi - lo)]);
        }
    }
    std::mem::swap(img, tmp);
}

/// Mean over the `(2r+1)^2` window (zero outside the image) in place; `tmp` is scratch
/// of the same size, `acc` of one row. The vertical sums run along rows (one running
/// sum per column, the same additions in the same order as a column walk). Compiled
/// for AVX2 too and chosen at run time (the same arithmetic).
fn box_mean_in_place(img: &mut Image<f32>, tmp: &mut Image<f32>, acc: &mut Vec<f32>, r: usize) {
    #[cfg(target_arch = "x86_64")]
    if crate::stabilize::has_avx2() {
        // SAFETY: the CPU has just been checked for AVX2, all the function needs; it
        // is the same safe code as `box_mean_generic`.
        #[allow(unsafe_code)]
        unsafe {
            box_mean_avx2(img, tmp, acc, r)
        };
        return;
    }
    box_mean_generic(img, tmp, acc, r);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn box_mean_avx2(img: &mut Image<f32>, tmp: &mut Image<f32>, acc: &mut Vec<f32>, r: usize) {
    box_mean_generic(img, tmp, acc, r);
}

#[inline(always)]
fn box_mean_generic(img: &mut Image<f32>, tmp: &mut Image<f32>, acc: &mut Vec<f32>, r: usize) {
    if r == 0 {
        return;
    }
    let (w, h) = img.size();
    let norm = 1.0 / ((2 * r + 1) * (2 * r + 1)) as f32;
    for y in 0..h {
        let (src, dst) = (img.row(y), tmp.row_mut(y));
        let mut a: f32 = src[..r.min(w)].iter().sum();
        for x in 0..w {
            if x + r < w {
                a += src[x + r];
            }
            if x > r {
                a -= src[x - r - 1];
            }
            dst[x] = a;
        }
    }
    acc.clear();
    acc.resize(w, 0.0);
    for y in 0..r.min(h) {
        for (a, &t) in acc.iter_mut().zip(tmp.row(y)) {
            *a += t;
        }
    }
    for y in 0..h {
        if y + r < h {
            for (a, &t) in acc.iter_mut().zip(tmp.row(y + r)) {
                *a += t;
            }
        }
        if y > r {
            for (a, &t) in acc.iter_mut().zip(tmp.row(y - r - 1)) {
                *a -= t;
            }
        }
        for (o, &a) in img.row_mut(y).iter_mut().zip(acc.iter()) {
            *o = a * norm;
        }
    }
}

/// The column-wise reference of [`box_mean_in_place`].
#[cfg(test)]
fn box_mean_reference(img: &mut Image<f32>, tmp: &mut Image<f32>, r: usize) {
    if r == 0 {
        return;
    }
    let (w, h) = img.size();
    let norm = 1.0 / ((2 * r + 1) * (2 * r + 1)) as f32;
    for y in 0..h {
        let (src, dst) = (img.row(y), tmp.row_mut(y));
        let mut acc: f32 = src[..r.min(w)].iter().sum();
        for x in 0..w {
            if x + r < w {
                acc += src[x + r];
            }
            if x > r {
                acc -= src[x - r - 1];
            }
            dst[x] = acc;
        }
    }
    for x in 0..w {
        let mut acc = 0.0f32;
        for y in 0..r.min(h) {
            acc += tmp.get(x, y);
        }
        for y in 0..h {
            if y + r < h {
                acc += tmp.get(x, y + r);
            }
            if y > r {
                acc -= tmp.get(x, y - r - 1);
            }
            img.set(x, y, acc * norm);
        }
    }
}

/// A margin (pixels) outside which the compensated previous frame may be undefined.
fn displacement_border(
    s: &Similarity,
    model: &PlanarFlow,
    w: usize,
    h: usize,
    (cx, cy, half): (f64, f64, f64),
) -> usize {
    let pts = [
        (0.0, 0.0),
        (w as f64 - 1.0, 0.0),
        (0.0, h as f64 - 1.0),
        (w as f64 - 1.0, h as f64 - 1.0),
    ];
    pts.iter()
        .map(|&(x, y)| {
            let (u, v) = model.flow((x - cx) / half, (y - cy) / half);
            let (px, py) = s.apply(x - u, y - v);
            (px - x).abs().max((py - y).abs())
        })
        .fold(0.0f64, f64::max)
        .min((w.max(h) / 4) as f64)
        .ceil() as usize
        + 2
}

/// [`warp_planar_into`] in `f32` with the row's terms hoisted (the per-frame path);
/// agrees with it within one grey level.
fn warp_planar_fast_into(
    src: &ImageView<'_, u8>,
    cur: &ImageView<'_, u8>,
    s: &Similarity,
    (far, ground, split): (&PlanarFlow, &PlanarFlow, usize),
    (cx, cy, half): (f64, f64, f64),
    dst: &mut Image<u8>,
) {
    let (w, h) = src.size();
    if w < 2 || h < 2 {
        warp_planar_into(src, cur, s, (far, ground, split), (cx, cy, half), dst);
        return;
    }
    let (wf, hf) = ((w - 1) as f32, (h - 1) as f32);
    let inv_half = (1.0 / half) as f32;
    let (sa, sb, stx, sty) = (s.a as f32, s.b as f32, s.tx as f32, s.ty as f32);
    let (cxf, cyf) = (cx as f32, cy as f32);
    for y in 0..h {
        let yn = (y as f32 - cyf) * inv_half;
        let a = if y < split { far } else { ground }.to_f32();
        // u = (a0 + a2 yn) + xn (a1 + a6 xn + a7 yn), v = (a3 + a5 yn + a7 yn^2) + xn (a4 + a6 yn).
        let (u0, u1) = (a[0] + a[2] * yn, a[1] + a[7] * yn);
        let (v0, v1) = (a[3] + a[5] * yn + a[7] * yn * yn, a[4] + a[6] * yn);
        let crow = cur.row(y);
        let out = dst.row_mut(y);
        let yf = y as f32;
        for (x, o) in out.iter_mut().enumerate() {
            let xf = x as f32;
            let xn = (xf - cxf) * inv_half;
            let u = u0 + xn * (u1 + a[6] * xn);
            let v = v0 + xn * v1;
            let (px, py) = (xf - u, yf - v);
            let qx = sa * px - sb * py + stx;
            let qy = sb * px + sa * py + sty;
            if !(qx >= 0.0 && qy >= 0.0 && qx <= wf && qy <= hf) {
                *o = crow[x];
                continue;
            }
            let (x0, y0) = (qx as usize, qy as usize);
            let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
            let (fx, fy) = (qx - x0 as f32, qy - y0 as f32);
            let (r0, r1) = (src.row(y0), src.row(y1));
            let top = r0[x0] as f32 + fx * (r0[x1] as f32 - r0[x0] as f32);
            let bot = r1[x0] as f32 + fx * (r1[x1] as f32 - r1[x0] as f32);
            *o = (top + fy * (bot - top) + 0.5) as u8;
        }
    }
}

/// `dst(p) = src(s(p - model(p)))`, bilinear, with the far model above row `split`
/// and the ground model from it on; outside the source: `cur(p)`. The scalar
/// reference of [`warp_planar_fast_into`].
fn warp_planar_into(
    src: &ImageView<'_, u8>,
    cur: &ImageView<'_, u8>,
    s: &Similarity,
    (far, ground, split): (&PlanarFlow, &PlanarFlow, usize),
    (cx, cy, half): (f64, f64, f64),
    dst: &mut Image<u8>,
) {
    let (w, h) = src.size();
    let (wf, hf) = ((w - 1) as f64, (h - 1) as f64);
    let inv_half = 1.0 / half;
    for y in 0..h {
        let yn = (y as f64 - cy) * inv_half;
        let crow = cur.row(y);
        let out = dst.row_mut(y);
        let model = if y < split { far } else { ground };
        for x in 0..w {
            let (u, v) = model.flow((x as f64 - cx) * inv_half, yn);
            let (qx, qy) = s.apply(x as f64 - u, y as f64 - v);
            if !(qx >= 0.0 && qy >= 0.0 && qx <= wf && qy <= hf) {
                out[x] = crow[x];
                continue;
            }
            out[x] = (sample_u8_clamped(src, qx, qy) + 0.5) as u8;
        }
    }
}

/// The normal-flow images of one frame (working level): the speed along the unit
/// gradient, the unit gradient and its magnitude.
struct NormalFlow<'a> {
    speed: &'a mut Image<f32>,
    nx: &'a mut Image<f32>,
    ny: &'a mut Image<f32>,
    grad: &'a mut Image<f32>,
}

/// [`normal_flow_reference`] with branch-free rows, compiled for AVX2 too and chosen
/// at run time: the same `speed`, and the same `nx`, `ny`, `grad` where `speed` is
/// not NaN (elsewhere they hold values no one reads).
fn normal_flow_into(
    cur: &ImageView<'_, u8>,
    warped: &ImageView<'_, u8>,
    border: usize,
    min_g2: f32,
    out: NormalFlow<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    if crate::stabilize::has_avx2() {
        // SAFETY: the CPU has just been checked for AVX2, all the function needs; it
        // is the same safe code as `normal_flow_generic`.
        #[allow(unsafe_code)]
        unsafe {
            normal_flow_avx2(cur, warped, border, min_g2, out)
        };
        return;
    }
    normal_flow_generic(cur, warped, border, min_g2, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn normal_flow_avx2(
    cur: &ImageView<'_, u8>,
    warped: &ImageView<'_, u8>,
    border: usize,
    min_g2: f32,
    out: NormalFlow<'_>,
) {
    normal_flow_generic(cur, warped, border, min_g2, out);
}

#[inline(always)]
fn normal_flow_generic(
    cur: &ImageView<'_, u8>,
    warped: &ImageView<'_, u8>,
    border: usize,
    min_g2: f32,
    out: NormalFlow<'_>,
) {
    let (w, h) = cur.size();
    let b = border.max(1);
    for y in 0..h {
        let sp = out.speed.row_mut(y);
        if y < b || y + b >= h || 2 * b >= w {
            sp.fill(f32::NAN);
            continue;
        }
        sp[..b].fill(f32::NAN);
        sp[w - b..].fill(f32::NAN);
        // Columns b..w-b, and their neighbours one either side.
        let n = w - 2 * b;
        let (lo, hi) = (b - 1, w - b + 1);
        let (c0, c1, c2) = (
            &cur.row(y - 1)[b..w - b],
            &cur.row(y)[lo..hi],
            &cur.row(y + 1)[b..w - b],
        );
        let (w0, w1, w2) = (
            &warped.row(y - 1)[b..w - b],
            &warped.row(y)[lo..hi],
            &warped.row(y + 1)[b..w - b],
        );
        let sp = &mut sp[b..w - b];
        let nxr = &mut out.nx.row_mut(y)[b..w - b];
        let nyr = &mut out.ny.row_mut(y)[b..w - b];
        let gr = &mut out.grad.row_mut(y)[b..w - b];
        for i in 0..n {
            let ix = 0.25 * ((c1[i + 2] as f32 + w1[i + 2] as f32) - (c1[i] as f32 + w1[i] as f32));
            let iy = 0.25 * ((c2[i] as f32 + w2[i] as f32) - (c0[i] as f32 + w0[i] as f32));
            let it = c1[i + 1] as f32 - w1[i + 1] as f32;
            let g2 = ix * ix + iy * iy;
            let g = g2.sqrt();
            let inv = 1.0 / g;
            gr[i] = g;
            sp[i] = if g2 < min_g2 { f32::NAN } else { -it * inv };
            nxr[i] = ix * inv;
            nyr[i] = iy * inv;
        }
    }
}

/// Normal flow of `cur` against `warped` (averaged central-difference gradients, the
/// temporal difference): `speed` along the unit gradient `(nx, ny)`, NaN where the
/// gradient is weaker than `sqrt(min_g2)` or within `border` of the edge. The scalar
/// reference of [`normal_flow_into`].
#[cfg(test)]
#[allow(clippy::too_many_arguments)]
fn normal_flow_reference(
    cur: &ImageView<'_, u8>,
    warped: &ImageView<'_, u8>,
    border: usize,
    min_g2: f32,
    speed: &mut Image<f32>,
    nx: &mut Image<f32>,
    ny: &mut Image<f32>,
    grad: &mut Image<f32>,
) {
    let (w, h) = cur.size();
    let b = border.max(1);
    for y in 0..h {
        let sp = speed.row_mut(y);
        if y < b || y + b >= h {
            sp.fill(f32::NAN);
            continue;
        }
        let (c0, c1, c2) = (cur.row(y - 1), cur.row(y), cur.row(y + 1));
        let (w0, w1, w2) = (warped.row(y - 1), warped.row(y), warped.row(y + 1));
        let (nxr, nyr, gr) = (nx.row_mut(y), ny.row_mut(y), grad.row_mut(y));
        for x in 0..w {
            if x < b || x + b >= w {
                sp[x] = f32::NAN;
                continue;
            }
            let ix = 0.25
                * ((c1[x + 1] as f32 + w1[x + 1] as f32) - (c1[x - 1] as f32 + w1[x - 1] as f32));
            let iy = 0.25 * ((c2[x] as f32 + w2[x] as f32) - (c0[x] as f32 + w0[x] as f32));
            let it = c1[x] as f32 - w1[x] as f32;
            let g2 = ix * ix + iy * iy;
            if g2 < min_g2 {
                sp[x] = f32::NAN;
                continue;
            }
            let g = g2.sqrt();
            let inv = 1.0 / g;
            gr[x] = g;
            sp[x] = -it * inv;
            nxr[x] = ix * inv;
            nyr[x] = iy * inv;
        }
    }
}

/// The per-pixel inputs of [`residual_rows_into`] (working level).
struct ResidualInputs<'a> {
    speed: &'a Image<f32>,
    nx: &'a Image<f32>,
    ny: &'a Image<f32>,
    grad: &'a Image<f32>,
}

/// The fitted fields and the evidence parameters of [`residual_rows_into`].
#[derive(Clone, Copy)]
struct ResidualModel {
    ground: [f32; 8],
    far: [f32; 8],
    /// Rows above this one also take the far field's residual when smaller.
    far_rows: usize,
    centre: (f32, f32),
    inv_half: f32,
    tau: f32,
    cap: f32,
    inv_gref2: f32,
}

/// Per pixel: `res`, the magnitude of the residual normal flow (the smaller of the
/// ground's and, above `far_rows`, the far field's; NaN without a usable gradient),
/// and `(vx, vy)`, the residual normal-flow vector shrunk by the slack, capped and
/// weighted by the gradient (0 without a usable gradient). Branch-free rows, compiled
/// for AVX2 too and chosen at run time; the same arithmetic either way.
fn residual_rows_into(
    inp: ResidualInputs<'_>,
    model: ResidualModel,
    res: &mut Image<f32>,
    vx: &mut Image<f32>,
    vy: &mut Image<f32>,
) {
    #[cfg(target_arch = "x86_64")]
    if crate::stabilize::has_avx2() {
        // SAFETY: the CPU has just been checked for AVX2, all the function needs; it
        // is the same safe code as `residual_rows_generic`.
        #[allow(unsafe_code)]
        unsafe {
            residual_rows_avx2(inp, model, res, vx, vy)
        };
        return;
    }
    residual_rows_generic(inp, model, res, vx, vy);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn residual_rows_avx2(
    inp: ResidualInputs<'_>,
    model: ResidualModel,
    res: &mut Image<f32>,
    vx: &mut Image<f32>,
    vy: &mut Image<f32>,
) {
    residual_rows_generic(inp, model, res, vx, vy);
}

#[inline(always)]
fn residual_rows_generic(
    inp: ResidualInputs<'_>,
    model: ResidualModel,
    res: &mut Image<f32>,
    vx: &mut Image<f32>,
    vy: &mut Image<f32>,
) {
    let (w, h) = inp.speed.size();
    let m = &model;
    for y in 0..h {
        let sp = &inp.speed.row(y)[..w];
        let (nxr, nyr, gr) = (
            &inp.nx.row(y)[..w],
            &inp.ny.row(y)[..w],
            &inp.grad.row(y)[..w],
        );
        let rr = &mut res.row_mut(y)[..w];
        let (vxr, vyr) = (&mut vx.row_mut(y)[..w], &mut vy.row_mut(y)[..w]);
        let yn = (y as f32 - m.centre.1) * m.inv_half;
        let rows = ResidualRow {
            sp,
            nxr,
            nyr,
            gr,
            rr,
            vxr,
            vyr,
        };
        if y < m.far_rows {
            residual_row::<true>(rows, yn, m);
        } else {
            residual_row::<false>(rows, yn, m);
        }
    }
}

/// One row's slices of [`residual_rows_generic`], all of the image's width.
struct ResidualRow<'a> {
    sp: &'a [f32],
    nxr: &'a [f32],
    nyr: &'a [f32],
    gr: &'a [f32],
    rr: &'a mut [f32],
    vxr: &'a mut [f32],
    vyr: &'a mut [f32],
}

/// One row of [`residual_rows_generic`] (with the far field's residual when `FAR`),
/// written to vectorize: selects instead of branches, `i32` columns.
#[inline(always)]
fn residual_row<const FAR: bool>(row: ResidualRow<'_>, yn: f32, m: &ResidualModel) {
    #[inline(always)]
    fn dot(x: f32, y: f32, nx: f32, ny: f32, a: &[f32; 8]) -> f32 {
        // The terms of `Sample::basis` in its order, summed as `Sample::residual` does.
        let r = nx * x + ny * y;
        let b = [nx, nx * x, nx * y, ny, ny * x, ny * y, r * x, r * y];
        let mut p = 0.0;
        for k in 0..8 {
            p += b[k] * a[k];
        }
        p
    }
    let n = row.sp.len().min(i32::MAX as usize);
    let (sp, nxr, nyr, gr) = (&row.sp[..n], &row.nxr[..n], &row.nyr[..n], &row.gr[..n]);
    let (rr, vxr, vyr) = (&mut row.rr[..n], &mut row.vxr[..n], &mut row.vyr[..n]);
    for xi in 0..n as i32 {
        let x = xi as usize;
        let sv = sp[x];
        let (nx, ny) = (nxr[x], nyr[x]);
        let xn = (xi as f32 - m.centre.0) * m.inv_half;
        let rg = sv - dot(xn, yn, nx, ny, &m.ground);
        let r = if FAR {
            let rf = sv - dot(xn, yn, nx, ny, &m.far);
            if rf.abs() < rg.abs() { rf } else { rg }
        } else {
            rg
        };
        // `max`/`min` and `copysign` are `clamp` and `signum` where `r` is a number
        // (every pixel whose value is kept).
        let mag = (r.abs() - m.tau).max(0.0).min(m.cap)
            * (gr[x] * gr[x] * m.inv_gref2).min(1.0)
            * 1.0f32.copysign(r);
        let valid = !sv.is_nan();
        rr[x] = if valid { r.abs() } else { f32::NAN };
        vxr[x] = if valid { mag * nx } else { 0.0 };
        vyr[x] = if valid { mag * ny } else { 0.0 };
    }
}

/// Greedy one-to-one matching of detected boxes to truth boxes by IoU (best pairs
/// first); returns the number of pairs with IoU >= `min_iou` (true positives).
pub fn match_boxes(detections: &[PixelBox], truth: &[PixelBox], min_iou: f64) -> usize {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, d) in detections.iter().enumerate() {
        for (j, t) in truth.iter().enumerate() {
            let iou = d.iou(t);
            if iou >= min_iou {
                pairs.push((iou, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap_or(std::cmp::Ordering::Equal));
    let mut used_d = vec![false; detections.len()];
    let mut used_t = vec![false; truth.len()];
    let mut tp = 0;
    for (_, i, j) in pairs {
        if !used_d[i] && !used_t[j] {
            used_d[i] = true;
            used_t[j] = true;
            tp += 1;
        }
    }
    tp
}

/// Object-level detection counts accumulated over frames.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct DetectionScore {
    /// Detections matched to a truth object.
    pub true_positives: usize,
    /// Detections matched to nothing.
    pub false_positives: usize,
    /// Truth objects not detected.
    pub false_negatives: usize,
}

impl DetectionScore {
    /// Adds one frame: detections and truth boxes, matched at `min_iou`.
    pub fn add(&mut self, detections: &[PixelBox], truth: &[PixelBox], min_iou: f64) {
        let tp = match_boxes(detections, truth, min_iou);
        self.true_positives += tp;
        self.false_positives += detections.len() - tp;
        self.false_negatives += truth.len() - tp;
    }

    /// TP / (TP + FP), 1 when nothing was detected.
    pub fn precision(&self) -> f64 {
        let d = self.true_positives + self.false_positives;
        if d == 0 {
            1.0
        } else {
            self.true_positives as f64 / d as f64
        }
    }

    /// TP / (TP + FN), 1 when there was nothing to detect.
    pub fn recall(&self) -> f64 {
        let d = self.true_positives + self.false_negatives;
        if d == 0 {
            1.0
        } else {
            self.true_positives as f64 / d as f64
        }
    }

    /// Harmonic mean of precision and recall.
    pub fn f1(&self) -> f64 {
        let (p, r) = (self.precision(), self.recall());
        if p + r == 0.0 {
            0.0
        } else {
            2.0 * p * r / (p + r)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_planar_warp_matches_the_reference() {
        let src = Image::from_fn(61, 47, |x, y| ((x * 37 + y * 91 + x * y) % 251) as u8);
        let cur = Image::from_fn(61, 47, |x, y| ((x + y) % 7) as u8);
        let far = PlanarFlow {
            a: [0.3, -0.2, 0.0, 0.4, 0.1, 0.0, 0.0, 0.0],
        };
        let ground = PlanarFlow {
            a: [-0.5, 0.7, 0.2, 0.9, -0.3, 1.1, 0.4, -0.6],
        };
        let s = Similarity::about(1.01, 0.02, 1.3, -0.7, 30.0, 23.0);
        let geo = (30.0, 23.0, 30.5);
        let (mut a, mut b) = (Image::new(61, 47), Image::new(61, 47));
        warp_planar_into(
            &src.view(),
            &cur.view(),
            &s,
            (&far, &ground, 20),
            geo,
            &mut a,
        );
        warp_planar_fast_into(
            &src.view(),
            &cur.view(),
            &s,
            (&far, &ground, 20),
            geo,
            &mut b,
        );
        let mut differ = 0;
        for (p, q) in a.as_slice().iter().zip(b.as_slice()) {
            let d = (*p as i32 - *q as i32).abs();
            // A source point on the border may fall either side in f32: then one of
            // the two copies `cur`.
            if d > 1 {
                differ += 1;
            }
        }
        assert!(differ <= 2, "{differ} pixels differ by more than 1");
    }

    #[test]
    fn fast_normal_flow_matches_the_reference() {
        let (w, h) = (37, 29);
        let cur = Image::from_fn(w, h, |x, y| ((x * 37 + y * 91 + x * y) % 251) as u8);
        let warped = Image::from_fn(w, h, |x, y| ((x * 41 + y * 83 + 3 * x * y) % 241) as u8);
        for (border, min_g2) in [(1, 9.0), (3, 100.0), (20, 9.0)] {
            let mut a: Vec<Image<f32>> = (0..4).map(|_| Image::new(w, h)).collect();
            let mut b = a.clone();
            let [s, x, y, g] = &mut a[..] else {
                unreachable!()
            };
            normal_flow_into(
                &cur.view(),
                &warped.view(),
                border,
                min_g2,
                NormalFlow {
                    speed: s,
                    nx: x,
                    ny: y,
                    grad: g,
                },
            );
            let [s2, x2, y2, g2] = &mut b[..] else {
                unreachable!()
            };
            normal_flow_reference(&cur.view(), &warped.view(), border, min_g2, s2, x2, y2, g2);
            let mut valid = 0;
            for i in 0..w * h {
                let (p, q) = (a[0].as_slice()[i], b[0].as_slice()[i]);
                assert_eq!(p.to_bits(), q.to_bits(), "speed {i}, border {border}");
                if !p.is_nan() {
                    valid += 1;
                    for k in 1..4 {
                        assert_eq!(a[k].as_slice()[i], b[k].as_slice()[i], "image {k} at {i}");
                    }
                }
            }
            assert!(border == 20 || valid > 100, "{valid} valid pixels");
        }
    }

    #[test]
    fn residual_rows_match_the_samples() {
        let (w, h) = (23, 19);
        let f = |k: usize| {
            Image::from_fn(w, h, move |x, y| {
                ((x * 7 + y * 13 + k) % 17) as f32 / 8.0 - 1.0
            })
        };
        let speed = Image::from_fn(w, h, |x, y| {
            if (x + 2 * y) % 5 == 0 {
                f32::NAN
            } else {
                ((x * 3 + y) % 11) as f32 / 5.0 - 1.0
            }
        });
        let (nx, ny, grad) = (f(1), f(2), Image::from_fn(w, h, |x, y| (x + y) as f32));
        let model = ResidualModel {
            ground: [0.3, -0.2, 0.1, 0.5, -0.4, 0.2, 0.05, -0.07],
            far: [-0.1, 0.2, 0.0, 0.3, 0.1, 0.0, 0.0, 0.0],
            far_rows: 7,
            centre: (11.0, 9.0),
            inv_half: 1.0 / 11.5,
            tau: 0.2,
            cap: 1.0,
            inv_gref2: 1.0 / 256.0,
        };
        let (mut res, mut vx, mut vy) = (Image::new(w, h), Image::new(w, h), Image::new(w, h));
        residual_rows_into(
            ResidualInputs {
                speed: &speed,
                nx: &nx,
                ny: &ny,
                grad: &grad,
            },
            model,
            &mut res,
            &mut vx,
            &mut vy,
        );
        for y in 0..h {
            for x in 0..w {
                let sv = speed.get(x, y);
                if sv.is_nan() {
                    assert!(res.get(x, y).is_nan() && vx.get(x, y) == 0.0 && vy.get(x, y) == 0.0);
                    continue;
                }
                let smp = Sample {
                    row: y as u32,
                    xn: (x as f32 - 11.0) * model.inv_half,
                    yn: (y as f32 - 9.0) * model.inv_half,
                    nx: nx.get(x, y),
                    ny: ny.get(x, y),
                    s: sv,
                };
                let mut r = smp.residual(&model.ground);
                if y < model.far_rows && smp.residual(&model.far).abs() < r.abs() {
                    r = smp.residual(&model.far);
                }
                let g = grad.get(x, y);
                let m = (r.abs() - 0.2).clamp(0.0, 1.0) * (g * g / 256.0).min(1.0) * r.signum();
                assert_eq!(res.get(x, y), r.abs(), "({x}, {y})");
                assert_eq!(vx.get(x, y), m * smp.nx, "({x}, {y})");
                assert_eq!(vy.get(x, y), m * smp.ny, "({x}, {y})");
            }
        }
    }

    #[test]
    fn shift_moves_and_zero_fills() {
        let (w, h) = (9, 7);
        let img = Image::from_fn(w, h, |x, y| (x * 10 + y) as f32 + 1.0);
        for shift in [(0, 0), (2, -1), (-3, 2), (9, 0), (-12, 1), (1, 7)] {
            let mut a = img.clone();
            shift_in_place(&mut a, &mut Image::new(w, h), shift);
            for y in 0..h {
                for x in 0..w {
                    let (sx, sy) = (x as isize + shift.0, y as isize + shift.1);
                    let want = if (0..w as isize).contains(&sx) && (0..h as isize).contains(&sy) {
                        img.get(sx as usize, sy as usize)
                    } else {
                        0.0
                    };
                    assert_eq!(a.get(x, y), want, "{shift:?} at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn box_mean_matches_the_reference() {
        for (w, h, r) in [(17, 11, 1), (9, 23, 2), (3, 4, 3), (40, 30, 0)] {
            let img = Image::from_fn(w, h, |x, y| ((x * 31 + y * 17) % 23) as f32 - 11.0);
            let (mut a, mut b) = (img.clone(), img.clone());
            let mut tmp = Image::new(w, h);
            box_mean_in_place(&mut a, &mut tmp, &mut Vec::new(), r);
            box_mean_reference(&mut b, &mut tmp, r);
            assert_eq!(a.as_slice(), b.as_slice(), "{w}x{h} r {r}");
        }
    }

    #[test]
    fn fast_planar_fit_matches_the_reference() {
        let truth = PlanarFlow {
            a: [0.8, -0.3, 0.2, -0.4, 0.25, 0.5, 0.3, -0.2],
        };
        let mut rng = crate::synthetic::SplitMix64::new(5);
        let mut samples = Vec::new();
        for j in 0..64u32 {
            for i in 0..64 {
                let (xn, yn) = (i as f32 / 32.0 - 1.0, j as f32 / 32.0 - 1.0);
                let ang = rng.uniform(0.0, std::f64::consts::TAU) as f32;
                let (nx, ny) = (ang.cos(), ang.sin());
                let (u, v) = truth.flow(xn as f64, yn as f64);
                let noise = rng.uniform(-0.1, 0.1) as f32;
                let bad = if rng.next_f64() < 0.15 { 1.5 } else { 0.0 };
                samples.push(Sample {
                    row: j,
                    xn,
                    yn,
                    nx,
                    ny,
                    s: nx * u as f32 + ny * v as f32 + noise + bad,
                });
            }
        }
        let init = PlanarFlow {
            a: [0.5, 0.0, 0.0, -0.2, 0.0, 0.3, 0.0, 0.0],
        };
        for (free, init, iters) in [
            (&GROUND_TERMS, PlanarFlow::default(), 4),
            (&FAR_TERMS, PlanarFlow::default(), 3),
            (&GROUND_TERMS, init, 2),
        ] {
            let mut scratch = FitScratch::default();
            let (a, sa) = fit_planar(&samples, free, &init, iters, &mut scratch);
            let (b, sb) = fit_planar_reference(&samples, free, &init, iters, &mut scratch);
            for (x, y) in a.a.iter().zip(&b.a) {
                assert!((x - y).abs() < 2e-3, "{:?} vs {:?}", a.a, b.a);
            }
            assert!((sa - sb).abs() < 0.01 * sb, "{sa} vs {sb}");
        }
    }

    #[test]
    fn planar_fit_recovers_a_planar_field() {
        let truth = PlanarFlow {
            a: [0.4, -0.3, 0.2, -0.1, 0.25, 0.5, 0.3, -0.2],
        };
        let mut samples = Vec::new();
        for j in 0..30 {
            for i in 0..30 {
                let (xn, yn) = (i as f32 / 15.0 - 1.0, j as f32 / 15.0 - 1.0);
                let ang = (i * 7 + j * 13) as f32 * 0.37;
                let (nx, ny) = (ang.cos(), ang.sin());
                let (u, v) = truth.flow(xn as f64, yn as f64);
                // Every 10th sample an outlier (an independently moving pixel).
                let bad = if (i + j) % 10 == 0 { 2.0 } else { 0.0 };
                samples.push(Sample {
                    row: j,
                    xn,
                    yn,
                    nx,
                    ny,
                    s: nx * u as f32 + ny * v as f32 + bad,
                });
            }
        }
        let (fit, _) = fit_planar(
            &samples,
            &GROUND_TERMS,
            &PlanarFlow::default(),
            6,
            &mut FitScratch::default(),
        );
        for (f, t) in fit.a.iter().zip(&truth.a) {
            assert!((f - t).abs() < 1e-3, "{:?} vs {:?}", fit.a, truth.a);
        }
        // Expansion about (0.2, -0.1): the focus of expansion is the field's zero.
        let k = 0.05;
        let e = PlanarFlow {
            a: [-0.2 * k, k, 0.0, 0.1 * k, 0.0, k, 0.0, 0.0],
        };
        let (x, y) = e.zero(3.0).unwrap();
        assert!((x - 0.2).abs() < 1e-9 && (y + 0.1).abs() < 1e-9, "{x} {y}");
    }
}
