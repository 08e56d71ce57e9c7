//! Lane-parallel sub-pixel estimation of a strip row: [`GridFit`](super::GridFit) (the
//! scalar definition) computed for [`LANES`] columns at once with selects instead of
//! branches, so it compiles to vector code.

use super::sad::{LANES, RowWinner};

/// Thresholds and scale of the output.
#[derive(Clone, Copy, Debug)]
pub(super) struct Limits {
    /// Largest accepted best SAD.
    pub max_sad: f32,
    /// Smallest accepted confidence.
    pub min_conf: f32,
    /// Velocity scale (the subsampling factor).
    pub scale: f32,
}

/// One output row's slices from the strip's first column (`sw` long).
pub(super) struct RowOut<'a> {
    pub u: &'a mut [f32],
    pub v: &'a mut [f32],
    pub valid: &'a mut [u8],
    pub conf: &'a mut [f32],
}

/// Writes the flow of the `sw` columns of a strip row from their winners.
#[allow(unsafe_code)]
pub(super) fn estimate_row(
    side: usize,
    win: &RowWinner<'_>,
    sw: usize,
    lim: Limits,
    out: RowOut<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: `estimate_avx2` only requires the AVX2 instruction set, and the CPU
            // has just been checked to support it. It is the same safe code as
            // `estimate_generic`, compiled with 256-bit vectors.
            unsafe { estimate_avx2(side, win, sw, lim, out) };
            return;
        }
    }
    estimate_generic(side, win, sw, lim, out);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn estimate_avx2(side: usize, win: &RowWinner<'_>, sw: usize, lim: Limits, out: RowOut<'_>) {
    estimate_generic(side, win, sw, lim, out);
}

#[inline(always)]
pub(super) fn estimate_generic(
    side: usize,
    win: &RowWinner<'_>,
    sw: usize,
    lim: Limits,
    out: RowOut<'_>,
) {
    match side {
        3 => rows::<3>(win, sw, lim, out),
        _ => rows::<5>(win, sw, lim, out),
    }
}

#[inline(always)]
fn rows<const SIDE: usize>(win: &RowWinner<'_>, sw: usize, lim: Limits, out: RowOut<'_>) {
    let n = (SIDE * SIDE) as f32;
    for c in 0..sw.div_ceil(LANES) {
        let c0 = c * LANES;
        let mut fx = [[u16::MAX; LANES]; SIDE];
        let mut fy = [[u16::MAX; LANES]; SIDE];
        let mut sum = [0u32; LANES];
        for (iy, fy) in fy.iter_mut().enumerate() {
            for (ix, fx) in fx.iter_mut().enumerate() {
                let at = (iy * SIDE + ix) * win.strip + c0;
                let g = &win.grid[at..at + LANES];
                for l in 0..LANES {
                    fx[l] = fx[l].min(g[l]);
                    fy[l] = fy[l].min(g[l]);
                    sum[l] += u32::from(g[l]);
                }
            }
        }
        let fxf = fx.map(|a| a.map(f32::from));
        let fyf = fy.map(|a| a.map(f32::from));
        let (px, qx) = axis::<SIDE>(&fxf, &fyf);
        let (py, qy) = axis::<SIDE>(&fyf, &fxf);
        let delay = &win.delay[c0..c0 + LANES];
        let (mut u, mut v, mut valid, mut conf) =
            ([0f32; LANES], [0f32; LANES], [0u8; LANES], [0f32; LANES]);
        for l in 0..LANES {
            let mut best = fxf[0][l];
            for f in &fxf[1..] {
                best = best.min(f[l]);
            }
            // Exact integers in f32 (below 2^24), so one rounding each.
            let s = sum[l] as f32;
            let cf = if s > 0.0 { (s - n * best) / s } else { 0.0 };
            let ok = !(best > lim.max_sad || cf < lim.min_conf);
            let k = f32::from(delay[l]);
            conf[l] = cf;
            valid[l] = u8::from(ok);
            u[l] = if ok {
                px[l] * lim.scale / (qx[l] * k)
            } else {
                0.0
            };
            v[l] = if ok {
                py[l] * lim.scale / (qy[l] * k)
            } else {
                0.0
            };
        }
        let m = LANES.min(sw - c0);
        out.u[c0..c0 + m].copy_from_slice(&u[..m]);
        out.v[c0..c0 + m].copy_from_slice(&v[..m]);
        out.valid[c0..c0 + m].copy_from_slice(&valid[..m]);
        out.conf[c0..c0 + m].copy_from_slice(&conf[..m]);
    }
}

/// The minimum of lane `l` of the profile `f`, its index (the first) and the samples
/// either side of it (for a minimum on the edge, the two ends of the profile).
#[inline(always)]
fn minimum<const SIDE: usize>(f: &[[f32; LANES]; SIDE], l: usize) -> (f32, usize, f32, f32) {
    let mut s0 = f[0][l];
    let mut w = 0;
    for (i, fi) in f.iter().enumerate().skip(1) {
        if fi[l] < s0 {
            s0 = fi[l];
            w = i;
        }
    }
    let (mut minus, mut plus) = (f[0][l], f[SIDE - 1][l]);
    for i in 1..SIDE - 1 {
        if w == i {
            minus = f[i - 1][l];
            plus = f[i + 1][l];
        }
    }
    (s0, w, minus, plus)
}

/// [`GridFit::axis`](super::GridFit) for every lane of the profiles `f`, with `other`
/// the profiles of the other axis: the sub-pixel position as a numerator and a positive
/// denominator (exact integers or halves), without dividing.
#[inline(always)]
fn axis<const SIDE: usize>(
    f: &[[f32; LANES]; SIDE],
    other: &[[f32; LANES]; SIDE],
) -> ([f32; LANES], [f32; LANES]) {
    let r = (SIDE / 2) as f32;
    let mut num_out = [0f32; LANES];
    let mut den_out = [1f32; LANES];
    for l in 0..LANES {
        let (s0, w, minus, plus) = minimum(f, l);
        // The other axis's share of the SADs (see `GridFit::floor`).
        let (o0, ow, ominus, oplus) = minimum(other, l);
        let fl = if ow > 0 && ow < SIDE - 1 {
            (0.5 * (ominus - oplus).abs()).min(o0)
        } else {
            0.0
        };
        let d = w as f32 - r;
        // Inside: the V through the neighbours.
        let den_in = 2.0 * (minus.max(plus) - s0);
        let ok_in = s0 > 0.0 && den_in > 0.0;
        let num_in = minus - plus;
        // On the edge.
        let left = w == 0;
        let (dir, inner, far) = if left {
            (-1.0f32, f[1][l], f[2][l])
        } else {
            (1.0f32, f[SIDE - 2][l], f[SIDE - 3][l])
        };
        let slope = far - inner;
        let beyond = slope > 0.0 && inner - s0 >= slope;
        // Without the other axis's share of the SADs.
        let e0 = s0 - fl;
        let ok_edge = e0 > 0.0 && inner > s0;
        let num_edge = if beyond { dir * e0 } else { -dir * e0 };
        let den_edge = if beyond { inner - s0 } else { inner + e0 - fl };
        let edge = left || w == SIDE - 1;
        let (num, den, ok) = if edge {
            (num_edge, den_edge, ok_edge)
        } else {
            (num_in, den_in, ok_in)
        };
        let (num, den) = if ok { (num, den) } else { (0.0, 1.0) };
        let half = 0.5 * den;
        num_out[l] = d * den + num.max(-half).min(half);
        den_out[l] = den;
    }
    (num_out, den_out)
}
