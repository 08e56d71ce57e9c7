//! Electronic image stabilization (the paper's section 4.1.1), made robust.
//!
//! Per frame, [`MotionEstimator`] registers the new frame against the previous one:
//!
//! 1. the frame is filtered (3x3 binomial) and reduced to a pyramid of 2x2 box averages;
//! 2. a 5x5 feature detector (the smaller eigenvalue of the gradient structure tensor
//!    summed over 5x5) runs on the top level; its maxima are taken in vertical strips
//!    (one candidate per cell, the best few per strip), optionally favouring a band
//!    around the horizon (`horizon_fraction`, `horizon_weight`);
//! 3. an 11x11 patch around each feature is correlated (sum of squared differences)
//!    with the previous frame; the subpixel peak comes from a second-order surface fit
//!    over the 3x3 neighbourhood of the best integer shift;
//! 4. a similarity (rotation, translation, scale) is fitted to all matches by RANSAC
//!    (two-point samples), then by iteratively reweighted least squares (Tukey weights)
//!    on the inliers; the fit is carried down the pyramid, each finer level searching a
//!    small window around the prediction of the coarser one.
//!
//! [`Stabilizer`] accumulates the inter-frame motion into the camera path
//! (`reference_from_frame`), smooths the path ([`Smoothing`]: lock to a reference as the
//! paper does, a causal low-pass that lets pans through, or a centred sliding window with
//! a bounded lag), and warps each frame by the difference between the smoothed and the
//! raw path with bilinear interpolation. When tracking is lost (too few inliers) it
//! re-anchors: the path restarts at the current frame instead of drifting.
//!
//! The defaults ([`StabilizeParams::preset`] `paper`) suit a robot's camera: the
//! low-pass lets intended motion through. [`StabilizeParams::itf`] (`itf`) locks to
//! the first frame with OpenCV-style black borders, for clips and for the inter-frame
//! fidelity comparison with OpenCV's usual stabilizer.
//!
//! ```
//! use rcs_vision::image::Image;
//! use rcs_vision::stabilize::{StabilizeParams, Stabilizer};
//! use rcs_vision::synthetic::Texture;
//!
//! let tex = Texture::standard(3);
//! let frame = |dx: f64| Image::from_fn(96, 96, |x, y| tex.sample(x as f64 - dx, y as f64) as u8);
//! let mut stab = Stabilizer::new(StabilizeParams::default()).unwrap();
//! let mut out = Image::<u8>::new(96, 96);
//! stab.process(&frame(0.0).view(), &mut out.view_mut()).unwrap();
//! let report = stab.process(&frame(1.5).view(), &mut out.view_mut()).unwrap().unwrap();
//! // The content moved 1.5 px right: a point of the new frame is 1.5 px left in the old.
//! assert!((report.prev_from_cur.tx + 1.5).abs() < 0.1);
//! ```

use crate::error::{Result, VisionError, parse_param as parse};
use crate::image::{Image, ImageView, ImageViewMut, check_size};
use crate::synthetic::{Affine2, SplitMix64};

mod warp;

/// A 2-D similarity `p' = s R(angle) p + t`, stored as `a = s cos(angle)`,
/// `b = s sin(angle)`: `x' = a x - b y + tx`, `y' = b x + a y + ty`. A positive angle
/// turns +x towards +y (clockwise on screen), as [`Affine2::rotation_about`].
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Similarity {
    /// `scale * cos(angle)`.
    pub a: f64,
    /// `scale * sin(angle)`.
    pub b: f64,
    /// Translation in x, pixels.
    pub tx: f64,
    /// Translation in y, pixels.
    pub ty: f64,
}

impl Similarity {
    /// The identity.
    pub const IDENTITY: Self = Self {
        a: 1.0,
        b: 0.0,
        tx: 0.0,
        ty: 0.0,
    };

    /// Scale, rotation (radians) about the origin, then translation.
    pub fn new(scale: f64, angle_rad: f64, tx: f64, ty: f64) -> Self {
        let (s, c) = angle_rad.sin_cos();
        Self {
            a: scale * c,
            b: scale * s,
            tx,
            ty,
        }
    }

    /// Scale and rotation about (cx, cy), then a translation by (dx, dy):
    /// `p' = c + s R (p - c) + d`.
    pub fn about(scale: f64, angle_rad: f64, dx: f64, dy: f64, cx: f64, cy: f64) -> Self {
        let m = Self::new(scale, angle_rad, 0.0, 0.0);
        let (rx, ry) = m.apply(cx, cy);
        Self {
            tx: cx + dx - rx,
            ty: cy + dy - ry,
            ..m
        }
    }

    /// Applies the map to (x, y).
    #[inline]
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        (
            self.a * x - self.b * y + self.tx,
            self.b * x + self.a * y + self.ty,
        )
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Self) -> Self {
        let (tx, ty) = self.apply(other.tx, other.ty);
        Self {
            a: self.a * other.a - self.b * other.b,
            b: self.a * other.b + self.b * other.a,
            tx,
            ty,
        }
    }

    /// The inverse map (the identity for a degenerate map of zero scale).
    pub fn inverse(&self) -> Self {
        let n = self.a * self.a + self.b * self.b;
        if n <= f64::MIN_POSITIVE || !n.is_finite() {
            return Self::IDENTITY;
        }
        let (a, b) = (self.a / n, -self.b / n);
        let m = Self {
            a,
            b,
            tx: 0.0,
            ty: 0.0,
        };
        let (tx, ty) = m.apply(self.tx, self.ty);
        Self {
            a,
            b,
            tx: -tx,
            ty: -ty,
        }
    }

    /// The scale factor.
    pub fn scale(&self) -> f64 {
        self.a.hypot(self.b)
    }

    /// The rotation angle in radians, in (-pi, pi].
    pub fn angle(&self) -> f64 {
        self.b.atan2(self.a)
    }

    /// Where the map moves the point (cx, cy), minus the point: the translation of the
    /// map "about" that point.
    pub fn translation_at(&self, cx: f64, cy: f64) -> (f64, f64) {
        let (x, y) = self.apply(cx, cy);
        (x - cx, y - cy)
    }

    /// As a general affine map.
    pub fn to_affine(&self) -> Affine2 {
        Affine2([self.a, -self.b, self.tx, self.b, self.a, self.ty])
    }

    /// The same map expressed in coordinates `x_new = factor * x_old + offset` (both
    /// axes), e.g. `factor = 2, offset = 0.5` from a 2x2-box pyramid level to the level
    /// below it.
    pub fn rescaled(&self, factor: f64, offset: f64) -> Self {
        let (rx, ry) = (
            self.a * offset - self.b * offset,
            self.b * offset + self.a * offset,
        );
        Self {
            a: self.a,
            b: self.b,
            tx: factor * self.tx + offset - rx,
            ty: factor * self.ty + offset - ry,
        }
    }

    /// Whether every coefficient is finite.
    pub fn is_finite(&self) -> bool {
        self.a.is_finite() && self.b.is_finite() && self.tx.is_finite() && self.ty.is_finite()
    }
}

impl Default for Similarity {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// How the camera path is smoothed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Smoothing {
    /// Align every frame to the reference frame (the paper's behaviour): all motion is
    /// removed, intended motion too. The reference moves on when tracking is lost or
    /// the correction exceeds `max_correction_px`.
    Lock,
    /// A causal low-pass (Brown's double exponential smoothing, time constant
    /// `time_constant_frames`): no frame of delay, steady pans pass without lag, shake
    /// faster than the time constant is removed.
    LowPass,
    /// A centred moving average over `2 * window_lag_frames + 1` frames: the best
    /// smoothing, at a delay of `window_lag_frames` frames.
    Window,
}

impl std::str::FromStr for Smoothing {
    type Err = ();
    fn from_str(s: &str) -> std::result::Result<Self, ()> {
        match s {
            "lock" => Ok(Self::Lock),
            "low_pass" => Ok(Self::LowPass),
            "window" => Ok(Self::Window),
            _ => Err(()),
        }
    }
}

/// Parameters of [`MotionEstimator`] and [`Stabilizer`]. Defaults follow the paper
/// (5x5 detector, 11x11 patches, vertical strips, similarity model).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StabilizeParams {
    /// Number of vertical strips the features are spread over.
    pub strips: usize,
    /// Cells per strip (one candidate maximum per cell).
    pub cells_per_strip: usize,
    /// Features kept per strip (the strongest cells).
    pub features_per_strip: usize,
    /// Height of the horizon band as a fraction of the image height (0 top, 1 bottom).
    pub horizon_fraction: f64,
    /// How strongly features near the horizon are favoured (0: not at all; 1: a
    /// feature on the horizon counts double).
    pub horizon_weight: f64,
    /// Features weaker than this fraction of the strongest are dropped.
    pub min_response_ratio: f64,
    /// Correlation patch radius (5: 11x11 patches).
    pub patch_radius: usize,
    /// Largest inter-frame shift searched, pixels at full resolution.
    pub max_shift_px: f64,
    /// Pyramid levels (1: full resolution only). Reduced automatically for small frames.
    pub levels: usize,
    /// Search radius at the finer levels around the coarser prediction, pixels.
    pub fine_search_px: usize,
    /// RANSAC iterations (two-point samples).
    pub ransac_iterations: usize,
    /// A match is an inlier when its residual is below this, pixels at full resolution.
    pub inlier_threshold_px: f64,
    /// Fewer inliers than this means tracking is lost (re-anchor).
    pub min_inliers: usize,
    /// Reweighting iterations after RANSAC.
    pub irls_iterations: usize,
    /// Gauss-Newton (inverse compositional Lucas-Kanade) steps refining each
    /// full-resolution match after the surface fit (0: the surface fit alone, as the
    /// paper). The surface fit of a 3x3 SSD neighbourhood is biased towards whole
    /// pixels; the refinement removes most of that bias.
    pub refine_iterations: usize,
    /// Fit the scale (true) or only rotation and translation (false).
    pub fit_scale: bool,
    /// Path smoothing mode.
    pub smoothing: Smoothing,
    /// Time constant of the low-pass, frames.
    pub time_constant_frames: f64,
    /// Half width of the sliding window (and the delay it costs), frames.
    pub window_lag_frames: usize,
    /// Largest correction applied, pixels at the image centre (0: unlimited). Beyond it
    /// the smoothed path is pulled towards the raw one (lock mode re-anchors).
    pub max_correction_px: f64,
    /// Seed of the RANSAC sampler (runs are deterministic).
    pub seed: u64,
    /// Gauss-Newton steps of a direct (photometric) refinement of the frame-to-frame
    /// similarity after the feature fit (0: off, the paper's method). Each step
    /// minimizes the robust (Huber) sum of squared intensity differences between the
    /// frame and the warped previous frame at pyramid level `direct_level`, which is
    /// what the inter-frame fidelity measures; the best model seen is kept.
    pub direct_iterations: usize,
    /// Pyramid level of the direct refinement (0: full resolution; clamped to the
    /// top level).
    pub direct_level: usize,
    /// Pixel step of the direct refinement in x and y (1: every pixel).
    pub direct_step: usize,
    /// Huber threshold of the direct refinement, grey levels.
    pub direct_huber: f64,
    /// Central fraction of the width and height the direct refinement uses (1: the
    /// whole frame; e.g. 0.7 for the part a cropped display keeps).
    pub direct_region: f64,
    /// Output pixels that the warped frame does not cover keep the previous output's
    /// value (a mosaic of the earlier frames) instead of black (false).
    pub border_hold: bool,
    /// The frame's edge fades into the black fill over one pixel, taps outside the
    /// frame counting as black in the bilinear blend (OpenCV's `warpAffine` with a
    /// constant border), instead of the edge pixels being replicated over half a pixel
    /// and black beyond (false).
    pub border_blend: bool,
}

impl Default for StabilizeParams {
    fn default() -> Self {
        Self {
            strips: 8,
            cells_per_strip: 6,
            features_per_strip: 4,
            horizon_fraction: 0.5,
            horizon_weight: 0.0,
            min_response_ratio: 0.01,
            patch_radius: 5,
            max_shift_px: 24.0,
            levels: 3,
            fine_search_px: 2,
            ransac_iterations: 64,
            inlier_threshold_px: 1.0,
            min_inliers: 6,
            irls_iterations: 4,
            refine_iterations: 2,
            fit_scale: true,
            smoothing: Smoothing::LowPass,
            time_constant_frames: 8.0,
            window_lag_frames: 8,
            max_correction_px: 0.0,
            seed: 1,
            direct_iterations: 0,
            direct_level: 1,
            direct_step: 1,
            direct_huber: 8.0,
            direct_region: 1.0,
            border_hold: false,
            border_blend: false,
        }
    }
}

impl StabilizeParams {
    /// The names [`StabilizeParams::preset`] knows.
    pub const PRESETS: [&'static str; 2] = ["paper", "itf"];

    /// A named parameter set: `paper` is [`Default`] (the paper's method with a causal
    /// low-pass path, for a moving robot: intended motion passes);
    /// `itf` is [`StabilizeParams::itf`].
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming `preset` for an unknown name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Self::default()),
            "itf" => Ok(Self::itf()),
            _ => Err(invalid(
                "preset",
                name,
                "unknown stabilization preset (paper or itf)",
            )),
        }
    }

    /// The configuration for inter-frame fidelity on a clip, and for comparison with
    /// OpenCV's usual feature-track stabilizer (which locks to the first frame and
    /// leaves uncovered pixels black): lock mode, the frame's edge blended into the
    /// black fill as OpenCV's `warpAffine` does (`border_blend`), and 8 features in
    /// each of 8 strips instead of 4. All motion is removed, intended motion too, so
    /// the picture drifts out of the frame on a pan: for clips, not for a robot's
    /// camera.
    pub fn itf() -> Self {
        Self {
            smoothing: Smoothing::Lock,
            border_blend: true,
            cells_per_strip: 8,
            features_per_strip: 8,
            ..Self::default()
        }
    }
}

fn invalid(name: &'static str, value: impl ToString, reason: &'static str) -> VisionError {
    VisionError::InvalidParameter {
        name,
        value: value.to_string(),
        reason,
    }
}

impl StabilizeParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming the first bad parameter.
    pub fn validate(&self) -> Result<()> {
        /// `lo..=hi` for a count.
        fn count(
            name: &'static str,
            v: usize,
            lo: usize,
            hi: usize,
            why: &'static str,
        ) -> Result<()> {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(invalid(name, v, why))
            }
        }
        /// `ok` (already tested, finite included) for a real.
        fn real(name: &'static str, v: f64, ok: bool, why: &'static str) -> Result<()> {
            if ok && v.is_finite() {
                Ok(())
            } else {
                Err(invalid(name, v, why))
            }
        }
        let cells = self.cells_per_strip;
        count("strips", self.strips, 1, 64, "must be 1..=64")?;
        count("cells_per_strip", cells, 1, 64, "must be 1..=64")?;
        let why = "must be 1..=cells_per_strip";
        count("features_per_strip", self.features_per_strip, 1, cells, why)?;
        let hf = self.horizon_fraction;
        real(
            "horizon_fraction",
            hf,
            (0.0..=1.0).contains(&hf),
            "must be in 0..=1",
        )?;
        let hw = self.horizon_weight;
        real("horizon_weight", hw, hw >= 0.0, "must be >= 0")?;
        let mr = self.min_response_ratio;
        real(
            "min_response_ratio",
            mr,
            (0.0..1.0).contains(&mr),
            "must be in 0..1",
        )?;
        count("patch_radius", self.patch_radius, 1, 15, "must be 1..=15")?;
        let ms = self.max_shift_px;
        real(
            "max_shift_px",
            ms,
            (1.0..=256.0).contains(&ms),
            "must be 1..=256",
        )?;
        count("levels", self.levels, 1, 6, "must be 1..=6")?;
        count("fine_search_px", self.fine_search_px, 1, 8, "must be 1..=8")?;
        let why = "must be at least 1";
        count(
            "ransac_iterations",
            self.ransac_iterations,
            1,
            usize::MAX,
            why,
        )?;
        let it = self.inlier_threshold_px;
        real("inlier_threshold_px", it, it > 0.0, "must be > 0")?;
        count(
            "min_inliers",
            self.min_inliers,
            2,
            usize::MAX,
            "must be at least 2",
        )?;
        count(
            "refine_iterations",
            self.refine_iterations,
            0,
            10,
            "must be 0..=10",
        )?;
        let tc = self.time_constant_frames;
        real("time_constant_frames", tc, tc >= 1.0, "must be at least 1")?;
        count(
            "window_lag_frames",
            self.window_lag_frames,
            0,
            256,
            "must be 0..=256",
        )?;
        let mc = self.max_correction_px;
        real("max_correction_px", mc, mc >= 0.0, "must be >= 0")?;
        let why = "must be 0..=20";
        count("direct_iterations", self.direct_iterations, 0, 20, why)?;
        count("direct_level", self.direct_level, 0, 5, "must be 0..=5")?;
        count("direct_step", self.direct_step, 1, 16, "must be 1..=16")?;
        let hu = self.direct_huber;
        real("direct_huber", hu, hu > 0.0, "must be > 0")?;
        let dr = self.direct_region;
        let why = "must be in 0.1..=1";
        real("direct_region", dr, (0.1..=1.0).contains(&dr), why)?;
        Ok(())
    }

    /// Sets one parameter from text (`--set KEY=VALUE`), then validates; on an error
    /// `self` is left as it was.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] for an unknown key or a bad value.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let mut next = self.clone();
        let n = "must be a non-negative integer";
        let f = "must be a number";
        let b = "must be true or false";
        let sm = "must be lock, low_pass or window";
        macro_rules! fields {
            ($($field:ident: $why:expr),* $(,)?) => {
                match key {
                    $(stringify!($field) => {
                        next.$field = parse(stringify!($field), value, $why)?
                    })*
                    _ => {
                        return Err(VisionError::InvalidParameter {
                            name: "key",
                            value: key.to_string(),
                            reason: "unknown stabilization parameter",
                        });
                    }
                }
            };
        }
        fields!(
            strips: n, cells_per_strip: n, features_per_strip: n, horizon_fraction: f,
            horizon_weight: f, min_response_ratio: f, patch_radius: n, max_shift_px: f,
            levels: n, fine_search_px: n, ransac_iterations: n, inlier_threshold_px: f,
            min_inliers: n, irls_iterations: n, refine_iterations: n, fit_scale: b, smoothing: sm,
            time_constant_frames: f, window_lag_frames: n, max_correction_px: f, seed: n,
            direct_iterations: n, direct_level: n, direct_step: n, direct_huber: f,
            direct_region: f, border_hold: b, border_blend: b,
        );
        next.validate()?;
        *self = next;
        Ok(())
    }
}

// ---------------------------------------------------------------------------------------
// Kernels (u8, integer arithmetic).

/// 3x3 binomial smoothing ((1 2 1) x (1 2 1) / 16) of an 8-bit image, replicated
/// borders. `row_tmp` is scratch (resized to the width). Vertical pass first, into one
/// row of sums, then the horizontal pass: both are slice-wise loops that vectorize.
#[inline(always)]
fn binomial3_into(src: &ImageView<'_, u8>, dst: &mut Image<u8>, row_tmp: &mut Vec<u16>) {
    let (w, h) = src.size();
    dst.resize(w, h);
    if w == 0 || h == 0 {
        return;
    }
    row_tmp.resize(w, 0);
    let v = &mut row_tmp[..w];
    for y in 0..h {
        let (a, b, c) = (
            src.row(y.saturating_sub(1)),
            src.row(y),
            src.row((y + 1).min(h - 1)),
        );
        for (((o, &a), &b), &c) in v.iter_mut().zip(a).zip(b).zip(c) {
            *o = a as u16 + 2 * b as u16 + c as u16;
        }
        let out = dst.row_mut(y);
        if w == 1 {
            out[0] = ((4 * v[0] + 8) >> 4) as u8;
            continue;
        }
        out[0] = ((3 * v[0] + v[1] + 8) >> 4) as u8;
        out[w - 1] = ((v[w - 2] + 3 * v[w - 1] + 8) >> 4) as u8;
        for (((o, &l), &m), &r) in out[1..w - 1]
            .iter_mut()
            .zip(&v[..w - 2])
            .zip(&v[1..w - 1])
            .zip(&v[2..])
        {
            *o = ((l + 2 * m + r + 8) >> 4) as u8;
        }
    }
}

/// The filtered pyramid of `frame` into `levels` (binomial, then 2x2 boxes), compiled
/// for AVX2 too and chosen at run time.
#[allow(unsafe_code)]
fn pyramid_into(frame: &ImageView<'_, u8>, levels: &mut [Image<u8>], row_tmp: &mut Vec<u16>) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: `pyramid_avx2` only requires AVX2, which the CPU has just been
        // checked to support; it is the same safe code as `pyramid_generic`.
        unsafe { pyramid_avx2(frame, levels, row_tmp) };
        return;
    }
    pyramid_generic(frame, levels, row_tmp);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn pyramid_avx2(frame: &ImageView<'_, u8>, levels: &mut [Image<u8>], row_tmp: &mut Vec<u16>) {
    pyramid_generic(frame, levels, row_tmp);
}

#[inline(always)]
fn pyramid_generic(frame: &ImageView<'_, u8>, levels: &mut [Image<u8>], row_tmp: &mut Vec<u16>) {
    let Some((first, rest)) = levels.split_first_mut() else {
        return;
    };
    binomial3_into(frame, first, row_tmp);
    let mut below = &*first;
    for level in rest {
        box_down2_into(below, level);
        below = level;
    }
}

/// 2x2 box average into `dst` of size `(w/2, h/2)` (rounded down). Pixel i of `dst`
/// covers pixels 2i and 2i+1 of `src`: its centre is at `2i + 0.5` there.
#[inline(always)]
fn box_down2_into(src: &Image<u8>, dst: &mut Image<u8>) {
    let (w, h) = (src.width() / 2, src.height() / 2);
    dst.resize(w, h);
    for y in 0..h {
        let r0 = &src.row(2 * y)[..2 * w];
        let r1 = &src.row(2 * y + 1)[..2 * w];
        let out = dst.row_mut(y);
        for ((o, a), b) in out
            .iter_mut()
            .zip(r0.chunks_exact(2))
            .zip(r1.chunks_exact(2))
        {
            let s = a[0] as u16 + a[1] as u16 + b[0] as u16 + b[1] as u16;
            *o = ((s + 2) >> 2) as u8;
        }
    }
}

/// Bilinear sample of an 8-bit image at `(sx, sy)`, clamped into the image (replicated
/// borders); the image must not be empty.
pub(crate) fn sample_u8_clamped(src: &ImageView<'_, u8>, sx: f64, sy: f64) -> f64 {
    let (sw, sh) = src.size();
    let sx = sx.clamp(0.0, (sw - 1) as f64);
    let sy = sy.clamp(0.0, (sh - 1) as f64);
    let (xi, yi) = (sx as usize, sy as usize);
    let (x1, y1) = ((xi + 1).min(sw - 1), (yi + 1).min(sh - 1));
    let (wx, wy) = (sx - xi as f64, sy - yi as f64);
    let (r0, r1) = (src.row(yi), src.row(y1));
    let top = r0[xi] as f64 + wx * (r0[x1] as f64 - r0[xi] as f64);
    let bot = r1[xi] as f64 + wx * (r1[x1] as f64 - r1[xi] as f64);
    top + wy * (bot - top)
}

/// Bilinear warp of an 8-bit image by a similarity: `dst(p) = src(src_from_dst(p))`,
/// pixel centres at integer coordinates. Destination pixels whose source falls outside
/// the image by more than half a pixel get `fill`; those within half a pixel of the
/// border are sampled with replicated borders. 16.16 fixed-point positions, 8-bit
/// weights; rows are split into runs that vectorize. Allocates nothing.
pub fn warp_similarity_into(
    src: &ImageView<'_, u8>,
    src_from_dst: &Similarity,
    dst: &mut ImageViewMut<'_, u8>,
    fill: u8,
) {
    warp::warp_fast(src, src_from_dst, dst, fill, None, warp::Border::Replicate);
}

/// Inter-frame transformation fidelity: the mean PSNR (dB) between consecutive frames
/// over the central `crop` fraction of width and height (0.7 in the literature). Fewer
/// than two frames, or frames of different sizes, give `None`.
pub fn itf_psnr(frames: &[ImageView<'_, u8>], crop: f64) -> Option<f64> {
    if frames.len() < 2 {
        return None;
    }
    let (w, h) = frames[0].size();
    if frames.iter().any(|f| f.size() != (w, h)) || w == 0 || h == 0 {
        return None;
    }
    let cw = ((w as f64 * crop) as usize).clamp(1, w);
    let ch = ((h as f64 * crop) as usize).clamp(1, h);
    let (x0, y0) = ((w - cw) / 2, (h - ch) / 2);
    let mut total = 0.0;
    for pair in frames.windows(2) {
        let mut sse = 0u64;
        for y in y0..y0 + ch {
            let a = &pair[0].row(y)[x0..x0 + cw];
            let b = &pair[1].row(y)[x0..x0 + cw];
            for (&p, &q) in a.iter().zip(b) {
                let d = p as i32 - q as i32;
                sse += (d * d) as u64;
            }
        }
        let mse = (sse as f64 / (cw * ch) as f64).max(1e-12);
        total += 10.0 * (255.0f64 * 255.0 / mse).log10();
    }
    Some(total / (frames.len() - 1) as f64)
}

// ---------------------------------------------------------------------------------------
// Robust similarity fitting.

/// One correspondence: a point of the current frame and where it is in the previous.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Match {
    /// x in the current frame.
    pub x: f64,
    /// y in the current frame.
    pub y: f64,
    /// x in the previous frame.
    pub px: f64,
    /// y in the previous frame.
    pub py: f64,
}

/// Weighted least-squares similarity mapping (x, y) to (px, py). `None` when the
/// points are degenerate (all weight on one point).
fn fit_weighted(matches: &[Match], weights: &[f64], fit_scale: bool) -> Option<Similarity> {
    let mut sw = 0.0;
    let (mut mx, mut my, mut mpx, mut mpy) = (0.0, 0.0, 0.0, 0.0);
    for (m, &w) in matches.iter().zip(weights) {
        sw += w;
        mx += w * m.x;
        my += w * m.y;
        mpx += w * m.px;
        mpy += w * m.py;
    }
    if sw <= 0.0 {
        return None;
    }
    let (mx, my, mpx, mpy) = (mx / sw, my / sw, mpx / sw, mpy / sw);
    let (mut sa, mut sb, mut ss) = (0.0, 0.0, 0.0);
    for (m, &w) in matches.iter().zip(weights) {
        let (x, y) = (m.x - mx, m.y - my);
        let (u, v) = (m.px - mpx, m.py - mpy);
        sa += w * (x * u + y * v);
        sb += w * (x * v - y * u);
        ss += w * (x * x + y * y);
    }
    if ss <= 1e-9 {
        return None;
    }
    let (mut a, mut b) = (sa / ss, sb / ss);
    if !fit_scale {
        let n = a.hypot(b);
        if n <= 1e-12 {
            return None;
        }
        a /= n;
        b /= n;
    }
    let m = Similarity {
        a,
        b,
        tx: 0.0,
        ty: 0.0,
    };
    let (rx, ry) = m.apply(mx, my);
    Some(Similarity {
        tx: mpx - rx,
        ty: mpy - ry,
        ..m
    })
}

#[inline]
fn residual2(s: &Similarity, m: &Match) -> f64 {
    let (x, y) = s.apply(m.x, m.y);
    (x - m.px).powi(2) + (y - m.py).powi(2)
}

/// RANSAC (two-point samples) then IRLS with Tukey weights. Returns the model and the
/// inlier count; `weights` is scratch (resized to `matches.len()`).
fn robust_fit(
    matches: &[Match],
    threshold: f64,
    iterations: usize,
    irls_iterations: usize,
    fit_scale: bool,
    rng: &mut SplitMix64,
    weights: &mut Vec<f64>,
) -> Option<(Similarity, usize)> {
    let n = matches.len();
    if n < 2 {
        return None;
    }
    let t2 = threshold * threshold;
    let mut best: Option<(usize, f64, Similarity)> = None;
    for _ in 0..iterations {
        let i = (rng.next_u64() % n as u64) as usize;
        let mut j = (rng.next_u64() % (n as u64 - 1)) as usize;
        if j >= i {
            j += 1;
        }
        let (p, q) = (&matches[i], &matches[j]);
        let (dx, dy) = (p.x - q.x, p.y - q.y);
        let d2 = dx * dx + dy * dy;
        if d2 < 4.0 {
            continue;
        }
        let (ex, ey) = (p.px - q.px, p.py - q.py);
        // Complex division (ex + i ey) / (dx + i dy).
        let (mut a, mut b) = ((ex * dx + ey * dy) / d2, (ey * dx - ex * dy) / d2);
        if !fit_scale {
            let s = a.hypot(b);
            if s <= 1e-12 {
                continue;
            }
            a /= s;
            b /= s;
        }
        let m = Similarity {
            a,
            b,
            tx: 0.0,
            ty: 0.0,
        };
        let (rx, ry) = m.apply(p.x, p.y);
        let model = Similarity {
            tx: p.px - rx,
            ty: p.py - ry,
            ..m
        };
        let (mut count, mut cost) = (0usize, 0.0);
        for mm in matches {
            let r2 = residual2(&model, mm);
            if r2 < t2 {
                count += 1;
                cost += r2;
            } else {
                cost += t2;
            }
        }
        if best
            .as_ref()
            .is_none_or(|(c, k, _)| count > *c || (count == *c && cost < *k))
        {
            best = Some((count, cost, model));
        }
    }
    let (_, _, mut model) = best?;
    weights.clear();
    weights.extend(
        matches
            .iter()
            .map(|m| if residual2(&model, m) < t2 { 1.0 } else { 0.0 }),
    );
    model = fit_weighted(matches, weights, fit_scale).unwrap_or(model);
    let c2 = 4.0 * t2; // Tukey's constant: twice the inlier threshold
    for _ in 0..irls_iterations {
        for (w, m) in weights.iter_mut().zip(matches) {
            let r2 = residual2(&model, m);
            *w = if r2 < c2 {
                let u = 1.0 - r2 / c2;
                u * u
            } else {
                0.0
            };
        }
        match fit_weighted(matches, weights, fit_scale) {
            Some(m) => model = m,
            None => break,
        }
    }
    let inliers = matches.iter().filter(|m| residual2(&model, m) < t2).count();
    Some((model, inliers))
}

// ---------------------------------------------------------------------------------------
// Feature detection and matching.

/// Scratch of [`match_patch`].
#[derive(Debug, Default)]
struct MatchScratch {
    /// SSD per shift, `nx * ny`.
    ssd: Vec<i32>,
    /// The current frame's patch, `side * side`.
    patch: Vec<i16>,
    /// The previous frame's search window, rows of `stride` (padded with zeros so
    /// whole blocks of shifts can be read).
    window: Vec<u8>,
    /// Scratch of the Lucas-Kanade refinement.
    refine: RefineScratch,
}

/// Shifts per SSD block: the accumulators of one block are one vector.
const SHIFT_LANES: usize = 8;

/// Patch SSD search. Finds where the `2r+1` square patch of `cur` centred at (cx, cy)
/// is in `prev`, searching shifts of up to `search` around (qx, qy). Returns the
/// subpixel position in `prev`, or `None` when the window leaves the image or the best
/// shift is on the border of the search window.
#[allow(clippy::too_many_arguments)]
fn match_patch(
    cur: &Image<u8>,
    prev: &Image<u8>,
    cx: usize,
    cy: usize,
    qx: isize,
    qy: isize,
    r: usize,
    search: usize,
    scratch: &mut MatchScratch,
) -> Option<(f64, f64)> {
    let (w, h) = (prev.width() as isize, prev.height() as isize);
    let (ri, si) = (r as isize, search as isize);
    let dx_lo = (-si).max(ri - qx);
    let dx_hi = si.min(w - 1 - ri - qx);
    let dy_lo = (-si).max(ri - qy);
    let dy_hi = si.min(h - 1 - ri - qy);
    if dx_lo > dx_hi || dy_lo > dy_hi || dx_hi - dx_lo < 2 || dy_hi - dy_lo < 2 {
        return None;
    }
    let nx = (dx_hi - dx_lo + 1) as usize;
    let ny = (dy_hi - dy_lo + 1) as usize;
    let side = 2 * r + 1;
    ssd_search(
        cur,
        prev,
        (cx - r, cy - r),
        side,
        (qx + dx_lo - ri, qy + dy_lo - ri),
        (nx, ny),
        scratch,
    );
    let ssd = &scratch.ssd;
    let (mut best, mut bi) = (i32::MAX, 0usize);
    for (i, &s) in ssd.iter().enumerate() {
        if s < best {
            best = s;
            bi = i;
        }
    }
    let (kx, ky) = (bi % nx, bi / nx);
    if kx == 0 || ky == 0 || kx == nx - 1 || ky == ny - 1 {
        return None;
    }
    let f = |dx: isize, dy: isize| {
        ssd[(ky as isize + dy) as usize * nx + (kx as isize + dx) as usize] as f64
    };
    let (ox, oy) = quadratic_peak(&f);
    Some((
        (qx + dx_lo + kx as isize) as f64 + ox,
        (qy + dy_lo + ky as isize) as f64 + oy,
    ))
}

/// Whether the CPU has AVX2 (checked once; the answer is cached by the standard
/// library).
#[inline]
pub(crate) fn has_avx2() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx2")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `scratch.ssd[k * nx + i]`: the sum of squared differences between the `side`
/// square of `cur` at `(px, py)` (top-left) and that of `prev` at `(wx + i, wy + k)`,
/// for `i < nx`, `k < ny`; every square must lie inside its image. Integer arithmetic
/// on 16-bit differences, blocks of [`SHIFT_LANES`] shifts that vectorize; compiled
/// for AVX2 too and chosen at run time.
#[allow(unsafe_code)]
fn ssd_search(
    cur: &Image<u8>,
    prev: &Image<u8>,
    at: (usize, usize),
    side: usize,
    window: (isize, isize),
    shifts: (usize, usize),
    scratch: &mut MatchScratch,
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: `ssd_search_avx2` only requires AVX2, which the CPU has just been
        // checked to support; it is the same safe code as `ssd_search_generic`.
        unsafe { ssd_search_avx2(cur, prev, at, side, window, shifts, scratch) };
        return;
    }
    ssd_search_generic(cur, prev, at, side, window, shifts, scratch);
}

/// [`ssd_search`] with AVX2 intrinsics: blocks of 16 shifts (8 when there are at
/// most 8) in 16-bit lanes; two patch columns at a time, their differences
/// interleaved so that one `madd` squares and adds both. Exactly
/// [`ssd_search_generic`]'s sums (integer arithmetic, no overflow: a lane holds at
/// most `2 * 255^2` per step and `side^2 * 255^2` in all).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[allow(unsafe_code)]
fn ssd_search_avx2(
    cur: &Image<u8>,
    prev: &Image<u8>,
    (px, py): (usize, usize),
    side: usize,
    (wx, wy): (isize, isize),
    (nx, ny): (usize, usize),
    scratch: &mut MatchScratch,
) {
    use std::arch::x86_64::*;
    let (wx, wy) = (wx as usize, wy as usize);
    let lanes = if nx > 8 { 16 } else { 8 };
    let blocks = nx.div_ceil(lanes);
    // One column more than the shifts need, so the pair loads at `i + 1` stay inside.
    let stride = blocks * lanes + side;
    let (cols, rows) = (nx + side - 1, ny + side - 1);
    let MatchScratch {
        ssd, patch, window, ..
    } = scratch;
    window.clear();
    window.resize(stride * rows, 0);
    for (j, dst) in window.chunks_exact_mut(stride).enumerate() {
        dst[..cols].copy_from_slice(&prev.row(wy + j)[wx..wx + cols]);
    }
    patch.clear();
    for j in 0..side {
        patch.extend(cur.row(py + j)[px..px + side].iter().map(|&v| v as i16));
    }
    ssd.clear();
    ssd.resize(nx * ny, 0);
    let pairs = side / 2;
    for (k, out) in ssd.chunks_exact_mut(nx).enumerate() {
        for b in 0..blocks {
            let x0 = b * lanes;
            let n = lanes.min(nx - x0);
            if lanes == 16 {
                let mut lo = _mm256_setzero_si256();
                let mut hi = _mm256_setzero_si256();
                for (j, prow) in patch.chunks_exact(side).enumerate() {
                    let base = (k + j) * stride + x0;
                    let wrow = &window[base..base + side + 16];
                    let load = |i: usize| {
                        let w = &wrow[i..i + 16];
                        // SAFETY: `w` holds the 16 bytes read.
                        _mm256_cvtepu8_epi16(unsafe { _mm_loadu_si128(w.as_ptr().cast()) })
                    };
                    let diff = |i: usize| _mm256_sub_epi16(_mm256_set1_epi16(prow[i]), load(i));
                    for q in 0..pairs {
                        let (d0, d1) = (diff(2 * q), diff(2 * q + 1));
                        let (a, c) = (_mm256_unpacklo_epi16(d0, d1), _mm256_unpackhi_epi16(d0, d1));
                        lo = _mm256_add_epi32(lo, _mm256_madd_epi16(a, a));
                        hi = _mm256_add_epi32(hi, _mm256_madd_epi16(c, c));
                    }
                    if side % 2 == 1 {
                        let (d0, d1) = (diff(side - 1), _mm256_setzero_si256());
                        let (a, c) = (_mm256_unpacklo_epi16(d0, d1), _mm256_unpackhi_epi16(d0, d1));
                        lo = _mm256_add_epi32(lo, _mm256_madd_epi16(a, a));
                        hi = _mm256_add_epi32(hi, _mm256_madd_epi16(c, c));
                    }
                }
                let (mut l, mut h) = ([0i32; 8], [0i32; 8]);
                // SAFETY: each array holds the 32 bytes stored.
                unsafe {
                    _mm256_storeu_si256(l.as_mut_ptr().cast(), lo);
                    _mm256_storeu_si256(h.as_mut_ptr().cast(), hi);
                }
                // The unpacks work within 128-bit halves: `lo` holds shifts 0-3 and
                // 8-11, `hi` shifts 4-7 and 12-15.
                let all = [
                    l[0], l[1], l[2], l[3], h[0], h[1], h[2], h[3], l[4], l[5], l[6], l[7], h[4],
                    h[5], h[6], h[7],
                ];
                out[x0..x0 + n].copy_from_slice(&all[..n]);
            } else {
                let mut lo = _mm_setzero_si128();
                let mut hi = _mm_setzero_si128();
                for (j, prow) in patch.chunks_exact(side).enumerate() {
                    let base = (k + j) * stride + x0;
                    let wrow = &window[base..base + side + 8];
                    let load = |i: usize| {
                        let w = &wrow[i..i + 8];
                        // SAFETY: `w` holds the 8 bytes read.
                        _mm_cvtepu8_epi16(unsafe { _mm_loadl_epi64(w.as_ptr().cast()) })
                    };
                    let diff = |i: usize| _mm_sub_epi16(_mm_set1_epi16(prow[i]), load(i));
                    for q in 0..pairs {
                        let (d0, d1) = (diff(2 * q), diff(2 * q + 1));
                        let (a, c) = (_mm_unpacklo_epi16(d0, d1), _mm_unpackhi_epi16(d0, d1));
                        lo = _mm_add_epi32(lo, _mm_madd_epi16(a, a));
                        hi = _mm_add_epi32(hi, _mm_madd_epi16(c, c));
                    }
                    if side % 2 == 1 {
                        let (d0, d1) = (diff(side - 1), _mm_setzero_si128());
                        let (a, c) = (_mm_unpacklo_epi16(d0, d1), _mm_unpackhi_epi16(d0, d1));
                        lo = _mm_add_epi32(lo, _mm_madd_epi16(a, a));
                        hi = _mm_add_epi32(hi, _mm_madd_epi16(c, c));
                    }
                }
                let mut all = [0i32; 8];
                // SAFETY: `all` holds the 32 bytes stored.
                unsafe {
                    _mm_storeu_si128(all.as_mut_ptr().cast(), lo);
                    _mm_storeu_si128(all.as_mut_ptr().add(4).cast(), hi);
                }
                out[x0..x0 + n].copy_from_slice(&all[..n]);
            }
        }
    }
}

/// [`ssd_search`] in the baseline instruction set.
#[inline(always)]
fn ssd_search_generic(
    cur: &Image<u8>,
    prev: &Image<u8>,
    (px, py): (usize, usize),
    side: usize,
    (wx, wy): (isize, isize),
    (nx, ny): (usize, usize),
    scratch: &mut MatchScratch,
) {
    let (wx, wy) = (wx as usize, wy as usize);
    let blocks = nx.div_ceil(SHIFT_LANES);
    let stride = blocks * SHIFT_LANES + side - 1;
    let (cols, rows) = (nx + side - 1, ny + side - 1);
    let MatchScratch {
        ssd, patch, window, ..
    } = scratch;
    window.clear();
    window.resize(stride * rows, 0);
    for (j, dst) in window.chunks_exact_mut(stride).enumerate() {
        dst[..cols].copy_from_slice(&prev.row(wy + j)[wx..wx + cols]);
    }
    patch.clear();
    for j in 0..side {
        patch.extend(cur.row(py + j)[px..px + side].iter().map(|&v| v as i16));
    }
    ssd.clear();
    ssd.resize(nx * ny, 0);
    for (k, out) in ssd.chunks_exact_mut(nx).enumerate() {
        for b in 0..blocks {
            let x0 = b * SHIFT_LANES;
            let mut acc = [0i32; SHIFT_LANES];
            for (j, prow) in patch.chunks_exact(side).enumerate() {
                let wrow =
                    &window[(k + j) * stride + x0..(k + j) * stride + x0 + SHIFT_LANES + side - 1];
                for (i, &c) in prow.iter().enumerate() {
                    let Ok(win) = <&[u8; SHIFT_LANES]>::try_from(&wrow[i..i + SHIFT_LANES]) else {
                        continue;
                    };
                    for (a, &p) in acc.iter_mut().zip(win) {
                        let d = c - p as i16;
                        *a += d as i32 * d as i32;
                    }
                }
            }
            let n = SHIFT_LANES.min(nx - x0);
            out[x0..x0 + n].copy_from_slice(&acc[..n]);
        }
    }
}

/// Scratch of [`refine_match`]: the template and its gradients, row-major
/// `side * side`, and per-column accumulators.
#[derive(Debug, Default)]
struct RefineScratch {
    tpl: Vec<f32>,
    gx: Vec<f32>,
    gy: Vec<f32>,
    acc: Vec<f32>,
}

/// Refines the match of the `2r+1` patch of `cur` centred at `c` found at `p` in
/// `prev` by inverse-compositional Lucas-Kanade steps (translation only): the
/// template's gradients are central differences of `cur`, computed once with the
/// Hessian; each step samples the previous frame bilinearly (one set of weights for
/// the whole patch). Keeps `p` when the patch's gradients are degenerate, a window
/// leaves its image, or the refinement moves more than a pixel. Compiled for AVX2 too
/// and chosen at run time.
#[allow(unsafe_code)]
fn refine_match(
    cur: &Image<u8>,
    prev: &Image<u8>,
    c: (usize, usize),
    p: (f64, f64),
    r: usize,
    iterations: usize,
    scratch: &mut RefineScratch,
) -> (f64, f64) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: `refine_match_avx2` only requires AVX2, which the CPU has just been
        // checked to support; it is the same safe code as `refine_match_generic`.
        return unsafe { refine_match_avx2(cur, prev, c, p, r, iterations, scratch) };
    }
    refine_match_generic(cur, prev, c, p, r, iterations, scratch)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn refine_match_avx2(
    cur: &Image<u8>,
    prev: &Image<u8>,
    c: (usize, usize),
    p: (f64, f64),
    r: usize,
    iterations: usize,
    scratch: &mut RefineScratch,
) -> (f64, f64) {
    refine_match_generic(cur, prev, c, p, r, iterations, scratch)
}

/// [`refine_match`] in the baseline instruction set.
#[inline(always)]
fn refine_match_generic(
    cur: &Image<u8>,
    prev: &Image<u8>,
    (cx, cy): (usize, usize),
    (px, py): (f64, f64),
    r: usize,
    iterations: usize,
    scratch: &mut RefineScratch,
) -> (f64, f64) {
    let (w, h) = cur.size();
    if cx < r + 1 || cy < r + 1 || cx + r + 1 >= w || cy + r + 1 >= h {
        return (px, py);
    }
    let side = 2 * r + 1;
    let RefineScratch { tpl, gx, gy, acc } = scratch;
    tpl.clear();
    gx.clear();
    gy.clear();
    let x0 = cx - r;
    for j in cy - r..=cy + r {
        let (ra, rc, rb) = (cur.row(j - 1), cur.row(j), cur.row(j + 1));
        tpl.extend(rc[x0..x0 + side].iter().map(|&v| v as f32));
        let (right, left) = (&rc[x0 + 1..x0 + side + 1], &rc[x0 - 1..x0 + side - 1]);
        gx.extend(
            right
                .iter()
                .zip(left)
                .map(|(&a, &b)| 0.5 * (a as f32 - b as f32)),
        );
        let (below, above) = (&rb[x0..x0 + side], &ra[x0..x0 + side]);
        gy.extend(
            below
                .iter()
                .zip(above)
                .map(|(&a, &b)| 0.5 * (a as f32 - b as f32)),
        );
    }
    let (mut hxx, mut hxy, mut hyy) = (0.0f64, 0.0f64, 0.0f64);
    for (&a, &b) in gx.iter().zip(gy.iter()) {
        let (a, b) = (a as f64, b as f64);
        hxx += a * a;
        hxy += a * b;
        hyy += b * b;
    }
    let det = hxx * hyy - hxy * hxy;
    if det <= 1e-6 * (hxx + hyy).powi(2) || det <= 0.0 {
        return (px, py);
    }
    let (pw, ph) = (prev.width() as f64, prev.height() as f64);
    let rf = r as f64;
    acc.resize(2 * side, 0.0);
    let (mut x, mut y) = (px, py);
    for _ in 0..iterations {
        // The window's top-left sample and its (shared) bilinear weights.
        let (wx0, wy0) = (x - rf, y - rf);
        if wx0 < 0.0 || wy0 < 0.0 || wx0 + 2.0 * rf + 1.0 >= pw || wy0 + 2.0 * rf + 1.0 >= ph {
            return (px, py);
        }
        let (xi, yi) = (wx0.floor() as usize, wy0.floor() as usize);
        let (fx, fy) = ((wx0 - xi as f64) as f32, (wy0 - yi as f64) as f32);
        let (w00, w01, w10, w11) = (
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        );
        acc.fill(0.0);
        let (ax, ay) = acc.split_at_mut(side);
        for j in 0..side {
            let s0 = &prev.row(yi + j)[xi..xi + side + 1];
            let s1 = &prev.row(yi + j + 1)[xi..xi + side + 1];
            let rows = j * side..(j + 1) * side;
            let (t, gxr, gyr) = (&tpl[rows.clone()], &gx[rows.clone()], &gy[rows]);
            for i in 0..side {
                let v = w00 * s0[i] as f32
                    + w01 * s0[i + 1] as f32
                    + w10 * s1[i] as f32
                    + w11 * s1[i + 1] as f32;
                let e = v - t[i];
                ax[i] += gxr[i] * e;
                ay[i] += gyr[i] * e;
            }
        }
        let bx: f64 = ax.iter().map(|&v| v as f64).sum();
        let by: f64 = ay.iter().map(|&v| v as f64).sum();
        let dx = (hyy * bx - hxy * by) / det;
        let dy = (hxx * by - hxy * bx) / det;
        x -= dx;
        y -= dy;
        if (x - px).abs() > 1.0 || (y - py).abs() > 1.0 || !x.is_finite() || !y.is_finite() {
            return (px, py);
        }
        if dx * dx + dy * dy < 1e-6 {
            break;
        }
    }
    (x, y)
}

/// The first implementation of [`refine_match`] (gradients recomputed on every
/// step, f64 throughout), kept as the tests' reference.
///
/// Refines the match of the `2r+1` patch of `cur` centred at `c` found at `p` in
/// `prev` by inverse-compositional Lucas-Kanade steps (translation only): the
/// template's gradients are central differences of `cur`, the previous frame is
/// sampled bilinearly (one set of weights for the whole patch). Keeps `p` when the
/// patch's gradients are degenerate, a window leaves its image, or the refinement
/// moves more than a pixel.
#[cfg(test)]
fn refine_match_reference(
    cur: &Image<u8>,
    prev: &Image<u8>,
    (cx, cy): (usize, usize),
    (px, py): (f64, f64),
    r: usize,
    iterations: usize,
) -> (f64, f64) {
    let (w, h) = cur.size();
    if cx < r + 1 || cy < r + 1 || cx + r + 1 >= w || cy + r + 1 >= h {
        return (px, py);
    }
    let (mut hxx, mut hxy, mut hyy) = (0.0f64, 0.0f64, 0.0f64);
    for j in cy - r..=cy + r {
        let (ra, rc, rb) = (cur.row(j - 1), cur.row(j), cur.row(j + 1));
        for i in cx - r..=cx + r {
            let gx = 0.5 * (rc[i + 1] as f64 - rc[i - 1] as f64);
            let gy = 0.5 * (rb[i] as f64 - ra[i] as f64);
            hxx += gx * gx;
            hxy += gx * gy;
            hyy += gy * gy;
        }
    }
    let det = hxx * hyy - hxy * hxy;
    if det <= 1e-6 * (hxx + hyy).powi(2) || det <= 0.0 {
        return (px, py);
    }
    let (pw, ph) = (prev.width() as f64, prev.height() as f64);
    let rf = r as f64;
    let (mut x, mut y) = (px, py);
    for _ in 0..iterations {
        // The window's top-left sample and its (shared) bilinear weights.
        let (x0, y0) = (x - rf, y - rf);
        if x0 < 0.0 || y0 < 0.0 || x0 + 2.0 * rf + 1.0 >= pw || y0 + 2.0 * rf + 1.0 >= ph {
            return (px, py);
        }
        let (xi, yi) = (x0.floor() as usize, y0.floor() as usize);
        let (fx, fy) = (x0 - xi as f64, y0 - yi as f64);
        let (w00, w01, w10, w11) = (
            (1.0 - fx) * (1.0 - fy),
            fx * (1.0 - fy),
            (1.0 - fx) * fy,
            fx * fy,
        );
        let (mut bx, mut by) = (0.0f64, 0.0f64);
        for j in 0..=2 * r {
            let (ra, rc, rb) = (
                cur.row(cy - r + j - 1),
                cur.row(cy - r + j),
                cur.row(cy - r + j + 1),
            );
            let (s0, s1) = (prev.row(yi + j), prev.row(yi + j + 1));
            for i in 0..=2 * r {
                let t = cx - r + i;
                let gx = 0.5 * (rc[t + 1] as f64 - rc[t - 1] as f64);
                let gy = 0.5 * (rb[t] as f64 - ra[t] as f64);
                let q = xi + i;
                let v = w00 * s0[q] as f64
                    + w01 * s0[q + 1] as f64
                    + w10 * s1[q] as f64
                    + w11 * s1[q + 1] as f64;
                let e = v - rc[t] as f64;
                bx += gx * e;
                by += gy * e;
            }
        }
        let dx = (hyy * bx - hxy * by) / det;
        let dy = (hxx * by - hxy * bx) / det;
        x -= dx;
        y -= dy;
        if (x - px).abs() > 1.0 || (y - py).abs() > 1.0 || !x.is_finite() || !y.is_finite() {
            return (px, py);
        }
        if dx * dx + dy * dy < 1e-6 {
            break;
        }
    }
    (x, y)
}

/// The stationary point of the second-order surface least-squares fitted to the 3x3
/// neighbourhood `f(-1..=1, -1..=1)`, clamped to half a pixel. Falls back to separate
/// parabolas when the surface is not a bowl.
fn quadratic_peak(f: &impl Fn(isize, isize) -> f64) -> (f64, f64) {
    let col = |x: isize| f(x, -1) + f(x, 0) + f(x, 1);
    let row = |y: isize| f(-1, y) + f(0, y) + f(1, y);
    let c1 = (col(1) - col(-1)) / 6.0;
    let c2 = (row(1) - row(-1)) / 6.0;
    let c3 = (col(1) + col(-1) - 2.0 * col(0)) / 6.0;
    let c5 = (row(1) + row(-1) - 2.0 * row(0)) / 6.0;
    let c4 = (f(1, 1) + f(-1, -1) - f(1, -1) - f(-1, 1)) / 4.0;
    let det = 4.0 * c3 * c5 - c4 * c4;
    if c3 > 0.0 && det > 1e-12 {
        let ox = (-2.0 * c5 * c1 + c4 * c2) / det;
        let oy = (-2.0 * c3 * c2 + c4 * c1) / det;
        if ox.abs() <= 1.0 && oy.abs() <= 1.0 {
            return (ox.clamp(-0.5, 0.5), oy.clamp(-0.5, 0.5));
        }
    }
    let parabola = |m: f64, z: f64, p: f64| {
        let d = m - 2.0 * z + p;
        if d > 0.0 {
            (0.5 * (m - p) / d).clamp(-0.5, 0.5)
        } else {
            0.0
        }
    };
    (
        parabola(f(-1, 0), f(0, 0), f(1, 0)),
        parabola(f(0, -1), f(0, 0), f(0, 1)),
    )
}

/// The result of registering one frame against the previous.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Motion {
    /// Where a point of the current frame is in the previous one.
    pub prev_from_cur: Similarity,
    /// Patches that found a correlation peak at the finest level.
    pub matches: usize,
    /// Matches that agree with `prev_from_cur`.
    pub inliers: usize,
}

/// Frame-to-frame registration (steps 1-4 of the module docs). Holds the previous
/// frame's pyramid and all scratch buffers; after the first two frames of a size it
/// allocates nothing.
#[derive(Debug)]
pub struct MotionEstimator {
    params: StabilizeParams,
    prev: Vec<Image<u8>>,
    cur: Vec<Image<u8>>,
    has_prev: bool,
    top: usize,
    row_tmp: Vec<u16>,
    response: Image<f32>,
    sums: [Image<i32>; 3],
    box_tmp: Image<i32>,
    cells: Vec<(f32, usize, usize)>,
    cell_best: Vec<(f32, usize, usize)>,
    features: Vec<(usize, usize, bool)>,
    matches: Vec<Match>,
    weights: Vec<f64>,
    scratch: MatchScratch,
    rng: SplitMix64,
    failed: bool,
}

impl MotionEstimator {
    /// A new estimator.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] when the parameters do not validate.
    pub fn new(params: StabilizeParams) -> Result<Self> {
        params.validate()?;
        let rng = SplitMix64::new(params.seed);
        Ok(Self {
            params,
            prev: Vec::new(),
            cur: Vec::new(),
            has_prev: false,
            top: 0,
            row_tmp: Vec::new(),
            response: Image::new(0, 0),
            sums: [Image::new(0, 0), Image::new(0, 0), Image::new(0, 0)],
            box_tmp: Image::new(0, 0),
            cells: Vec::new(),
            cell_best: Vec::new(),
            features: Vec::new(),
            matches: Vec::new(),
            weights: Vec::new(),
            scratch: MatchScratch::default(),
            rng,
            failed: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &StabilizeParams {
        &self.params
    }

    /// Forgets the previous frame: the next frame starts a new sequence.
    pub fn reset(&mut self) {
        self.has_prev = false;
    }

    /// The frame size this estimator is working at, once it has seen a frame.
    pub fn frame_size(&self) -> Option<(usize, usize)> {
        self.prev
            .first()
            .filter(|_| self.has_prev)
            .map(|i| i.size())
    }

    fn search_radius(&self, level: usize) -> usize {
        (self.params.max_shift_px / (1u64 << level) as f64).ceil() as usize + 1
    }

    /// Registers `frame` against the previous frame. The first frame (and the first
    /// after [`MotionEstimator::reset`]) gives `Ok(None)`; so does a frame whose motion
    /// cannot be found (fewer than `min_inliers` inliers): check
    /// [`MotionEstimator::last_failed`] to tell them apart.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when the frame's size differs from the previous
    /// frame's; [`VisionError::InvalidParameter`] when the frame is too small for the
    /// patch size and search range.
    pub fn estimate(&mut self, frame: &ImageView<'_, u8>) -> Result<Option<Motion>> {
        let (w, h) = frame.size();
        if self.has_prev {
            check_size("frame", self.prev[0].size(), (w, h))?;
        } else {
            self.configure(w, h)?;
        }
        self.build_pyramid(frame);
        let result = if self.has_prev { self.register() } else { None };
        self.failed = self.has_prev && result.is_none();
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.has_prev = true;
        Ok(result)
    }

    /// Like [`MotionEstimator::estimate`], but with `register == false` only builds the
    /// pyramid (no motion is estimated).
    pub(crate) fn advance(
        &mut self,
        frame: &ImageView<'_, u8>,
        register: bool,
    ) -> Result<Option<Motion>> {
        if register {
            return self.estimate(frame);
        }
        let (w, h) = frame.size();
        if self.has_prev {
            check_size("frame", self.prev[0].size(), (w, h))?;
        } else {
            self.configure(w, h)?;
        }
        self.build_pyramid(frame);
        self.failed = false;
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.has_prev = true;
        Ok(None)
    }

    /// After a call of `estimate`/`advance`: the filtered pyramid of the frame just
    /// given, and that of the frame before it (valid only when there was one).
    pub(crate) fn pyramids(&self) -> (&[Image<u8>], &[Image<u8>]) {
        (&self.prev, &self.cur)
    }

    /// Whether the last [`MotionEstimator::estimate`] had a previous frame but found no
    /// motion.
    pub fn last_failed(&self) -> bool {
        self.failed
    }

    fn configure(&mut self, w: usize, h: usize) -> Result<()> {
        let p = &self.params;
        let r = p.patch_radius;
        let fits = |level: usize, search: usize| {
            let need = 2 * (r + search + 2) + 4;
            (w >> level) >= need && (h >> level) >= need
        };
        let mut top = p.levels - 1;
        while top > 0 && !fits(top, self.search_radius(top)) {
            top -= 1;
        }
        if !fits(top, self.search_radius(top).min(p.fine_search_px.max(2))) {
            return Err(VisionError::InvalidParameter {
                name: "frame size",
                value: format!("{w}x{h}"),
                reason: "too small for the patch size and search range",
            });
        }
        self.top = top;
        self.prev.resize_with(top + 1, || Image::new(0, 0));
        self.cur.resize_with(top + 1, || Image::new(0, 0));
        Ok(())
    }

    fn build_pyramid(&mut self, frame: &ImageView<'_, u8>) {
        pyramid_into(frame, &mut self.cur[..=self.top], &mut self.row_tmp);
    }

    /// 5x5 structure-tensor minimum eigenvalue on the top level, maxima per cell
    /// ([`MotionEstimator::detect_generic`], compiled for AVX2 too and chosen at run
    /// time).
    #[allow(unsafe_code)]
    fn detect(&mut self) {
        #[cfg(target_arch = "x86_64")]
        if has_avx2() {
            // SAFETY: `detect_avx2` only requires AVX2, which the CPU has just been
            // checked to support; it is the same safe code as `detect_generic`.
            unsafe { self.detect_avx2() };
            return;
        }
        self.detect_generic();
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn detect_avx2(&mut self) {
        self.detect_generic();
    }

    #[inline(always)]
    fn detect_generic(&mut self) {
        let p = &self.params;
        let img = &self.cur[self.top];
        let (w, h) = img.size();
        let margin = p.patch_radius + self.search_radius(self.top) + 1;
        self.features.clear();
        if w <= 2 * margin + 2 || h <= 2 * margin + 2 {
            return;
        }
        // Gradient products, then 5x5 box sums (horizontal then vertical running sums).
        for s in &mut self.sums {
            s.resize(w, h);
        }
        for y in 1..h - 1 {
            let (ra, rc, rb) = (img.row(y - 1), img.row(y), img.row(y + 1));
            let [sxx, syy, sxy] = &mut self.sums;
            let (oxx, oyy, oxy) = (sxx.row_mut(y), syy.row_mut(y), sxy.row_mut(y));
            for x in 1..w - 1 {
                let gx = rc[x + 1] as i32 - rc[x - 1] as i32;
                let gy = rb[x] as i32 - ra[x] as i32;
                oxx[x] = gx * gx;
                oyy[x] = gy * gy;
                oxy[x] = gx * gy;
            }
            oxx[0] = 0;
            oyy[0] = 0;
            oxy[0] = 0;
            oxx[w - 1] = 0;
            oyy[w - 1] = 0;
            oxy[w - 1] = 0;
        }
        for s in &mut self.sums {
            s.row_mut(0).fill(0);
            s.row_mut(h - 1).fill(0);
            box5_in_place(s, &mut self.box_tmp);
        }
        self.response.resize(w, h);
        for y in margin..h - margin {
            let (sxx, syy, sxy) = (
                &self.sums[0].row(y)[margin..w - margin],
                &self.sums[1].row(y)[margin..w - margin],
                &self.sums[2].row(y)[margin..w - margin],
            );
            let out = &mut self.response.row_mut(y)[margin..w - margin];
            for (((o, &a), &c), &b) in out.iter_mut().zip(sxx).zip(syy).zip(sxy) {
                let (a, c, b) = (a as f32, c as f32, b as f32);
                let half_tr = 0.5 * (a + c);
                let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
                *o = half_tr - d;
            }
        }
        let (uw, uh) = (w - 2 * margin, h - 2 * margin);
        let strips = p.strips.min(uw);
        let cells = p.cells_per_strip.min(uh);
        // Each cell's maximum (the cells tile the usable area, so the largest of them is
        // the image's).
        self.cell_best.clear();
        let mut max_resp = 0.0f32;
        for s in 0..strips {
            let xa = margin + s * uw / strips;
            let xb = margin + (s + 1) * uw / strips;
            for c in 0..cells {
                let ya = margin + c * uh / cells;
                let yb = margin + (c + 1) * uh / cells;
                let mut best = (0.0f32, 0usize, 0usize);
                for y in ya..yb {
                    let row = &self.response.row(y)[xa..xb];
                    for (i, &r) in row.iter().enumerate() {
                        if r > best.0 {
                            best = (r, xa + i, y);
                        }
                    }
                }
                max_resp = max_resp.max(best.0);
                self.cell_best.push(best);
            }
        }
        if max_resp <= 0.0 {
            return;
        }
        let min_resp = p.min_response_ratio as f32 * max_resp;
        for s in 0..strips {
            self.cells.clear();
            for &best in &self.cell_best[s * cells..(s + 1) * cells] {
                if best.0 > min_resp {
                    let yf = (best.2 as f64 + 0.5) / h as f64 - p.horizon_fraction;
                    let weight = 1.0 + p.horizon_weight * (-yf * yf / (2.0 * 0.1 * 0.1)).exp();
                    self.cells
                        .push(((best.0 as f64 * weight) as f32, best.1, best.2));
                }
            }
            self.cells.sort_unstable_by(|a, b| {
                b.0.partial_cmp(&a.0).unwrap_or(std::cmp::Ordering::Equal)
            });
            for (i, &(_, x, y)) in self.cells.iter().take(p.features_per_strip).enumerate() {
                self.features.push((x, y, i == 0));
            }
        }
    }

    /// Matches the features at `level`, searching `search` pixels around where `model`
    /// (in that level's coordinates) predicts them; only each strip's strongest when
    /// `lead_only`.
    fn match_level(&mut self, level: usize, search: usize, model: &Similarity, lead_only: bool) {
        let r = self.params.patch_radius;
        let refine = self.params.refine_iterations;
        let (cur, prev) = (&self.cur[level], &self.prev[level]);
        let (w, h) = cur.size();
        let up = self.top - level;
        self.matches.clear();
        for &(fx, fy, lead) in &self.features {
            if lead_only && !lead {
                continue;
            }
            let cx = (fx << up) + ((1usize << up) >> 1);
            let cy = (fy << up) + ((1usize << up) >> 1);
            if cx < r || cy < r || cx + r >= w || cy + r >= h {
                continue;
            }
            let (qx, qy) = model.apply(cx as f64, cy as f64);
            let (qx, qy) = (qx.round() as isize, qy.round() as isize);
            if let Some((mx, my)) =
                match_patch(cur, prev, cx, cy, qx, qy, r, search, &mut self.scratch)
            {
                let (mx, my) = if level == 0 && refine > 0 {
                    refine_match(
                        cur,
                        prev,
                        (cx, cy),
                        (mx, my),
                        r,
                        refine,
                        &mut self.scratch.refine,
                    )
                } else {
                    (mx, my)
                };
                self.matches.push(Match {
                    x: cx as f64,
                    y: cy as f64,
                    px: mx,
                    py: my,
                });
            }
        }
    }

    fn fit_level(&mut self, level: usize) -> Option<(Similarity, usize)> {
        let p = &self.params;
        let threshold = (p.inlier_threshold_px / (1u64 << level) as f64).max(0.5);
        robust_fit(
            &self.matches,
            threshold,
            p.ransac_iterations,
            p.irls_iterations,
            p.fit_scale,
            &mut self.rng,
            &mut self.weights,
        )
    }

    fn register(&mut self) -> Option<Motion> {
        self.detect();
        let min_inliers = self.params.min_inliers;
        let fine = self.params.fine_search_px;
        let top = self.top;
        // Coarse stage: the strongest feature of each strip searches the whole range;
        // when they agree, the others search a small window around their prediction.
        let mut model = Similarity::IDENTITY;
        let mut top_search = self.search_radius(top);
        self.match_level(top, top_search, &model, true);
        if let Some((m, n)) = self.fit_level(top)
            && n >= 4
            && 2 * n > self.matches.len()
        {
            model = m;
            top_search = fine.max(2);
        }
        // Then the top level with every feature, and the full resolution (the levels
        // between are skipped: the top level's subpixel fit predicts well enough).
        let mut inliers = 0;
        let levels: &[usize] = if top == 0 { &[0] } else { &[top, 0] };
        for &level in levels {
            let search = if level == top { top_search } else { fine };
            self.match_level(level, search, &model, false);
            let (m, n) = self.fit_level(level)?;
            if n < min_inliers.min(self.features.len().max(2)) || n < 2 {
                return None;
            }
            inliers = n;
            model = m;
            for _ in 0..level {
                model = model.rescaled(2.0, 0.5);
            }
        }
        if inliers < min_inliers {
            return None;
        }
        if self.params.direct_iterations > 0 {
            model = self.refine_direct(model);
        }
        Some(Motion {
            prev_from_cur: model,
            matches: self.matches.len(),
            inliers,
        })
    }
}

impl MotionEstimator {
    /// The direct refinement (`direct_iterations`): inverse-compositional Gauss-Newton
    /// on the similarity `prev_from_cur` (full-resolution coordinates in and out) at
    /// level `direct_level`, Huber-weighted; returns the model of least cost seen.
    // Small dense normal equations read best with indices.
    #[allow(clippy::needless_range_loop)]
    fn refine_direct(&self, model: Similarity) -> Similarity {
        let p = &self.params;
        let level = p.direct_level.min(self.top);
        let (cur, prev) = (&self.cur[level], &self.prev[level]);
        let (w, h) = cur.size();
        let step = p.direct_step;
        let side = |n: usize| 2.max((n as f64 * (1.0 - p.direct_region) / 2.0) as usize);
        let (mx, my) = (side(w), side(h));
        if w <= 2 * mx + 2 || h <= 2 * my + 2 {
            return model;
        }
        // Level coordinates: x_level = x_full / 2^l - (1 - 2^-l) / 2.
        let mut m = model;
        for _ in 0..level {
            m = m.rescaled(0.5, -0.25);
        }
        // Template coordinates centred on the image, for conditioning.
        let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
        let norm = cx.max(cy);
        let huber = p.direct_huber;
        let (pw, ph) = ((prev.width() - 1) as f64, (prev.height() - 1) as f64);
        let mut best = (f64::INFINITY, m);
        for pass in 0..=p.direct_iterations {
            let mut jtj = [[0.0f64; 4]; 4];
            let mut jte = [0.0f64; 4];
            let (mut cost, mut wsum) = (0.0f64, 0.0f64);
            for y in (my..h - my).step_by(step) {
                let (ra, rc, rb) = (cur.row(y - 1), cur.row(y), cur.row(y + 1));
                let yn = (y as f64 - cy) / norm;
                for x in (mx..w - mx).step_by(step) {
                    let gx = 0.5 * (rc[x + 1] as f64 - rc[x - 1] as f64);
                    let gy = 0.5 * (rb[x] as f64 - ra[x] as f64);
                    // Flat pixels carry no information on the motion.
                    if gx.abs() + gy.abs() < 1.0 {
                        continue;
                    }
                    let (u, v) = m.apply(x as f64, y as f64);
                    if !(u >= 0.0 && v >= 0.0 && u < pw && v < ph) {
                        continue;
                    }
                    // Bilinear sample; (u, v) and its right and lower neighbours are
                    // inside.
                    let (xi, yi) = (u as usize, v as usize);
                    let (fx, fy) = (u - xi as f64, v - yi as f64);
                    let (s0, s1) = (prev.row(yi), prev.row(yi + 1));
                    let top = s0[xi] as f64 + fx * (s0[xi + 1] as f64 - s0[xi] as f64);
                    let bot = s1[xi] as f64 + fx * (s1[xi + 1] as f64 - s1[xi] as f64);
                    let e = top + fy * (bot - top) - rc[x] as f64;
                    let ae = e.abs();
                    let wt = if ae <= huber { 1.0 } else { huber / ae };
                    cost += if ae <= huber {
                        e * e
                    } else {
                        huber * (2.0 * ae - huber)
                    };
                    wsum += 1.0;
                    let xn = (x as f64 - cx) / norm;
                    // The increment about the centre c: x' - c = (1 + d0 / n)(x - c)
                    // - (d1 / n)(y - cy) + d2, y' likewise (n = norm): d/d(d0..d3).
                    let j = [gx * xn + gy * yn, -gx * yn + gy * xn, gx, gy];
                    for r in 0..4 {
                        jte[r] += wt * j[r] * e;
                        for c in r..4 {
                            jtj[r][c] += wt * j[r] * j[c];
                        }
                    }
                }
            }
            if wsum < 16.0 {
                return model;
            }
            let cost = cost / wsum;
            if cost < best.0 {
                best = (cost, m);
            }
            if pass == p.direct_iterations {
                break;
            }
            for r in 0..4 {
                for c in 0..r {
                    jtj[r][c] = jtj[c][r];
                }
            }
            if !p.fit_scale {
                jtj[0][0] += 1e12;
            }
            let Some(d) = solve4(jtj, jte) else {
                break;
            };
            let (ia, ib) = (1.0 + d[0] / norm, d[1] / norm);
            let inc = Similarity::about(ia.hypot(ib), ib.atan2(ia), d[2], d[3], cx, cy);
            m = m.compose(&inc.inverse());
            if !m.is_finite() {
                break;
            }
        }
        let mut out = best.1;
        for _ in 0..level {
            out = out.rescaled(2.0, 0.5);
        }
        out
    }
}

/// Solves the symmetric 4x4 system `a x = b` by Gaussian elimination with partial
/// pivoting; `None` when it is singular.
#[allow(clippy::needless_range_loop)]
fn solve4(mut a: [[f64; 4]; 4], mut b: [f64; 4]) -> Option<[f64; 4]> {
    for k in 0..4 {
        let piv = (k..4).max_by(|&i, &j| a[i][k].abs().total_cmp(&a[j][k].abs()))?;
        if a[piv][k].abs() < 1e-12 {
            return None;
        }
        a.swap(k, piv);
        b.swap(k, piv);
        for i in k + 1..4 {
            let f = a[i][k] / a[k][k];
            for j in k..4 {
                a[i][j] -= f * a[k][j];
            }
            b[i] -= f * b[k];
        }
    }
    let mut x = [0.0; 4];
    for k in (0..4).rev() {
        let s: f64 = (k + 1..4).map(|j| a[k][j] * x[j]).sum();
        x[k] = (b[k] - s) / a[k][k];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// 5x5 box sum in place (zero outside), separable: horizontal into `tmp`, vertical
/// back; slice-wise sums that vectorize.
#[inline(always)]
fn box5_in_place(img: &mut Image<i32>, tmp: &mut Image<i32>) {
    let (w, h) = img.size();
    tmp.resize(w, h);
    for y in 0..h {
        let src = img.row(y);
        let out = tmp.row_mut(y);
        let edge = |x: usize| -> i32 { src[x.saturating_sub(2)..=(x + 2).min(w - 1)].iter().sum() };
        if w < 5 {
            for (x, o) in out.iter_mut().enumerate() {
                *o = edge(x);
            }
            continue;
        }
        for x in [0, 1, w - 2, w - 1] {
            out[x] = edge(x);
        }
        for (((((o, &a), &b), &c), &d), &e) in out[2..w - 2]
            .iter_mut()
            .zip(&src[..w - 4])
            .zip(&src[1..w - 3])
            .zip(&src[2..w - 2])
            .zip(&src[3..w - 1])
            .zip(&src[4..])
        {
            *o = a + b + c + d + e;
        }
    }
    for y in 0..h {
        let out = img.row_mut(y);
        out.copy_from_slice(tmp.row(y));
        for yy in y.saturating_sub(2)..=(y + 2).min(h - 1) {
            if yy != y {
                for (o, &t) in out.iter_mut().zip(tmp.row(yy)) {
                    *o += t;
                }
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The stabilizer.

/// How well a frame was tracked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Quality {
    /// The first frame of a sequence: it is the reference.
    Reference,
    /// Motion found with many inliers.
    Good,
    /// Motion found, but fewer than half the matches agree.
    Weak,
    /// No motion found: the path was re-anchored at this frame.
    Lost,
}

/// What the stabilizer reports for each output frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct StabilizedFrame {
    /// Index of the input frame this output shows (0 for the first frame given).
    pub index: u64,
    /// Estimated motion from this frame to the previous one (identity when lost).
    pub prev_from_cur: Similarity,
    /// The raw camera path: where a point of this frame is in the reference frame.
    pub reference_from_frame: Similarity,
    /// The correction applied: the output shows the input moved by this map.
    pub out_from_in: Similarity,
    /// Matches found at the finest level.
    pub matches: usize,
    /// Matches agreeing with the motion.
    pub inliers: usize,
    /// Tracking quality.
    pub quality: Quality,
}

/// Path parameters about the image centre: translation of the centre, angle, log scale.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct PathParams {
    tx: f64,
    ty: f64,
    angle: f64,
    log_scale: f64,
}

impl PathParams {
    fn lerp(self, o: Self, k: f64) -> Self {
        Self {
            tx: self.tx + k * (o.tx - self.tx),
            ty: self.ty + k * (o.ty - self.ty),
            angle: self.angle + k * (o.angle - self.angle),
            log_scale: self.log_scale + k * (o.log_scale - self.log_scale),
        }
    }
    fn add_scaled(self, o: Self, k: f64) -> Self {
        Self {
            tx: self.tx + k * o.tx,
            ty: self.ty + k * o.ty,
            angle: self.angle + k * o.angle,
            log_scale: self.log_scale + k * o.log_scale,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct PathEntry {
    index: u64,
    segment: u64,
    raw: PathParams,
    raw_sim: Similarity,
    smoothed: PathParams,
    motion: Option<Motion>,
    quality: Quality,
}

/// The stabilizer: registration, path smoothing and warping (module docs).
///
/// Call [`Stabilizer::process`] once per frame; it writes a stabilized frame into the
/// caller's buffer and reports it. With [`Smoothing::Window`] the output lags the
/// input by `window_lag_frames` frames (the first calls return `Ok(None)`); call
/// [`Stabilizer::finish`] until it returns `Ok(None)` to get the last frames. Buffers
/// are made on the first frames; afterwards nothing allocates.
#[derive(Debug)]
pub struct Stabilizer {
    params: StabilizeParams,
    estimator: MotionEstimator,
    size: Option<(usize, usize)>,
    next_index: u64,
    emitted: u64,
    segment: u64,
    raw: Similarity,
    raw_params: PathParams,
    s1: PathParams,
    s2: PathParams,
    anchor: PathParams,
    path: Vec<PathEntry>,
    frames: Vec<Image<u8>>,
    /// The last output (`border_hold`), when `has_last_out`.
    last_out: Image<u8>,
    has_last_out: bool,
}

impl Stabilizer {
    /// A new stabilizer.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] when the parameters do not validate.
    pub fn new(params: StabilizeParams) -> Result<Self> {
        let estimator = MotionEstimator::new(params.clone())?;
        Ok(Self {
            params,
            estimator,
            size: None,
            next_index: 0,
            emitted: 0,
            segment: 0,
            raw: Similarity::IDENTITY,
            raw_params: PathParams::default(),
            s1: PathParams::default(),
            s2: PathParams::default(),
            anchor: PathParams::default(),
            path: Vec::new(),
            frames: Vec::new(),
            last_out: Image::new(0, 0),
            has_last_out: false,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &StabilizeParams {
        &self.params
    }

    /// Frames of delay between input and output (non-zero only for
    /// [`Smoothing::Window`]).
    pub fn lag_frames(&self) -> usize {
        match self.params.smoothing {
            Smoothing::Window => self.params.window_lag_frames,
            _ => 0,
        }
    }

    /// Starts a new sequence (frames of another size may follow). Buffers are kept.
    pub fn reset(&mut self) {
        self.estimator.reset();
        self.estimator.rng = SplitMix64::new(self.params.seed);
        self.size = None;
        self.next_index = 0;
        self.emitted = 0;
        self.segment = 0;
        self.raw = Similarity::IDENTITY;
        self.raw_params = PathParams::default();
        self.has_last_out = false;
        for e in &mut self.path {
            e.index = u64::MAX;
        }
    }

    fn centre(&self) -> (f64, f64) {
        let (w, h) = self.size.unwrap_or((0, 0));
        ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0)
    }

    fn to_sim(&self, p: PathParams) -> Similarity {
        let (cx, cy) = self.centre();
        Similarity::about(p.log_scale.exp(), p.angle, p.tx, p.ty, cx, cy)
    }

    fn re_anchor(&mut self) {
        self.segment += 1;
        self.anchor = self.raw_params;
        self.s1 = self.raw_params;
        self.s2 = self.raw_params;
    }

    /// Processes one frame: registers it, updates the path, and (unless the output
    /// lags) writes the stabilized frame into `out` and reports it.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when `frame` differs in size from the first frame
    /// or `out` from `frame`; [`VisionError::InvalidParameter`] when the frame is too
    /// small to register.
    pub fn process(
        &mut self,
        frame: &ImageView<'_, u8>,
        out: &mut ImageViewMut<'_, u8>,
    ) -> Result<Option<StabilizedFrame>> {
        let size = frame.size();
        if let Some(s) = self.size
            && s != size
        {
            // Formatted only on the error path: the per-frame call does not allocate.
            check_size(&format!("frame {}", self.next_index), s, size)?;
        }
        check_size("stabilized output", size, out.size())?;
        let motion = self.estimator.estimate(frame)?;
        let first = self.size.is_none();
        self.size = Some(size);
        let lag = self.lag_frames();
        if self.path.len() != 2 * lag + 1 {
            self.path = vec![
                PathEntry {
                    index: u64::MAX,
                    segment: 0,
                    raw: PathParams::default(),
                    raw_sim: Similarity::IDENTITY,
                    smoothed: PathParams::default(),
                    motion: None,
                    quality: Quality::Reference,
                };
                2 * lag + 1
            ];
        }
        let quality = match motion {
            _ if first => Quality::Reference,
            None => Quality::Lost,
            Some(m) if 2 * m.inliers < m.matches => Quality::Weak,
            Some(_) => Quality::Good,
        };
        let (cx, cy) = self.centre();
        if first {
            self.raw = Similarity::IDENTITY;
            self.raw_params = PathParams::default();
            self.re_anchor();
        } else if let Some(m) = motion {
            let d = m.prev_from_cur;
            self.raw = self.raw.compose(&d);
            let (tx, ty) = self.raw.translation_at(cx, cy);
            self.raw_params = PathParams {
                tx,
                ty,
                angle: self.raw_params.angle + d.angle(),
                log_scale: self.raw_params.log_scale + d.scale().ln(),
            };
        } else {
            self.re_anchor();
        }
        // Causal smoothing.
        let smoothed = match self.params.smoothing {
            Smoothing::Lock => self.anchor,
            Smoothing::LowPass => {
                let alpha = 1.0 / self.params.time_constant_frames;
                self.s1 = self.s1.lerp(self.raw_params, alpha);
                self.s2 = self.s2.lerp(self.s1, alpha);
                // Brown's level: 2 s1 - s2.
                self.s1.add_scaled(self.s2, -1.0).add_scaled(self.s1, 1.0)
            }
            Smoothing::Window => self.raw_params,
        };
        let index = self.next_index;
        self.next_index += 1;
        let n = self.path.len();
        self.path[(index % n as u64) as usize] = PathEntry {
            index,
            segment: self.segment,
            raw: self.raw_params,
            raw_sim: self.raw,
            smoothed,
            motion,
            quality,
        };
        if lag == 0 {
            let report = self.emit(index, index, frame, out);
            return Ok(Some(report));
        }
        let slots = lag + 1;
        if self.frames.len() != slots {
            self.frames = (0..slots).map(|_| Image::new(size.0, size.1)).collect();
        }
        let slot = (index % slots as u64) as usize;
        {
            let dst = &mut self.frames[slot];
            dst.resize(size.0, size.1);
            for y in 0..size.1 {
                dst.row_mut(y).copy_from_slice(frame.row(y));
            }
        }
        if index < lag as u64 {
            return Ok(None);
        }
        self.emit_from_ring(index - lag as u64, index, out)
            .map(Some)
    }

    /// Emits the next frame still held back by the sliding window (nothing for the
    /// other modes). Call it after the last frame until it returns `Ok(None)`.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when `out` differs in size from the frames.
    pub fn finish(&mut self, out: &mut ImageViewMut<'_, u8>) -> Result<Option<StabilizedFrame>> {
        if self.emitted >= self.next_index || self.lag_frames() == 0 {
            return Ok(None);
        }
        if let Some(s) = self.size {
            check_size("stabilized output", s, out.size())?;
        }
        let last = self.next_index - 1;
        self.emit_from_ring(self.emitted, last, out).map(Some)
    }

    fn emit_from_ring(
        &mut self,
        j: u64,
        last: u64,
        out: &mut ImageViewMut<'_, u8>,
    ) -> Result<StabilizedFrame> {
        let slots = self.frames.len() as u64;
        let frame = std::mem::replace(&mut self.frames[(j % slots) as usize], Image::new(0, 0));
        let report = self.emit(j, last, &frame.view(), out);
        self.frames[(j % slots) as usize] = frame;
        Ok(report)
    }

    fn emit(
        &mut self,
        j: u64,
        last: u64,
        frame: &ImageView<'_, u8>,
        out: &mut ImageViewMut<'_, u8>,
    ) -> StabilizedFrame {
        let n = self.path.len() as u64;
        let entry = self.path[(j % n) as usize];
        let mut smoothed = entry.smoothed;
        if self.params.smoothing == Smoothing::Window {
            let lag = self.params.window_lag_frames as u64;
            let (lo, hi) = (j.saturating_sub(lag), (j + lag).min(last));
            let mut acc = PathParams::default();
            let mut count = 0.0;
            for k in lo..=hi {
                let e = &self.path[(k % n) as usize];
                if e.index == k && e.segment == entry.segment {
                    acc = acc.add_scaled(e.raw, 1.0);
                    count += 1.0;
                }
            }
            if count > 0.0 {
                smoothed = PathParams::default().add_scaled(acc, 1.0 / count);
            }
        }
        let max = self.params.max_correction_px;
        if max > 0.0 {
            let (dx, dy) = (smoothed.tx - entry.raw.tx, smoothed.ty - entry.raw.ty);
            let d = dx.hypot(dy);
            if d > max {
                if self.params.smoothing == Smoothing::Lock {
                    self.anchor = self.raw_params;
                    smoothed = entry.raw;
                } else {
                    let k = max / d;
                    smoothed.tx = entry.raw.tx + k * dx;
                    smoothed.ty = entry.raw.ty + k * dy;
                    if self.params.smoothing == Smoothing::LowPass {
                        // Pull the filter state along so it does not wind up.
                        let shift = PathParams {
                            tx: smoothed.tx - entry.smoothed.tx,
                            ty: smoothed.ty - entry.smoothed.ty,
                            ..PathParams::default()
                        };
                        self.s1 = self.s1.add_scaled(shift, 1.0);
                        self.s2 = self.s2.add_scaled(shift, 1.0);
                    }
                }
            }
        }
        let s = self.to_sim(smoothed);
        // out_from_in = S^-1 ∘ C; the warp samples the input at in_from_out.
        let out_from_in = s.inverse().compose(&entry.raw_sim);
        let in_from_out = entry.raw_sim.inverse().compose(&s);
        let border = if self.params.border_blend {
            warp::Border::Constant
        } else {
            warp::Border::Replicate
        };
        if self.params.border_hold {
            let bg = self.last_out.view();
            let bg = (self.has_last_out && bg.size() == out.size()).then_some(&bg);
            warp::warp_fast(frame, &in_from_out, out, 0, bg, border);
            let (w, h) = out.size();
            self.last_out.resize(w, h);
            for y in 0..h {
                self.last_out.row_mut(y).copy_from_slice(out.row(y));
            }
            self.has_last_out = true;
        } else {
            warp::warp_fast(frame, &in_from_out, out, 0, None, border);
        }
        self.emitted = j + 1;
        StabilizedFrame {
            index: j,
            prev_from_cur: entry
                .motion
                .map_or(Similarity::IDENTITY, |m| m.prev_from_cur),
            reference_from_frame: entry.raw_sim,
            out_from_in,
            matches: entry.motion.map_or(0, |m| m.matches),
            inliers: entry.motion.map_or(0, |m| m.inliers),
            quality: entry.quality,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn similarity_algebra() {
        let s = Similarity::about(1.03, 0.2, 1.5, -2.0, 10.0, 20.0);
        let t = Similarity::new(0.98, -0.1, 3.0, 4.0);
        let (x, y) = s.compose(&t).apply(5.0, 7.0);
        let (u, v) = t.apply(5.0, 7.0);
        let (u, v) = s.apply(u, v);
        assert!((x - u).abs() < 1e-12 && (y - v).abs() < 1e-12);
        let (p, q) = s.inverse().apply(x, y);
        let (e, f) = t.apply(5.0, 7.0);
        assert!((p - e).abs() < 1e-9 && (q - f).abs() < 1e-9);
        let (cx, cy) = s.apply(10.0, 20.0);
        assert!((cx - 11.5).abs() < 1e-12 && (cy - 18.0).abs() < 1e-12);
        assert!((s.angle() - 0.2).abs() < 1e-12 && (s.scale() - 1.03).abs() < 1e-12);
        let aff = s.to_affine().apply(3.0, 4.0);
        let sim = s.apply(3.0, 4.0);
        assert!((aff.0 - sim.0).abs() < 1e-12 && (aff.1 - sim.1).abs() < 1e-12);
        // Rescaling between pyramid levels: x_fine = 2 x_coarse + 0.5.
        let r = s.rescaled(2.0, 0.5);
        let (a, b) = s.apply(3.0, 4.0);
        let (c, d) = r.apply(6.5, 8.5);
        assert!((c - (2.0 * a + 0.5)).abs() < 1e-12 && (d - (2.0 * b + 0.5)).abs() < 1e-12);
    }

    #[test]
    fn robust_fit_ignores_outliers() {
        let truth = Similarity::about(1.01, 0.02, 2.0, -1.0, 50.0, 50.0);
        let mut rng = SplitMix64::new(3);
        let mut ms: Vec<Match> = (0..40)
            .map(|_| {
                let (x, y) = (rng.uniform(0.0, 100.0), rng.uniform(0.0, 100.0));
                let (px, py) = truth.apply(x, y);
                Match { x, y, px, py }
            })
            .collect();
        for m in ms.iter_mut().take(12) {
            m.px += 7.0;
        }
        let mut w = Vec::new();
        let (fit, n) = robust_fit(&ms, 1.0, 64, 4, true, &mut rng, &mut w).unwrap();
        assert_eq!(n, 28);
        assert!((fit.a - truth.a).abs() < 1e-9 && (fit.tx - truth.tx).abs() < 1e-6);
    }

    #[test]
    fn quadratic_peak_of_a_bowl() {
        let f = |x: isize, y: isize| {
            let (dx, dy) = (x as f64 - 0.3, y as f64 + 0.2);
            2.0 * dx * dx + dx * dy + 3.0 * dy * dy
        };
        let (ox, oy) = quadratic_peak(&f);
        assert!((ox - 0.3).abs() < 1e-9 && (oy + 0.2).abs() < 1e-9);
    }

    #[test]
    fn warp_identity_and_shift() {
        let img = Image::from_fn(20, 10, |x, y| (x * 10 + y) as u8);
        let mut out = Image::new(20, 10);
        warp_similarity_into(&img.view(), &Similarity::IDENTITY, &mut out.view_mut(), 0);
        assert_eq!(out, img);
        warp_similarity_into(
            &img.view(),
            &Similarity::new(1.0, 0.0, 1.5, 0.0),
            &mut out.view_mut(),
            7,
        );
        assert_eq!(out.get(2, 3), 38); // between 33 and 43
        assert_eq!(out.get(19, 3), 7); // source at 20.5: outside
    }

    #[test]
    fn constant_border_fades_the_edge_into_the_fill() {
        let img = Image::from_fn(20, 10, |_, _| 200u8);
        let mut out = Image::new(20, 10);
        let m = Similarity::new(1.0, 0.0, 0.5, -0.25);
        warp::warp_fast(
            &img.view(),
            &m,
            &mut out.view_mut(),
            0,
            None,
            warp::Border::Constant,
        );
        assert_eq!(out.get(5, 5), 200);
        // Source x 19.5: half the blend outside. Source y -0.25: a quarter outside.
        assert_eq!(out.get(19, 5), 100);
        assert_eq!(out.get(5, 0), 150);
        assert_eq!(out.get(19, 0), 75);
        // The replicated border keeps the edge value within half a pixel.
        warp::warp_fast(
            &img.view(),
            &m,
            &mut out.view_mut(),
            0,
            None,
            warp::Border::Replicate,
        );
        assert_eq!((out.get(19, 5), out.get(5, 0)), (0, 200));
    }

    fn noise_image(w: usize, h: usize, seed: u64) -> Image<u8> {
        let mut rng = SplitMix64::new(seed);
        Image::from_fn(w, h, |_, _| (rng.next_u64() >> 56) as u8)
    }

    #[test]
    fn fast_warp_is_bit_exact_with_the_reference() {
        let mut rng = SplitMix64::new(17);
        for case in 0..300 {
            let (sw, sh) = (
                2 + (rng.next_u64() % 90) as usize,
                2 + (rng.next_u64() % 70) as usize,
            );
            let src = noise_image(sw, sh, case);
            let (dw, dh) = if case % 3 == 0 {
                (
                    1 + (rng.next_u64() % 90) as usize,
                    1 + (rng.next_u64() % 70) as usize,
                )
            } else {
                (sw, sh)
            };
            // Mostly stabilizer-like maps (near identity), some wild ones.
            let (scale, angle, shift) = if case % 5 == 4 {
                (rng.uniform(0.3, 3.0), rng.uniform(-3.2, 3.2), 40.0)
            } else {
                (rng.uniform(0.97, 1.03), rng.uniform(-0.05, 0.05), 12.0)
            };
            let m = Similarity::about(
                scale,
                angle,
                rng.uniform(-shift, shift),
                rng.uniform(-shift, shift),
                sw as f64 / 2.0,
                sh as f64 / 2.0,
            );
            let mut fast = Image::new(dw, dh);
            let mut slow = Image::new(dw, dh);
            warp_similarity_into(&src.view(), &m, &mut fast.view_mut(), 7);
            let replicate = warp::Border::Replicate;
            warp::warp_reference(&src.view(), &m, &mut slow.view_mut(), 7, replicate);
            assert_eq!(fast, slow, "case {case}: {m:?} {sw}x{sh} -> {dw}x{dh}");
            // The baseline build of the same code (the dispatch above may take AVX2).
            warp::warp_generic(&src.view(), &m, &mut fast.view_mut(), 7, None, replicate);
            assert_eq!(fast, slow, "generic, case {case}");
            let constant = warp::Border::Constant;
            warp::warp_fast(&src.view(), &m, &mut fast.view_mut(), 7, None, constant);
            warp::warp_reference(&src.view(), &m, &mut slow.view_mut(), 7, constant);
            assert_eq!(fast, slow, "constant border, case {case}");
            warp::warp_generic(&src.view(), &m, &mut fast.view_mut(), 7, None, constant);
            assert_eq!(fast, slow, "constant border, generic, case {case}");
        }
    }

    #[test]
    fn binomial_and_box_match_their_definitions() {
        for (w, h) in [(1, 1), (1, 5), (5, 1), (2, 3), (37, 23), (64, 9)] {
            let src = noise_image(w, h, (w * 100 + h) as u64);
            let mut out = Image::new(0, 0);
            let mut tmp = Vec::new();
            binomial3_into(&src.view(), &mut out, &mut tmp);
            let k = [1u32, 2, 1];
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0;
                    for (j, kj) in k.iter().enumerate() {
                        for (i, ki) in k.iter().enumerate() {
                            let sy = (y + j).saturating_sub(1).min(h - 1);
                            let sx = (x + i).saturating_sub(1).min(w - 1);
                            s += kj * ki * src.get(sx, sy) as u32;
                        }
                    }
                    assert_eq!(out.get(x, y) as u32, (s + 8) >> 4, "{w}x{h} at {x},{y}");
                }
            }
            let mut boxed = Image::from_fn(w, h, |x, y| src.get(x, y) as i32 - 100);
            let orig = boxed.clone();
            let mut tmp = Image::new(0, 0);
            box5_in_place(&mut boxed, &mut tmp);
            for y in 0..h {
                for x in 0..w {
                    let mut s = 0;
                    for yy in y.saturating_sub(2)..=(y + 2).min(h - 1) {
                        for xx in x.saturating_sub(2)..=(x + 2).min(w - 1) {
                            s += orig.get(xx, yy);
                        }
                    }
                    assert_eq!(boxed.get(x, y), s, "box5 {w}x{h} at {x},{y}");
                }
            }
        }
    }

    #[test]
    fn ssd_search_matches_its_definition() {
        let cur = noise_image(60, 50, 1);
        let prev = noise_image(60, 50, 2);
        let mut scratch = MatchScratch::default();
        for (side, nx, ny, px, py, wx, wy) in [
            (11, 5, 5, 20, 20, 18, 17),
            (11, 15, 15, 10, 12, 3, 5),
            (3, 9, 4, 0, 0, 49, 44),
            (7, 17, 3, 53, 43, 0, 0),
        ] {
            ssd_search(
                &cur,
                &prev,
                (px, py),
                side,
                (wx, wy),
                (nx, ny),
                &mut scratch,
            );
            for k in 0..ny {
                for i in 0..nx {
                    let mut s = 0i32;
                    for j in 0..side {
                        for t in 0..side {
                            let d = cur.get(px + t, py + j) as i32
                                - prev.get(wx as usize + i + t, wy as usize + k + j) as i32;
                            s += d * d;
                        }
                    }
                    assert_eq!(scratch.ssd[k * nx + i], s, "side {side} shift {i},{k}");
                }
            }
            // The baseline build of the same code (the dispatch above may take AVX2).
            let fast = scratch.ssd.clone();
            ssd_search_generic(
                &cur,
                &prev,
                (px, py),
                side,
                (wx, wy),
                (nx, ny),
                &mut scratch,
            );
            assert_eq!(scratch.ssd, fast, "generic, side {side}");
        }
    }

    #[test]
    fn refine_match_agrees_with_its_reference() {
        // A smooth texture shifted by a subpixel amount: the refinement converges, and
        // the single-precision version with precomputed gradients gives the reference's
        // answer.
        let tex = crate::synthetic::Texture::standard(7);
        let cur = Image::from_fn(80, 64, |x, y| tex.sample(x as f64, y as f64) as u8);
        let prev = Image::from_fn(80, 64, |x, y| {
            tex.sample(x as f64 - 0.37, y as f64 + 0.21) as u8
        });
        let mut scratch = RefineScratch::default();
        let mut rng = SplitMix64::new(4);
        for _ in 0..40 {
            let (cx, cy) = (
                8 + (rng.next_u64() % 64) as usize,
                8 + (rng.next_u64() % 48) as usize,
            );
            let start = (
                cx as f64 + 0.37 + rng.uniform(-0.4, 0.4),
                cy as f64 - 0.21 + rng.uniform(-0.4, 0.4),
            );
            for (r, it) in [(5, 1), (5, 2), (3, 4)] {
                let want = refine_match_reference(&cur, &prev, (cx, cy), start, r, it);
                let got = refine_match(&cur, &prev, (cx, cy), start, r, it, &mut scratch);
                assert!(
                    (got.0 - want.0).abs() < 1e-3 && (got.1 - want.1).abs() < 1e-3,
                    "at {cx},{cy} r {r} it {it}: {got:?} vs {want:?}"
                );
            }
        }
    }

    #[test]
    fn binomial_keeps_constants_and_box_halves() {
        let img = Image::filled(7, 5, 90u8);
        let mut out = Image::new(0, 0);
        let mut tmp = Vec::new();
        binomial3_into(&img.view(), &mut out, &mut tmp);
        assert!(out.pixels().all(|p| p == 90));
        let mut half = Image::new(0, 0);
        box_down2_into(&out, &mut half);
        assert_eq!(half.size(), (3, 2));
        assert!(half.pixels().all(|p| p == 90));
    }

    #[test]
    fn presets_are_valid_and_unknown_names_are_errors() {
        for name in StabilizeParams::PRESETS {
            StabilizeParams::preset(name).unwrap().validate().unwrap();
        }
        assert_eq!(
            StabilizeParams::preset("paper").unwrap(),
            StabilizeParams::default()
        );
        assert_eq!(StabilizeParams::itf().smoothing, Smoothing::Lock);
        let e = StabilizeParams::preset("shiny").unwrap_err().to_string();
        assert!(e.contains("preset") && e.contains("shiny"), "{e}");
    }

    #[test]
    fn params_set_and_validate() {
        let mut p = StabilizeParams::default();
        p.set("smoothing", "window").unwrap();
        assert_eq!(p.smoothing, Smoothing::Window);
        p.set("patch_radius", "4").unwrap();
        assert!(p.set("patch_radius", "0").is_err());
        assert_eq!(
            p.patch_radius, 4,
            "a value that fails validation is not kept"
        );
        assert!(p.set("nope", "1").is_err());
        assert!(p.set("strips", "x").is_err());
        let mut p = StabilizeParams::default();
        p.set("border_hold", "true").unwrap();
        assert!(p.border_hold);
        p.set("direct_iterations", "3").unwrap();
        assert!(p.set("direct_region", "0").is_err());
        assert!(p.set("direct_step", "0").is_err());
    }
}
