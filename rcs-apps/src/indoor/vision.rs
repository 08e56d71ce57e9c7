//! The vision side of the indoor robot, from frames only: half-height subsampling, Camus
//! correlation flow, its divergence, and a spatio-temporal median, as in the paper's
//! Figure 12. [`CamusDivergence`] is the [`DivergenceSource`] the harness (and the indoor
//! hierarchy's SP node) uses.

use serde::{Deserialize, Serialize};

use rcs_vision::Flow;
use rcs_vision::camus::{Camus, CamusParams};
use rcs_vision::image::Image;
use rcs_vision::median::{MedianParams, ScalarMedian};

use super::harness::DivergenceSource;
use crate::sim::{SimError, check, parse_value};

/// Parameters of the divergence pipeline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VisionParams {
    /// Camera frame rate the frames arrive at, Hz (turns 1/frame into 1/s).
    pub frame_hz: f64,
    /// A divergence field is produced every this many frames.
    pub every_frames: usize,
    /// Subsample rows by two before the flow (the paper's half-height images).
    pub half_height: bool,
    /// Camus temporal depth (past frames searched).
    pub temporal_depth: usize,
    /// Camus template side.
    pub patch_size: usize,
    /// Median spatial radius.
    pub median_radius: usize,
    /// Median temporal window (divergence fields).
    pub median_frames: usize,
    /// Half height of the band of rows about the middle over which the divergence is
    /// fitted, rows of the flow field.
    pub band_half_rows: usize,
    /// Half width of the column window of the least-squares slope fit, columns.
    pub fit_half_columns: usize,
    /// Use `2 du/dx` (horizontal expansion only, blind to the floor's vertical expansion)
    /// instead of `du/dx + dv/dy`.
    pub horizontal_only: bool,
    /// Fit the slope of u on the half window that fits better (see
    /// [`band_divergence_fit_into`]): no false divergence at occlusion edges. Off by
    /// default: it gains forward distance (gauntlet 17.9% -> 24.3% of nominal), but the
    /// edge spikes it removes also warned of obstacles close beside the path, and it
    /// collided where the defaults did not (gauntlet, random seeds 2, 5 and 11).
    pub split_fit: bool,
}

impl Default for VisionParams {
    fn default() -> Self {
        Self {
            frame_hz: 10.0,
            every_frames: 3,
            half_height: true,
            temporal_depth: 10,
            patch_size: 7,
            median_radius: 1,
            median_frames: 3,
            band_half_rows: 2,
            fit_half_columns: 5,
            horizontal_only: true,
            split_fit: false,
        }
    }
}

const VISION_KEYS: &str = "frame_hz, every_frames, half_height, temporal_depth, patch_size, median_radius, median_frames, band_half_rows, fit_half_columns, horizontal_only, split_fit";

impl VisionParams {
    /// Checks ranges (Camus and the median check their own on construction).
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad field.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.frame_hz > 0.0 && self.frame_hz.is_finite(),
            "frame_hz",
            self.frame_hz,
            "must be positive",
        )?;
        check(
            self.every_frames >= 1,
            "every_frames",
            self.every_frames as f64,
            "must be at least 1",
        )?;
        Ok(())
    }

    /// Sets one field from text.
    ///
    /// # Errors
    /// [`SimError::UnknownKey`] or [`SimError::BadValue`] naming the key.
    pub fn set(&mut self, key: &str, value: &str) -> Result<(), SimError> {
        match key {
            "frame_hz" => self.frame_hz = parse_value(key, value)?,
            "every_frames" => self.every_frames = parse_value(key, value)?,
            "half_height" => self.half_height = parse_value(key, value)?,
            "temporal_depth" => self.temporal_depth = parse_value(key, value)?,
            "patch_size" => self.patch_size = parse_value(key, value)?,
            "median_radius" => self.median_radius = parse_value(key, value)?,
            "median_frames" => self.median_frames = parse_value(key, value)?,
            "band_half_rows" => self.band_half_rows = parse_value(key, value)?,
            "fit_half_columns" => self.fit_half_columns = parse_value(key, value)?,
            "horizontal_only" => self.horizontal_only = parse_value(key, value)?,
            "split_fit" => self.split_fit = parse_value(key, value)?,
            _ => {
                return Err(SimError::UnknownKey {
                    key: key.to_string(),
                    known: VISION_KEYS,
                });
            }
        }
        Ok(())
    }
}

fn vision_error(e: rcs_vision::VisionError) -> SimError {
    SimError::Vision(e.to_string())
}

/// Frames in, median-filtered divergence (1/s) out: the SP chain of the indoor robot.
#[derive(Debug)]
pub struct CamusDivergence {
    params: VisionParams,
    camus: Camus,
    median: ScalarMedian,
    half: Image<u8>,
    flow: Flow,
    div: Image<f32>,
    valid: Image<u8>,
    filtered: Image<f32>,
    filtered_valid: Image<u8>,
    frames: u64,
}

impl CamusDivergence {
    /// The chain with its parameters.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] or [`SimError::Vision`] for bad parameters.
    pub fn new(params: VisionParams) -> Result<Self, SimError> {
        params.validate()?;
        let camus = Camus::new(CamusParams {
            temporal_depth: params.temporal_depth,
            patch_size: params.patch_size,
            ..CamusParams::default()
        })
        .map_err(vision_error)?;
        let median = ScalarMedian::new(MedianParams {
            spatial_radius: params.median_radius,
            temporal_frames: params.median_frames,
        })
        .map_err(vision_error)?;
        Ok(Self {
            params,
            camus,
            median,
            half: Image::new(0, 0),
            flow: Flow::new(0, 0),
            div: Image::new(0, 0),
            valid: Image::new(0, 0),
            filtered: Image::new(0, 0),
            filtered_valid: Image::new(0, 0),
            frames: 0,
        })
    }

    /// The newest flow field (of the half-height image).
    pub fn flow(&self) -> &Flow {
        &self.flow
    }

    /// The frame the flow is computed on (half height when so set).
    pub fn flow_frame(&self) -> &Image<u8> {
        &self.half
    }
}

/// Least-squares slope of u over the columns `x0..=x1` (offsets from `x`) and rows
/// `y0..=y1` of `flow`, from the valid flow only, with the fit's residual sum of squares
/// per sample; `None` with fewer than 3 samples or no spread in x.
fn u_slope(
    flow: &Flow,
    y0: usize,
    y1: usize,
    x: usize,
    x0: usize,
    x1: usize,
) -> Option<(f64, f64)> {
    // u = a + b (x' - x): sums for the slope b and the residual.
    let (mut su, mut sx, mut sxx, mut sxu, mut suu, mut n) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0);
    for y in y0..=y1 {
        for xx in x0..=x1 {
            if flow.valid.get(xx, y) == 0 {
                continue;
            }
            let dx = xx as f64 - x as f64;
            let u = f64::from(flow.u.get(xx, y));
            su += u;
            sx += dx;
            sxx += dx * dx;
            sxu += dx * u;
            suu += u * u;
            n += 1.0;
        }
    }
    let den = n * sxx - sx * sx;
    if n < 3.0 || den <= 1e-9 {
        return None;
    }
    let b = (n * sxu - sx * su) / den;
    // Residual of the fit: S_uu - b S_xu (centred sums).
    let (cuu, cxu) = (suu - su * su / n, sxu - sx * su / n);
    Some((b, (cuu - b * cxu).max(0.0) / n))
}

/// Least-squares slope of v over the rows `y0..=y1` (offsets from `mid`) of column `x`.
fn v_slope(flow: &Flow, y0: usize, y1: usize, mid: usize, x: usize) -> Option<f64> {
    let (mut sv, mut sy, mut syy, mut syv, mut m) = (0.0f64, 0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for y in y0..=y1 {
        if flow.valid.get(x, y) == 0 {
            continue;
        }
        let dy = y as f64 - mid as f64;
        let v = f64::from(flow.v.get(x, y));
        sv += v;
        sy += dy;
        syy += dy * dy;
        syv += dy * v;
        m += 1.0;
    }
    let den = m * syy - sy * sy;
    if m >= 3.0 && den > 1e-9 {
        Some((m * syv - sy * sv) / den)
    } else {
        None
    }
}

/// The divergence of the middle band of `flow`, one value per column (`div` and `valid`
/// resized to `width x 1`): per column, least-squares slopes of u over the columns within
/// `half_columns` and of v over the rows within `half_rows` of the middle, from the valid
/// flow only; `2 du/dx` when `horizontal_only`. A wide baseline is what makes divergence
/// measurable from quantized flow: Camus's velocities come in steps of `1/k` pixel per
/// frame, and a two-pixel central difference of them is mostly quantization noise.
///
/// With `split`, the slope of u comes from the half window (columns `x - half_columns
/// ..= x` or `x ..= x + half_columns`) that fits a line better: an occlusion edge (a near
/// obstacle's side against the far background) is a step in u, which a window across it
/// reads as a steep slope, a false divergence spike beside every obstacle; one of the two
/// half windows lies on one side of the edge.
pub fn band_divergence_into(
    flow: &Flow,
    half_rows: usize,
    half_columns: usize,
    horizontal_only: bool,
    div: &mut Image<f32>,
    valid: &mut Image<u8>,
) {
    band_divergence_fit_into(
        flow,
        half_rows,
        half_columns,
        horizontal_only,
        false,
        div,
        valid,
    );
}

/// [`band_divergence_into`] with the choice of the split fit (`split`, see there).
pub fn band_divergence_fit_into(
    flow: &Flow,
    half_rows: usize,
    half_columns: usize,
    horizontal_only: bool,
    split: bool,
    div: &mut Image<f32>,
    valid: &mut Image<u8>,
) {
    let (w, h) = flow.size();
    div.resize(w, 1);
    valid.resize(w, 1);
    if h == 0 {
        return;
    }
    let mid = h / 2;
    let (y0, y1) = (mid.saturating_sub(half_rows), (mid + half_rows).min(h - 1));
    for x in 0..w {
        let (x0, x1) = (
            x.saturating_sub(half_columns),
            (x + half_columns).min(w - 1),
        );
        let fit = if split {
            match (
                u_slope(flow, y0, y1, x, x0, x),
                u_slope(flow, y0, y1, x, x, x1),
            ) {
                (Some(l), Some(r)) => Some(if l.1 <= r.1 { l } else { r }),
                (l, r) => l.or(r),
            }
        } else {
            u_slope(flow, y0, y1, x, x0, x1)
        };
        let Some((du_dx, _)) = fit else {
            div.set(x, 0, 0.0);
            valid.set(x, 0, 0);
            continue;
        };
        let d = if horizontal_only {
            2.0 * du_dx
        } else {
            du_dx + v_slope(flow, y0, y1, mid, x).unwrap_or(du_dx)
        };
        div.set(x, 0, d as f32);
        valid.set(x, 0, 1);
    }
}

/// Averages pairs of rows of `src` into `dst` (resized to half height).
pub fn half_height_into(src: &Image<u8>, dst: &mut Image<u8>) {
    let (w, h) = src.size();
    dst.resize(w, h / 2);
    for y in 0..h / 2 {
        let (a, b) = (src.row(2 * y), src.row(2 * y + 1));
        for ((d, &p), &q) in dst.row_mut(y).iter_mut().zip(a).zip(b) {
            *d = (u16::from(p) + u16::from(q)).div_ceil(2) as u8;
        }
    }
}

impl DivergenceSource for CamusDivergence {
    fn push_frame(&mut self, frame: &Image<u8>, _time_s: f64) -> Result<bool, SimError> {
        self.frames += 1;
        let ready = if self.params.half_height {
            half_height_into(frame, &mut self.half);
            self.camus.push(&self.half.view(), &mut self.flow)
        } else {
            self.half.resize(frame.width(), frame.height());
            self.half.as_mut_slice().copy_from_slice(frame.as_slice());
            self.camus.push(&frame.view(), &mut self.flow)
        }
        .map_err(vision_error)?;
        if !ready || !self.frames.is_multiple_of(self.params.every_frames as u64) {
            return Ok(false);
        }
        band_divergence_fit_into(
            &self.flow,
            self.params.band_half_rows,
            self.params.fit_half_columns,
            self.params.horizontal_only,
            self.params.split_fit,
            &mut self.div,
            &mut self.valid,
        );
        self.median
            .push(
                &self.div,
                &self.valid,
                &mut self.filtered,
                &mut self.filtered_valid,
            )
            .map_err(vision_error)?;
        // 1/frame to 1/s.
        let k = self.params.frame_hz as f32;
        for (v, &ok) in self
            .filtered
            .as_mut_slice()
            .iter_mut()
            .zip(self.filtered_valid.as_slice())
        {
            *v = if ok != 0 { *v * k } else { 0.0 };
        }
        Ok(true)
    }

    fn divergence(&self) -> &Image<f32> {
        &self.filtered
    }

    fn reset(&mut self) {
        self.camus.reset();
        self.median.reset();
        self.frames = 0;
    }
}
