//! Liu, Hong, Herman and Chellappa's gradient flow: Hermite-polynomial spatio-temporal
//! derivatives fitted to a coherent local motion model.
//!
//! # The method
//!
//! At every pixel, the separable Hermite filters of [`crate::hermite`] measure the
//! derivatives `D_abc` of the Gaussian-smoothed sequence at the centre frame. Brightness
//! constancy `I_x u + I_y v + I_t = 0` holds at every point of the filter's aperture, with
//! the local motion model `u = u0 + ux dx + uy dy`, `v = v0 + vx dx + vy dy`
//! (translation plus expansion `ux = vy = s`, `uy = vx = 0`, as in the paper; the full
//! affine model as an option). Weighting the constraint with the Gaussian filter and its
//! first derivatives (`alpha` = 0, x, y, t) and integrating by parts gives one linear
//! equation per weighting, exact in the derivatives up to third order, because
//! `dx G = -sigma^2 d/dx G` turns the model's position terms into higher derivatives:
//!
//! ```text
//! D_{a+x} u0 + D_{a+y} v0 + s [sigma^2 (D_{a+2x} + D_{a+2y}) + (a_x + a_y) D_a] + D_{a+t} = 0
//! ```
//!
//! (derivative order 3: four equations; order 2: the `alpha = 0` equation exact and the
//! other three without their third-order terms; order 1: the `alpha = 0` equation of
//! first derivatives only). The equations of all pixels of a Gaussian-weighted window,
//! with the model's offsets from the window centre, are solved by least squares; the
//! window sums of the model's position moments are separable convolutions, so the
//! translation-plus-expansion fit costs a fixed number of 1-D passes per pixel. The
//! confidence of a pixel is `l / (l + confidence_scale)`, `l` the smallest eigenvalue of
//! the translation block of the normal equations (the aperture problem's measure).
//!
//! # Front end and output
//!
//! Optional spatial subsampling (`subsample` 2x reductions, as the paper's 64x64 frames
//! were), a coarse-to-fine pyramid with warping for motions above a pixel (`levels`,
//! `warps`), after every pass a confidence-weighted, edge-aware fill-in (a normalized
//! convolution on a bilateral grid over position and intensity, `fill_*`: every pixel
//! gets a flow, 100% density; `fill_method = domain_transform` filters at pixel
//! resolution instead, by Gastal and Oliveira's recursive filter, see `liu/dt_fill.rs`) and a 3x3 median of the flow (`pass_median`), a median
//! post-filter, and temporal smoothing of the output stream. Pixels are marked invalid
//! only when `min_confidence > 0`.
//!
//! # Speed
//!
//! Every 1-D pass of the Hermite bank and of the window moments runs over contiguous
//! rows and is folded for (anti)symmetric kernels; the temporal pass comes first, so each
//! frame's samples are combined once per temporal order and no spatial pass is repeated
//! per frame. The per-pixel fit is a closed-form 3x3 solve in `f32` on the
//! diagonally scaled normal equations (tested against the direct `f64` fit kept as the
//! reference, which also serves the affine model). The fill-in costs a fixed amount per
//! pixel and round whatever its scale (the trilinear splat and slice of every pixel: all
//! pixels take part, as few have a confidence near 1); it is the largest stage at every
//! size. Two rounds that keep `c^1.5` of a pixel's own flow (`fill_keep`) do as well as
//! three that keep `c`. A coarser grid (`fill_cell`, no blur from 1.58) saves its blur
//! and most of its cells (which outnumber the pixels on images of a wide intensity
//! range) for a little accuracy; `fill_iterations = 1` or `fill_scale = 0` (a blend
//! with the 3x3 median) trade more, and so does the domain-transform fill-in
//! (`fill_method = domain_transform`: about 40% less CPU at 316x252 and 35% at 64x64 in
//! the sixth session, but RubberWhale 5.15 degrees at best, with `fill_scale = 8`,
//! `fill_sigma = 5`, `fill_iterations = 3`), and fewer passes at the coarse level
//! (`coarse_warps`). [`LiuParams::fast`] (preset `fast`) takes well under half the CPU
//! time for RubberWhale 5.19 degrees. [`Liu::stage_times`] reports the wall time of
//! every stage: with the defaults the fill-in takes somewhat under half, the fit
//! (products, window moments, solve) a quarter and the warps a sixth.
//!
//! # Use
//!
//! ```
//! use rcs_vision::liu::{Liu, LiuParams};
//! use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture};
//! use rcs_vision::Flow;
//!
//! let seq = SyntheticSequence::new(Texture::standard(3), Affine2::translation(0.4, -0.3), 48, 48);
//! let frames: Vec<_> = (0..5).map(|k| seq.frame(k)).collect();
//! let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
//! let mut liu = Liu::new(LiuParams::default()).unwrap();
//! let mut flow = Flow::new(48, 48);
//! liu.compute_into(&views, 2, &mut flow).unwrap();
//! let (u, v) = flow.get(24, 24).unwrap();
//! assert!((u - 0.4).abs() < 0.02 && (v + 0.3).abs() < 0.02);
//! ```

// Numeric kernels index several parallel buffers by pixel: index loops read clearer.
#![allow(clippy::needless_range_loop)]

use crate::error::{Result, VisionError};
use crate::flow::Flow;
use crate::hermite::{FILTER_COUNT, HermiteBank, conv_h, conv_v, derivative_index};
use crate::image::{Image, ImageView, check_size};
use crate::kernels::{downsample2_into, half_size, sample_bilinear};
use dt_fill::DtFill;
use serde::Deserialize;

mod dt_fill;

/// The local motion model fitted in each neighbourhood.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MotionModel {
    /// Translation plus isotropic expansion (u0, v0, s): the paper's model.
    #[default]
    TranslationExpansion,
    /// The full first-order (affine) model (u0, v0, ux, uy, vx, vy).
    Affine,
}

/// How the low-confidence flow is filled in from its confident neighbours.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FillMethod {
    /// A normalized convolution on a bilateral grid over position and intensity (Chen,
    /// Paris and Durand 2007); its cost grows with the grid's cells.
    #[default]
    Grid,
    /// Gastal and Oliveira's domain-transform recursive filter at pixel resolution
    /// (`fill_passes` row-then-column iterations); a fixed cost per pixel.
    DomainTransform,
}

/// Parameters of [`Liu`]. `Default` is the paper's real-time setting (five frames,
/// translation plus expansion, 100% density) with a coarse-to-fine front end for motions
/// above one pixel (two levels, five warp passes each), and derivatives to second order
/// on 3x3x5 filters: the paper's third-order terms on 5x5x5 filters measured no more
/// accurate on RubberWhale or the Barron trees, at about twice the cost of the filters
/// (`order = 3`, `support = 5` restore them).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LiuParams {
    /// Temporal filter length in frames (odd, >= 3).
    pub frames: usize,
    /// Spatial filter length in pixels (odd, >= 3; 5 or more for order 3).
    pub support: usize,
    /// Spatial Gaussian standard deviation of the filters, pixels.
    pub sigma: f32,
    /// Temporal Gaussian standard deviation of the filters, frames.
    pub sigma_t: f32,
    /// Highest derivative order used (1 to 3).
    pub order: u8,
    /// Local motion model.
    pub model: MotionModel,
    /// Radius of the least-squares window, pixels.
    pub window_radius: usize,
    /// Gaussian standard deviation of the window weights, pixels.
    pub window_sigma: f32,
    /// Pyramid levels processed (1: single scale, as on the original platform).
    pub levels: usize,
    /// Warp-and-refit passes per level.
    pub warps: usize,
    /// Front-end 2x subsamplings before estimation; the flow is upsampled back.
    pub subsample: usize,
    /// `tau` of the confidence `l / (l + tau)` (grey levels squared per pixel squared).
    pub confidence_scale: f32,
    /// Residual velocity (pixels per frame) at which the fit's confidence halves.
    pub residual_scale: f32,
    /// Spatial scale (standard deviation, pixels) of the confidence-weighted, edge-aware
    /// fill-in of low-confidence pixels (0: blend with the 3x3 median instead).
    pub fill_scale: f32,
    /// Range scale of the fill-in (grey levels): an intensity step of `fill_sigma` is as
    /// far as `fill_scale` pixels of distance.
    pub fill_sigma: f32,
    /// Rounds of the fill-in's blend (1 to 5): each pixel keeps its confidence's share
    /// (see `fill_keep`) of its own flow and takes the rest from the filtered
    /// neighbourhood, again and again. Both fill-in methods use it.
    pub fill_iterations: usize,
    /// The fill-in's filter.
    pub fill_method: FillMethod,
    /// The grid fill-in's cell, as a multiple (1 to 2) of `fill_scale` pixels and
    /// `fill_sigma` grey levels: a coarser grid of the same filter width (its blur
    /// narrows to make up for the coarser sampling, down to none at 1.58 and above,
    /// where the filter widens).
    pub fill_cell: f32,
    /// Exponent (1 to 4) of the confidence a pixel keeps of its own flow in each round of
    /// the grid fill-in (1: the confidence; more: more of the neighbourhood's, so fewer
    /// rounds reach as far). The default 1.5 with 2 rounds measured as accurate as 1 with
    /// 3 rounds (RubberWhale 4.999 against 4.988 degrees, the held-out synthetic mean
    /// 0.562 against 0.565) for a third fewer rounds.
    pub fill_keep: f32,
    /// Row-then-column iterations per round of the domain-transform fill-in (1 to 3;
    /// more is closer to a Gaussian).
    pub fill_passes: usize,
    /// Standard deviation (pixels) of the Gaussian that smooths the intensity image
    /// before the domain-transform fill-in measures its steps (0: none), so texture and
    /// noise do not stop the fill-in as edges do.
    pub fill_guide_sigma: f32,
    /// Warp-and-refit passes per level above the finest (0: `warps`).
    pub coarse_warps: usize,
    /// Rounds of the fill-in after every pass but the last of each level (0:
    /// `fill_iterations`): the passes in between only steer the next warp.
    pub pass_fill_iterations: usize,
    /// 3x3 median of the flow after every warp pass (before the next warp), as in Sun,
    /// Roth and Black's "Secrets of optical flow".
    pub pass_median: bool,
    /// Pixels with a lower confidence are marked invalid (0: 100% density).
    pub min_confidence: f32,
    /// Radius of the median post-filter (0: none).
    pub median_radius: usize,
    /// Weight of the previous output in the output stream's temporal smoothing (0: none).
    pub temporal_smoothing: f32,
}

impl Default for LiuParams {
    fn default() -> Self {
        Self {
            frames: 5,
            support: 3,
            sigma: 0.5,
            sigma_t: 0.8,
            order: 2,
            model: MotionModel::TranslationExpansion,
            window_radius: 1,
            window_sigma: 1.0,
            levels: 2,
            warps: 5,
            subsample: 0,
            confidence_scale: 0.3,
            residual_scale: 0.1,
            fill_scale: 4.0,
            fill_sigma: 12.0,
            fill_iterations: 2,
            fill_method: FillMethod::Grid,
            fill_cell: 1.0,
            fill_keep: 1.5,
            fill_passes: 1,
            fill_guide_sigma: 2.0,
            coarse_warps: 0,
            pass_fill_iterations: 0,
            pass_median: true,
            min_confidence: 0.0,
            median_radius: 1,
            temporal_smoothing: 0.0,
        }
    }
}

const KNOWN_KEYS: &str = "frames, support, sigma, sigma_t, order, model, window_radius, \
window_sigma, levels, warps, subsample, confidence_scale, residual_scale, fill_scale, \
fill_sigma, fill_iterations, fill_method, fill_cell, fill_keep, fill_passes, fill_guide_sigma, coarse_warps, pass_fill_iterations, pass_median, min_confidence, median_radius, \
temporal_smoothing";

pub(crate) fn parse_value<T: std::str::FromStr>(name: &'static str, value: &str) -> Result<T> {
    value
        .trim()
        .parse()
        .map_err(|_| VisionError::InvalidParameter {
            name,
            value: value.to_string(),
            reason: "not a number of the right kind",
        })
}

pub(crate) fn invalid(
    name: &'static str,
    value: impl ToString,
    reason: &'static str,
) -> VisionError {
    VisionError::InvalidParameter {
        name,
        value: value.to_string(),
        reason,
    }
}

pub(crate) fn check_positive(name: &'static str, v: f32) -> Result<()> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(name, v, "must be positive and finite"))
    }
}

impl LiuParams {
    /// The names [`LiuParams::preset`] knows.
    pub const PRESETS: [&'static str; 2] = ["default", "fast"];

    /// A named parameter set: `default` is [`Default`], `fast` is [`LiuParams::fast`].
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming `preset` for an unknown name.
    pub fn preset(name: &str) -> Result<Self> {
        match name.trim() {
            "default" => Ok(Self::default()),
            "fast" => Ok(Self::fast()),
            _ => Err(invalid(
                "preset",
                name,
                "unknown Liu preset (default or fast)",
            )),
        }
    }

    /// Fewer passes and a cheaper fill-in for well under half the CPU time of
    /// [`Default`]: three warps at the finest level and two at the coarser ones, one
    /// fill-in round per pass that keeps `c^2` of a pixel's flow (`fill_keep = 2`) over a
    /// wider filter (`fill_scale = 5`) on a coarser grid without blur (`fill_cell = 1.6`).
    /// Measured (seventh session, thread CPU, same runs): 2.25 ms at 64x64 and 45.5 ms at
    /// 316x252 against the defaults' 4.76 and 106 ms; RubberWhale 5.19 degrees against
    /// 5.00 (over the 5.0 target), Barron trees 0.69 against 0.65, the held-out synthetic
    /// sequences 0.54 against 0.56 (better). The sixth session's preset (one fill-in round
    /// only between passes, three at the last) measured 2.52 and 55.0 ms, RubberWhale
    /// 5.29, trees 0.69, held-out 0.53.
    pub fn fast() -> Self {
        Self {
            warps: 3,
            coarse_warps: 2,
            fill_iterations: 1,
            fill_keep: 2.0,
            fill_scale: 5.0,
            fill_cell: 1.6,
            ..Self::default()
        }
    }

    /// Checks every parameter.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        if self.frames < 3 || self.frames.is_multiple_of(2) || self.frames > 31 {
            return Err(invalid("frames", self.frames, "must be odd, 3 to 31"));
        }
        if self.support < 3 || self.support.is_multiple_of(2) || self.support > 31 {
            return Err(invalid("support", self.support, "must be odd, 3 to 31"));
        }
        if self.order == 3 && self.support < 5 {
            return Err(invalid(
                "support",
                self.support,
                "derivative order 3 needs a support of at least 5",
            ));
        }
        check_positive("sigma", self.sigma)?;
        check_positive("sigma_t", self.sigma_t)?;
        check_positive("window_sigma", self.window_sigma)?;
        check_positive("confidence_scale", self.confidence_scale)?;
        check_positive("residual_scale", self.residual_scale)?;
        check_positive("fill_sigma", self.fill_sigma)?;
        if !(self.fill_scale.is_finite() && (0.0..=64.0).contains(&self.fill_scale)) {
            return Err(invalid("fill_scale", self.fill_scale, "must be 0 to 64"));
        }
        if !(self.fill_cell.is_finite() && (1.0..=2.0).contains(&self.fill_cell)) {
            return Err(invalid("fill_cell", self.fill_cell, "must be 1 to 2"));
        }
        if !(self.fill_keep.is_finite() && (1.0..=4.0).contains(&self.fill_keep)) {
            return Err(invalid("fill_keep", self.fill_keep, "must be 1 to 4"));
        }
        if !(1..=5).contains(&self.fill_iterations) {
            return Err(invalid(
                "fill_iterations",
                self.fill_iterations,
                "must be 1 to 5",
            ));
        }
        if !(1..=3).contains(&self.order) {
            return Err(invalid("order", self.order, "must be 1, 2 or 3"));
        }
        if self.window_radius > 15 {
            return Err(invalid(
                "window_radius",
                self.window_radius,
                "must be 0 to 15",
            ));
        }
        if !(1..=dt_fill::MAX_PASSES).contains(&self.fill_passes) {
            return Err(invalid("fill_passes", self.fill_passes, "must be 1 to 3"));
        }
        if !(self.fill_guide_sigma.is_finite() && (0.0..=8.0).contains(&self.fill_guide_sigma)) {
            return Err(invalid(
                "fill_guide_sigma",
                self.fill_guide_sigma,
                "must be 0 to 8",
            ));
        }
        if self.pass_fill_iterations > 5 {
            return Err(invalid(
                "pass_fill_iterations",
                self.pass_fill_iterations,
                "must be 0 to 5",
            ));
        }
        if self.coarse_warps > 10 {
            return Err(invalid(
                "coarse_warps",
                self.coarse_warps,
                "must be 0 to 10",
            ));
        }
        if !(1..=8).contains(&self.levels) {
            return Err(invalid("levels", self.levels, "must be 1 to 8"));
        }
        if !(1..=10).contains(&self.warps) {
            return Err(invalid("warps", self.warps, "must be 1 to 10"));
        }
        if self.subsample > 4 {
            return Err(invalid("subsample", self.subsample, "must be 0 to 4"));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(invalid(
                "min_confidence",
                self.min_confidence,
                "must be in 0..=1",
            ));
        }
        if self.median_radius > 3 {
            return Err(invalid(
                "median_radius",
                self.median_radius,
                "must be 0 to 3",
            ));
        }
        if !(0.0..1.0).contains(&self.temporal_smoothing) {
            return Err(invalid(
                "temporal_smoothing",
                self.temporal_smoothing,
                "must be in 0..1",
            ));
        }
        Ok(())
    }

    /// Sets one parameter from text (`--set KEY=VALUE`).
    ///
    /// # Errors
    /// [`VisionError::UnknownParameter`] for an unknown key,
    /// [`VisionError::InvalidParameter`] for a value that does not parse.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        match key {
            "frames" => self.frames = parse_value("frames", value)?,
            "support" => self.support = parse_value("support", value)?,
            "sigma" => self.sigma = parse_value("sigma", value)?,
            "sigma_t" => self.sigma_t = parse_value("sigma_t", value)?,
            "order" => self.order = parse_value("order", value)?,
            "model" => {
                self.model = match value.trim() {
                    "translation_expansion" => MotionModel::TranslationExpansion,
                    "affine" => MotionModel::Affine,
                    _ => {
                        return Err(invalid(
                            "model",
                            value,
                            "must be translation_expansion or affine",
                        ));
                    }
                }
            }
            "window_radius" => self.window_radius = parse_value("window_radius", value)?,
            "window_sigma" => self.window_sigma = parse_value("window_sigma", value)?,
            "levels" => self.levels = parse_value("levels", value)?,
            "warps" => self.warps = parse_value("warps", value)?,
            "subsample" => self.subsample = parse_value("subsample", value)?,
            "confidence_scale" => self.confidence_scale = parse_value("confidence_scale", value)?,
            "residual_scale" => self.residual_scale = parse_value("residual_scale", value)?,
            "fill_scale" => self.fill_scale = parse_value("fill_scale", value)?,
            "fill_sigma" => self.fill_sigma = parse_value("fill_sigma", value)?,
            "fill_iterations" => self.fill_iterations = parse_value("fill_iterations", value)?,
            "fill_method" => {
                self.fill_method = match value.trim() {
                    "grid" => FillMethod::Grid,
                    "domain_transform" => FillMethod::DomainTransform,
                    _ => {
                        return Err(invalid(
                            "fill_method",
                            value,
                            "must be grid or domain_transform",
                        ));
                    }
                }
            }
            "fill_cell" => self.fill_cell = parse_value("fill_cell", value)?,
            "fill_keep" => self.fill_keep = parse_value("fill_keep", value)?,
            "fill_passes" => self.fill_passes = parse_value("fill_passes", value)?,
            "fill_guide_sigma" => self.fill_guide_sigma = parse_value("fill_guide_sigma", value)?,
            "coarse_warps" => self.coarse_warps = parse_value("coarse_warps", value)?,
            "pass_fill_iterations" => {
                self.pass_fill_iterations = parse_value("pass_fill_iterations", value)?
            }
            "pass_median" => self.pass_median = parse_value("pass_median", value)?,
            "min_confidence" => self.min_confidence = parse_value("min_confidence", value)?,
            "median_radius" => self.median_radius = parse_value("median_radius", value)?,
            "temporal_smoothing" => {
                self.temporal_smoothing = parse_value("temporal_smoothing", value)?
            }
            _ => {
                return Err(VisionError::UnknownParameter {
                    algorithm: "liu",
                    key: key.to_string(),
                    known: KNOWN_KEYS,
                });
            }
        }
        Ok(())
    }
}

const fn idx(ox: u8, oy: u8, ot: u8) -> usize {
    match derivative_index(ox, oy, ot) {
        Some(i) => i,
        None => 0,
    }
}
const DX: usize = idx(1, 0, 0);
const DY: usize = idx(0, 1, 0);
const DT: usize = idx(0, 0, 1);
const DXX: usize = idx(2, 0, 0);
const DXY: usize = idx(1, 1, 0);
const DYY: usize = idx(0, 2, 0);
const DXT: usize = idx(1, 0, 1);
const DYT: usize = idx(0, 1, 1);
const DTT: usize = idx(0, 0, 2);
const DXXX: usize = idx(3, 0, 0);
const DXXY: usize = idx(2, 1, 0);
const DXYY: usize = idx(1, 2, 0);
const DYYY: usize = idx(0, 3, 0);
const DXXT: usize = idx(2, 0, 1);
const DXYT: usize = idx(1, 1, 1);
const DYYT: usize = idx(0, 2, 1);

/// The derivatives the fit of `model` needs up to `order` (`D_xyt` only enters the
/// affine model's terms).
fn mask_for(order: u8, model: MotionModel) -> u32 {
    let mut ids = vec![DX, DY, DT];
    if order >= 2 {
        ids.extend([DXX, DXY, DYY, DXT, DYT, DTT]);
    }
    if order >= 3 {
        ids.extend([DXXX, DXXY, DXYY, DYYY, DXXT, DYYT]);
        if model == MotionModel::Affine {
            ids.push(DXYT);
        }
    }
    ids.iter().fold(0, |m, &i| m | (1 << i))
}

/// One motion-constraint equation at a pixel: `a u + b v + mux ux + muy uy + mvx vx +
/// mvy vy + d = 0`, with the model evaluated at the pixel.
type Equation = [f32; 7];

/// The equations at pixel `i` of the derivative images; returns how many were written.
#[inline]
fn equations(
    d: &[Image<f32>],
    i: usize,
    order: u8,
    sigma: f32,
    sigma_t: f32,
    out: &mut [Equation; 4],
) -> usize {
    let g = |k: usize| d[k].as_slice()[i];
    let s2 = sigma * sigma;
    if order == 1 {
        out[0] = [g(DX), g(DY), 0.0, 0.0, 0.0, 0.0, g(DT)];
        return 1;
    }
    let (dxx, dxy, dyy) = (g(DXX), g(DXY), g(DYY));
    out[0] = [g(DX), g(DY), s2 * dxx, s2 * dxy, s2 * dxy, s2 * dyy, g(DT)];
    let (dx, dy) = (g(DX), g(DY));
    let (t3, w) = if order >= 3 {
        (
            [
                g(DXXX),
                g(DXXY),
                g(DXYY),
                g(DYYY),
                g(DXXT),
                g(DXYT),
                g(DYYT),
            ],
            s2,
        )
    } else {
        ([0.0; 7], 0.0)
    };
    let [dxxx, dxxy, dxyy, dyyy, dxxt, dxyt, dyyt] = t3;
    let (sx, st) = (sigma, sigma_t);
    out[1] = [
        sx * dxx,
        sx * dxy,
        sx * (w * dxxx + dx),
        sx * w * dxxy,
        sx * (w * dxxy + dy),
        sx * w * dxyy,
        sx * g(DXT),
    ];
    out[2] = [
        sx * dxy,
        sx * dyy,
        sx * w * dxxy,
        sx * (w * dxyy + dx),
        sx * w * dxyy,
        sx * (w * dyyy + dy),
        sx * g(DYT),
    ];
    out[3] = [
        st * g(DXT),
        st * g(DYT),
        st * w * dxxt,
        st * w * dxyt,
        st * w * dxyt,
        st * w * dyyt,
        st * g(DTT),
    ];
    4
}

/// Solves the symmetric `n x n` system `m x = r` (Gaussian elimination with partial
/// pivoting). `None` when singular.
fn solve<const N: usize>(mut m: [[f64; N]; N], mut r: [f64; N]) -> Option<[f64; N]> {
    for c in 0..N {
        let p = (c..N).max_by(|&a, &b| m[a][c].abs().total_cmp(&m[b][c].abs()))?;
        if m[p][c].abs() < 1e-12 {
            return None;
        }
        m.swap(c, p);
        r.swap(c, p);
        for row in c + 1..N {
            let f = m[row][c] / m[c][c];
            for k in c..N {
                m[row][k] -= f * m[c][k];
            }
            r[row] -= f * r[c];
        }
    }
    let mut x = [0.0; N];
    for c in (0..N).rev() {
        let mut s = r[c];
        for k in c + 1..N {
            s -= m[c][k] * x[k];
        }
        x[c] = s / m[c][c];
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Smallest eigenvalue of the symmetric 2x2 matrix [[a, b], [b, c]].
#[inline]
pub(crate) fn min_eigenvalue_2x2(a: f64, b: f64, c: f64) -> f64 {
    0.5 * (a + c) - (0.25 * (a - c) * (a - c) + b * b).sqrt()
}

/// Smallest eigenvalue of the symmetric 2x2 matrix [[a, b], [b, c]], at least 0.
#[inline(always)]
fn min_eigenvalue_2x2_f32(a: f32, b: f32, c: f32) -> f32 {
    let h = 0.5 * (a - c);
    (0.5 * (a + c) - (h * h + b * b).sqrt()).max(0.0)
}

/// Closed-form solve of the symmetric 3x3 system `m x = r`, `m` given as its upper
/// triangle `[m11, m12, m13, m22, m23, m33]`: the matrix is scaled to unit diagonal (so
/// `f32` keeps its precision whatever the units of the unknowns), then solved by its
/// adjugate. When the third unknown is undetermined the 2x2 translation block is solved
/// alone (third unknown 0), and when that too is singular the result is 0.
#[inline(always)]
fn solve3_scaled(m: [f32; 6], r: [f32; 3]) -> [f32; 3] {
    let [a11, a12, a13, a22, a23, a33] = m;
    let ridge = 1e-7 * (a11 + a22 + a33).abs() + 1e-12;
    let d1 = 1.0 / (a11.max(0.0) + ridge).sqrt();
    let d2 = 1.0 / (a22.max(0.0) + ridge).sqrt();
    let d3 = 1.0 / (a33.max(0.0) + ridge).sqrt();
    let (b11, b22, b33) = (a11 * d1 * d1, a22 * d2 * d2, a33 * d3 * d3);
    let (b12, b13, b23) = (a12 * d1 * d2, a13 * d1 * d3, a23 * d2 * d3);
    let (r1, r2, r3) = (r[0] * d1, r[1] * d2, r[2] * d3);
    let c11 = b22 * b33 - b23 * b23;
    let c12 = b13 * b23 - b12 * b33;
    let c13 = b12 * b23 - b13 * b22;
    let c22 = b11 * b33 - b13 * b13;
    let c23 = b12 * b13 - b11 * b23;
    let c33 = b11 * b22 - b12 * b12;
    let det = b11 * c11 + b12 * c12 + b13 * c13;
    if det > 1e-5 {
        let k = 1.0 / det;
        [
            d1 * k * (c11 * r1 + c12 * r2 + c13 * r3),
            d2 * k * (c12 * r1 + c22 * r2 + c23 * r3),
            d3 * k * (c13 * r1 + c23 * r2 + c33 * r3),
        ]
    } else if c33 > 1e-6 {
        let k = 1.0 / c33;
        [
            d1 * k * (b22 * r1 - b12 * r2),
            d2 * k * (b11 * r2 - b12 * r1),
            0.0,
        ]
    } else {
        [0.0; 3]
    }
}

/// The 10 product images of the fast fit: at every pixel, the sums over its
/// motion-constraint equations (see [`equations`], whose expansion column is `c = e[2] +
/// e[5]`) of `a a, a b, b b, a c, b c, c c, a d, b d, c d, d d`, in that order.
fn products<const ORDER: u8>(
    d: &[Image<f32>],
    n: usize,
    sigma: f32,
    sigma_t: f32,
    prods: &mut [Image<f32>],
) {
    let [paa, pab, pbb, pac, pbc, pcc, pad, pbd, pcd, pdd] = prods else {
        return;
    };
    let (paa, pab, pbb) = (
        &mut paa.as_mut_slice()[..n],
        &mut pab.as_mut_slice()[..n],
        &mut pbb.as_mut_slice()[..n],
    );
    let (pac, pbc, pcc) = (
        &mut pac.as_mut_slice()[..n],
        &mut pbc.as_mut_slice()[..n],
        &mut pcc.as_mut_slice()[..n],
    );
    let (pad, pbd, pcd, pdd) = (
        &mut pad.as_mut_slice()[..n],
        &mut pbd.as_mut_slice()[..n],
        &mut pcd.as_mut_slice()[..n],
        &mut pdd.as_mut_slice()[..n],
    );
    let s = |k: usize| &d[k].as_slice()[..n];
    // Derivatives above the order are not computed: stand-ins that are never read.
    let s2 = |k: usize| if ORDER >= 2 { s(k) } else { s(DX) };
    let s3 = |k: usize| if ORDER >= 3 { s(k) } else { s(DX) };
    let (dx, dy, dt) = (s(DX), s(DY), s(DT));
    let (dxx, dxy, dyy, dxt, dyt, dtt) = (s2(DXX), s2(DXY), s2(DYY), s2(DXT), s2(DYT), s2(DTT));
    let (dxxx, dxxy, dxyy, dyyy) = (s3(DXXX), s3(DXXY), s3(DXYY), s3(DYYY));
    let (dxxt, dyyt) = (s3(DXXT), s3(DYYT));
    let s2c = sigma * sigma;
    let (sx, st) = (sigma, sigma_t);
    // Block by block (in L1), one equation at a time: its (a, b, c, d) terms into four
    // short buffers, then the ten products accumulated, each loop a plain vectorizable
    // pass over contiguous floats.
    const B: usize = 256;
    let mut t = [[0.0f32; B]; 4];
    let mut start = 0;
    while start < n {
        let m = B.min(n - start);
        let r = start..start + m;
        let equations = if ORDER == 1 { 1 } else { 4 };
        for e in 0..equations {
            let [ta, tb, tc, td] = &mut t;
            let (ta, tb, tc, td) = (&mut ta[..m], &mut tb[..m], &mut tc[..m], &mut td[..m]);
            fn z<'a>(k: &'a [f32], r: &std::ops::Range<usize>) -> &'a [f32] {
                &k[r.clone()]
            }
            match e {
                0 => {
                    ta.copy_from_slice(z(dx, &r));
                    tb.copy_from_slice(z(dy, &r));
                    td.copy_from_slice(z(dt, &r));
                    if ORDER == 1 {
                        tc.fill(0.0);
                    } else {
                        for ((c, &p), &q) in tc.iter_mut().zip(z(dxx, &r)).zip(z(dyy, &r)) {
                            *c = s2c * (p + q);
                        }
                    }
                }
                1 | 2 => {
                    // alpha = x: (D_xx, D_xy, D_x + s2 (D_xxx + D_xyy), D_xt); alpha = y:
                    // (D_xy, D_yy, D_y + s2 (D_xxy + D_yyy), D_yt); both times sigma.
                    let (pa, pb, p1, p2, first, pd) = if e == 1 {
                        (
                            z(dxx, &r),
                            z(dxy, &r),
                            z(dxxx, &r),
                            z(dxyy, &r),
                            z(dx, &r),
                            z(dxt, &r),
                        )
                    } else {
                        (
                            z(dxy, &r),
                            z(dyy, &r),
                            z(dxxy, &r),
                            z(dyyy, &r),
                            z(dy, &r),
                            z(dyt, &r),
                        )
                    };
                    let third = if ORDER >= 3 { s2c } else { 0.0 };
                    for j in 0..m {
                        ta[j] = sx * pa[j];
                        tb[j] = sx * pb[j];
                        tc[j] = sx * (third * (p1[j] + p2[j]) + first[j]);
                        td[j] = sx * pd[j];
                    }
                }
                _ => {
                    let (pa, pb, p1, p2, pd) =
                        (z(dxt, &r), z(dyt, &r), z(dxxt, &r), z(dyyt, &r), z(dtt, &r));
                    let third = if ORDER >= 3 { s2c } else { 0.0 };
                    for j in 0..m {
                        ta[j] = st * pa[j];
                        tb[j] = st * pb[j];
                        tc[j] = st * third * (p1[j] + p2[j]);
                        td[j] = st * pd[j];
                    }
                }
            }
            let outs = [
                &mut paa[r.clone()],
                &mut pab[r.clone()],
                &mut pbb[r.clone()],
                &mut pac[r.clone()],
                &mut pbc[r.clone()],
                &mut pcc[r.clone()],
                &mut pad[r.clone()],
                &mut pbd[r.clone()],
                &mut pcd[r.clone()],
                &mut pdd[r.clone()],
            ];
            let pairs: [(&[f32], &[f32]); 10] = [
                (ta, ta),
                (ta, tb),
                (tb, tb),
                (ta, tc),
                (tb, tc),
                (tc, tc),
                (ta, td),
                (tb, td),
                (tc, td),
                (td, td),
            ];
            for (o, (p, q)) in outs.into_iter().zip(pairs) {
                if e == 0 {
                    for ((o, &p), &q) in o.iter_mut().zip(p).zip(q) {
                        *o = p * q;
                    }
                } else {
                    for ((o, &p), &q) in o.iter_mut().zip(p).zip(q) {
                        *o += p * q;
                    }
                }
            }
        }
        start += m;
    }
}

/// Largest per-pass flow increment, pixels (a gradient fit cannot see further).
const MAX_INCREMENT: f64 = 3.0;
const MAX_INCREMENT_F32: f32 = MAX_INCREMENT as f32;
/// Smallest image side processed at the coarsest pyramid level.
const MIN_LEVEL_SIDE: usize = 12;

/// Liu et al.'s flow with its parameters and reusable buffers.
#[derive(Clone, Debug)]
pub struct Liu {
    params: LiuParams,
    bank: HermiteBank,
    mask: u32,
    wk: [Vec<f32>; 3],
    pyr: Vec<Vec<Image<f32>>>,
    warped: Vec<Image<f32>>,
    deriv: Vec<Image<f32>>,
    prods: Vec<Image<f32>>,
    hbuf: [Image<f32>; 3],
    mom: Vec<Image<f32>>,
    eqs: Vec<[Equation; 4]>,
    u: Image<f32>,
    v: Image<f32>,
    u2: Image<f32>,
    v2: Image<f32>,
    conf: Image<f32>,
    expansion: Image<f32>,
    prev: Flow,
    has_prev: bool,
    fill: GridFill,
    dt: DtFill,
    scratch: Vec<f32>,
    warp_buf: WarpRow,
    times: StageTimes,
}

/// Wall time spent in each stage of [`Liu::compute_into`] since [`Liu::new`] or
/// [`Liu::reset_stage_times`], seconds (for profiling; a few clock reads per pass).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Copying the window and building the pyramid.
    pub pyramid: f64,
    /// Warping the frames by the current flow.
    pub warp: f64,
    /// The Hermite filter bank.
    pub hermite: f64,
    /// The fit: equation products, window moments and the per-pixel solve.
    pub fit: f64,
    /// Of `fit`: the per-pixel equation products.
    pub products: f64,
    /// Of `fit`: the window moments.
    pub moments: f64,
    /// The fill-in (and its per-level preparation).
    pub fill: f64,
    /// The per-pass and final medians, upsampling and output.
    pub other: f64,
}

/// Adds the time since `*t0` to `acc` and restarts `*t0`.
#[inline]
fn lap(acc: &mut f64, t0: &mut std::time::Instant) {
    let now = std::time::Instant::now();
    *acc += (now - *t0).as_secs_f64();
    *t0 = now;
}

/// Window passes of one product image: (horizontal kernel, vertical kernel, moment image).
type Steps = &'static [(usize, usize, usize)];

// Product images (per-pixel sums over the equations).
const PAA: usize = 0;
const PAB: usize = 1;
const PBB: usize = 2;
const PAC: usize = 3;
const PBC: usize = 4;
const PCC: usize = 5;
const PAD: usize = 6;
const PBD: usize = 7;
const PCD: usize = 8;
const PDD: usize = 9;
// Moment images: W[p] for p in 0..10, then these.
const WX_AA: usize = 10;
const WX_AB: usize = 11;
const WX_AC: usize = 12;
const WX_AD: usize = 13;
const WY_AB: usize = 14;
const WY_BB: usize = 15;
const WY_BC: usize = 16;
const WY_BD: usize = 17;
const WXX_AA: usize = 18;
const WXY_AB: usize = 19;
const WYY_BB: usize = 20;

impl Liu {
    /// A flow estimator with validated parameters.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] as [`LiuParams::validate`].
    pub fn new(params: LiuParams) -> Result<Self> {
        params.validate()?;
        let bank = HermiteBank::new(params.support, params.sigma, params.frames, params.sigma_t)?;
        let r = params.window_radius as isize;
        let mut w: Vec<f32> = (-r..=r)
            .map(|d| (-(d * d) as f32 / (2.0 * params.window_sigma * params.window_sigma)).exp())
            .collect();
        let sum: f32 = w.iter().sum();
        w.iter_mut().for_each(|x| *x /= sum);
        let w1: Vec<f32> = w
            .iter()
            .enumerate()
            .map(|(i, &x)| x * (i as isize - r) as f32)
            .collect();
        let w2: Vec<f32> = w
            .iter()
            .enumerate()
            .map(|(i, &x)| x * ((i as isize - r) * (i as isize - r)) as f32)
            .collect();
        let img = || Image::new(0, 0);
        Ok(Self {
            mask: mask_for(params.order, params.model),
            bank,
            wk: [w, w1, w2],
            pyr: Vec::new(),
            warped: (0..params.frames).map(|_| img()).collect(),
            deriv: (0..FILTER_COUNT).map(|_| img()).collect(),
            prods: (0..10).map(|_| img()).collect(),
            hbuf: [img(), img(), img()],
            mom: (0..21).map(|_| img()).collect(),
            eqs: Vec::new(),
            u: img(),
            v: img(),
            u2: img(),
            v2: img(),
            conf: img(),
            expansion: img(),
            prev: Flow::new(0, 0),
            has_prev: false,
            fill: GridFill::new(
                params.fill_scale,
                params.fill_sigma,
                params.fill_iterations,
                params.fill_cell,
                params.fill_keep,
            ),
            dt: DtFill::new(
                params.fill_scale,
                params.fill_sigma,
                params.fill_iterations,
                params.fill_passes,
                params.fill_guide_sigma,
            ),
            scratch: Vec::new(),
            warp_buf: WarpRow::default(),
            times: StageTimes::default(),
            params,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &LiuParams {
        &self.params
    }

    /// Number of frames one estimate needs.
    pub fn frames_needed(&self) -> usize {
        self.params.frames
    }

    /// The confidence (0..1) of the last estimate's pixels, at the processing resolution
    /// (the input's, divided by `2^subsample`).
    pub fn confidence(&self) -> &Image<f32> {
        &self.conf
    }

    /// The expansion term (`s`, or half the affine divergence) of the last fit at the
    /// processing resolution, per frame. With warping it is the residual expansion of the
    /// last pass on top of the warp.
    pub fn expansion(&self) -> &Image<f32> {
        &self.expansion
    }

    /// The time spent per stage since [`Liu::new`] or [`Liu::reset_stage_times`].
    pub fn stage_times(&self) -> StageTimes {
        self.times
    }

    /// Zeroes the per-stage times.
    pub fn reset_stage_times(&mut self) {
        self.times = StageTimes::default();
    }

    /// Forgets the previous output (for the output stream's temporal smoothing).
    pub fn reset(&mut self) {
        self.has_prev = false;
    }

    /// Estimates the flow of frame `reference` of `frames` into `out` (resized to the
    /// frames' size). The temporal window is the `frames` parameter's frames centred on
    /// `reference`, shifted inwards at the ends of the sequence; the flow is that of the
    /// window's centre frame, in pixels per frame. Allocates only on the first call and
    /// when the size grows.
    ///
    /// # Errors
    /// [`VisionError::TooFewFrames`] when fewer frames than the window are given,
    /// [`VisionError::SizeMismatch`] when frames differ in size,
    /// [`VisionError::InvalidParameter`] for a `reference` outside the frames or empty
    /// images.
    pub fn compute_into(
        &mut self,
        frames: &[ImageView<'_, f32>],
        reference: usize,
        out: &mut Flow,
    ) -> Result<()> {
        let t = self.params.frames;
        if frames.len() < t {
            return Err(VisionError::TooFewFrames {
                what: "Liu flow",
                needed: t,
                got: frames.len(),
            });
        }
        if reference >= frames.len() {
            return Err(invalid("reference", reference, "is not one of the frames"));
        }
        let size = frames[0].size();
        for (i, f) in frames.iter().enumerate() {
            if f.size() != size {
                check_size(&format!("frame {i}"), size, f.size())?;
            }
        }
        let (w, h) = size;
        if w == 0 || h == 0 {
            return Err(invalid(
                "frame size",
                format!("{w}x{h}"),
                "images must not be empty",
            ));
        }
        let mut t0 = std::time::Instant::now();
        let start = reference.saturating_sub(t / 2).min(frames.len() - t);
        let window = &frames[start..start + t];

        // Pyramid: level 0 is the input; `subsample` levels are skipped at the fine end.
        let mut n_levels = self.params.subsample + self.params.levels;
        {
            let (mut lw, mut lh) = (w, h);
            let mut possible = 1;
            while possible < n_levels {
                let (nw, nh) = half_size(lw, lh);
                if nw.min(nh) < MIN_LEVEL_SIDE {
                    break;
                }
                (lw, lh) = (nw, nh);
                possible += 1;
            }
            n_levels = n_levels.min(possible);
        }
        let finest = self.params.subsample.min(n_levels - 1);
        while self.pyr.len() < n_levels {
            self.pyr.push((0..t).map(|_| Image::new(0, 0)).collect());
        }
        for (k, f) in window.iter().enumerate() {
            let dst = &mut self.pyr[0][k];
            dst.resize(w, h);
            for y in 0..h {
                dst.row_mut(y).copy_from_slice(f.row(y));
            }
        }
        for l in 1..n_levels {
            let (pw, ph) = self.pyr[l - 1][0].size();
            let (nw, nh) = half_size(pw, ph);
            let (lower, upper) = self.pyr.split_at_mut(l);
            for k in 0..t {
                upper[0][k].resize(nw, nh);
                downsample2_into(&lower[l - 1][k].view(), &mut upper[0][k].view_mut())?;
            }
        }

        lap(&mut self.times.pyramid, &mut t0);
        // Coarse to fine.
        let coarsest = n_levels - 1;
        for l in (finest..=coarsest).rev() {
            let (lw, lh) = self.pyr[l][0].size();
            if l == coarsest {
                self.u.resize(lw, lh);
                self.v.resize(lw, lh);
                self.u.fill(0.0);
                self.v.fill(0.0);
            } else {
                upsample_flow(&self.u, &mut self.u2, lw, lh);
                upsample_flow(&self.v, &mut self.v2, lw, lh);
                std::mem::swap(&mut self.u, &mut self.u2);
                std::mem::swap(&mut self.v, &mut self.v2);
            }
            lap(&mut self.times.other, &mut t0);
            if self.params.fill_scale > 0.0 {
                match self.params.fill_method {
                    FillMethod::Grid => self.fill.prepare(&self.pyr[l][t / 2]),
                    FillMethod::DomainTransform => self.dt.prepare(&self.pyr[l][t / 2]),
                }
            }
            lap(&mut self.times.fill, &mut t0);
            let warps = if l > finest && self.params.coarse_warps > 0 {
                self.params.coarse_warps
            } else {
                self.params.warps
            };
            for pass in 0..warps {
                let zero = l == coarsest && pass == 0;
                let rounds = if pass + 1 < warps && self.params.pass_fill_iterations > 0 {
                    self.params.pass_fill_iterations
                } else {
                    self.params.fill_iterations
                };
                self.level_pass(l, zero, rounds)?;
            }
            t0 = std::time::Instant::now();
        }

        // Back to the input resolution.
        let (pw, ph) = self.u.size();
        if (pw, ph) != (w, h) {
            let mut l = finest;
            while l > 0 {
                let (nw, nh) = self.pyr[l - 1][0].size();
                upsample_flow(&self.u, &mut self.u2, nw, nh);
                upsample_flow(&self.v, &mut self.v2, nw, nh);
                std::mem::swap(&mut self.u, &mut self.u2);
                std::mem::swap(&mut self.v, &mut self.v2);
                l -= 1;
            }
        }
        if self.params.median_radius == 1 {
            median3_into(&self.u, &mut self.u2, &mut self.scratch);
            median3_into(&self.v, &mut self.v2, &mut self.scratch);
            std::mem::swap(&mut self.u, &mut self.u2);
            std::mem::swap(&mut self.v, &mut self.v2);
        } else if self.params.median_radius > 1 {
            median_into(&self.u, &mut self.u2, self.params.median_radius);
            median_into(&self.v, &mut self.v2, self.params.median_radius);
            std::mem::swap(&mut self.u, &mut self.u2);
            std::mem::swap(&mut self.v, &mut self.v2);
        }
        out.resize(w, h);
        let beta = self.params.temporal_smoothing;
        let smooth = beta > 0.0 && self.has_prev && self.prev.size() == (w, h);
        let shift = finest;
        let (cw, ch) = self.conf.size();
        for y in 0..h {
            for x in 0..w {
                let mut u = self.u.get(x, y);
                let mut v = self.v.get(x, y);
                if smooth {
                    u = (1.0 - beta) * u + beta * self.prev.u.get(x, y);
                    v = (1.0 - beta) * v + beta * self.prev.v.get(x, y);
                }
                let c = self
                    .conf
                    .get((x >> shift).min(cw - 1), (y >> shift).min(ch - 1));
                if self.params.min_confidence > 0.0 && c < self.params.min_confidence {
                    out.set_invalid(x, y);
                    out.u.set(x, y, u);
                    out.v.set(x, y, v);
                } else {
                    out.set(x, y, u, v);
                }
            }
        }
        if beta > 0.0 {
            self.prev.resize(w, h);
            self.prev.u.as_mut_slice().copy_from_slice(out.u.as_slice());
            self.prev.v.as_mut_slice().copy_from_slice(out.v.as_slice());
            self.has_prev = true;
        }
        lap(&mut self.times.other, &mut t0);
        Ok(())
    }

    /// One warp-derivatives-fit-update pass at pyramid level `l`, with `fill_rounds`
    /// rounds of the fill-in.
    fn level_pass(&mut self, l: usize, zero_flow: bool, fill_rounds: usize) -> Result<()> {
        let t = self.params.frames;
        let c = (t / 2) as f32;
        let (w, h) = self.pyr[l][0].size();
        let mut t0 = std::time::Instant::now();
        if zero_flow {
            self.bank
                .apply_images_into(&self.pyr[l], self.mask, &mut self.deriv)?;
        } else {
            for k in 0..t {
                let dst = &mut self.warped[k];
                let src = &self.pyr[l][k];
                dst.resize(w, h);
                if k == t / 2 {
                    dst.as_mut_slice().copy_from_slice(src.as_slice());
                } else {
                    warp_into(src, &self.u, &self.v, k as f32 - c, dst, &mut self.warp_buf);
                }
            }
            lap(&mut self.times.warp, &mut t0);
            self.bank
                .apply_images_into(&self.warped, self.mask, &mut self.deriv)?;
        }
        lap(&mut self.times.hermite, &mut t0);
        self.conf.resize(w, h);
        self.expansion.resize(w, h);
        self.u2.resize(w, h);
        self.v2.resize(w, h);
        match self.params.model {
            MotionModel::TranslationExpansion => self.fit_fast(w, h),
            MotionModel::Affine => self.fit_direct(w, h, true),
        }
        // u2, v2 hold the increments: add, then blend with the median by confidence.
        for i in 0..w * h {
            let su = self.u.as_slice()[i] + self.u2.as_slice()[i];
            let sv = self.v.as_slice()[i] + self.v2.as_slice()[i];
            self.u.as_mut_slice()[i] = su;
            self.v.as_mut_slice()[i] = sv;
        }
        lap(&mut self.times.fit, &mut t0);
        if self.params.fill_scale <= 0.0 {
            median3_into(&self.u, &mut self.u2, &mut self.scratch);
            median3_into(&self.v, &mut self.v2, &mut self.scratch);
            let conf = self.conf.as_slice();
            for i in 0..w * h {
                let k = conf[i];
                let u = &mut self.u.as_mut_slice()[i];
                *u = k * *u + (1.0 - k) * self.u2.as_slice()[i];
                let v = &mut self.v.as_mut_slice()[i];
                *v = k * *v + (1.0 - k) * self.v2.as_slice()[i];
            }
        } else {
            match self.params.fill_method {
                FillMethod::Grid => {
                    self.fill.rounds = fill_rounds;
                    self.fill.apply(&mut self.u, &mut self.v, &self.conf)
                }
                FillMethod::DomainTransform => {
                    self.dt.set_rounds(fill_rounds);
                    self.dt.apply(&mut self.u, &mut self.v, &self.conf)
                }
            }
        }
        lap(&mut self.times.fill, &mut t0);
        if self.params.pass_median {
            median3_into(&self.u, &mut self.u2, &mut self.scratch);
            median3_into(&self.v, &mut self.v2, &mut self.scratch);
            std::mem::swap(&mut self.u, &mut self.u2);
            std::mem::swap(&mut self.v, &mut self.v2);
        }
        lap(&mut self.times.other, &mut t0);
        Ok(())
    }

    /// Translation-plus-expansion fit with separable window moments; increments into
    /// `u2`, `v2`.
    fn fit_fast(&mut self, w: usize, h: usize) {
        let n = w * h;
        let mut t0 = std::time::Instant::now();
        for p in &mut self.prods {
            p.resize(w, h);
        }
        let (sigma, sigma_t) = (self.params.sigma, self.params.sigma_t);
        match self.params.order {
            1 => products::<1>(&self.deriv, n, sigma, sigma_t, &mut self.prods),
            2 => products::<2>(&self.deriv, n, sigma, sigma_t, &mut self.prods),
            _ => products::<3>(&self.deriv, n, sigma, sigma_t, &mut self.prods),
        }
        lap(&mut self.times.products, &mut t0);
        for m in &mut self.mom {
            m.resize(w, h);
        }
        for hb in &mut self.hbuf {
            hb.resize(w, h);
        }
        // (product, horizontal kernels needed, [(h kernel, v kernel, destination)]).
        const PLAN: [(usize, Steps); 10] = [
            (PAA, &[(0, 0, PAA), (1, 0, WX_AA), (2, 0, WXX_AA)]),
            (
                PAB,
                &[(0, 0, PAB), (1, 0, WX_AB), (0, 1, WY_AB), (1, 1, WXY_AB)],
            ),
            (PBB, &[(0, 0, PBB), (0, 1, WY_BB), (0, 2, WYY_BB)]),
            (PAC, &[(0, 0, PAC), (1, 0, WX_AC)]),
            (PBC, &[(0, 0, PBC), (0, 1, WY_BC)]),
            (PCC, &[(0, 0, PCC)]),
            (PAD, &[(0, 0, PAD), (1, 0, WX_AD)]),
            (PBD, &[(0, 0, PBD), (0, 1, WY_BD)]),
            (PCD, &[(0, 0, PCD)]),
            (PDD, &[(0, 0, PDD)]),
        ];
        for (p, steps) in PLAN {
            let mut done = [false; 3];
            for &(hk, vk, dst) in steps {
                if !done[hk] {
                    conv_h(
                        self.prods[p].as_slice(),
                        self.hbuf[hk].as_mut_slice(),
                        w,
                        h,
                        &self.wk[hk],
                    );
                    done[hk] = true;
                }
                conv_v(
                    self.hbuf[hk].as_slice(),
                    self.mom[dst].as_mut_slice(),
                    w,
                    h,
                    &self.wk[vk],
                );
            }
        }
        lap(&mut self.times.moments, &mut t0);
        let tau = self.params.confidence_scale;
        let inv_rho2 = 1.0 / (self.params.residual_scale * self.params.residual_scale);
        let g = |k: usize| &self.mom[k].as_slice()[..n];
        let (paa, pab, pbb, pac, pbc, pcc, pad, pbd, pcd, pdd) = (
            g(PAA),
            g(PAB),
            g(PBB),
            g(PAC),
            g(PBC),
            g(PCC),
            g(PAD),
            g(PBD),
            g(PCD),
            g(PDD),
        );
        let (wx_aa, wx_ab, wx_ac, wx_ad, wy_ab, wy_bb, wy_bc, wy_bd) = (
            g(WX_AA),
            g(WX_AB),
            g(WX_AC),
            g(WX_AD),
            g(WY_AB),
            g(WY_BB),
            g(WY_BC),
            g(WY_BD),
        );
        let (wxx_aa, wxy_ab, wyy_bb) = (g(WXX_AA), g(WXY_AB), g(WYY_BB));
        let conf = &mut self.conf.as_mut_slice()[..n];
        let u2 = &mut self.u2.as_mut_slice()[..n];
        let v2 = &mut self.v2.as_mut_slice()[..n];
        let ex = &mut self.expansion.as_mut_slice()[..n];
        for i in 0..n {
            let n11 = paa[i];
            let n12 = pab[i];
            let n22 = pbb[i];
            let n13 = wx_aa[i] + wy_ab[i] + pac[i];
            let n23 = wx_ab[i] + wy_bb[i] + pbc[i];
            let n33 =
                wxx_aa[i] + 2.0 * wxy_ab[i] + wyy_bb[i] + 2.0 * (wx_ac[i] + wy_bc[i]) + pcc[i];
            let r = [-pad[i], -pbd[i], -(wx_ad[i] + wy_bd[i] + pcd[i])];
            let x = solve3_scaled([n11, n12, n13, n22, n23, n33], r);
            let (du, dv, s) = (x[0], x[1], x[2]);
            let lmin = min_eigenvalue_2x2_f32(n11, n12, n22);
            // Residual of the fit, as a velocity variance: how well the model explains
            // the derivatives (large across motion boundaries).
            let resid = (pdd[i] - (du * r[0] + dv * r[1] + s * r[2])).max(0.0);
            let rel = resid / (n11 + n22 + 1e-9);
            let fit = 1.0 / (1.0 + rel * inv_rho2);
            conf[i] = fit * lmin / (lmin + tau);
            u2[i] = du.clamp(-MAX_INCREMENT_F32, MAX_INCREMENT_F32);
            v2[i] = dv.clamp(-MAX_INCREMENT_F32, MAX_INCREMENT_F32);
            ex[i] = s;
        }
    }

    /// The direct fit: every equation of every window pixel accumulated into the normal
    /// equations (the reference the fast path is tested against, and the affine model).
    fn fit_direct(&mut self, w: usize, h: usize, affine: bool) {
        let n = w * h;
        let (order, sigma, sigma_t) = (self.params.order, self.params.sigma, self.params.sigma_t);
        self.eqs.resize(n, [[0.0; 7]; 4]);
        let mut count = 1;
        for i in 0..n {
            let mut eq = [[0.0f32; 7]; 4];
            count = equations(&self.deriv, i, order, sigma, sigma_t, &mut eq);
            self.eqs[i] = eq;
        }
        let r = self.params.window_radius as isize;
        let wk = &self.wk[0];
        let rho2 = f64::from(self.params.residual_scale).powi(2);
        let tau = f64::from(self.params.confidence_scale);
        for y in 0..h {
            for x in 0..w {
                let mut m = [[0.0f64; 6]; 6];
                let mut rhs = [0.0f64; 6];
                let mut dd = 0.0f64;
                for dy in -r..=r {
                    let qy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
                    for dx in -r..=r {
                        let qx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
                        let wt = f64::from(wk[(dx + r) as usize] * wk[(dy + r) as usize]);
                        let (fx, fy) = (dx as f64, dy as f64);
                        for e in &self.eqs[qy * w + qx][..count] {
                            let e: [f64; 7] = e.map(f64::from);
                            let row: [f64; 6] = if affine {
                                [
                                    e[0],
                                    e[1],
                                    e[0] * fx + e[2],
                                    e[0] * fy + e[3],
                                    e[1] * fx + e[4],
                                    e[1] * fy + e[5],
                                ]
                            } else {
                                [
                                    e[0],
                                    e[1],
                                    e[0] * fx + e[1] * fy + e[2] + e[5],
                                    0.0,
                                    0.0,
                                    0.0,
                                ]
                            };
                            for a in 0..6 {
                                for b in 0..6 {
                                    m[a][b] += wt * row[a] * row[b];
                                }
                                rhs[a] -= wt * row[a] * e[6];
                            }
                            dd += wt * e[6] * e[6];
                        }
                    }
                }
                let trace: f64 = (0..6).map(|k| m[k][k]).sum();
                let ridge = 1e-9 * trace + 1e-12;
                for (k, row) in m.iter_mut().enumerate() {
                    row[k] += ridge;
                }
                let mut explained = 0.0;
                let (du, dv, s) = if affine {
                    match solve(m, rhs) {
                        Some(x) => {
                            explained = (0..6).map(|k| x[k] * rhs[k]).sum::<f64>();
                            (x[0], x[1], 0.5 * (x[2] + x[5]))
                        }
                        None => (0.0, 0.0, 0.0),
                    }
                } else {
                    let m3 = [
                        [m[0][0], m[0][1], m[0][2]],
                        [m[1][0], m[1][1], m[1][2]],
                        [m[2][0], m[2][1], m[2][2]],
                    ];
                    match solve(m3, [rhs[0], rhs[1], rhs[2]]) {
                        Some(x) => {
                            explained = x[0] * rhs[0] + x[1] * rhs[1] + x[2] * rhs[2];
                            (x[0], x[1], x[2])
                        }
                        None => (0.0, 0.0, 0.0),
                    }
                };
                let i = y * w + x;
                let lmin = min_eigenvalue_2x2(m[0][0], m[0][1], m[1][1]).max(0.0);
                let rel = (dd - explained).max(0.0) / (m[0][0] + m[1][1] + 1e-9);
                let fit = 1.0 / (1.0 + rel / rho2);
                self.conf.as_mut_slice()[i] = (fit * lmin / (lmin + tau)) as f32;
                self.u2.as_mut_slice()[i] = du.clamp(-MAX_INCREMENT, MAX_INCREMENT) as f32;
                self.v2.as_mut_slice()[i] = dv.clamp(-MAX_INCREMENT, MAX_INCREMENT) as f32;
                self.expansion.as_mut_slice()[i] = s as f32;
            }
        }
    }
}

/// One row's bilinear sample positions: the top-left source index and the fractions.
#[derive(Clone, Debug, Default)]
struct WarpRow {
    index: Vec<u32>,
    fx: Vec<f32>,
    fy: Vec<f32>,
}

/// [`warp_reference`] in two passes per row: the sample positions of the whole row
/// first (plain float arithmetic over contiguous arrays, which the compiler vectorizes),
/// then the four-sample gathers and the blend. The same operations on the same values:
/// bit-identical to the reference.
fn warp_into(
    src: &Image<f32>,
    u: &Image<f32>,
    v: &Image<f32>,
    dt: f32,
    dst: &mut Image<f32>,
    buf: &mut WarpRow,
) {
    let (w, h) = src.size();
    if w == 0 || h == 0 || w * h > u32::MAX as usize {
        return warp_reference(src, u, v, dt, dst);
    }
    let s = src.as_slice();
    let (xmax, ymax) = ((w - 1) as f32, (h - 1) as f32);
    let (x1max, y1max) = (w.saturating_sub(2) as i32, h.saturating_sub(2) as i32);
    // The right and lower neighbours' offsets (0 on a one-pixel side, as the
    // reference's clamps give).
    let (dx, dy) = (usize::from(w > 1), if h > 1 { w } else { 0 });
    buf.index.resize(w, 0);
    buf.fx.resize(w, 0.0);
    buf.fy.resize(w, 0.0);
    let (index, fxs, fys) = (&mut buf.index[..w], &mut buf.fx[..w], &mut buf.fy[..w]);
    let wi = w as i32;
    for y in 0..h {
        let (ur, vr) = (&u.row(y)[..w], &v.row(y)[..w]);
        let yf = y as f32;
        for x in 0..w {
            let px = (x as f32 + dt * ur[x]).clamp(0.0, xmax);
            let py = (yf + dt * vr[x]).clamp(0.0, ymax);
            let x0 = (px as i32).min(x1max);
            let y0 = (py as i32).min(y1max);
            fxs[x] = px - x0 as f32;
            fys[x] = py - y0 as f32;
            index[x] = (y0 * wi + x0) as u32;
        }
        let out = &mut dst.row_mut(y)[..w];
        for (((o, &i), &fx), &fy) in out.iter_mut().zip(&*index).zip(&*fxs).zip(&*fys) {
            let i = i as usize;
            let (p00, p01) = (s[i], s[i + dx]);
            let (p10, p11) = (s[i + dy], s[i + dy + dx]);
            let top = p00 + fx * (p01 - p00);
            let bottom = p10 + fx * (p11 - p10);
            *o = top + fy * (bottom - top);
        }
    }
}

/// `dst` = `src` warped by `dt` times the flow (`dst(x) = src(x + dt (u, v)(x))`),
/// bilinear with replicated borders (as [`sample_bilinear`]), row by row: the reference
/// of [`warp_into`].
fn warp_reference(src: &Image<f32>, u: &Image<f32>, v: &Image<f32>, dt: f32, dst: &mut Image<f32>) {
    let (w, h) = src.size();
    let s = src.as_slice();
    let (xmax, ymax) = ((w - 1) as f32, (h - 1) as f32);
    let (x1max, y1max) = (w.saturating_sub(2), h.saturating_sub(2));
    for y in 0..h {
        let (ur, vr) = (&u.row(y)[..w], &v.row(y)[..w]);
        let out = &mut dst.row_mut(y)[..w];
        for x in 0..w {
            let px = (x as f32 + dt * ur[x]).clamp(0.0, xmax);
            let py = (y as f32 + dt * vr[x]).clamp(0.0, ymax);
            let x0 = (px as usize).min(x1max);
            let y0 = (py as usize).min(y1max);
            let (fx, fy) = (px - x0 as f32, py - y0 as f32);
            let x1 = (x0 + 1).min(w - 1);
            let i0 = y0 * w;
            let i1 = (y0 + 1).min(h - 1) * w;
            let top = s[i0 + x0] + fx * (s[i0 + x1] - s[i0 + x0]);
            let bottom = s[i1 + x0] + fx * (s[i1 + x1] - s[i1 + x0]);
            out[x] = top + fy * (bottom - top);
        }
    }
}

/// Median of three.
#[inline(always)]
fn med3(a: f32, b: f32, c: f32) -> f32 {
    a.min(b).max(a.max(b).min(c))
}

/// The 3x3 median of `src` (replicated borders) into `dst`: the same result as
/// [`median_into`] with radius 1, by the column-sort network (sort each column of three,
/// then the median is the median of the largest low, the median middle and the smallest
/// high), branch-free over contiguous rows. `scratch` is resized as needed.
pub(crate) fn median3_into(src: &Image<f32>, dst: &mut Image<f32>, scratch: &mut Vec<f32>) {
    let (w, h) = src.size();
    dst.resize(w, h);
    if w == 0 || h == 0 {
        return;
    }
    let wp = w + 2;
    scratch.resize(3 * wp, 0.0);
    let (lo, rest) = scratch.split_at_mut(wp);
    let (mi, hi) = rest.split_at_mut(wp);
    let s = src.as_slice();
    let out = dst.as_mut_slice();
    for y in 0..h {
        let a = &s[y.saturating_sub(1) * w..][..w];
        let b = &s[y * w..][..w];
        let c = &s[(y + 1).min(h - 1) * w..][..w];
        for ((((l, m), hh), (&p, &q)), &r) in lo[1..=w]
            .iter_mut()
            .zip(&mut mi[1..=w])
            .zip(&mut hi[1..=w])
            .zip(a.iter().zip(b))
            .zip(c)
        {
            let (p, q) = (p.min(q), p.max(q));
            let (q, r) = (q.min(r), q.max(r));
            *l = p.min(q);
            *m = p.max(q);
            *hh = r;
        }
        for col in [&mut *lo, &mut *mi, &mut *hi] {
            col[0] = col[1];
            col[w + 1] = col[w];
        }
        let o = &mut out[y * w..][..w];
        for (x, o) in o.iter_mut().enumerate() {
            let l = lo[x].max(lo[x + 1]).max(lo[x + 2]);
            let hh = hi[x].min(hi[x + 1]).min(hi[x + 2]);
            let m = med3(mi[x], mi[x + 1], mi[x + 2]);
            *o = med3(l, m, hh);
        }
    }
}

/// Confidence-weighted, edge-aware fill-in by a normalized convolution on a bilateral
/// grid (Chen, Paris and Durand 2007): the flow times its confidence, and the confidence,
/// are splatted into a coarse 3-D grid over (x, y, intensity), blurred there with a
/// separable binomial kernel and read back by trilinear interpolation. Each pixel then
/// keeps `c` of its own flow and takes `1 - c` from the confidence-weighted average of
/// the pixels near it in space and in intensity (so flow is not carried across
/// intensity edges, where motion boundaries usually are). The cost per pixel is fixed,
/// whatever the spatial scale; the grid is small (a cell per `scale` pixels and per
/// `range` grey levels).
#[derive(Clone, Debug)]
struct GridFill {
    scale: f32,
    range: f32,
    rounds: usize,
    /// The cell as a multiple of (`scale` pixels, `range` grey levels).
    cell: f32,
    /// Side weight `a` of the `[a, 1 - 2a, a]` blur along each axis (0: none).
    blur: f32,
    layout: GridLayout,
    /// Planar grids: confidence-weighted u, v and the confidence; blur scratch.
    /// Interleaved (u, v) per cell: a trilinear corner pair is four contiguous floats.
    uv: Vec<[f32; 2]>,
    uv_tmp: Vec<[f32; 2]>,
    /// The next round's splat, made while the current round is sliced.
    uv_next: Vec<[f32; 2]>,
    c: Vec<f32>,
    c_tmp: Vec<f32>,
    /// Per pixel: `(1 - c') / (sliced confidence)`, the same in every round.
    inv: Vec<f32>,
    /// Exponent of the confidence a pixel keeps of its own flow per round.
    keep: f32,
    /// Per pixel: `c' = c^keep`.
    kept: Vec<f32>,
}

/// Most intensity cells of the grid (the range scale grows for images of wider range).
const MAX_GRID_Z: usize = 256;

impl GridFill {
    /// A fill of spatial scale `scale` (pixels) and range scale `range` (grey levels) on
    /// a grid of cells `cell` (>= 1) times those; each pixel keeps `c^keep` of its flow.
    fn new(scale: f32, range: f32, rounds: usize, cell: f32, keep: f32) -> Self {
        Self {
            scale: scale.max(1.0),
            range,
            rounds,
            cell: cell.max(1.0),
            blur: grid_blur_weight(cell),
            layout: GridLayout::default(),
            uv: Vec::new(),
            uv_tmp: Vec::new(),
            uv_next: Vec::new(),
            c: Vec::new(),
            c_tmp: Vec::new(),
            inv: Vec::new(),
            keep,
            kept: Vec::new(),
        }
    }

    /// The grid coordinates of the pixels of the intensity image `guide` (once per
    /// pyramid level).
    fn prepare(&mut self, guide: &Image<f32>) {
        let (w, h) = guide.size();
        let g = guide.as_slice();
        let (lo, hi) = g
            .iter()
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), &v| {
                (a.min(v), b.max(v))
            });
        let (lo, hi) = if lo.is_finite() && hi.is_finite() {
            (lo, hi)
        } else {
            (0.0, 0.0)
        };
        let range = (self.cell * self.range).max((hi - lo) / (MAX_GRID_Z - 3) as f32);
        let inv_s = 1.0 / (self.cell * self.scale);
        let inv_r = 1.0 / range;
        // Cells 1..=n hold data; 0 and n + 1 are zero margins for the blur and slice.
        let cells = |extent: f32| (extent.max(0.0).ceil() as usize) + 3;
        self.layout.gw = cells((w.max(1) - 1) as f32 * inv_s);
        self.layout.gh = cells((h.max(1) - 1) as f32 * inv_s);
        self.layout.gz = cells((hi - lo) * inv_r).min(MAX_GRID_Z);
        let (gw, gh) = (self.layout.gw, self.layout.gh);
        let axis = |n: usize, out: &mut Vec<(u32, f32)>| {
            out.clear();
            out.extend((0..n).map(|i| {
                let p = i as f32 * inv_s + 1.0;
                let p0 = p.floor();
                (p0 as u32, p - p0)
            }));
        };
        axis(w, &mut self.layout.col);
        axis(h, &mut self.layout.row);
        let n = w * h;
        self.layout.base.resize(n, 0);
        self.layout.fz.resize(n, 0.0);
        let zmax = (self.layout.gz - 2) as f32;
        for y in 0..h {
            let ry = self.layout.row[y].0;
            for x in 0..w {
                let i = y * w + x;
                let cx = self.layout.col[x].0;
                let z = ((g[i] - lo) * inv_r + 1.0).clamp(1.0, zmax);
                let z0 = z.floor();
                self.layout.base[i] = ((z0 as usize * gh + ry as usize) * gw + cx as usize) as u32;
                self.layout.fz[i] = z - z0;
            }
        }
        let cells = self.layout.gw * self.layout.gh * self.layout.gz;
        self.uv.resize(cells, [0.0; 2]);
        self.uv_tmp.resize(cells, [0.0; 2]);
        self.uv_next.resize(cells, [0.0; 2]);
        self.c.resize(cells, 0.0);
        self.c_tmp.resize(cells, 0.0);
    }

    /// Blends `u`, `v` (the size of the prepared guide) with their confidence-weighted,
    /// edge-aware neighbourhood average, `rounds` times: [`GridFill::apply_reference`]
    /// with each round's slice and the next round's splat in one sweep over the pixels
    /// (the footprint computed once for both; the same sums in the same order, so
    /// bit-identical to the reference).
    fn apply(&mut self, u: &mut Image<f32>, v: &mut Image<f32>, conf: &Image<f32>) {
        let (w, h) = u.size();
        let n = w * h;
        if self.layout.base.len() != n || self.rounds == 0 {
            return;
        }
        let cs = &conf.as_slice()[..n];
        let (gw, gh, gz) = (self.layout.gw, self.layout.gh, self.layout.gz);
        // Round 0's splat, of the flow and of the confidence.
        self.uv.fill([0.0; 2]);
        self.c.fill(0.0);
        {
            let (guv, gc) = (&mut self.uv, &mut self.c);
            let (us, vs) = (&u.as_slice()[..n], &v.as_slice()[..n]);
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let k = cs[i];
                    let (ku, kv) = (k * us[i], k * vs[i]);
                    for (j, w0, w1) in corners(&self.layout, x, y, i) {
                        let p = &mut guv[j..j + 2];
                        p[0][0] += w0 * ku;
                        p[0][1] += w0 * kv;
                        p[1][0] += w1 * ku;
                        p[1][1] += w1 * kv;
                        gc[j] += w0 * k;
                        gc[j + 1] += w1 * k;
                    }
                }
            }
        }
        if blur_grid(&mut self.c, &mut self.c_tmp, 1, [gw, gh, gz], self.blur) {
            std::mem::swap(&mut self.c, &mut self.c_tmp);
        }
        self.inv.resize(n, 0.0);
        self.kept.resize(n, 0.0);
        for round in 0..self.rounds {
            let (first, last) = (round == 0, round + 1 == self.rounds);
            if blur_grid(
                self.uv.as_flattened_mut(),
                self.uv_tmp.as_flattened_mut(),
                2,
                [gw, gh, gz],
                self.blur,
            ) {
                std::mem::swap(&mut self.uv, &mut self.uv_tmp);
            }
            if !last {
                self.uv_next.fill([0.0; 2]);
            }
            let (guv, gc, next) = (&self.uv, &self.c, &mut self.uv_next);
            let (us, vs) = (&mut u.as_mut_slice()[..n], &mut v.as_mut_slice()[..n]);
            let inv = &mut self.inv[..n];
            let (kept, keep) = (&mut self.kept[..n], self.keep);
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let k = cs[i];
                    let c = corners(&self.layout, x, y, i);
                    let mut acc = [0.0f32; 2];
                    if first {
                        let mut den = 0.0f32;
                        for &(j, w0, w1) in &c {
                            let (p, q) = (guv[j], guv[j + 1]);
                            acc[0] += w0 * p[0] + w1 * q[0];
                            acc[1] += w0 * p[1] + w1 * q[1];
                            den += w0 * gc[j] + w1 * gc[j + 1];
                        }
                        let kk = keep_weight(k, keep);
                        kept[i] = kk;
                        inv[i] = (1.0 - kk) / (den + 1e-6);
                    } else {
                        for &(j, w0, w1) in &c {
                            let (p, q) = (guv[j], guv[j + 1]);
                            acc[0] += w0 * p[0] + w1 * q[0];
                            acc[1] += w0 * p[1] + w1 * q[1];
                        }
                    }
                    let (g, kk) = (inv[i], kept[i]);
                    let nu = kk * us[i] + g * (acc[0] + 1e-6 * us[i]);
                    let nv = kk * vs[i] + g * (acc[1] + 1e-6 * vs[i]);
                    us[i] = nu;
                    vs[i] = nv;
                    if !last {
                        let (ku, kv) = (k * nu, k * nv);
                        for &(j, w0, w1) in &c {
                            let p = &mut next[j..j + 2];
                            p[0][0] += w0 * ku;
                            p[0][1] += w0 * kv;
                            p[1][0] += w1 * ku;
                            p[1][1] += w1 * kv;
                        }
                    }
                }
            }
            if !last {
                std::mem::swap(&mut self.uv, &mut self.uv_next);
            }
        }
    }

    /// [`GridFill::apply`] round by round: splat, blur, slice (the reference).
    #[cfg_attr(not(test), allow(dead_code))]
    fn apply_reference(&mut self, u: &mut Image<f32>, v: &mut Image<f32>, conf: &Image<f32>) {
        let (w, h) = u.size();
        let n = w * h;
        if self.layout.base.len() != n {
            return;
        }
        let cs = &conf.as_slice()[..n];
        for round in 0..self.rounds {
            // The confidence does not change between rounds: its grid is splatted and
            // blurred once.
            let first = round == 0;
            self.uv.fill([0.0; 2]);
            if first {
                self.c.fill(0.0);
            }
            {
                // Trilinear splat (the transpose of the slice below).
                let (guv, gc) = (&mut self.uv, &mut self.c);
                let (us, vs) = (&u.as_slice()[..n], &v.as_slice()[..n]);
                for y in 0..h {
                    for x in 0..w {
                        let i = y * w + x;
                        let k = cs[i];
                        let (ku, kv) = (k * us[i], k * vs[i]);
                        for (j, w0, w1) in corners(&self.layout, x, y, i) {
                            let (p, q) = (&mut guv[j..j + 2], [w0, w1]);
                            for (cell, wt) in p.iter_mut().zip(q) {
                                cell[0] += wt * ku;
                                cell[1] += wt * kv;
                            }
                            if first {
                                gc[j] += w0 * k;
                                gc[j + 1] += w1 * k;
                            }
                        }
                    }
                }
            }
            let (gw, gh, gz) = (self.layout.gw, self.layout.gh, self.layout.gz);
            if blur_grid(
                self.uv.as_flattened_mut(),
                self.uv_tmp.as_flattened_mut(),
                2,
                [gw, gh, gz],
                self.blur,
            ) {
                std::mem::swap(&mut self.uv, &mut self.uv_tmp);
            }
            if first && blur_grid(&mut self.c, &mut self.c_tmp, 1, [gw, gh, gz], self.blur) {
                std::mem::swap(&mut self.c, &mut self.c_tmp);
            }
            let (guv, gc) = (&self.uv, &self.c);
            let (us, vs) = (&mut u.as_mut_slice()[..n], &mut v.as_mut_slice()[..n]);
            self.inv.resize(n, 0.0);
            self.kept.resize(n, 0.0);
            let inv = &mut self.inv[..n];
            let (kept, keep) = (&mut self.kept[..n], self.keep);
            for y in 0..h {
                for x in 0..w {
                    let i = y * w + x;
                    let k = cs[i];
                    let mut acc = [0.0f32; 2];
                    if first {
                        // The sliced confidence, kept for the later rounds.
                        let mut den = 0.0f32;
                        for (j, w0, w1) in corners(&self.layout, x, y, i) {
                            let (p, q) = (guv[j], guv[j + 1]);
                            acc[0] += w0 * p[0] + w1 * q[0];
                            acc[1] += w0 * p[1] + w1 * q[1];
                            den += w0 * gc[j] + w1 * gc[j + 1];
                        }
                        let kk = keep_weight(k, keep);
                        kept[i] = kk;
                        inv[i] = (1.0 - kk) / (den + 1e-6);
                    } else {
                        for (j, w0, w1) in corners(&self.layout, x, y, i) {
                            let (p, q) = (guv[j], guv[j + 1]);
                            acc[0] += w0 * p[0] + w1 * q[0];
                            acc[1] += w0 * p[1] + w1 * q[1];
                        }
                    }
                    let (g, kk) = (inv[i], kept[i]);
                    us[i] = kk * us[i] + g * (acc[0] + 1e-6 * us[i]);
                    vs[i] = kk * vs[i] + g * (acc[1] + 1e-6 * vs[i]);
                }
            }
        }
    }
}

/// Where the pixels of one image fall in the bilateral grid.
#[derive(Clone, Debug, Default)]
struct GridLayout {
    /// Grid size with the 1-cell zero margins.
    gw: usize,
    gh: usize,
    gz: usize,
    /// Per pixel: the base cell of its trilinear splat and slice, and its intensity
    /// fraction.
    base: Vec<u32>,
    fz: Vec<f32>,
    /// Per column and row: the base cell offset and fraction.
    col: Vec<(u32, f32)>,
    row: Vec<(u32, f32)>,
}

/// The trilinear footprint of pixel `i` at (x, y): four (cell, weight, weight of the
/// next cell along x) triples.
#[inline(always)]
fn corners(l: &GridLayout, x: usize, y: usize, i: usize) -> [(usize, f32, f32); 4] {
    let (gw, plane) = (l.gw, l.gw * l.gh);
    let (fx, fy, fz) = (l.col[x].1, l.row[y].1, l.fz[i]);
    let b = l.base[i] as usize;
    let mut out = [(0, 0.0, 0.0); 4];
    let mut k = 0;
    for (dz, wz) in [(0, 1.0 - fz), (plane, fz)] {
        for (dy, wy) in [(0, 1.0 - fy), (gw, fy)] {
            out[k] = (b + dz + dy, wz * wy * (1.0 - fx), wz * wy * fx);
            k += 1;
        }
    }
    out
}

/// `c^keep`: the share of its own flow a pixel of confidence `c` keeps in a round of the
/// fill-in (`c` itself, exactly, for `keep` = 1).
#[inline(always)]
fn keep_weight(c: f32, keep: f32) -> f32 {
    if keep == 1.0 {
        return c;
    }
    let c = c.max(0.0);
    // Cheap forms of the common exponents; `powf` otherwise.
    match keep {
        1.5 => c * c.sqrt(),
        2.0 => c * c,
        3.0 => c * c * c,
        _ => c.powf(keep),
    }
}

/// The side weight `a` of the grid's `[a, 1 - 2a, a]` blur that keeps the fill-in's
/// filter width when its cells are `cell` times the base cell: the variances (in base
/// cells squared) of the trilinear splat (1/6), the blur (`2a`) and the trilinear slice
/// (1/6) add up to the base grid's `1/6 + 1/2 + 1/6`, the blur taking what is left (0
/// to 1/4: exactly 1/4 on the base grid; 0 from a cell of about 1.58).
fn grid_blur_weight(cell: f32) -> f32 {
    let m = f64::from(cell.max(1.0));
    let total = 1.0 / 6.0 + 0.5 + 1.0 / 6.0;
    (0.5 * (total / (m * m) - 1.0 / 3.0)).clamp(0.0, 0.25) as f32
}

/// Separable `[a, 1 - 2a, a]` blur (`a` = `side`; `[1, 2, 1] / 4` at 1/4) of a `gw x gh
/// x gz` grid of `lanes` interleaved values per cell along its three axes (zero
/// outside), into `tmp` (of the same size; `g` is left as scratch). Each axis is one
/// contiguous pass over the whole grid: the grid's margin cells (first and last along
/// every axis) are zero before the pass along their axis, so the wrap-around between
/// rows and planes adds nothing. Returns whether it blurred (false for `side` = 0, `g`
/// untouched).
fn blur_grid(
    g: &mut [f32],
    tmp: &mut [f32],
    lanes: usize,
    [gw, gh, gz]: [usize; 3],
    side: f32,
) -> bool {
    if side <= 0.0 {
        return false;
    }
    let len = gw * gh * gz * lanes;
    let (g, tmp) = (&mut g[..len], &mut tmp[..len]);
    axis_pass(g, tmp, lanes, side);
    axis_pass(tmp, g, gw * lanes, side);
    axis_pass(g, tmp, gw * gh * lanes, side);
    true
}

/// `dst[i] = (1 - 2a) src[i] + a (src[i - s] + src[i + s])`, zero outside.
fn axis_pass(src: &[f32], dst: &mut [f32], s: usize, a: f32) {
    let n = src.len();
    let c0 = 1.0 - 2.0 * a;
    if n <= 2 * s {
        for i in 0..n {
            let prev = if i >= s { src[i - s] } else { 0.0 };
            let next = if i + s < n { src[i + s] } else { 0.0 };
            dst[i] = c0 * src[i] + a * (prev + next);
        }
        return;
    }
    for i in 0..s {
        dst[i] = c0 * src[i] + a * src[i + s];
    }
    let m = n - 2 * s;
    let (mid, behind, ahead) = (&src[s..s + m], &src[..m], &src[2 * s..2 * s + m]);
    for (((d, &c), &p), &q) in dst[s..s + m].iter_mut().zip(mid).zip(behind).zip(ahead) {
        *d = c0 * c + a * (p + q);
    }
    for i in n - s..n {
        dst[i] = c0 * src[i] + a * src[i - s];
    }
}

/// `dst` (resized to `w x h`) = 2 x the bilinear upsampling of the coarser flow component
/// `src` (coarse pixel (x, y) is fine pixel (2x, 2y)).
pub(crate) fn upsample_flow(src: &Image<f32>, dst: &mut Image<f32>, w: usize, h: usize) {
    dst.resize(w, h);
    let sv = src.view();
    for y in 0..h {
        for x in 0..w {
            dst.set(
                x,
                y,
                2.0 * sample_bilinear(&sv, x as f32 * 0.5, y as f32 * 0.5),
            );
        }
    }
}

/// Median of the `(2r+1)^2` neighbourhood (replicated borders), `r <= 3`, into `dst`.
pub(crate) fn median_into(src: &Image<f32>, dst: &mut Image<f32>, r: usize) {
    let (w, h) = src.size();
    dst.resize(w, h);
    let r = r.min(3) as isize;
    let sv = src.view();
    let mut buf = [0.0f32; 49];
    for y in 0..h {
        for x in 0..w {
            let mut k = 0;
            for dy in -r..=r {
                for dx in -r..=r {
                    buf[k] = sv.get_clamped(x as isize + dx, y as isize + dy);
                    k += 1;
                }
            }
            let s = &mut buf[..k];
            let mid = k / 2;
            let (_, m, _) = s.select_nth_unstable_by(mid, f32::total_cmp);
            dst.set(x, y, *m);
        }
    }
}

/// One estimate with fresh buffers: the flow of frame `reference` of `frames`
/// (see [`Liu::compute_into`]). For a stream, keep a [`Liu`] and call
/// [`Liu::compute_into`], which reuses its buffers.
///
/// # Errors
/// As [`Liu::new`] and [`Liu::compute_into`].
pub fn estimate(
    params: &LiuParams,
    frames: &[ImageView<'_, f32>],
    reference: usize,
) -> Result<Flow> {
    let mut liu = Liu::new(params.clone())?;
    let (w, h) = frames.first().map_or((0, 0), |f| f.size());
    let mut flow = Flow::new(w, h);
    liu.compute_into(frames, reference, &mut flow)?;
    Ok(flow)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{Affine2, SyntheticSequence, Texture};

    fn frames(seq: &SyntheticSequence, n: i64) -> Vec<Image<f32>> {
        (0..n).map(|k| seq.frame(k - n / 2)).collect()
    }

    #[test]
    fn fast_fit_matches_direct_fit() {
        let seq = SyntheticSequence::new(
            Texture::standard(11),
            Affine2::similarity_about(1.01, 0.01, 0.3, -0.2, 20.0, 16.0),
            40,
            32,
        );
        let f = frames(&seq, 5);
        for (order, support) in [(3, 5), (2, 3), (1, 3)] {
            let params = LiuParams {
                levels: 1,
                order,
                support,
                ..LiuParams::default()
            };
            let mut liu = Liu::new(params).unwrap();
            // Every derivative the direct fit's equations read.
            liu.bank
                .apply_images_into(&f, mask_for(order, MotionModel::Affine), &mut liu.deriv)
                .unwrap();
            for im in [&mut liu.conf, &mut liu.expansion, &mut liu.u2, &mut liu.v2] {
                im.resize(40, 32);
            }
            liu.fit_fast(40, 32);
            let fast = (liu.u2.clone(), liu.v2.clone(), liu.expansion.clone());
            liu.fit_direct(40, 32, false);
            for (a, b) in [
                (&fast.0, &liu.u2),
                (&fast.1, &liu.v2),
                (&fast.2, &liu.expansion),
            ] {
                for (p, q) in a.pixels().zip(b.pixels()) {
                    assert!(
                        (p - q).abs() < 2e-3 * (1.0 + q.abs()),
                        "order {order}: {p} vs {q}"
                    );
                }
            }
        }
    }

    #[test]
    fn fused_grid_fill_matches_the_reference() {
        let mut rng = crate::synthetic::SplitMix64::new(6);
        for ((w, h, rounds), (cell, keep)) in [(1, 1, 3), (9, 4, 1), (23, 17, 2), (40, 31, 3)]
            .into_iter()
            .cycle()
            .zip([1.0, 1.0, 1.0, 1.0, 1.3, 1.6, 1.6, 2.0])
            .zip([1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 3.0, 1.0])
            .map(|((a, b), c)| (a, (b, c)))
        {
            let guide = Image::from_fn(w, h, |_, _| rng.uniform(0.0, 255.0) as f32);
            let conf = Image::from_fn(w, h, |_, _| rng.uniform(0.0, 1.0) as f32);
            let u = Image::from_fn(w, h, |_, _| rng.uniform(-3.0, 3.0) as f32);
            let v = Image::from_fn(w, h, |_, _| rng.uniform(-3.0, 3.0) as f32);
            let mut fill = GridFill::new(4.0, 10.0, rounds, cell, keep);
            fill.prepare(&guide);
            let (mut u1, mut v1, mut u2, mut v2) = (u.clone(), v.clone(), u, v);
            fill.apply(&mut u1, &mut v1, &conf);
            fill.apply_reference(&mut u2, &mut v2, &conf);
            assert_eq!(
                (u1, v1),
                (u2, v2),
                "{w}x{h}, {rounds} rounds, cell {cell}, keep {keep}"
            );
        }
    }

    #[test]
    fn fast_warp_matches_the_reference() {
        let mut rng = crate::synthetic::SplitMix64::new(5);
        let mut buf = WarpRow::default();
        for (w, h) in [(1, 1), (1, 4), (5, 1), (2, 2), (7, 5), (33, 17)] {
            let src = Image::from_fn(w, h, |_, _| rng.uniform(0.0, 255.0) as f32);
            // Flows that reach past every border.
            let u = Image::from_fn(w, h, |_, _| rng.uniform(-6.0, 6.0) as f32);
            let v = Image::from_fn(w, h, |_, _| rng.uniform(-6.0, 6.0) as f32);
            for dt in [-2.0, -1.0, 0.5, 2.0] {
                let (mut a, mut b) = (Image::filled(w, h, 0.0f32), Image::filled(w, h, 0.0f32));
                warp_reference(&src, &u, &v, dt, &mut a);
                warp_into(&src, &u, &v, dt, &mut b, &mut buf);
                assert_eq!(a, b, "{w}x{h}, dt {dt}");
            }
        }
    }

    #[test]
    fn fast_median_matches_the_reference() {
        let mut rng = crate::synthetic::SplitMix64::new(3);
        for (w, h) in [(1, 1), (2, 3), (7, 5), (33, 17)] {
            let src = Image::from_fn(w, h, |_, _| rng.uniform(-5.0, 5.0) as f32);
            let (mut a, mut b, mut scratch) = (Image::new(0, 0), Image::new(0, 0), Vec::new());
            median_into(&src, &mut a, 1);
            median3_into(&src, &mut b, &mut scratch);
            assert_eq!(a, b, "{w}x{h}");
        }
    }

    #[test]
    fn closed_form_solve_matches_elimination() {
        let mut rng = crate::synthetic::SplitMix64::new(8);
        for _ in 0..200 {
            // A random symmetric positive definite matrix with unknowns of mixed units.
            let q: [[f64; 3]; 3] =
                std::array::from_fn(|_| std::array::from_fn(|_| rng.uniform(-1.0, 1.0)));
            let scale = [300.0, 40.0, 0.5];
            let mut m = [[0.0f64; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    let dot: f64 = (0..3).map(|k| q[i][k] * q[j][k]).sum();
                    m[i][j] = scale[i] * scale[j] * (dot + if i == j { 0.3 } else { 0.0 });
                }
            }
            let r: [f64; 3] = std::array::from_fn(|i| scale[i] * rng.uniform(-1.0, 1.0));
            let Some(x) = solve(m, r) else { continue };
            let f = |v: f64| v as f32;
            let y = solve3_scaled(
                [
                    f(m[0][0]),
                    f(m[0][1]),
                    f(m[0][2]),
                    f(m[1][1]),
                    f(m[1][2]),
                    f(m[2][2]),
                ],
                [f(r[0]), f(r[1]), f(r[2])],
            );
            for k in 0..3 {
                let tol = 1e-3 * (x[k].abs() + 1.0 / scale[k]);
                assert!((f64::from(y[k]) - x[k]).abs() < tol, "{k}: {y:?} vs {x:?}");
            }
        }
        // Singular: the translation block alone, then nothing.
        let y = solve3_scaled([4.0, 0.0, 0.0, 1.0, 0.0, 0.0], [8.0, 3.0, 1.0]);
        assert!((y[0] - 2.0).abs() < 1e-4 && (y[1] - 3.0).abs() < 1e-4 && y[2] == 0.0);
        assert_eq!(solve3_scaled([0.0; 6], [1.0; 3]), [0.0; 3]);
    }

    /// Two intensity regions; confident flow (1 left, -1 right, v 0.5) on every fourth
    /// column, noise elsewhere: `fill(guide, u, v, confidence)` must spread each
    /// region's flow over that region only. Shared by the grid and domain-transform fills.
    pub(crate) fn assert_fills_within_regions(
        fill: impl FnOnce(&Image<f32>, &mut Image<f32>, &mut Image<f32>, &Image<f32>),
    ) {
        let (w, h) = (40, 20);
        let guide = Image::from_fn(w, h, |x, _| if x < 20 { 50.0 } else { 200.0 });
        let conf = Image::from_fn(w, h, |x, _| if x % 4 == 1 { 1.0 } else { 0.0 });
        let mut u = Image::from_fn(w, h, |x, y| match (x % 4, x < 20) {
            (1, true) => 1.0,
            (1, false) => -1.0,
            _ => ((x * 7 + y * 3) % 5) as f32,
        });
        let mut v = Image::filled(w, h, 0.5f32);
        fill(&guide, &mut u, &mut v, &conf);
        for y in 0..h {
            for x in 0..w {
                let expected = if x < 20 { 1.0 } else { -1.0 };
                assert!(
                    (u.get(x, y) - expected).abs() < 1e-3,
                    "({x}, {y}): {}",
                    u.get(x, y)
                );
                assert!((v.get(x, y) - 0.5).abs() < 1e-3);
            }
        }
    }

    #[test]
    fn fill_spreads_confident_flow_within_regions_only() {
        for cell in [1.0, 1.6] {
            assert_fills_within_regions(|guide, u, v, conf| {
                let mut fill = GridFill::new(4.0, 10.0, 2, cell, 1.0);
                fill.prepare(guide);
                fill.apply(u, v, conf);
            });
        }
    }

    #[test]
    fn grid_blur_keeps_the_filter_width() {
        // The base grid keeps its [1, 2, 1] / 4 blur exactly.
        assert_eq!(grid_blur_weight(1.0), 0.25);
        // Coarser cells: blur, splat and slice variances add up to the base grid's.
        for cell in [1.1, 1.3, 1.5] {
            let a = f64::from(grid_blur_weight(cell));
            let m = f64::from(cell);
            let total = m * m * (2.0 * a + 1.0 / 3.0);
            assert!((total - 5.0 / 6.0).abs() < 1e-6, "{cell}: {total}");
        }
        assert_eq!(grid_blur_weight(1.6), 0.0);
    }

    #[test]
    fn domain_transform_fill_and_coarse_warps_recover_an_affine_motion() {
        let seq = SyntheticSequence::new(
            Texture::standard(9),
            Affine2([1.01, 0.008, -0.05, -0.006, 0.995, 0.1]),
            48,
            48,
        );
        let f = frames(&seq, 5);
        let views: Vec<_> = f.iter().map(|f| f.view()).collect();
        let mut p = LiuParams::default();
        for (k, v) in [
            ("fill_method", "domain_transform"),
            ("fill_scale", "8"),
            ("fill_sigma", "5"),
            ("coarse_warps", "3"),
        ] {
            p.set(k, v).unwrap();
        }
        let flow = estimate(&p, &views, 2).unwrap();
        let truth = seq.flow();
        for y in 6..42 {
            for x in 6..42 {
                let ((u, v), (tu, tv)) = (flow.get(x, y).unwrap(), truth.get(x, y).unwrap());
                assert!((u - tu).abs() < 0.05 && (v - tv).abs() < 0.05, "({x}, {y})");
            }
        }
        assert!(p.set("fill_method", "box").is_err());
        p.fill_passes = 4;
        assert!(p.validate().is_err());
    }

    #[test]
    fn parameters_set_validate_and_reject() {
        let mut p = LiuParams::default();
        p.set("support", "7").unwrap();
        p.set("model", "affine").unwrap();
        assert_eq!((p.support, p.model), (7, MotionModel::Affine));
        assert!(p.validate().is_ok());
        assert!(matches!(
            p.set("nope", "1"),
            Err(VisionError::UnknownParameter { .. })
        ));
        assert!(p.set("sigma", "abc").is_err());
        p.set("frames", "4").unwrap();
        assert!(p.validate().is_err());
        let p: LiuParams = serde_json_like();
        assert_eq!(p, LiuParams::default());
        for name in LiuParams::PRESETS {
            assert!(
                LiuParams::preset(name).unwrap().validate().is_ok(),
                "{name}"
            );
        }
        assert_eq!(LiuParams::preset("fast").unwrap(), LiuParams::fast());
        assert!(LiuParams::preset("quick").is_err());
    }

    fn serde_json_like() -> LiuParams {
        // Deserialize from an empty map: every field takes its default.
        use serde::de::value::{Error, MapDeserializer};
        let map: MapDeserializer<'_, std::vec::IntoIter<(&str, u8)>, Error> =
            MapDeserializer::new(Vec::new().into_iter());
        LiuParams::deserialize(map).unwrap()
    }
}
