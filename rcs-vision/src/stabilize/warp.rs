//! The bilinear similarity warp: per row, the source coordinates are linear in x, so
//! a row splits into a fill part, a thin clamped border, and runs over which the
//! integer source position advances by exactly one column and stays on one pair of
//! rows. Each run is a contiguous, branch-free loop (blocks of [`LANES`] pixels that
//! the compiler vectorizes). Bit-exact with the per-pixel fixed-point reference
//! (`warp_reference`, kept for the tests).

use super::{Similarity, sample_u8_clamped};
use crate::image::{ImageView, ImageViewMut};

/// How a warp treats source positions near the image's edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Border {
    /// Positions within half a pixel outside the image sample the replicated edge;
    /// further out the pixel gets the fill (a hard edge).
    Replicate,
    /// Taps outside the image count as the fill value in the bilinear blend (OpenCV's
    /// `BORDER_CONSTANT`): the edge fades into the fill over one pixel.
    Constant,
}

/// Pixels per vector block.
const LANES: usize = 16;
/// 16.16 fixed point.
const ONE: f64 = 65536.0;

/// Per-image constants of a warp in fixed point.
struct Setup {
    m: Similarity,
    ax: i64,
    ay: i64,
    /// Change of the x and y fractions per pixel within a run, and their reciprocals.
    dgx: i64,
    dgy: i64,
    inv_dgx: f64,
    inv_dgy: f64,
    /// `dgx * i` and `dgy * i` for the lanes of a block (wrapping 16-bit).
    ox: [u16; LANES],
    oy: [u16; LANES],
}

impl Setup {
    /// The row's fixed-point source position at x = 0.
    fn new(m: &Similarity) -> Self {
        let ax = (m.a * ONE).round() as i64;
        let ay = (m.b * ONE).round() as i64;
        let (dgx, dgy) = (ax - 65536, ay);
        let inv = |d: i64| if d == 0 { 0.0 } else { 1.0 / d as f64 };
        let mut ox = [0u16; LANES];
        let mut oy = [0u16; LANES];
        for i in 0..LANES {
            ox[i] = dgx.wrapping_mul(i as i64) as u16;
            oy[i] = dgy.wrapping_mul(i as i64) as u16;
        }
        Self {
            m: *m,
            ax,
            ay,
            dgx,
            dgy,
            inv_dgx: inv(dgx),
            inv_dgy: inv(dgy),
            ox,
            oy,
        }
    }

    fn row_start(&self, y: usize) -> (i64, i64) {
        let (x0, y0) = self.m.apply(0.0, y as f64);
        ((x0 * ONE).round() as i64, (y0 * ONE).round() as i64)
    }
}

/// The x range `[xa, xb]` of a row over which `lo <= start + step * x < hi` for both
/// coordinates, from the reals (clipped to `0..w`); fixed up by the exact test
/// afterwards.
fn clip_range(
    (fx0, ax): (i64, i64),
    (fy0, ay): (i64, i64),
    (lo_x, hi_x): (i64, i64),
    (lo_y, hi_y): (i64, i64),
    w: usize,
) -> (i64, i64) {
    let (mut xa, mut xb) = (0i64, w as i64 - 1);
    let mut clip = |start: i64, step: i64, lo: i64, hi: i64| {
        if step == 0 {
            if !(lo..hi).contains(&start) {
                xa = 1;
                xb = 0;
            }
        } else {
            let t0 = (lo - start) as f64 / step as f64;
            let t1 = (hi - 1 - start) as f64 / step as f64;
            let (a, b) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
            xa = xa.max(a.ceil() as i64);
            xb = xb.min(b.floor() as i64);
        }
    };
    clip(fx0, ax, lo_x, hi_x);
    clip(fy0, ay, lo_y, hi_y);
    (xa, xb)
}

/// Bilinear warp (see [`super::warp_similarity_into`]): [`warp_generic`], compiled
/// for AVX2 too and chosen at run time.
#[allow(unsafe_code)]
pub(super) fn warp_fast(
    src: &ImageView<'_, u8>,
    m: &Similarity,
    dst: &mut ImageViewMut<'_, u8>,
    fill: u8,
    background: Option<&ImageView<'_, u8>>,
    border: Border,
) {
    #[cfg(target_arch = "x86_64")]
    if super::has_avx2() {
        // SAFETY: `warp_avx2` only requires AVX2, which the CPU has just been checked
        // to support; it is the same safe code as `warp_generic`.
        unsafe { warp_avx2(src, m, dst, fill, background, border) };
        return;
    }
    warp_generic(src, m, dst, fill, background, border);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn warp_avx2(
    src: &ImageView<'_, u8>,
    m: &Similarity,
    dst: &mut ImageViewMut<'_, u8>,
    fill: u8,
    background: Option<&ImageView<'_, u8>>,
    border: Border,
) {
    warp_generic(src, m, dst, fill, background, border);
}

/// [`warp_fast`] in the baseline instruction set. Pixels without a source get `fill`,
/// or with a `background` (of the destination's size) its pixel.
#[inline(always)]
pub(super) fn warp_generic(
    src: &ImageView<'_, u8>,
    m: &Similarity,
    dst: &mut ImageViewMut<'_, u8>,
    fill: u8,
    background: Option<&ImageView<'_, u8>>,
    border: Border,
) {
    let background = background.filter(|b| b.size() == dst.size());
    let fill_span = |out: &mut [u8], y: usize, xs: std::ops::Range<usize>| match background {
        Some(b) => out[xs.clone()].copy_from_slice(&b.row(y)[xs]),
        None => out[xs].fill(fill),
    };
    let (sw, sh) = src.size();
    let (dw, dh) = dst.size();
    if dw == 0 || dh == 0 {
        return;
    }
    if sw < 2 || sh < 2 || !m.is_finite() {
        for y in 0..dh {
            fill_span(dst.row_mut(y), y, 0..dw);
        }
        return;
    }
    let s = Setup::new(m);
    // The fast path needs all four neighbours inside; a sample is taken at all when
    // the position is within half a pixel of the image (replicated border) or one of
    // its taps is inside (constant border).
    let fast_x = (0, ((sw - 1) as i64) << 16);
    let fast_y = (0, ((sh - 1) as i64) << 16);
    let (valid_x, valid_y) = valid_ranges(sw, sh, border);
    for y in 0..dh {
        let (fx0, fy0) = s.row_start(y);
        let at = |x: i64| (fx0 + s.ax * x, fy0 + s.ay * x);
        let within = |x: i64, bx: (i64, i64), by: (i64, i64)| {
            let (fx, fy) = at(x);
            (bx.0..bx.1).contains(&fx) && (by.0..by.1).contains(&fy)
        };
        let out = dst.row_mut(y);
        // Valid range: exact (the set is an interval, so grow and shrink to it).
        let (mut va, mut vb) = clip_range((fx0, s.ax), (fy0, s.ay), valid_x, valid_y, dw);
        let last = dw as i64 - 1;
        va = va.clamp(0, last + 1);
        vb = vb.clamp(-1, last);
        if va <= vb {
            while va > 0 && within(va - 1, valid_x, valid_y) {
                va -= 1;
            }
            while va <= vb && !within(va, valid_x, valid_y) {
                va += 1;
            }
            while vb < last && within(vb + 1, valid_x, valid_y) {
                vb += 1;
            }
            while vb >= va && !within(vb, valid_x, valid_y) {
                vb -= 1;
            }
        }
        if va > vb {
            fill_span(out, y, 0..dw);
            continue;
        }
        // Fast range: as the reference computes it (shrunk only).
        let (mut xa, mut xb) = clip_range((fx0, s.ax), (fy0, s.ay), fast_x, fast_y, dw);
        while xa <= xb && !within(xa, fast_x, fast_y) {
            xa += 1;
        }
        while xb >= xa && !within(xb, fast_x, fast_y) {
            xb -= 1;
        }
        let (va, vb) = (va as usize, vb as usize);
        fill_span(out, y, 0..va);
        fill_span(out, y, vb + 1..dw);
        let clamped = |x: usize| -> u8 {
            let (fx, fy) = at(x as i64);
            edge_sample(src, fx, fy, fill, border)
        };
        if xa > xb {
            for (x, o) in out.iter_mut().enumerate().take(vb + 1).skip(va) {
                *o = clamped(x);
            }
            continue;
        }
        let (xa, xb) = (xa as usize, xb as usize);
        for (x, o) in out.iter_mut().enumerate().take(xa).skip(va) {
            *o = clamped(x);
        }
        for (x, o) in out.iter_mut().enumerate().take(vb + 1).skip(xb + 1) {
            *o = clamped(x);
        }
        fast_row(src, &s, (fx0, fy0), &mut out[xa..=xb], xa);
    }
}

/// The source positions (16.16) that give a sample rather than the fill, per axis:
/// half-open ranges.
fn valid_ranges(sw: usize, sh: usize, border: Border) -> ((i64, i64), (i64, i64)) {
    let range = |n: usize| match border {
        Border::Replicate => (-(1i64 << 15), ((n as i64) << 16) - (1 << 15)),
        // Some tap inside: floor(f) + 1 >= 0 and floor(f) <= n - 1, and a weight on it.
        Border::Constant => (-(1i64 << 16) + 1, (n as i64) << 16),
    };
    (range(sw), range(sh))
}

/// A sample near the edge (not all four taps inside): the replicated edge, or the
/// bilinear blend with taps outside counted as `fill` (the fast path's weights, so a
/// fully inside position gives the fast path's value).
fn edge_sample(src: &ImageView<'_, u8>, fx: i64, fy: i64, fill: u8, border: Border) -> u8 {
    match border {
        Border::Replicate => {
            let v = sample_u8_clamped(src, fx as f64 / ONE, fy as f64 / ONE);
            v.round().clamp(0.0, 255.0) as u8
        }
        Border::Constant => {
            let (sw, sh) = src.size();
            let (xi, yi) = (fx >> 16, fy >> 16);
            let tap = |x: i64, y: i64| {
                if (0..sw as i64).contains(&x) && (0..sh as i64).contains(&y) {
                    src.row(y as usize)[x as usize]
                } else {
                    fill
                }
            };
            let (wx, wy) = (((fx >> 8) & 0xff) as u32, ((fy >> 8) & 0xff) as u32);
            bilinear(
                tap(xi, yi),
                tap(xi + 1, yi),
                tap(xi, yi + 1),
                tap(xi + 1, yi + 1),
                wx,
                wy,
            )
        }
    }
}

/// Pixels from fraction `g` (in `[0, 65536)`) while `g + d * i` stays in
/// `[0, 65536)`: the largest such `i`, plus one. `inv` is `1 / d`; the quotient it
/// gives is corrected to the exact one (no integer division per run).
#[inline(always)]
fn run_steps(g: i64, d: i64, inv: f64) -> usize {
    if d == 0 {
        return usize::MAX;
    }
    // The largest t >= 0 with 0 <= g + d t <= 65535.
    let room = if d > 0 { 65535 - g } else { g };
    let mut t = (room as f64 * inv.abs()) as i64;
    let ad = d.abs();
    while t > 0 && ad * t > room {
        t -= 1;
    }
    while ad * (t + 1) <= room {
        t += 1;
    }
    t as usize + 1
}

/// The fast part of a row: `out[k]` is output pixel `x0 + k`, every source position
/// has its four neighbours inside the image.
#[inline(always)]
fn fast_row(src: &ImageView<'_, u8>, s: &Setup, (fx0, fy0): (i64, i64), out: &mut [u8], x0: usize) {
    let n = out.len();
    let (dgx, dgy) = (s.dgx, s.dgy);
    let mut k = 0usize;
    while k < n {
        let x = (x0 + k) as i64;
        let fx = fx0 + s.ax * x;
        let fy = fy0 + s.ay * x;
        let (xi, yi) = ((fx >> 16) as usize, (fy >> 16) as usize);
        let gx = fx & 0xffff;
        let gy = fy & 0xffff;
        // Pixels while the fractions stay in [0, 1): the run's length.
        let len = run_steps(gx, dgx, s.inv_dgx)
            .min(run_steps(gy, dgy, s.inv_dgy))
            .min(n - k);
        let (r0, r1) = (src.row(yi), src.row(yi + 1));
        let run = &mut out[k..k + len];
        let top = &r0[xi..xi + len + 1];
        let bot = &r1[xi..xi + len + 1];
        // |dgx|, |dgy| < 65536 whenever len > 1, and the fractions stay in [0, 65536).
        if len >= LANES {
            run_blocks(
                top,
                bot,
                run,
                (gx as i32, dgx as i32),
                (gy as i32, dgy as i32),
                (&s.ox, &s.oy),
            );
        } else {
            for (i, o) in run.iter_mut().enumerate() {
                let gx = (gx + dgx * i as i64) as u32;
                let gy = (gy + dgy * i as i64) as u32;
                *o = bilinear(top[i], top[i + 1], bot[i], bot[i + 1], gx >> 8, gy >> 8);
            }
        }
        k += len;
    }
}

/// The reference's 8-bit-weight bilinear interpolation (weights 0..=255 of 256).
#[inline(always)]
fn bilinear(a: u8, b: u8, c: u8, d: u8, wx: u32, wy: u32) -> u8 {
    let top = a as u32 * (256 - wx) + b as u32 * wx;
    let bot = c as u32 * (256 - wx) + d as u32 * wx;
    ((top * (256 - wy) + bot * wy + 32768) >> 16) as u8
}

/// [`bilinear`] in 16-bit arithmetic (for 16-bit vector lanes): the vertical step is
/// split into the high and low bytes of the horizontal results, `v = 256 h + l`, so
/// that no intermediate exceeds 16 bits; the result is exactly [`bilinear`]'s.
///
/// Each blend `p (256 - w) + q w` is computed as `256 p + (q - p) w` in wrapping
/// 16-bit arithmetic (one multiplication): the true value lies in `[0, 65536)`, so
/// the wrapped one equals it.
#[inline(always)]
fn bilinear16(a: u8, b: u8, c: u8, d: u8, wx: u16, wy: u16) -> u8 {
    let blend = |p: u16, q: u16, w: u16| (p << 8).wrapping_add(q.wrapping_sub(p).wrapping_mul(w));
    let top = blend(a as u16, b as u16, wx);
    let bot = blend(c as u16, d as u16, wx);
    let hi = blend(top >> 8, bot >> 8, wy);
    let lo = blend(top & 255, bot & 255, wy);
    // (256 hi + lo + 32768) >> 16, and the sum below stays under 65536 because the
    // result is at most 255.
    ((hi + (lo >> 8) + 128) >> 8) as u8
}

/// A run of at least [`LANES`] pixels in blocks; the last block overlaps the one
/// before it (recomputing a few pixels identically). The fractions stay in
/// `[0, 65536)` over the run, so they are exact in wrapping 16-bit arithmetic.
#[inline(always)]
fn run_blocks(
    top: &[u8],
    bot: &[u8],
    out: &mut [u8],
    (gx, dgx): (i32, i32),
    (gy, dgy): (i32, i32),
    (ox, oy): (&[u16; LANES], &[u16; LANES]),
) {
    let n = out.len();
    let mut k = 0;
    loop {
        let start = k.min(n - LANES);
        let bx = (gx + dgx * start as i32) as u16;
        let by = (gy + dgy * start as i32) as u16;
        let (Ok(t0), Ok(t1), Ok(b0), Ok(b1), Ok(o)) = (
            <&[u8; LANES]>::try_from(&top[start..start + LANES]),
            <&[u8; LANES]>::try_from(&top[start + 1..start + 1 + LANES]),
            <&[u8; LANES]>::try_from(&bot[start..start + LANES]),
            <&[u8; LANES]>::try_from(&bot[start + 1..start + 1 + LANES]),
            <&mut [u8; LANES]>::try_from(&mut out[start..start + LANES]),
        ) else {
            return;
        };
        for i in 0..LANES {
            let wx = bx.wrapping_add(ox[i]) >> 8;
            let wy = by.wrapping_add(oy[i]) >> 8;
            o[i] = bilinear16(t0[i], t1[i], b0[i], b1[i], wx, wy);
        }
        if start + LANES >= n {
            return;
        }
        k = start + LANES;
    }
}

/// The per-pixel reference the fast warp is tested against (the previous
/// implementation, unchanged).
#[cfg(test)]
pub(super) fn warp_reference(
    src: &ImageView<'_, u8>,
    src_from_dst: &Similarity,
    dst: &mut ImageViewMut<'_, u8>,
    fill: u8,
    border: Border,
) {
    let (sw, sh) = src.size();
    let (dw, dh) = dst.size();
    if dw == 0 || dh == 0 {
        return;
    }
    if sw < 2 || sh < 2 || !src_from_dst.is_finite() {
        dst.fill(fill);
        return;
    }
    let m = src_from_dst;
    let ax = (m.a * ONE).round() as i64;
    let ay = (m.b * ONE).round() as i64;
    let ((lo_x, hi_x), (lo_y, hi_y)) = valid_ranges(sw, sh, border);
    let fast_x = (0, ((sw - 1) as i64) << 16);
    let fast_y = (0, ((sh - 1) as i64) << 16);
    for y in 0..dh {
        let (x0, y0) = m.apply(0.0, y as f64);
        let fx0 = (x0 * ONE).round() as i64;
        let fy0 = (y0 * ONE).round() as i64;
        let inside = |x: i64| {
            let (fx, fy) = (fx0 + ax * x, fy0 + ay * x);
            (fast_x.0..fast_x.1).contains(&fx) && (fast_y.0..fast_y.1).contains(&fy)
        };
        let (mut xa, mut xb) = clip_range((fx0, ax), (fy0, ay), fast_x, fast_y, dw);
        while xa <= xb && !inside(xa) {
            xa += 1;
        }
        while xb >= xa && !inside(xb) {
            xb -= 1;
        }
        let out = dst.row_mut(y);
        for (x, o) in out.iter_mut().enumerate() {
            let fx = fx0 + ax * x as i64;
            let fy = fy0 + ay * x as i64;
            let xs = x as i64;
            *o = if xa <= xs && xs <= xb {
                let (xi, yi) = ((fx >> 16) as usize, (fy >> 16) as usize);
                let (r0, r1) = (src.row(yi), src.row(yi + 1));
                let wx = ((fx >> 8) & 0xff) as u32;
                let wy = ((fy >> 8) & 0xff) as u32;
                bilinear(r0[xi], r0[xi + 1], r1[xi], r1[xi + 1], wx, wy)
            } else if fx < lo_x || fx >= hi_x || fy < lo_y || fy >= hi_y {
                fill
            } else {
                edge_sample(src, fx, fy, fill, border)
            };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::SplitMix64;

    #[test]
    fn run_steps_is_the_integer_quotient() {
        let mut rng = SplitMix64::new(8);
        for k in 0..20000 {
            let g = (rng.next_u64() % 65536) as i64;
            let d = match k % 4 {
                0 => (rng.next_u64() % 65536) as i64 - 32768,
                1 => (rng.next_u64() % 600) as i64 - 300,
                2 => (rng.next_u64() % 400_000) as i64 - 200_000,
                _ => [1, -1, 65535, -65535, 65536, -65536, 2, -2][k / 4 % 8],
            };
            let inv = if d == 0 { 0.0 } else { 1.0 / d as f64 };
            let want = match d {
                0 => usize::MAX,
                d if d > 0 => ((65535 - g) / d) as usize + 1,
                d => (g / -d) as usize + 1,
            };
            assert_eq!(run_steps(g, d, inv), want, "g {g} d {d}");
        }
    }

    #[test]
    fn sixteen_bit_bilinear_is_exact() {
        let mut rng = SplitMix64::new(5);
        for wx in 0..256u16 {
            for wy in 0..256u16 {
                for k in 0..8 {
                    let v = rng.next_u64();
                    let [a, b, c, d] = if k == 0 {
                        [255; 4]
                    } else {
                        [v as u8, (v >> 8) as u8, (v >> 16) as u8, (v >> 24) as u8]
                    };
                    let want = bilinear(a, b, c, d, wx as u32, wy as u32);
                    assert_eq!(
                        bilinear16(a, b, c, d, wx, wy),
                        want,
                        "{a} {b} {c} {d} {wx} {wy}"
                    );
                }
            }
        }
    }
}
