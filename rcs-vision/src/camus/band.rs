//! The SAD search with bands of rows as the SIMD lanes (x86_64, SSE4.1; AVX2 encoding
//! where the CPU has it): the same integer winners as [`sad::row_generic`](super::sad),
//! with running sums in both directions and no shuffles.
//!
//! The output rows are cut into 8 bands of `b = ceil(h / 8)` rows; lane `l` of every
//! vector is band `l`, so band row `i` is output row `l * b + i` in lane `l`. Each frame
//! is stored once more as *pairs*: the 16 bytes of (band row `t`, padded column `x`) are,
//! per lane, the pixel of the row entering a patch column at band row `t` and the one
//! leaving it (`p` rows above). One 16-byte load, one u8 absolute difference and one
//! `pmaddubsw` by `(1, -1)` give the change of the vertical patch sum of 8 lanes.
//! With the lanes across rows, both box-sum directions become plain running sums:
//! - vertical: per map and column, the sum over the patch rows (`V`, in memory),
//!   updated per band row by the entering row's `|cur - prev|` minus the leaving row's
//!   (the first `p` rows only add, multiplier `(1, 0)`);
//! - horizontal: per map, the patch sum `H` moving along the row (in registers), one
//!   column sum added and one taken off per step.
//!
//! The loop runs per band row, then per delay (the grid's `H` stay in registers), then
//! along the row; the running best SAD, delay and grid of each output column are kept in
//! memory across the delays and updated by blends (one block per column). The
//! sub-pixel fit runs on these blocks with 128-bit selects (the same values as
//! `estimate.rs`), and the flow is scattered back to the output rows.

#![allow(unsafe_code)]

use std::arch::x86_64::*;

use super::MAX_TEMPORAL_DEPTH;
use super::estimate::Limits;
use super::sad::Geometry;
use crate::flow::Flow;
use crate::image::Image;

/// Lanes: bands of rows.
pub(super) const L: usize = 8;
/// Bytes per pair position: (entering, leaving) per lane.
const PL: usize = 2 * L;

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

/// Writes lane `l` of the values `src` (index `x * L + l`, `x < sw`) to row `l * b + i`
/// (those below `h`), columns `x0..x0 + sw`, of the `w x h` image `dst`, transposing
/// 4 x 4 blocks.
fn scatter(
    src: &[f32],
    sw: usize,
    dst: &mut [f32],
    (w, h): (usize, usize),
    b: usize,
    i: usize,
    x0: usize,
) {
    assert!(src.len() >= sw * L && dst.len() >= w * h && x0 + sw <= w);
    let whole = sw / 4 * 4;
    for half in 0..2 {
        let ys: [usize; 4] = std::array::from_fn(|j| (4 * half + j) * b + i);
        for x in (0..whole).step_by(4) {
            // SAFETY: SSE is part of x86_64; the loads are of `src[(x + c) * L + 4 half
            // ..][..4]` (below `sw * L`), the stores of rows checked below `h`, columns
            // `x0 + x .. x0 + x + 4 <= w`.
            unsafe {
                let a: [__m128; 4] =
                    std::array::from_fn(|c| _mm_loadu_ps(src.as_ptr().add((x + c) * L + 4 * half)));
                let t0 = _mm_unpacklo_ps(a[0], a[1]);
                let t1 = _mm_unpacklo_ps(a[2], a[3]);
                let t2 = _mm_unpackhi_ps(a[0], a[1]);
                let t3 = _mm_unpackhi_ps(a[2], a[3]);
                let r = [
                    _mm_movelh_ps(t0, t1),
                    _mm_movehl_ps(t1, t0),
                    _mm_movelh_ps(t2, t3),
                    _mm_movehl_ps(t3, t2),
                ];
                for (j, &y) in ys.iter().enumerate() {
                    if y < h {
                        _mm_storeu_ps(dst.as_mut_ptr().add(y * w + x0 + x), r[j]);
                    }
                }
            }
        }
        for (j, &y) in ys.iter().enumerate() {
            if y < h {
                for x in whole..sw {
                    dst[y * w + x0 + x] = src[x * L + 4 * half + j];
                }
            }
        }
    }
}

/// [`scatter`] for bytes, transposing 8 x 8 blocks.
fn scatter_u8(
    src: &[u8],
    sw: usize,
    dst: &mut [u8],
    (w, h): (usize, usize),
    b: usize,
    i: usize,
    x0: usize,
) {
    assert!(src.len() >= sw * L && dst.len() >= w * h && x0 + sw <= w);
    let whole = sw / 8 * 8;
    let ys: [usize; L] = std::array::from_fn(|l| l * b + i);
    for x in (0..whole).step_by(8) {
        // SAFETY: SSE2 is part of x86_64; the loads are of `src[(x + c) * L..][..8]`
        // (below `sw * L`), the stores of rows checked below `h`, columns
        // `x0 + x .. x0 + x + 8 <= w`.
        unsafe {
            let a: [__m128i; 8] =
                std::array::from_fn(|c| _mm_loadl_epi64(src.as_ptr().add((x + c) * L).cast()));
            let s0 = _mm_unpacklo_epi8(a[0], a[1]);
            let s1 = _mm_unpacklo_epi8(a[2], a[3]);
            let s2 = _mm_unpacklo_epi8(a[4], a[5]);
            let s3 = _mm_unpacklo_epi8(a[6], a[7]);
            let t0 = _mm_unpacklo_epi16(s0, s1);
            let t1 = _mm_unpackhi_epi16(s0, s1);
            let t2 = _mm_unpacklo_epi16(s2, s3);
            let t3 = _mm_unpackhi_epi16(s2, s3);
            // Lanes (2q, 2q + 1) in the low and high halves of `u[q]`.
            let u = [
                _mm_unpacklo_epi32(t0, t2),
                _mm_unpackhi_epi32(t0, t2),
                _mm_unpacklo_epi32(t1, t3),
                _mm_unpackhi_epi32(t1, t3),
            ];
            for (l, &y) in ys.iter().enumerate() {
                if y < h {
                    let v = u[l / 2];
                    let v = if l % 2 == 0 {
                        v
                    } else {
                        _mm_unpackhi_epi64(v, v)
                    };
                    _mm_storel_epi64(dst.as_mut_ptr().add(y * w + x0 + x).cast(), v);
                }
            }
        }
    }
    for (l, &y) in ys.iter().enumerate() {
        if y < h {
            for x in whole..sw {
                dst[y * w + x0 + x] = src[x * L + l];
            }
        }
    }
}

/// Byte pairs of two interleaved rows: `out[x * 16 + 2 l] = a[x * 8 + l]`,
/// `out[x * 16 + 2 l + 1] = b[x * 8 + l]`.
fn zip_rows(a: &[u8], b: &[u8], out: &mut [u8]) {
    let n = a.len() / L;
    assert!(b.len() == a.len() && out.len() == 2 * a.len());
    let whole = n / 2 * 2;
    // SAFETY: SSE2 is part of x86_64; every access is of 16 bytes at `x * 8` (x < whole,
    // x even) of `a` and `b` and at `x * 16` and `x * 16 + 16` of `out`, inside the
    // lengths asserted above.
    unsafe {
        for x in (0..whole).step_by(2) {
            let va = _mm_loadu_si128(a.as_ptr().add(x * L).cast());
            let vb = _mm_loadu_si128(b.as_ptr().add(x * L).cast());
            let o = out.as_mut_ptr().add(x * PL);
            _mm_storeu_si128(o.cast(), _mm_unpacklo_epi8(va, vb));
            _mm_storeu_si128(o.add(PL).cast(), _mm_unpackhi_epi8(va, vb));
        }
    }
    for x in whole..n {
        for l in 0..L {
            out[x * PL + 2 * l] = a[x * L + l];
            out[x * PL + 2 * l + 1] = b[x * L + l];
        }
    }
}

/// The pair frames and the buffers of the band kernel.
#[derive(Clone, Debug, Default)]
pub(super) struct Bands {
    /// Output rows per band.
    b: usize,
    /// Padded band rows of a frame: `b + 2 pad`.
    rows: usize,
    /// Pair rows stored per frame: `b + 2r + p - 1`.
    prows: usize,
    patch: usize,
    pw: usize,
    ph: usize,
    /// The interleaved rows of the frame being stored (`(t * pw + x) * L + lane`).
    plain: Vec<u8>,
    /// Per ring slot, the pair frame: pair row `q` holds padded band row `q` entering
    /// and row `q - p` leaving (zero for `q < p`), at `(q * pw + x) * PL + 2 lane`.
    pairs: Vec<Vec<u8>>,
    /// Per ring slot, the start-up pairs: row `q` holds padded band rows `q` and `q + 1`
    /// (both entering), so the start-up rows of the column sums go two at a time.
    doubles: Vec<Vec<u8>>,
    /// Rows of `doubles`: `2r + p - 2`.
    drows: usize,
    /// Column sums per delay, column and grid offset, `L` lanes each.
    v: Vec<u16>,
    /// The winners per output column `x`: best SAD so far, delay, then the SADs of
    /// the grid offsets, `L` lanes each (`(x * (N + 2) + field) * L + lane`).
    win: Vec<u16>,
    u: Vec<f32>,
    vv: Vec<f32>,
    valid: Vec<u8>,
    conf: Vec<f32>,
    /// Runs the SSE4.1 build even where the CPU has AVX2 (the tests check both).
    pub sse_only: bool,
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
        let prows = b + 2 * geo.r + geo.patch - 1;
        let drows = 2 * geo.r + geo.patch - 2;
        let maps = geo.depth * geo.offsets;
        let n = strip * L;
        Self {
            b,
            rows,
            prows,
            patch: geo.patch,
            pw,
            ph,
            plain: vec![0; rows * pw * L],
            pairs: vec![vec![0; prows * pw * PL]; slots],
            doubles: vec![vec![0; drows * pw * PL]; slots],
            drows,
            v: vec![0; (strip + geo.patch - 1) * maps * L],
            win: vec![0; (geo.offsets + 2) * n],
            u: vec![0.0; n],
            vv: vec![0.0; n],
            valid: vec![0; n],
            conf: vec![0.0; n],
            sse_only: false,
        }
    }

    /// Stores the padded frame `plain` as pairs in slot `slot`.
    pub fn store(&mut self, slot: usize, plain: &[u8]) {
        let (b, pw, ph) = (self.b, self.pw, self.ph);
        let row_len = pw * L;
        for t in 0..self.rows {
            let src: [&[u8]; L] = std::array::from_fn(|l| {
                let y = (l * b + t).min(ph - 1);
                &plain[y * pw..(y + 1) * pw]
            });
            let out = &mut self.plain[t * row_len..(t + 1) * row_len];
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
        let dst = &mut self.pairs[slot];
        let p = self.patch;
        // Rows below `p - 1` are only read through `doubles` (the start-up rows).
        for q in p - 1..self.prows {
            let out = &mut dst[q * row_len * 2..(q + 1) * row_len * 2];
            let entering = &self.plain[q * row_len..(q + 1) * row_len];
            if q >= p {
                let leaving = &self.plain[(q - p) * row_len..(q - p + 1) * row_len];
                zip_rows(entering, leaving, out);
            } else {
                for (o, &e) in out.chunks_exact_mut(2).zip(entering) {
                    o[0] = e;
                    o[1] = 0;
                }
            }
        }
        let dst = &mut self.doubles[slot];
        for q in 0..self.drows {
            let out = &mut dst[q * row_len * 2..(q + 1) * row_len * 2];
            let upper = &self.plain[q * row_len..(q + 1) * row_len];
            let lower = &self.plain[(q + 1) * row_len..(q + 2) * row_len];
            zip_rows(upper, lower, out);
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
        let avx2 = !self.sse_only && std::is_x86_feature_detected!("avx2");
        let p = g.patch as isize;
        let mut x0 = 0;
        while x0 < w {
            let sw = strip.min(w - x0);
            // The start-up rows `1 - p..0` (an even count: `p` is odd) two at a time,
            // from the double rows; then the output rows.
            let rows = (1 - p..0).step_by(2).chain(0..self.b as isize);
            for i in rows {
                // SAFETY: SSE4.1 (and AVX2 for the AVX2 build) is available (checked
                // above); `row` and `estimate` check their bounds.
                unsafe {
                    match (g.offsets, avx2) {
                        (9, true) => self.row_avx2::<3, 9>(g, ages, i, x0, sw, lim),
                        (9, false) => self.row_sse41::<3, 9>(g, ages, i, x0, sw, lim),
                        (_, true) => self.row_avx2::<5, 25>(g, ages, i, x0, sw, lim),
                        (_, false) => self.row_sse41::<5, 25>(g, ages, i, x0, sw, lim),
                    }
                }
                if i < 0 {
                    continue;
                }
                let i = i as usize;
                let (b, rows) = (self.b, h);
                scatter(&self.u, sw, out.u.as_mut_slice(), (w, rows), b, i, x0);
                scatter(&self.vv, sw, out.v.as_mut_slice(), (w, rows), b, i, x0);
                scatter(&self.conf, sw, conf.as_mut_slice(), (w, rows), b, i, x0);
                scatter_u8(
                    &self.valid,
                    sw,
                    out.valid.as_mut_slice(),
                    (w, rows),
                    b,
                    i,
                    x0,
                );
            }
            x0 += sw;
        }
    }

    /// [`Bands::row`] built for SSE4.1.
    ///
    /// # Safety
    /// The CPU must support SSE4.1.
    #[target_feature(enable = "ssse3,sse4.1")]
    unsafe fn row_sse41<const SIDE: usize, const N: usize>(
        &mut self,
        g: &Geometry,
        ages: &[usize; MAX_TEMPORAL_DEPTH + 1],
        i: isize,
        x0: usize,
        sw: usize,
        lim: Limits,
    ) {
        // SAFETY: the caller guarantees SSE4.1.
        unsafe {
            self.row::<SIDE, N>(g, ages, i, x0, sw);
            if i >= 0 {
                self.estimate::<SIDE, N, false>(sw, lim);
            }
        }
    }

    /// [`Bands::row`] built for AVX2 (the same 128-bit code, VEX encoded).
    ///
    /// # Safety
    /// The CPU must support AVX2.
    #[target_feature(enable = "avx2")]
    unsafe fn row_avx2<const SIDE: usize, const N: usize>(
        &mut self,
        g: &Geometry,
        ages: &[usize; MAX_TEMPORAL_DEPTH + 1],
        i: isize,
        x0: usize,
        sw: usize,
        lim: Limits,
    ) {
        // SAFETY: the caller guarantees AVX2 (which implies SSE4.1).
        unsafe {
            self.row::<SIDE, N>(g, ages, i, x0, sw);
            if i >= 0 {
                self.estimate::<SIDE, N, true>(sw, lim);
            }
        }
    }

    /// Band row `i` (from `1 - p`; rows below 0 only start the column sums) of the
    /// columns `x0..x0 + sw`: updates the column sums, and for `i >= 0` writes the
    /// winners into `delay` and `grid` (index `x * L + lane`).
    ///
    /// # Safety
    /// The CPU must support SSE4.1; only called from functions enabling it.
    #[inline(always)]
    unsafe fn row<const SIDE: usize, const N: usize>(
        &mut self,
        g: &Geometry,
        ages: &[usize; MAX_TEMPORAL_DEPTH + 1],
        i: isize,
        x0: usize,
        sw: usize,
    ) {
        // SAFETY: as this function's.
        unsafe {
            if i == 1 - g.patch as isize {
                self.pass::<SIDE, N, true, true>(g, ages, i, x0, sw);
            } else if i < 0 {
                self.pass::<SIDE, N, false, true>(g, ages, i, x0, sw);
            } else {
                self.pass::<SIDE, N, false, false>(g, ages, i, x0, sw);
            }
        }
    }

    /// [`Bands::row`] for one kind of row: `FIRST` (the first start-up row: the column
    /// sums are set, not updated), `WARM` (a start-up row: column sums only).
    ///
    /// # Safety
    /// The CPU must support SSE4.1; only called from functions enabling it.
    #[inline(always)]
    unsafe fn pass<const SIDE: usize, const N: usize, const FIRST: bool, const WARM: bool>(
        &mut self,
        g: &Geometry,
        ages: &[usize; MAX_TEMPORAL_DEPTH + 1],
        i: isize,
        x0: usize,
        sw: usize,
    ) {
        let (pw, r, p, depth) = (self.pw, g.r, g.patch, g.depth);
        let cols = sw + p - 1;
        let kstride = cols * N * L;
        // Every pointer formed below is inside these bounds.
        assert!(N == g.offsets && N == SIDE * SIDE && SIDE == 2 * r + 1);
        assert!(i >= 1 - p as isize && i < self.b as isize);
        assert!(FIRST == (i == 1 - p as isize) && WARM == (i < 0));
        assert!(self.win.len() >= sw * (N + 2) * L);
        assert!(self.v.len() >= depth * kstride);
        // Pair rows `qc - r ..= qc + r`, columns `x0 ..= x0 + cols - 1 + 2r`.
        let qc = (i + (r + p - 1) as isize) as usize;
        assert!(qc >= r && qc + r < self.prows && x0 + cols + 2 * r <= pw);
        for &slot in &ages[..=depth] {
            assert!(self.pairs[slot].len() >= self.prows * pw * PL);
            assert!(self.doubles[slot].len() >= self.drows * pw * PL);
        }
        // The start-up rows read double rows `qc - r ..= qc + r` too.
        assert!(!WARM || (qc + r < self.drows && (i + p as isize) % 2 == 1));
        let frames = if WARM { &self.doubles } else { &self.pairs };
        // Start-up rows come in twos (band rows `i` and `i + 1`, both entering).
        let leave: i8 = if WARM {
            1
        } else if i == 0 {
            0
        } else {
            -1
        };
        let at = |q: usize, x: usize| (q * pw + x) * PL;
        // SAFETY (of the raw accesses): pair positions inside the rows and columns
        // checked above; column sums below `depth * kstride`; winners below `sw * L`
        // per offset.
        unsafe {
            let mult = _mm_setr_epi8(
                1, leave, 1, leave, 1, leave, 1, leave, 1, leave, 1, leave, 1, leave, 1, leave,
            );
            let ld = |q: *const u16| _mm_loadu_si128(q.cast());
            let st = |q: *mut u16, v: __m128i| _mm_storeu_si128(q.cast(), v);
            let cur = frames[ages[0]].as_ptr().add(at(qc, x0 + r));
            let win = self.win.as_mut_ptr();
            for (k, &slot) in ages.iter().enumerate().take(depth + 1).skip(1) {
                let prev = frames[slot].as_ptr();
                // Per grid row, the pair under window column 0 at `dx = -r`; grid
                // column `dxi` (`dx = dxi - r`) is `dxi * PL` bytes before it.
                let prow: [*const u8; SIDE] =
                    std::array::from_fn(|dyi| prev.add(at(qc + r - dyi, x0 + 2 * r)));
                let vk = self.v.as_mut_ptr().add((k - 1) * kstride);
                // The new column sum of map `m` at window column `c`, stored.
                macro_rules! column {
                    ($a:expr, $c:expr, $m:expr) => {{
                        let (c, m) = ($c, $m);
                        let b =
                            _mm_loadu_si128(prow[m / SIDE].add(c * PL).sub((m % SIDE) * PL).cast());
                        let ad = _mm_sub_epi8(_mm_max_epu8($a, b), _mm_min_epu8($a, b));
                        let d = _mm_maddubs_epi16(ad, mult);
                        let q = vk.add((c * N + m) * L);
                        let vn = if FIRST { d } else { _mm_add_epi16(ld(q), d) };
                        st(q, vn);
                        vn
                    }};
                }
                let load_cur = |c: usize| _mm_loadu_si128(cur.add(c * PL).cast());
                if WARM {
                    for c in 0..cols {
                        let a = load_cur(c);
                        for m in 0..N {
                            column!(a, c, m);
                        }
                    }
                    continue;
                }
                let mut hs = [_mm_setzero_si128(); N];
                // The first `p` window columns only add.
                for c in 0..p {
                    let a = load_cur(c);
                    for (m, h) in hs.iter_mut().enumerate() {
                        *h = _mm_add_epi16(*h, column!(a, c, m));
                    }
                }
                let kv = _mm_set1_epi16(k as i16);
                for j in 0..sw {
                    if j > 0 {
                        // Column `j + p - 1` enters, column `j - 1` leaves.
                        let c = j + p - 1;
                        let a = load_cur(c);
                        let old = vk.add((j - 1) * N * L);
                        for (m, h) in hs.iter_mut().enumerate() {
                            let vn = column!(a, c, m);
                            *h = _mm_sub_epi16(_mm_add_epi16(*h, vn), ld(old.add(m * L)));
                        }
                    }
                    let mut mk = hs[0];
                    for h in &hs[1..] {
                        mk = _mm_min_epu16(mk, *h);
                    }
                    let best = win.add(j * (N + 2) * L);
                    let delay = best.add(L);
                    let grid = best.add(2 * L);
                    if k == 1 {
                        st(best, mk);
                        st(delay, kv);
                        for (m, &h) in hs.iter().enumerate() {
                            st(grid.add(m * L), h);
                        }
                    } else {
                        let b = ld(best);
                        let nb = _mm_min_epu16(mk, b);
                        // Lanes where this delay is strictly better.
                        let same = _mm_cmpeq_epi16(nb, b);
                        // Most columns keep their winner at the later delays.
                        if _mm_movemask_epi8(same) != 0xffff {
                            let improved = _mm_xor_si128(same, _mm_set1_epi16(-1));
                            st(best, nb);
                            st(delay, _mm_blendv_epi8(ld(delay), kv, improved));
                            for (m, &h) in hs.iter().enumerate() {
                                let gq = grid.add(m * L);
                                st(gq, _mm_blendv_epi8(ld(gq), h, improved));
                            }
                        }
                    }
                }
            }
        }
    }
    /// The flow of the `sw` columns of the winners (`u`, `vv`, `valid`, `conf`, index
    /// `x * L + lane`): [`GridFit`](super::GridFit) with vector selects, 4 lanes of f32
    /// at a time (`WIDE`: all 8 in one AVX vector, halving the latency-bound chain per
    /// column), the same values as `estimate::estimate_row` (exact integers, one
    /// rounding per division).
    ///
    /// # Safety
    /// The CPU must support SSE4.1 (`WIDE`: AVX2); only called from functions enabling
    /// it.
    #[inline(always)]
    unsafe fn estimate<const SIDE: usize, const N: usize, const WIDE: bool>(
        &mut self,
        sw: usize,
        lim: Limits,
    ) {
        assert!(N == SIDE * SIDE && self.win.len() >= sw * (N + 2) * L);
        assert!(self.u.len() >= sw * L && self.vv.len() >= sw * L);
        assert!(self.conf.len() >= sw * L && self.valid.len() >= sw * L);
        // SAFETY: all accesses are below the lengths asserted above.
        unsafe {
            let ld = |q: *const u16| _mm_loadu_si128(q.cast());
            for x in 0..sw {
                let w = self.win.as_ptr().add(x * (N + 2) * L);
                let delay = ld(w.add(L));
                let g: [__m128i; N] = std::array::from_fn(|m| ld(w.add((2 + m) * L)));
                let fx: [__m128i; SIDE] = std::array::from_fn(|ix| {
                    let mut a = g[ix];
                    for iy in 1..SIDE {
                        a = _mm_min_epu16(a, g[iy * SIDE + ix]);
                    }
                    a
                });
                let fy: [__m128i; SIDE] = std::array::from_fn(|iy| {
                    let mut a = g[iy * SIDE];
                    for ix in 1..SIDE {
                        a = _mm_min_epu16(a, g[iy * SIDE + ix]);
                    }
                    a
                });
                let zi = _mm_setzero_si128();
                // The grid sums of the 8 lanes, as u32 in two halves.
                let (mut sum_lo, mut sum_hi) = (zi, zi);
                for &v in &g {
                    sum_lo = _mm_add_epi32(sum_lo, _mm_unpacklo_epi16(v, zi));
                    sum_hi = _mm_add_epi32(sum_hi, _mm_unpackhi_epi16(v, zi));
                }
                let o = x * L;
                let oks = if WIDE {
                    // The 8 lanes at once (AVX2).
                    let f = |v: __m128i| _mm256_cvtepi32_ps(_mm256_cvtepu16_epi32(v));
                    let s = _mm256_cvtepi32_ps(_mm256_set_m128i(sum_hi, sum_lo));
                    let fxf: [__m256; SIDE] = std::array::from_fn(|i| f(fx[i]));
                    let fyf: [__m256; SIDE] = std::array::from_fn(|i| f(fy[i]));
                    let [u, v, cf, ok] = fit::<__m256, SIDE>(&fxf, &fyf, s, f(delay), lim);
                    _mm256_storeu_ps(self.u.as_mut_ptr().add(o), u);
                    _mm256_storeu_ps(self.vv.as_mut_ptr().add(o), v);
                    _mm256_storeu_ps(self.conf.as_mut_ptr().add(o), cf);
                    [_mm256_castps256_ps128(ok), _mm256_extractf128_ps::<1>(ok)]
                } else {
                    let mut oks = [_mm_setzero_ps(); 2];
                    for (half, ok_out) in oks.iter_mut().enumerate() {
                        // u16 lanes `4 half ..` as exact f32.
                        let f = |v: __m128i| {
                            let v = if half == 0 {
                                _mm_unpacklo_epi16(v, zi)
                            } else {
                                _mm_unpackhi_epi16(v, zi)
                            };
                            _mm_cvtepi32_ps(v)
                        };
                        let s = _mm_cvtepi32_ps(if half == 0 { sum_lo } else { sum_hi });
                        let fxf: [__m128; SIDE] = std::array::from_fn(|i| f(fx[i]));
                        let fyf: [__m128; SIDE] = std::array::from_fn(|i| f(fy[i]));
                        let [u, v, cf, ok] = fit::<__m128, SIDE>(&fxf, &fyf, s, f(delay), lim);
                        let o = o + 4 * half;
                        _mm_storeu_ps(self.u.as_mut_ptr().add(o), u);
                        _mm_storeu_ps(self.vv.as_mut_ptr().add(o), v);
                        _mm_storeu_ps(self.conf.as_mut_ptr().add(o), cf);
                        *ok_out = ok;
                    }
                    oks
                };
                // The 8 masks (all ones or zero) as bytes 1 or 0.
                let okw = _mm_packs_epi32(_mm_castps_si128(oks[0]), _mm_castps_si128(oks[1]));
                let okb = _mm_and_si128(_mm_packs_epi16(okw, okw), _mm_set1_epi8(1));
                _mm_storel_epi64(self.valid.as_mut_ptr().add(x * L).cast(), okb);
            }
        }
    }
}

/// The f32 vector operations of the sub-pixel fit, for 4 lanes (`__m128`, SSE4.1) and
/// 8 lanes (`__m256`, AVX): the same IEEE operations in either width, so the fit gives
/// the same values.
///
/// # Safety
/// Every method needs SSE4.1 (`__m128`) or AVX (`__m256`); only called from functions
/// enabling it.
trait Lanes: Copy {
    unsafe fn splat(x: f32) -> Self;
    unsafe fn add(self, b: Self) -> Self;
    unsafe fn sub(self, b: Self) -> Self;
    unsafe fn mul(self, b: Self) -> Self;
    unsafe fn div(self, b: Self) -> Self;
    unsafe fn min(self, b: Self) -> Self;
    unsafe fn max(self, b: Self) -> Self;
    unsafe fn and(self, b: Self) -> Self;
    /// `!self & b`.
    unsafe fn andnot(self, b: Self) -> Self;
    unsafe fn or(self, b: Self) -> Self;
    unsafe fn lt(self, b: Self) -> Self;
    unsafe fn gt(self, b: Self) -> Self;
    unsafe fn ge(self, b: Self) -> Self;
    unsafe fn eq(self, b: Self) -> Self;
    /// `!(self > b)` (true where unordered).
    unsafe fn ngt(self, b: Self) -> Self;
    /// `!(self < b)` (true where unordered).
    unsafe fn nlt(self, b: Self) -> Self;
    /// `b` where `mask`, else `self`.
    unsafe fn blend(self, b: Self, mask: Self) -> Self;
}

macro_rules! lanes_impl {
    ($t:ty, $set1:ident, $add:ident, $sub:ident, $mul:ident, $div:ident,
     $min:ident, $max:ident, $and:ident, $andnot:ident, $or:ident, $blendv:ident,
     $lt:expr, $gt:expr, $ge:expr, $eq:expr, $ngt:expr, $nlt:expr) => {
        impl Lanes for $t {
            #[inline(always)]
            unsafe fn splat(x: f32) -> Self {
                // SAFETY: as the trait's.
                unsafe { $set1(x) }
            }
            lanes_impl!(@bin $add add, $sub sub, $mul mul, $div div, $min min, $max max,
                $and and, $andnot andnot, $or or, $lt lt, $gt gt, $ge ge, $eq eq,
                $ngt ngt, $nlt nlt);
            #[inline(always)]
            unsafe fn blend(self, b: Self, mask: Self) -> Self {
                // SAFETY: as the trait's.
                unsafe { $blendv(self, b, mask) }
            }
        }
    };
    (@bin $($f:tt $name:ident),*) => {
        $(
            #[inline(always)]
            unsafe fn $name(self, b: Self) -> Self {
                // SAFETY: as the trait's.
                unsafe { ($f)(self, b) }
            }
        )*
    };
}

lanes_impl!(
    __m128,
    _mm_set1_ps,
    _mm_add_ps,
    _mm_sub_ps,
    _mm_mul_ps,
    _mm_div_ps,
    _mm_min_ps,
    _mm_max_ps,
    _mm_and_ps,
    _mm_andnot_ps,
    _mm_or_ps,
    _mm_blendv_ps,
    _mm_cmplt_ps,
    _mm_cmpgt_ps,
    _mm_cmpge_ps,
    _mm_cmpeq_ps,
    _mm_cmpngt_ps,
    _mm_cmpnlt_ps
);
lanes_impl!(
    __m256,
    _mm256_set1_ps,
    _mm256_add_ps,
    _mm256_sub_ps,
    _mm256_mul_ps,
    _mm256_div_ps,
    _mm256_min_ps,
    _mm256_max_ps,
    _mm256_and_ps,
    _mm256_andnot_ps,
    _mm256_or_ps,
    _mm256_blendv_ps,
    _mm256_cmp_ps::<_CMP_LT_OS>,
    |a, b| _mm256_cmp_ps::<_CMP_LT_OS>(b, a),
    |a, b| _mm256_cmp_ps::<_CMP_LE_OS>(b, a),
    _mm256_cmp_ps::<_CMP_EQ_OQ>,
    |a, b| _mm256_cmp_ps::<_CMP_NLT_US>(b, a),
    _mm256_cmp_ps::<_CMP_NLT_US>
);

/// The fit of one vector of lanes from the profiles `fx`, `fy` (the column and row
/// minima of the grid), the grid sums `s` and the delays `k`: `[u, v, confidence, ok]`
/// (`u`, `v` zero where not `ok`), as `estimate::estimate_row`.
///
/// # Safety
/// As [`Lanes`].
#[inline(always)]
unsafe fn fit<F: Lanes, const SIDE: usize>(
    fxf: &[F; SIDE],
    fyf: &[F; SIDE],
    s: F,
    k: F,
    lim: Limits,
) -> [F; 4] {
    // SAFETY: as this function's.
    unsafe {
        let (mx, my) = (minimum(fxf), minimum(fyf));
        // The best SAD (the smallest of either profile).
        let best = mx[0];
        let (nx, qx) = axis::<F, SIDE>(fxf, mx, share::<F, SIDE>(my));
        let (ny, qy) = axis::<F, SIDE>(fyf, my, share::<F, SIDE>(mx));
        let n = F::splat((SIDE * SIDE) as f32);
        let zero = F::splat(0.0);
        let cf = s.sub(n.mul(best)).div(s);
        let cf = cf.and(s.gt(zero));
        let ok = best
            .ngt(F::splat(lim.max_sad))
            .and(cf.nlt(F::splat(lim.min_conf)));
        let scale = F::splat(lim.scale);
        let u = nx.mul(scale).div(qx.mul(k));
        let v = ny.mul(scale).div(qy.mul(k));
        [u.and(ok), v.and(ok), cf, ok]
    }
}

/// `estimate::minimum` on a vector of lanes: the minimum of profile `f`, its index (as
/// f32) and the samples either side of it.
///
/// # Safety
/// As [`Lanes`].
#[inline(always)]
unsafe fn minimum<F: Lanes, const SIDE: usize>(f: &[F; SIDE]) -> [F; 4] {
    // SAFETY: as this function's.
    unsafe {
        let mut s0 = f[0];
        let mut w = F::splat(0.0);
        for (i, &fi) in f.iter().enumerate().skip(1) {
            let lt = fi.lt(s0);
            s0 = s0.blend(fi, lt);
            w = w.blend(F::splat(i as f32), lt);
        }
        let (mut minus, mut plus) = (f[0], f[SIDE - 1]);
        for i in 1..SIDE - 1 {
            let eq = w.eq(F::splat(i as f32));
            minus = minus.blend(f[i - 1], eq);
            plus = plus.blend(f[i + 1], eq);
        }
        [s0, w, minus, plus]
    }
}

/// The share of an axis in the other axis's SADs, from its [`minimum`]:
/// `|minus - plus| / 2`, at most the minimum, where the minimum is inside the grid;
/// else zero (`GridFit::floor`).
///
/// # Safety
/// As [`Lanes`].
#[inline(always)]
unsafe fn share<F: Lanes, const SIDE: usize>([o0, ow, ominus, oplus]: [F; 4]) -> F {
    // SAFETY: as this function's.
    unsafe {
        let sign = F::splat(-0.0);
        let half_diff = F::splat(0.5).mul(sign.andnot(ominus.sub(oplus)));
        let inside = ow.gt(F::splat(0.0)).and(ow.lt(F::splat((SIDE - 1) as f32)));
        half_diff.min(o0).and(inside)
    }
}

/// `estimate::axis` on a vector of lanes: the sub-pixel position of the minimum of
/// profile `f` (its [`minimum`]; `fl`: the other axis's [`share`]) as `(numerator,
/// denominator)`.
///
/// # Safety
/// As [`Lanes`].
#[inline(always)]
unsafe fn axis<F: Lanes, const SIDE: usize>(
    f: &[F; SIDE],
    [s0, w, minus, plus]: [F; 4],
    fl: F,
) -> (F, F) {
    // SAFETY: as this function's.
    unsafe {
        let zero = F::splat(0.0);
        let one = F::splat(1.0);
        let d = w.sub(F::splat((SIDE / 2) as f32));
        let pos = s0.gt(zero);
        let den_in = F::splat(2.0).mul(minus.max(plus).sub(s0));
        let ok_in = pos.and(den_in.gt(zero));
        let num_in = minus.sub(plus);
        let left = w.eq(zero);
        let dir = one.blend(F::splat(-1.0), left);
        let inner = f[SIDE - 2].blend(f[1], left);
        let far = f[SIDE - 3].blend(f[2], left);
        let slope = far.sub(inner);
        let beyond = slope.gt(zero).and(inner.sub(s0).ge(slope));
        let e0 = s0.sub(fl);
        let ok_edge = e0.gt(zero).and(inner.gt(s0));
        let ds0 = dir.mul(e0);
        let num_edge = zero.sub(ds0).blend(ds0, beyond);
        let short = inner.add(e0).sub(fl);
        let den_edge = short.blend(inner.sub(s0), beyond);
        let edge = left.or(w.eq(F::splat((SIDE - 1) as f32)));
        let num = num_in.blend(num_edge, edge);
        let den = den_in.blend(den_edge, edge);
        let ok = ok_in.blend(ok_edge, edge);
        let num = num.and(ok);
        let den = one.blend(den, ok);
        let half = F::splat(0.5).mul(den);
        let num = num.max(zero.sub(half)).min(half);
        (d.mul(den).add(num), den)
    }
}
