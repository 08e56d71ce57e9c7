//! The fill-in by Gastal and Oliveira's domain transform (2011, recursive filter): the
//! same confidence-weighted, edge-aware blend as the bilateral grid's, but filtered at
//! pixel resolution, so its cost is a fixed few operations per pixel whatever the image
//! or the scales.
//!
//! The image is filtered along its rows and then its columns by first-order recursive
//! filters, forwards and backwards, whose feedback between two neighbours is
//! `a^d`: `a = exp(-sqrt 2 / sigma)` and `d = 1 + (scale / range) |I(p) - I(q)|` the
//! neighbours' distance in the transformed domain (an intensity step of `range` grey
//! levels is as far as `scale` pixels). `passes` such row-then-column iterations with
//! Gastal and Oliveira's halving standard deviations approximate an edge-aware Gaussian
//! of standard deviation `scale`. The flow times its confidence and the confidence are
//! filtered alike; each pixel keeps `c` of its own flow and takes `1 - c` of their ratio
//! (a normalized convolution), `rounds` times.
//!
//! The row passes run on strips of [`LANES`] rows stored transposed in a small buffer
//! (one column of the strip is [`LANES`] contiguous floats), the column passes on strips
//! of [`COLS`] columns, so both vectorize over contiguous floats and each strip stays in
//! cache for its forward and backward sweeps. [`DtFill::apply_reference`] is the plain
//! per-pixel version the fast one is tested against.

// Numeric kernels index several parallel buffers by pixel: index loops read clearer.
#![allow(clippy::needless_range_loop)]

use crate::image::Image;
use crate::kernels::{convolve_separable_into, gaussian_kernel};

/// Rows per strip of the row passes (the vector lanes of their recursion).
pub(crate) const LANES: usize = 16;
/// Columns per strip of the column passes.
const COLS: usize = 64;
/// Most row-then-column iterations per round.
pub(crate) const MAX_PASSES: usize = 3;
/// Feedback weights below this are 0 (no denormals in the recursions).
const TINY: f32 = 1e-30;

/// The domain-transform fill-in with its weights and buffers.
#[derive(Clone, Debug)]
pub(crate) struct DtFill {
    scale: f32,
    range: f32,
    rounds: usize,
    passes: usize,
    w: usize,
    h: usize,
    /// Per pass, the row recursion's feedback from the left neighbour, in the strip
    /// layout (`strip * w * LANES + x * LANES + r`; 0 at x = 0 and in the rows past the
    /// image's last).
    wx: Vec<Vec<f32>>,
    /// Per pass, the column recursion's feedback from the neighbour above (row-major; 0
    /// in row 0).
    wy: Vec<Vec<f32>>,
    /// Filtered channels: confidence times u, times v, and the confidence.
    ch: [Vec<f32>; 3],
    /// One strip of the row passes, per channel, transposed.
    strip: [Vec<f32>; 3],
    /// Per pixel: `(1 - c) / (filtered confidence)`, the same in every round.
    inv: Vec<f32>,
    /// The Gaussian the guide is smoothed with before its steps are taken (empty: none),
    /// and the buffers of that smoothing.
    blur: Vec<f32>,
    tmp: Image<f32>,
    blurred: Image<f32>,
}

impl DtFill {
    /// A fill-in of spatial `scale` (pixels) and intensity `range` (grey levels),
    /// `rounds` blends of `passes` iterations each, its guide smoothed by a Gaussian of
    /// `guide_sigma` pixels first (0: not smoothed).
    pub(crate) fn new(
        scale: f32,
        range: f32,
        rounds: usize,
        passes: usize,
        guide_sigma: f32,
    ) -> Self {
        let blur = if guide_sigma > 0.0 {
            gaussian_kernel(guide_sigma).unwrap_or_default()
        } else {
            Vec::new()
        };
        Self {
            blur,
            tmp: Image::new(0, 0),
            blurred: Image::new(0, 0),
            scale: scale.max(1e-3),
            range: range.max(1e-6),
            rounds,
            passes: passes.clamp(1, MAX_PASSES),
            w: 0,
            h: 0,
            wx: Vec::new(),
            wy: Vec::new(),
            ch: [Vec::new(), Vec::new(), Vec::new()],
            strip: [Vec::new(), Vec::new(), Vec::new()],
            inv: Vec::new(),
        }
    }

    /// The standard deviation of pass `k` of the row-then-column iterations.
    fn sigma_of_pass(&self, k: usize) -> f32 {
        // Gastal and Oliveira, eq. 14: sigma_k = sigma sqrt 3 2^(N - k - 1) / sqrt(4^N - 1).
        let n = self.passes as i32;
        self.scale * 3f32.sqrt() * 2f32.powi(n - k as i32 - 1) / (4f32.powi(n) - 1.0).sqrt()
    }

    /// The feedback weights of the intensity image `guide` (once per pyramid level).
    pub(crate) fn prepare(&mut self, guide: &Image<f32>) {
        let (w, h) = guide.size();
        (self.w, self.h) = (w, h);
        let n = w * h;
        let strips = h.div_ceil(LANES);
        let ratio = self.scale / self.range;
        let g = if self.blur.is_empty() {
            guide.as_slice()
        } else {
            self.tmp.resize(w, h);
            self.blurred.resize(w, h);
            // The kernel was checked when it was made and the sizes match: no error.
            let _ = convolve_separable_into(
                &guide.view(),
                &self.blur,
                &self.blur,
                &mut self.tmp.view_mut(),
                &mut self.blurred.view_mut(),
            );
            self.blurred.as_slice()
        };
        self.wx.resize_with(self.passes, Vec::new);
        self.wy.resize_with(self.passes, Vec::new);
        for k in 0..self.passes {
            let ln_a = -std::f32::consts::SQRT_2 / self.sigma_of_pass(k);
            let feedback = |di: f32| {
                let v = (ln_a * (1.0 + ratio * di.abs())).exp();
                if v < TINY { 0.0 } else { v }
            };
            let wx = &mut self.wx[k];
            wx.clear();
            wx.resize(strips * w * LANES, 0.0);
            for y in 0..h {
                let (s, r) = (y / LANES, y % LANES);
                let row = &g[y * w..(y + 1) * w];
                for x in 1..w {
                    wx[(s * w + x) * LANES + r] = feedback(row[x] - row[x - 1]);
                }
            }
            let wy = &mut self.wy[k];
            wy.clear();
            wy.resize(n, 0.0);
            for y in 1..h {
                for x in 0..w {
                    wy[y * w + x] = feedback(g[y * w + x] - g[(y - 1) * w + x]);
                }
            }
        }
        for c in &mut self.ch {
            c.resize(n, 0.0);
        }
        for s in &mut self.strip {
            s.resize(w * LANES, 0.0);
        }
        self.inv.resize(n, 0.0);
    }

    /// Blends `u`, `v` (the size of the prepared guide) with their confidence-weighted,
    /// edge-aware neighbourhood average, `rounds` times.
    pub(crate) fn apply(&mut self, u: &mut Image<f32>, v: &mut Image<f32>, conf: &Image<f32>) {
        self.rounds_with(u, v, conf, Self::filter_fast);
    }

    /// Sets the number of blends [`DtFill::apply`] makes.
    pub(crate) fn set_rounds(&mut self, rounds: usize) {
        self.rounds = rounds;
    }

    /// [`DtFill::apply`] with the plain per-pixel recursions (the reference).
    #[cfg_attr(not(test), allow(dead_code))]
    pub(crate) fn apply_reference(
        &mut self,
        u: &mut Image<f32>,
        v: &mut Image<f32>,
        conf: &Image<f32>,
    ) {
        self.rounds_with(u, v, conf, Self::filter_reference);
    }

    fn rounds_with(
        &mut self,
        u: &mut Image<f32>,
        v: &mut Image<f32>,
        conf: &Image<f32>,
        filter: fn(&mut Self, usize),
    ) {
        let (w, h) = (self.w, self.h);
        let n = w * h;
        if u.size() != (w, h) || v.size() != (w, h) || conf.size() != (w, h) || n == 0 {
            return;
        }
        let cs = conf.as_slice();
        for round in 0..self.rounds {
            let first = round == 0;
            {
                let [cu, cv, cc] = &mut self.ch;
                let (us, vs) = (u.as_slice(), v.as_slice());
                for i in 0..n {
                    cu[i] = cs[i] * us[i];
                    cv[i] = cs[i] * vs[i];
                }
                if first {
                    cc[..n].copy_from_slice(cs);
                }
            }
            // The confidence does not change between rounds: it is filtered once.
            filter(self, if first { 3 } else { 2 });
            let [cu, cv, cc] = &self.ch;
            if first {
                for i in 0..n {
                    self.inv[i] = (1.0 - cs[i]) / (cc[i] + 1e-6);
                }
            }
            let (us, vs) = (u.as_mut_slice(), v.as_mut_slice());
            for i in 0..n {
                let (k, g) = (cs[i], self.inv[i]);
                us[i] = k * us[i] + g * (cu[i] + 1e-6 * us[i]);
                vs[i] = k * vs[i] + g * (cv[i] + 1e-6 * vs[i]);
            }
        }
    }

    /// The row-then-column passes over the first `nch` channels, plainly.
    #[cfg_attr(not(test), allow(dead_code))]
    fn filter_reference(&mut self, nch: usize) {
        let (w, h) = (self.w, self.h);
        for k in 0..self.passes {
            let (wx, wy) = (&self.wx[k], &self.wy[k]);
            let fx = |x: usize, y: usize| wx[((y / LANES) * w + x) * LANES + y % LANES];
            for c in &mut self.ch[..nch] {
                for y in 0..h {
                    for x in 1..w {
                        let i = y * w + x;
                        c[i] += fx(x, y) * (c[i - 1] - c[i]);
                    }
                    for x in (0..w.saturating_sub(1)).rev() {
                        let i = y * w + x;
                        c[i] += fx(x + 1, y) * (c[i + 1] - c[i]);
                    }
                }
                for x in 0..w {
                    for y in 1..h {
                        let i = y * w + x;
                        c[i] += wy[i] * (c[i - w] - c[i]);
                    }
                    for y in (0..h.saturating_sub(1)).rev() {
                        let i = y * w + x;
                        c[i] += wy[i + w] * (c[i + w] - c[i]);
                    }
                }
            }
        }
    }

    /// The row-then-column passes over the first `nch` channels by strips.
    fn filter_fast(&mut self, nch: usize) {
        let (w, h) = (self.w, self.h);
        for k in 0..self.passes {
            for s in 0..h.div_ceil(LANES) {
                let rows = LANES.min(h - s * LANES);
                let base = s * LANES * w;
                // Gather the strip transposed: column x is LANES contiguous floats.
                for (c, t) in self.ch[..nch].iter().zip(&mut self.strip) {
                    for r in 0..rows {
                        let src = &c[base + r * w..base + (r + 1) * w];
                        for (x, &p) in src.iter().enumerate() {
                            t[x * LANES + r] = p;
                        }
                    }
                }
                let wx = &self.wx[k][s * w * LANES..(s + 1) * w * LANES];
                for t in &mut self.strip[..nch] {
                    rows_forward_backward(t, wx, w);
                }
                for (c, t) in self.ch[..nch].iter_mut().zip(&self.strip) {
                    for r in 0..rows {
                        let dst = &mut c[base + r * w..base + (r + 1) * w];
                        for (x, p) in dst.iter_mut().enumerate() {
                            *p = t[x * LANES + r];
                        }
                    }
                }
            }
            let wy = &self.wy[k];
            for x0 in (0..w).step_by(COLS) {
                let m = COLS.min(w - x0);
                for c in &mut self.ch[..nch] {
                    columns_forward_backward(c, wy, w, h, x0, m);
                }
            }
        }
    }
}

/// The forward and backward recursions along x of one transposed strip (`t[x * LANES +
/// r]`), feedback `wx` in the same layout.
#[inline(never)]
fn rows_forward_backward(t: &mut [f32], wx: &[f32], w: usize) {
    for x in 1..w {
        let (done, rest) = t.split_at_mut(x * LANES);
        let prev = &done[(x - 1) * LANES..];
        let cur = &mut rest[..LANES];
        let a = &wx[x * LANES..(x + 1) * LANES];
        for r in 0..LANES {
            cur[r] = (1.0 - a[r]) * cur[r] + a[r] * prev[r];
        }
    }
    for x in (0..w.saturating_sub(1)).rev() {
        let (head, tail) = t.split_at_mut((x + 1) * LANES);
        let cur = &mut head[x * LANES..];
        let next = &tail[..LANES];
        let a = &wx[(x + 1) * LANES..(x + 2) * LANES];
        for r in 0..LANES {
            cur[r] = (1.0 - a[r]) * cur[r] + a[r] * next[r];
        }
    }
}

/// The forward and backward recursions along y of columns `x0..x0 + m` of the
/// row-major `w x h` channel `c`, feedback `wy` (row-major).
#[inline(never)]
fn columns_forward_backward(c: &mut [f32], wy: &[f32], w: usize, h: usize, x0: usize, m: usize) {
    for y in 1..h {
        let (done, rest) = c.split_at_mut(y * w);
        let prev = &done[(y - 1) * w + x0..(y - 1) * w + x0 + m];
        let cur = &mut rest[x0..x0 + m];
        let a = &wy[y * w + x0..y * w + x0 + m];
        for ((p, &q), &a) in cur.iter_mut().zip(prev).zip(a) {
            *p = (1.0 - a) * *p + a * q;
        }
    }
    for y in (0..h.saturating_sub(1)).rev() {
        let (head, tail) = c.split_at_mut((y + 1) * w);
        let cur = &mut head[y * w + x0..y * w + x0 + m];
        let next = &tail[x0..x0 + m];
        let a = &wy[(y + 1) * w + x0..(y + 1) * w + x0 + m];
        for ((p, &q), &a) in cur.iter_mut().zip(next).zip(a) {
            *p = (1.0 - a) * *p + a * q;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::SplitMix64;

    fn case(w: usize, h: usize, seed: u64) -> (Image<f32>, Image<f32>, Image<f32>, Image<f32>) {
        let mut rng = SplitMix64::new(seed);
        let guide = Image::from_fn(w, h, |x, y| {
            (if (x / 5 + y / 7) % 2 == 0 {
                40.0
            } else {
                160.0
            }) + rng.uniform(0.0, 8.0) as f32
        });
        let conf = Image::from_fn(w, h, |_, _| rng.uniform(0.0, 1.0).powi(3) as f32);
        let u = Image::from_fn(w, h, |_, _| rng.uniform(-2.0, 2.0) as f32);
        let v = Image::from_fn(w, h, |_, _| rng.uniform(-2.0, 2.0) as f32);
        (guide, conf, u, v)
    }

    #[test]
    fn strip_passes_match_the_reference() {
        for (w, h) in [(1, 1), (3, 2), (17, 40), (70, 33), (130, 19)] {
            for passes in 1..=MAX_PASSES {
                let (guide, conf, u0, v0) = case(w, h, (w * h + passes) as u64);
                let mut fast = DtFill::new(4.0, 10.0, 2, passes, 0.0);
                let mut slow = fast.clone();
                fast.prepare(&guide);
                slow.prepare(&guide);
                let (mut u1, mut v1, mut u2, mut v2) = (u0.clone(), v0.clone(), u0, v0);
                fast.apply(&mut u1, &mut v1, &conf);
                slow.apply_reference(&mut u2, &mut v2, &conf);
                for (a, b) in u1
                    .pixels()
                    .zip(u2.pixels())
                    .chain(v1.pixels().zip(v2.pixels()))
                {
                    assert!(
                        (a - b).abs() < 1e-4 * (1.0 + b.abs()),
                        "{w}x{h}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn fill_spreads_confident_flow_within_regions_only() {
        crate::liu::tests::assert_fills_within_regions(|guide, u, v, conf| {
            let mut fill = DtFill::new(4.0, 10.0, 2, 2, 0.0);
            fill.prepare(guide);
            fill.apply(u, v, conf);
        });
    }

    #[test]
    fn a_constant_confident_field_is_kept() {
        let (guide, _, _, _) = case(33, 21, 4);
        let conf = Image::filled(33, 21, 0.3f32);
        let (mut u, mut v) = (
            Image::filled(33, 21, 1.25f32),
            Image::filled(33, 21, -0.5f32),
        );
        let mut fill = DtFill::new(6.0, 5.0, 3, 3, 2.0);
        fill.prepare(&guide);
        fill.apply(&mut u, &mut v, &conf);
        assert!(u.pixels().all(|p| (p - 1.25).abs() < 1e-4));
        assert!(v.pixels().all(|p| (p + 0.5).abs() < 1e-4));
    }
}
