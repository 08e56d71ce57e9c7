//! The SAD search with bands of rows as the SIMD lanes (x86_64, SSE4.1): the same
//! integer winners as [`sad::row_generic`](super::sad), with running sums in both
//! directions and no shuffles.
//!
//! The output rows are cut into 8 bands of `b = ceil(h / 8)` rows; lane `l` of every
//! vector is band `l`, so band row `i` is output row `l * b + i` in lane `l`. Each frame
//! is stored once more, interleaved: the 8 bytes of (band row `t`, padded column `x`) are
//! the pixels of padded rows `l * b + t`, one 8-byte load per pixel position and frame.
//! With the lanes across rows, both box-sum directions become plain running sums:
//! - vertical: per map and column, the sum over the patch rows (`V`), updated per band
//!   row by adding the entering row's `|cur - prev|` and taking off the leaving row's;
//! - horizontal: per map, the patch sum `H` moving along the row, one column sum added
//!   and one taken off per step.
//!
//! Per output column, the minimum over each delay's grid and the running best delay
//! stay in registers; the grid of the winner is picked from the patch sums at the end of
//! the column. The winners go to a buffer indexed `x * 8 + lane`, the sub-pixel fit runs
//! on it unchanged, and the flow is scattered back to the output rows.

#![allow(unsafe_code)]

use std::arch::x86_64::{
    __m128i, _mm_add_epi16, _mm_blendv_epi8, _mm_cmpeq_epi16, _mm_cvtepu8_epi16, _mm_loadl_epi64,
    _mm_loadu_si128, _mm_max_epu16, _mm_min_epu16, _mm_movemask_epi8, _mm_set1_epi16,
    _mm_setzero_si128, _mm_storeu_si128, _mm_sub_epi16, _mm_unpackhi_epi8, _mm_unpackhi_epi16,
    _mm_unpackhi_epi32, _mm_unpacklo_epi8, _mm_unpacklo_epi16, _mm_unpacklo_epi32, _mm_xor_si128,
};

use super::MAX_TEMPORAL_DEPTH;
use super::estimate::{self, Limits, RowOut};
use super::sad::{Geometry, RowWinner};
use crate::flow::Flow;
use crate::image::Image;

/// Lanes: bands of rows.
pub(super) const L: usize = 8;
/// Most maps: 10 delays times a 5x5 grid.
const MAX_MAPS: usize = MAX_TEMPORAL_DEPTH * 25;

/// Whether this CPU runs the band kernel.
pub(super) fn usable() -> bool {
    std::is_x86_feature_detected!("sse4.1")
}

/// Columns `x..x + 16` of the 8 rows `src`, interleaved: `out[c * 8 + l] = src[l][x + c]`.
fn transpose_8x16(src: &[&[u8]; L], x: usize, out: &mut [u8; 16 * L]) {
    let rows: [&[u8; 16]; L] = std::array::from_fn(|l| {
        src[l][x..x + 16]
            .try_into()
            .unwrap_or_else(|_| unreachable!("16 columns"))
    });
    // SAFETY: SSE2 is part of x86_64; the loads and stores are of whole arrays.
    unsafe {
        let r: [__m128i; L] = std::array::from_fn(|l| _mm_loadu_si128(rows[l].as_ptr().cast()));
        let lo: [__m128i; 4] = std::array::from_fn(|j| _mm_unpacklo_epi8(r[2 * j], r[2 * j + 1]));
        let hi: [__m128i; 4] = std::array::from_fn(|j| _mm_unpackhi_epi8(r[2 * j], r[2 * j + 1]));
        let o = out.as_mut_ptr().cast::<__m128i>();
        for (h, pairs) in [lo, hi].iter().enumerate() {
            let a = _mm_unpacklo_epi16(pairs[0], pairs[1]);
            let b = _mm_unpackhi_epi16(pairs[0], pairs[1]);
            let c = _mm_unpacklo_epi16(pairs[2], pairs[3]);
            let d = _mm_unpackhi_epi16(pairs[2], pairs[3]);
            _mm_storeu_si128(o.add(4 * h), _mm_unpacklo_epi32(a, c));
            _mm_storeu_si128(o.add(4 * h + 1), _mm_unpackhi_epi32(a, c));
            _mm_storeu_si128(o.add(4 * h + 2), _mm_unpacklo_epi32(b, d));
            _mm_storeu_si128(o.add(4 * h + 3), _mm_unpackhi_epi32(b, d));
        }
    }
}

/// The interleaved frames and the buffers of the band kernel.
#[derive(Clone, Debug, Default)]
pub(super) struct Bands {
    /// Output rows per band.
    b: usize,
    /// Band rows stored per frame: `b + 2 pad`.
    rows: usize,
    pw: usize,
    ph: usize,
    /// Per ring slot, the interleaved frame (`(t * pw + x) * L + lane`).
    frames: Vec<Vec<u8>>,
    /// Column sums, per column (the first a zero column) then map, `L` lanes each.
    v: Vec<u16>,
    /// Patch sums per map.
    h: Vec<u16>,
    delay: Vec<u16>,
    grid: Vec<u16>,
    u: Vec<f32>,
    vv: Vec<f32>,
    valid: Vec<u8>,
    conf: Vec<f32>,
}

impl Bands {
    /// Buffers for `slots` frames of `height` output rows, padded `pw x ph`, searched
    /// with `geo` in strips of `strip` columns.
    pub fn new(
        slots: usize,
        height: usize,
        pw: usize,
        ph: usize,
        geo: &Geometry,
        strip: usize,
    ) -> Self {
        let b = height.div_ceil(L);
        let rows = b + (ph - height);
        let maps = geo.depth * geo.offsets;
        let n = strip * L;
        Self {
            b,
            rows,
            pw,
            ph,
            frames: vec![vec![0; rows * pw * L]; slots],
            v: vec![0; (strip + geo.patch) * maps * L],
            h: vec![0; maps * L],
            delay: vec![0; n],
            grid: vec![0; geo.offsets * n],
            u: vec![0.0; n],
            vv: vec![0.0; n],
            valid: vec![0; n],
            conf: vec![0.0; n],
        }
    }

    /// Interleaves the padded frame `plain` into slot `slot`.
    pub fn store(&mut self, slot: usize, plain: &[u8]) {
        let (b, pw, ph) = (self.b, self.pw, self.ph);
        let dst = &mut self.frames[slot];
        for t in 0..self.rows {
            let src: [&[u8]; L] = std::array::from_fn(|l| {
                let y = (l * b + t).min(ph - 1);
                &plain[y * pw..(y + 1) * pw]
            });
            let out = &mut dst[t * pw * L..(t + 1) * pw * L];
            let vec_cols = pw / 16 * 16;
            for x in (0..vec_cols).step_by(16) {
                let block: &mut [u8; 16 * L] = (&mut out[x * L..(x + 16) * L])
                    .try_into()
                    .unwrap_or_else(|_| unreachable!("a 128-byte block"));
                transpose_8x16(&src, x, block);
            }
            for (x, px) in out.chunks_exact_mut(L).enumerate().skip(vec_cols) {
                for (l, p) in px.iter_mut().enumerate() {
                    *p = src[l][x];
                }
            }
        }
    }

    /// The flow of the frames in the ring slots `ages` (age 0 the newest) into `out`
    /// and `conf` (`w x h`, already sized), in strips of `strip` columns.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        g: &Geometry,
        ages: &[usize; MAX_TEMPORAL_DEPTH + 1],
        (w, h): (usize, usize),
        strip: usize,
        lim: Limits,
        out: &mut Flow,
        conf: &mut Image<f32>,
    ) {
        assert!(usable());
        let n = strip * L;
        let mut x0 = 0;
        while x0 < w {
            let sw = strip.min(w - x0);
            for i in 0..self.b {
                // SAFETY: SSE4.1 is available (asserted above); `row` checks its bounds.
                unsafe {
                    match g.offsets {
                        9 => self.row::<3>(g, ages, i, x0, sw),
                        _ => self.row::<5>(g, ages, i, x0, sw),
                    }
                }
                let win = RowWinner {
                    delay: &mut self.delay,
                    grid: &mut self.grid,
                    strip: n,
                };
                let row = RowOut {
                    u: &mut self.u,
                    v: &mut self.vv,
                    valid: &mut self.valid,
                    conf: &mut self.conf,
                };
                estimate::estimate_row(g.side, &win, sw * L, lim, row);
                for l in 0..L {
                    let y = l * self.b + i;
                    if y >= h {
                        break;
                    }
                    let at = |x: usize| x * L + l;
                    for (x, d) in out.u.row_mut(y)[x0..x0 + sw].iter_mut().enumerate() {
                        *d = self.u[at(x)];
                    }
                    for (x, d) in out.v.row_mut(y)[x0..x0 + sw].iter_mut().enumerate() {
                        *d = self.vv[at(x)];
                    }
                    for (x, d) in out.valid.row_mut(y)[x0..x0 + sw].iter_mut().enumerate() {
                        *d = self.valid[at(x)];
                    }
                    for (x, d) in conf.row_mut(y)[x0..x0 + sw].iter_mut().enumerate() {
                        *d = self.conf[at(x)];
                    }
                }
            }
            x0 += sw;
        }
    }

    /// The winners of band row `i`, columns `x0..x0 + sw`, into `delay` and `grid`
    /// (index `x * L + lane`), updating the column sums (`i == 0` starts them afresh).
    ///
    /// # Safety
    /// The CPU must support SSE4.1.
    #[target_feature(enable = "ssse3,sse4.1")]
    unsafe fn row<const SIDE: usize>(
        &mut self,
        g: &Geometry,
        ages: &[usize; MAX_TEMPORAL_DEPTH + 1],
        i: usize,
        x0: usize,
        sw: usize,
    ) {
        const MAX_ROWS: usize = MAX_TEMPORAL_DEPTH * 5;
        let n = SIDE * SIDE;
        let (pw, r, p, depth) = (self.pw, g.r, g.patch, g.depth);
        let maps = depth * n;
        let cols = sw + p - 1;
        let gstride = self.delay.len();
        // Every pointer formed below is inside these bounds.
        assert!(n == g.offsets && SIDE == 2 * r + 1 && depth * SIDE <= MAX_ROWS);
        assert!(maps <= MAX_MAPS && sw * L <= gstride);
        assert!(self.v.len() >= (cols + 1) * maps * L && self.h.len() >= maps * L);
        assert!(self.grid.len() >= n * gstride);
        assert!(i + 2 * r + p - 1 < self.rows && x0 + sw + p - 2 + 2 * r < pw);
        for &slot in &ages[..=depth] {
            assert!(self.frames[slot].len() >= self.rows * pw * L);
        }
        let cx = x0 + r;
        let (tin, tout) = if i == 0 {
            (r, r)
        } else {
            (i + r + p - 1, i - 1 + r)
        };
        let px = |t: usize, x: usize| (t * pw + x) * L;
        let cur = self.frames[ages[0]].as_ptr();
        // Per delay and grid row, the previous frame under column `cx` of the rows
        // entering and leaving, at the first grid column (`dx = -r`); grid column `j`
        // is `j * L` bytes before it.
        let mut pin = [cur; MAX_ROWS];
        let mut pout = [cur; MAX_ROWS];
        for (k, &slot) in ages.iter().enumerate().take(depth + 1).skip(1) {
            let prev = self.frames[slot].as_ptr();
            for dyi in 0..SIDE {
                // Row `t - dy`, `dy = dyi - r`.
                let ti = tin + r - dyi;
                let to = tout + r - dyi;
                let at = (k - 1) * SIDE + dyi;
                // SAFETY: inside the frame (rows and columns bounded above).
                unsafe {
                    pin[at] = prev.add(px(ti, cx + r));
                    pout[at] = prev.add(px(to, cx + r));
                }
            }
        }
        let ld8 = |q: *const u8| -> __m128i {
            // SAFETY: every `q` is a pixel position inside a frame: 8 readable bytes.
            unsafe { _mm_cvtepu8_epi16(_mm_loadl_epi64(q.cast())) }
        };
        let ad = |a: __m128i, b: __m128i| _mm_sub_epi16(_mm_max_epu16(a, b), _mm_min_epu16(a, b));
        let vb = self.v.as_mut_ptr();
        let hb = self.h.as_mut_ptr();
        // Column `c` of the patch window is slot `c + 1` (slot 0 stays zero).
        let vcol = |c: usize| (c + 1) * maps * L;
        // SAFETY (of the raw accesses): column slots up to `cols`, maps below `maps`,
        // frame positions inside the checked rows and columns, grid and delay indices
        // below `sw * L` per offset.
        unsafe {
            let ld = |q: *const u16| _mm_loadu_si128(q.cast());
            let st = |q: *mut u16, v: __m128i| _mm_storeu_si128(q.cast(), v);
            if i == 0 {
                for m in 0..maps {
                    st(vb.add(m * L), _mm_setzero_si128());
                }
                for c in 0..cols {
                    let col = c * L;
                    let q = vb.add(vcol(c));
                    for k in 0..depth {
                        // The grid's sums as independent chains.
                        let mut acc = [[_mm_setzero_si128(); SIDE]; SIDE];
                        for j in 0..p {
                            let a = ld8(cur.add(px(tin + j, cx) + col));
                            for (dyi, row) in acc.iter_mut().enumerate() {
                                let b = pin[k * SIDE + dyi].add(j * pw * L + col);
                                for (dxi, s) in row.iter_mut().enumerate() {
                                    *s = _mm_add_epi16(*s, ad(a, ld8(b.sub(dxi * L))));
                                }
                            }
                        }
                        for (dyi, row) in acc.iter().enumerate() {
                            for (dxi, &s) in row.iter().enumerate() {
                                st(q.add(((k * SIDE + dyi) * SIDE + dxi) * L), s);
                            }
                        }
                    }
                }
            }
            let cin = cur.add(px(tin, cx));
            let cout = cur.add(px(tout, cx));
            let update = |c: usize| {
                let col = c * L;
                let (ci, co) = (ld8(cin.add(col)), ld8(cout.add(col)));
                let q = vb.add(vcol(c));
                for kd in 0..depth * SIDE {
                    let (bi, bo) = (pin[kd].add(col), pout[kd].add(col));
                    for dxi in 0..SIDE {
                        let d = _mm_sub_epi16(
                            ad(ci, ld8(bi.sub(dxi * L))),
                            ad(co, ld8(bo.sub(dxi * L))),
                        );
                        let at = q.add((kd * SIDE + dxi) * L);
                        st(at, _mm_add_epi16(ld(at), d));
                    }
                }
            };
            // The first `p - 1` columns, and the patch sums over them.
            for m in 0..maps {
                st(hb.add(m * L), _mm_setzero_si128());
            }
            for c in 0..p - 1 {
                if i > 0 {
                    update(c);
                }
                let q = vb.add(vcol(c));
                for m in 0..maps {
                    let at = hb.add(m * L);
                    st(at, _mm_add_epi16(ld(at), ld(q.add(m * L))));
                }
            }
            let ones = _mm_set1_epi16(-1);
            let delay_out = self.delay.as_mut_ptr();
            let grid_out = self.grid.as_mut_ptr();
            for x in 0..sw {
                let c = x + p - 1;
                let col = c * L;
                let running = i > 0;
                let (ci, co) = if running {
                    (ld8(cin.add(col)), ld8(cout.add(col)))
                } else {
                    (ones, ones)
                };
                let qn = vb.add(vcol(c));
                // Column `x - 1`, leaving the window (slot `x`; slot 0 is zero).
                let qo = vb.add(x * maps * L);
                let mut best = ones;
                let mut delay = _mm_setzero_si128();
                let mut m = 0;
                for k in 1..=depth {
                    let mut mk = ones;
                    for dyi in 0..SIDE {
                        let kd = (k - 1) * SIDE + dyi;
                        let (bi, bo) = (pin[kd].add(col), pout[kd].add(col));
                        for dxi in 0..SIDE {
                            let at = qn.add(m * L);
                            let mut vn = ld(at);
                            if running {
                                let d = _mm_sub_epi16(
                                    ad(ci, ld8(bi.sub(dxi * L))),
                                    ad(co, ld8(bo.sub(dxi * L))),
                                );
                                vn = _mm_add_epi16(vn, d);
                                st(at, vn);
                            }
                            let hm = hb.add(m * L);
                            let s = _mm_sub_epi16(_mm_add_epi16(ld(hm), vn), ld(qo.add(m * L)));
                            st(hm, s);
                            mk = _mm_min_epu16(mk, s);
                            m += 1;
                        }
                    }
                    let nb = _mm_min_epu16(mk, best);
                    let improved = _mm_xor_si128(_mm_cmpeq_epi16(nb, best), ones);
                    best = nb;
                    delay = _mm_blendv_epi8(delay, _mm_set1_epi16(k as i16), improved);
                }
                let o = x * L;
                st(delay_out.add(o), delay);
                // The grid of each lane's winning delay: a blend per delay that won in
                // some lane (a plain copy where it won in all).
                for k in 1..=depth {
                    let mask = _mm_cmpeq_epi16(delay, _mm_set1_epi16(k as i16));
                    let bits = _mm_movemask_epi8(mask);
                    if bits == 0 {
                        continue;
                    }
                    let hk = hb.add((k - 1) * n * L);
                    for oi in 0..n {
                        let s = ld(hk.add(oi * L));
                        let at = grid_out.add(oi * gstride + o);
                        let v = if bits == 0xffff {
                            s
                        } else {
                            _mm_blendv_epi8(ld(at), s, mask)
                        };
                        st(at, v);
                    }
                }
            }
        }
    }
}
