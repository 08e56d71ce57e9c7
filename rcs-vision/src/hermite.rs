//! Separable 3-D Hermite-polynomial differentiation filters (Liu, Hong, Herman and
//! Chellappa).
//!
//! The order-`n` 1-D filter is the `n`-th derivative of a sampled Gaussian, which is a
//! Hermite polynomial times the Gaussian: `G^(n)(x) = (-1/(s sqrt 2))^n H_n(x/(s sqrt 2)) G(x)`.
//! Sampled and truncated to its support, each filter is corrected so that its discrete
//! moments are exact: applied to a polynomial of degree up to `n + 1` it returns the
//! polynomial's `n`-th derivative (no bias from truncation or sampling).
//!
//! A 3-D filter is the product of three 1-D filters, one per axis (x, y, t). All
//! [`FILTER_COUNT`] = 20 combinations of total order up to 3 are available
//! ([`DERIVATIVES`]). [`HermiteBank`] applies any subset of them to a window of frames in
//! three passes, temporal first, and shares every intermediate result: the temporal pass
//! is done once per temporal order, the horizontal pass once per (x order, t order) pair,
//! so the 20 filters cost 4 temporal, 10 horizontal and 20 vertical 1-D passes.
//!
//! Outputs are derivatives of the Gaussian-smoothed sequence at the centre frame, in grey
//! levels per pixel^a per frame^b. Borders are replicated.

// Numeric kernels index several parallel buffers by pixel: index loops read clearer.
#![allow(clippy::needless_range_loop)]

use crate::error::{Result, VisionError};
use crate::image::{Image, ImageView, check_size};

/// Highest derivative order along one axis and in total.
pub const MAX_ORDER: usize = 3;

/// Number of 3-D filters of total order 0 to 3.
pub const FILTER_COUNT: usize = 20;

/// Derivative orders `[x, y, t]` of the 20 filters, ordered by total order. The index of
/// a derivative in this table is its index in [`HermiteBank::apply_into`]'s output.
pub const DERIVATIVES: [[u8; 3]; FILTER_COUNT] = [
    [0, 0, 0],
    [1, 0, 0],
    [0, 1, 0],
    [0, 0, 1],
    [2, 0, 0],
    [1, 1, 0],
    [0, 2, 0],
    [1, 0, 1],
    [0, 1, 1],
    [0, 0, 2],
    [3, 0, 0],
    [2, 1, 0],
    [1, 2, 0],
    [0, 3, 0],
    [2, 0, 1],
    [1, 1, 1],
    [0, 2, 1],
    [1, 0, 2],
    [0, 1, 2],
    [0, 0, 3],
];

/// Index in [`DERIVATIVES`] of the derivative of orders (x, y, t), or `None` when the
/// total order exceeds 3.
pub const fn derivative_index(ox: u8, oy: u8, ot: u8) -> Option<usize> {
    let mut i = 0;
    while i < FILTER_COUNT {
        let d = DERIVATIVES[i];
        if d[0] == ox && d[1] == oy && d[2] == ot {
            return Some(i);
        }
        i += 1;
    }
    None
}

/// A bit mask selecting the derivatives of orders (x, y, t) listed in `orders`.
pub fn derivative_mask(orders: &[[u8; 3]]) -> u32 {
    orders
        .iter()
        .filter_map(|o| derivative_index(o[0], o[1], o[2]))
        .fold(0, |m, i| m | (1 << i))
}

/// Physicists' Hermite polynomial `H_n(z)` for `n <= 3`.
fn hermite(n: usize, z: f64) -> f64 {
    match n {
        0 => 1.0,
        1 => 2.0 * z,
        2 => 4.0 * z * z - 2.0,
        _ => 8.0 * z * z * z - 12.0 * z,
    }
}

fn moment(k: &[f64], m: i32) -> f64 {
    let r = (k.len() / 2) as f64;
    k.iter()
        .enumerate()
        .map(|(i, &c)| c * (i as f64 - r).powi(m))
        .sum()
}

/// The 1-D differentiation filter of `order` (0 to 3), `2 radius + 1` taps, Gaussian
/// standard deviation `sigma`, in correlation order (`out(x) = sum_j k[j] in(x + j - radius)`).
///
/// Its moments are exact: `sum_j k[j] (j - radius)^m = order!` for `m = order` and 0 for
/// the other `m <= order + 1`.
///
/// # Errors
/// [`VisionError::InvalidParameter`] when `order > 3`, `sigma` is not positive and finite,
/// or the support is too short for the order (order 3 needs radius 2, orders 1-2 radius 1).
pub fn hermite_kernel(order: usize, radius: usize, sigma: f64) -> Result<Vec<f32>> {
    if order > MAX_ORDER {
        return Err(VisionError::InvalidParameter {
            name: "order",
            value: order.to_string(),
            reason: "Hermite filters are defined for orders 0 to 3",
        });
    }
    if !(sigma.is_finite() && sigma > 0.0) {
        return Err(VisionError::InvalidParameter {
            name: "sigma",
            value: sigma.to_string(),
            reason: "must be positive and finite",
        });
    }
    let min_radius = match order {
        0 => 0,
        3 => 2,
        _ => 1,
    };
    if radius < min_radius {
        return Err(VisionError::InvalidParameter {
            name: "support",
            value: (2 * radius + 1).to_string(),
            reason: "too short for the derivative order (order 3 needs 5 taps, orders 1-2 need 3)",
        });
    }
    let raw = |n: usize| -> Vec<f64> {
        let s2 = sigma * std::f64::consts::SQRT_2;
        (0..=2 * radius)
            .map(|i| {
                let x = i as f64 - radius as f64;
                let g = (-(x * x) / (2.0 * sigma * sigma)).exp();
                hermite(n, x / s2) * g / s2.powi(n as i32)
            })
            .collect()
    };
    let normalize = |k: &mut Vec<f64>, n: usize| {
        let target = [1.0, 1.0, 2.0, 6.0][n];
        let m = moment(k, n as i32);
        k.iter_mut().for_each(|c| *c *= target / m);
    };
    let mut k = raw(order);
    match order {
        2 => {
            let k0 = raw(0);
            let a = moment(&k, 0) / moment(&k0, 0);
            k.iter_mut().zip(&k0).for_each(|(c, c0)| *c -= a * c0);
        }
        3 => {
            let k1 = raw(1);
            let b = moment(&k, 1) / moment(&k1, 1);
            k.iter_mut().zip(&k1).for_each(|(c, c1)| *c -= b * c1);
        }
        _ => {}
    }
    normalize(&mut k, order);
    if k.iter().any(|c| !c.is_finite()) {
        return Err(VisionError::InvalidParameter {
            name: "sigma",
            value: sigma.to_string(),
            reason: "gives a degenerate filter for this support",
        });
    }
    Ok(k.into_iter().map(|c| c as f32).collect())
}

/// The parity of an odd-length kernel about its centre: `Some(1.0)` when symmetric,
/// `Some(-1.0)` when antisymmetric (centre tap 0), `None` otherwise.
fn parity(k: &[f32]) -> Option<f32> {
    let r = k.len() / 2;
    if k.len().is_multiple_of(2) {
        return None;
    }
    if (1..=r).all(|j| k[r + j] == k[r - j]) {
        Some(1.0)
    } else if k[r] == 0.0 && (1..=r).all(|j| k[r + j] == -k[r - j]) {
        Some(-1.0)
    } else {
        None
    }
}

/// Horizontal correlation of a row-major `w x h` buffer with `k` (replicated borders).
/// Symmetric and antisymmetric kernels (all Hermite and window kernels) are folded: each
/// pair of taps `j, -j` costs one multiply.
pub(crate) fn conv_h(src: &[f32], dst: &mut [f32], w: usize, h: usize, k: &[f32]) {
    let r = k.len() / 2;
    let Some(sign) = parity(k) else {
        return conv_h_general(src, dst, w, h, k);
    };
    if w <= 2 * r {
        return conv_h_general(src, dst, w, h, k);
    }
    let n = w - 2 * r;
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut dst[y * w..(y + 1) * w];
        let inner = &mut out[r..r + n];
        let c0 = k[r];
        for (o, &s) in inner.iter_mut().zip(&row[r..r + n]) {
            *o = c0 * s;
        }
        for j in 1..=r {
            let c = k[r + j];
            let (ahead, behind) = (&row[r + j..r + j + n], &row[r - j..r - j + n]);
            if sign > 0.0 {
                for ((o, &a), &b) in inner.iter_mut().zip(ahead).zip(behind) {
                    *o += c * (a + b);
                }
            } else {
                for ((o, &a), &b) in inner.iter_mut().zip(ahead).zip(behind) {
                    *o += c * (a - b);
                }
            }
        }
        for x in (0..r).chain(w - r..w) {
            out[x] = clamped_tap(row, x, k);
        }
    }
}

/// Vertical correlation of a row-major `w x h` buffer with `k` (replicated borders),
/// folded like [`conv_h`].
pub(crate) fn conv_v(src: &[f32], dst: &mut [f32], w: usize, h: usize, k: &[f32]) {
    let Some(sign) = parity(k) else {
        return conv_v_general(src, dst, w, h, k);
    };
    let r = k.len() / 2;
    let row = |y: isize| {
        let y = y.clamp(0, h as isize - 1) as usize;
        &src[y * w..(y + 1) * w]
    };
    for y in 0..h {
        let out = &mut dst[y * w..(y + 1) * w];
        let c0 = k[r];
        for (o, &s) in out.iter_mut().zip(row(y as isize)) {
            *o = c0 * s;
        }
        for j in 1..=r {
            let c = k[r + j];
            let (ahead, behind) = (row(y as isize + j as isize), row(y as isize - j as isize));
            if sign > 0.0 {
                for ((o, &a), &b) in out.iter_mut().zip(ahead).zip(behind) {
                    *o += c * (a + b);
                }
            } else {
                for ((o, &a), &b) in out.iter_mut().zip(ahead).zip(behind) {
                    *o += c * (a - b);
                }
            }
        }
    }
}

/// Horizontal correlation of a row-major `w x h` buffer with any `k` (replicated
/// borders): the reference of [`conv_h`].
pub(crate) fn conv_h_general(src: &[f32], dst: &mut [f32], w: usize, h: usize, k: &[f32]) {
    let r = k.len() / 2;
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let out = &mut dst[y * w..(y + 1) * w];
        if w > 2 * r {
            let n = w - 2 * r;
            let inner = &mut out[r..r + n];
            inner.fill(0.0);
            for (i, &c) in k.iter().enumerate() {
                for (o, &s) in inner.iter_mut().zip(&row[i..i + n]) {
                    *o += c * s;
                }
            }
            for x in (0..r).chain(w - r..w) {
                out[x] = clamped_tap(row, x, k);
            }
        } else {
            for x in 0..w {
                out[x] = clamped_tap(row, x, k);
            }
        }
    }
}

#[inline]
fn clamped_tap(row: &[f32], x: usize, k: &[f32]) -> f32 {
    let r = (k.len() / 2) as isize;
    let w = row.len() as isize;
    k.iter()
        .enumerate()
        .map(|(i, &c)| c * row[(x as isize + i as isize - r).clamp(0, w - 1) as usize])
        .sum()
}

/// Vertical correlation of a row-major `w x h` buffer with any `k` (replicated borders):
/// the reference of [`conv_v`].
pub(crate) fn conv_v_general(src: &[f32], dst: &mut [f32], w: usize, h: usize, k: &[f32]) {
    let r = (k.len() / 2) as isize;
    for y in 0..h {
        let out = &mut dst[y * w..(y + 1) * w];
        for (i, &c) in k.iter().enumerate() {
            let yy = (y as isize + i as isize - r).clamp(0, h as isize - 1) as usize;
            let row = &src[yy * w..(yy + 1) * w];
            if i == 0 {
                out.iter_mut().zip(row).for_each(|(o, &s)| *o = c * s);
            } else {
                out.iter_mut().zip(row).for_each(|(o, &s)| *o += c * s);
            }
        }
    }
}

/// Read access to a frame's rows, for both views and owned images.
trait FrameRows {
    fn size_of(&self) -> (usize, usize);
    fn row_of(&self, y: usize) -> &[f32];
}

impl FrameRows for ImageView<'_, f32> {
    fn size_of(&self) -> (usize, usize) {
        self.size()
    }
    fn row_of(&self, y: usize) -> &[f32] {
        self.row(y)
    }
}

impl FrameRows for Image<f32> {
    fn size_of(&self) -> (usize, usize) {
        self.size()
    }
    fn row_of(&self, y: usize) -> &[f32] {
        self.row(y)
    }
}

/// The 20 separable filters and the reusable buffers to apply them.
///
/// ```
/// use rcs_vision::hermite::{HermiteBank, derivative_index, FILTER_COUNT};
/// use rcs_vision::image::Image;
///
/// // A ramp moving right by 0.5 px per frame: I = 2 (x - 0.5 t).
/// let frames: Vec<Image<f32>> = (0..5)
///     .map(|t| Image::from_fn(16, 16, |x, _| 2.0 * (x as f32 - 0.5 * (t as f32 - 2.0))))
///     .collect();
/// let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
/// let mut bank = HermiteBank::new(5, 1.0, 5, 1.0).unwrap();
/// let mut out: Vec<Image<f32>> = (0..FILTER_COUNT).map(|_| Image::new(0, 0)).collect();
/// bank.apply_into(&views, u32::MAX, &mut out).unwrap();
/// let ix = out[derivative_index(1, 0, 0).unwrap()].get(8, 8);
/// let it = out[derivative_index(0, 0, 1).unwrap()].get(8, 8);
/// assert!((ix - 2.0).abs() < 1e-4 && (it + 1.0).abs() < 1e-4);
/// ```
#[derive(Clone, Debug)]
pub struct HermiteBank {
    spatial: [Vec<f32>; 4],
    temporal: [Vec<f32>; 4],
    frames: usize,
    t_buf: [Image<f32>; 4],
    x_buf: Vec<Image<f32>>,
}

impl HermiteBank {
    /// Filters of `support` taps (odd, >= 3) and Gaussian `sigma` pixels in x and y, and of
    /// `frames` taps (odd, >= 3) and `sigma_t` frames in t. Temporal order 3 needs 5
    /// frames; spatial order 3 needs a support of 5.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] for even or too short supports and bad sigmas.
    pub fn new(support: usize, sigma: f32, frames: usize, sigma_t: f32) -> Result<Self> {
        for (name, n) in [("support", support), ("frames", frames)] {
            if n < 3 || n.is_multiple_of(2) || n > 201 {
                return Err(VisionError::InvalidParameter {
                    name,
                    value: n.to_string(),
                    reason: "must be odd, between 3 and 201",
                });
            }
        }
        let kernel = |order: usize, taps: usize, s: f32| -> Result<Vec<f32>> {
            if taps / 2 < 2 && order == 3 {
                // Order 3 is not available on 3 taps: leave it empty; asking for it errors.
                return Ok(Vec::new());
            }
            hermite_kernel(order, taps / 2, f64::from(s))
        };
        let spatial = [
            kernel(0, support, sigma)?,
            kernel(1, support, sigma)?,
            kernel(2, support, sigma)?,
            kernel(3, support, sigma)?,
        ];
        let temporal = [
            kernel(0, frames, sigma_t)?,
            kernel(1, frames, sigma_t)?,
            kernel(2, frames, sigma_t)?,
            kernel(3, frames, sigma_t)?,
        ];
        Ok(Self {
            spatial,
            temporal,
            frames,
            t_buf: std::array::from_fn(|_| Image::new(0, 0)),
            x_buf: (0..16).map(|_| Image::new(0, 0)).collect(),
        })
    }

    /// Number of frames the filters span.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// The 1-D spatial filter of `order` (empty when unavailable).
    pub fn spatial_kernel(&self, order: usize) -> &[f32] {
        &self.spatial[order.min(3)]
    }

    /// The 1-D temporal filter of `order` (empty when unavailable).
    pub fn temporal_kernel(&self, order: usize) -> &[f32] {
        &self.temporal[order.min(3)]
    }

    /// Applies the filters selected by `mask` (bit `i` selects [`DERIVATIVES`]`[i]`) to
    /// `frames` (exactly [`HermiteBank::frames`] views of one size), writing derivative `i`
    /// at the centre frame into `out[i]` (resized as needed; unselected entries untouched).
    /// Allocates only when the image size grows.
    ///
    /// # Errors
    /// [`VisionError::TooFewFrames`] for the wrong number of frames,
    /// [`VisionError::SizeMismatch`] when frames differ in size or `out` is shorter than 20,
    /// [`VisionError::InvalidParameter`] when a selected filter is unavailable for the
    /// support.
    pub fn apply_into(
        &mut self,
        frames: &[ImageView<'_, f32>],
        mask: u32,
        out: &mut [Image<f32>],
    ) -> Result<()> {
        self.apply_generic(frames, mask, out)
    }

    /// [`HermiteBank::apply_into`] on owned images (no views to build, so no allocation).
    ///
    /// # Errors
    /// As [`HermiteBank::apply_into`].
    pub fn apply_images_into(
        &mut self,
        frames: &[Image<f32>],
        mask: u32,
        out: &mut [Image<f32>],
    ) -> Result<()> {
        self.apply_generic(frames, mask, out)
    }

    fn apply_generic<V: FrameRows>(
        &mut self,
        frames: &[V],
        mask: u32,
        out: &mut [Image<f32>],
    ) -> Result<()> {
        if frames.len() != self.frames {
            return Err(VisionError::TooFewFrames {
                what: "Hermite filter bank",
                needed: self.frames,
                got: frames.len(),
            });
        }
        if out.len() < FILTER_COUNT {
            return Err(VisionError::SizeMismatch {
                what: "Hermite output list (length x 1)".into(),
                expected_width: FILTER_COUNT,
                expected_height: 1,
                width: out.len(),
                height: 1,
            });
        }
        let size = frames[0].size_of();
        for (i, f) in frames.iter().enumerate() {
            if f.size_of() != size {
                return check_size(&format!("frame {i}"), size, f.size_of());
            }
        }
        for (i, d) in DERIVATIVES.iter().enumerate() {
            if mask & (1 << i) != 0
                && (self.spatial[d[0] as usize].is_empty()
                    || self.spatial[d[1] as usize].is_empty()
                    || self.temporal[d[2] as usize].is_empty())
            {
                return Err(VisionError::InvalidParameter {
                    name: "order",
                    value: format!("{d:?}"),
                    reason: "a third-order filter needs a support of at least 5 taps",
                });
            }
        }
        let (w, h) = size;
        // Which temporal orders and (x, t) pairs are needed.
        let mut need_t = [false; 4];
        let mut need_xt = [[false; 4]; 4];
        for (i, d) in DERIVATIVES.iter().enumerate() {
            if mask & (1 << i) != 0 {
                need_t[d[2] as usize] = true;
                need_xt[d[0] as usize][d[2] as usize] = true;
            }
        }
        for ot in 0..4 {
            if !need_t[ot] {
                continue;
            }
            let buf = &mut self.t_buf[ot];
            buf.resize(w, h);
            let k = &self.temporal[ot];
            let dst = buf.as_mut_slice();
            for y in 0..h {
                let out_row = &mut dst[y * w..(y + 1) * w];
                for (fi, f) in frames.iter().enumerate() {
                    let c = k[fi];
                    let row = f.row_of(y);
                    if fi == 0 {
                        out_row.iter_mut().zip(row).for_each(|(o, &s)| *o = c * s);
                    } else {
                        out_row.iter_mut().zip(row).for_each(|(o, &s)| *o += c * s);
                    }
                }
            }
        }
        for ox in 0..4 {
            for ot in 0..4 {
                if !need_xt[ox][ot] {
                    continue;
                }
                let buf = &mut self.x_buf[ox * 4 + ot];
                buf.resize(w, h);
                conv_h(
                    self.t_buf[ot].as_slice(),
                    buf.as_mut_slice(),
                    w,
                    h,
                    &self.spatial[ox],
                );
            }
        }
        for (i, d) in DERIVATIVES.iter().enumerate() {
            if mask & (1 << i) == 0 {
                continue;
            }
            let src = &self.x_buf[d[0] as usize * 4 + d[2] as usize];
            let dst = &mut out[i];
            dst.resize(w, h);
            conv_v(
                src.as_slice(),
                dst.as_mut_slice(),
                w,
                h,
                &self.spatial[d[1] as usize],
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernels_have_exact_moments() {
        for radius in 2..6 {
            for sigma in [0.8, 1.0, 1.5, 2.5] {
                for order in 0..=3 {
                    let k: Vec<f64> = hermite_kernel(order, radius, sigma)
                        .unwrap()
                        .into_iter()
                        .map(f64::from)
                        .collect();
                    for m in 0..=order + 1 {
                        let expected = if m == order {
                            [1.0, 1.0, 2.0, 6.0][order]
                        } else {
                            0.0
                        };
                        let got = moment(&k, m as i32);
                        assert!(
                            (got - expected).abs() < 1e-5,
                            "order {order} radius {radius} sigma {sigma} moment {m}: {got}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn folded_convolutions_match_the_general_ones() {
        let (w, h) = (13, 9);
        let src: Vec<f32> = (0..w * h).map(|i| ((i * 37) % 101) as f32 - 50.0).collect();
        let kernels = [
            hermite_kernel(0, 2, 1.0).unwrap(),
            hermite_kernel(1, 2, 1.0).unwrap(),
            hermite_kernel(2, 3, 0.8).unwrap(),
            hermite_kernel(3, 2, 1.0).unwrap(),
            vec![0.2, 0.5, 0.1],
        ];
        for k in &kernels {
            for (fast, general) in [
                (
                    conv_h as fn(&[f32], &mut [f32], usize, usize, &[f32]),
                    conv_h_general as fn(&[f32], &mut [f32], usize, usize, &[f32]),
                ),
                (conv_v, conv_v_general),
            ] {
                let (mut a, mut b) = (vec![0.0; w * h], vec![0.0; w * h]);
                fast(&src, &mut a, w, h, k);
                general(&src, &mut b, w, h, k);
                for (p, q) in a.iter().zip(&b) {
                    assert!((p - q).abs() < 1e-3 * (1.0 + q.abs()), "{p} vs {q} ({k:?})");
                }
            }
        }
    }

    #[test]
    fn bad_parameters_are_errors() {
        assert!(hermite_kernel(4, 3, 1.0).is_err());
        assert!(hermite_kernel(3, 1, 1.0).is_err());
        assert!(hermite_kernel(1, 2, 0.0).is_err());
        assert!(HermiteBank::new(4, 1.0, 5, 1.0).is_err());
        assert!(HermiteBank::new(5, 1.0, 1, 1.0).is_err());
        let mut bank = HermiteBank::new(3, 1.0, 3, 1.0).unwrap();
        let img = Image::<f32>::new(8, 8);
        let v = vec![img.view(); 3];
        let mut out: Vec<Image<f32>> = (0..FILTER_COUNT).map(|_| Image::new(0, 0)).collect();
        // Third order on 3 taps is unavailable.
        assert!(bank.apply_into(&v, u32::MAX, &mut out).is_err());
        assert!(bank.apply_into(&v, 0x3FF, &mut out).is_ok());
        assert!(bank.apply_into(&v[..2], 0x3FF, &mut out).is_err());
    }
}
