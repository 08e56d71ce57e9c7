//! The SAD search of Camus flow: for each output pixel of a row, the delay whose best
//! search-grid SAD is smallest and the whole grid of SADs at that delay.
//!
//! Two implementations with identical integer results:
//! - [`row_fast`]: running vertical column sums for every (delay, offset) map, then, per
//!   chunk of [`LANES`] columns, the horizontal patch sums and the running minimum over
//!   delays, in fixed-width arrays so the compiler emits straight vector code (the AVX2
//!   build handles 16 columns per instruction). Nothing per map is stored but the column
//!   sums.
//! - [`pixel_reference`]: the SADs of one pixel summed directly, for the tests.

/// Columns handled together in the fused minimum (16 u16 lanes: one AVX2 register).
pub(super) const LANES: usize = 16;
/// Bytes of readable slack after every padded frame: the vector loops read whole chunks
/// past the last column of a strip (the results there are computed and ignored).
pub(super) const FRAME_SLACK: usize = 128;

/// The search geometry in padded-frame coordinates.
#[derive(Clone, Copy, Debug)]
pub(super) struct Geometry {
    /// Padded row length.
    pub pw: usize,
    /// Patch side.
    pub patch: usize,
    /// Search radius.
    pub r: usize,
    /// Temporal depth S.
    pub depth: usize,
    /// Search grid side, `2r + 1`.
    pub side: usize,
    /// Grid size, `side^2`.
    pub offsets: usize,
    /// Stride of one map's column sums in the column-sum buffer.
    pub cstride: usize,
}

impl Geometry {
    pub fn new(pw: usize, patch: usize, r: usize, depth: usize, strip: usize) -> Self {
        let side = 2 * r + 1;
        Self {
            pw,
            patch,
            r,
            depth,
            side,
            offsets: side * side,
            // Room for a 32-wide window from the last chunk start (patch <= 17).
            cstride: (strip + patch - 1).max(strip + LANES).div_ceil(LANES) * LANES,
        }
    }

    /// Length of the column-sum buffer.
    pub fn colsum_len(&self) -> usize {
        self.depth * self.offsets * self.cstride
    }

    /// Offset `(dx, dy)` of grid index `oi`.
    #[cfg(test)]
    pub fn offset(&self, oi: usize) -> (isize, isize) {
        (
            (oi % self.side) as isize - self.r as isize,
            (oi / self.side) as isize - self.r as isize,
        )
    }
}

/// The padded frames by age (0: the newest).
pub(super) struct FrameSet<'a> {
    pub ring: &'a [Vec<u8>],
    pub ages: &'a [usize; super::MAX_TEMPORAL_DEPTH + 1],
}

impl FrameSet<'_> {
    #[inline(always)]
    pub fn frame(&self, age: usize) -> &[u8] {
        &self.ring[self.ages[age]]
    }
}

/// The winner of each column of a strip row: its delay (1-based) and the SADs of the
/// whole search grid at that delay (`grid[oi * strip + j]`; the best SAD is their minimum).
pub(super) struct RowWinner<'a> {
    pub delay: &'a mut [u16],
    pub grid: &'a mut [u16],
    /// Stride of `grid` per offset.
    pub strip: usize,
}

/// Computes the winners of output row `y` for the `sw` columns starting at `x0`,
/// updating the running column sums (`y == 0` starts them afresh; rows must come in
/// order). Columns `sw..` up to the next multiple of [`LANES`] are computed too and left
/// in `win` (its slices must hold them).
#[allow(unsafe_code)]
pub(super) fn row_fast(
    g: &Geometry,
    f: &FrameSet<'_>,
    x0: usize,
    sw: usize,
    y: usize,
    colsum: &mut [u16],
    win: &mut RowWinner<'_>,
) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: `row_avx2` only requires the AVX2 instruction set, and the CPU has
            // just been checked to support it. It is the same safe code as
            // `row_generic`, compiled with 256-bit vectors.
            unsafe { row_avx2(g, f, x0, sw, y, colsum, win) };
            return;
        }
    }
    row_generic(g, f, x0, sw, y, colsum, win);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn row_avx2(
    g: &Geometry,
    f: &FrameSet<'_>,
    x0: usize,
    sw: usize,
    y: usize,
    colsum: &mut [u16],
    win: &mut RowWinner<'_>,
) {
    row_generic(g, f, x0, sw, y, colsum, win);
}

/// [`row_fast`] without run-time CPU dispatch (the baseline instruction set).
#[inline(always)]
pub(super) fn row_generic(
    g: &Geometry,
    f: &FrameSet<'_>,
    x0: usize,
    sw: usize,
    y: usize,
    colsum: &mut [u16],
    win: &mut RowWinner<'_>,
) {
    let chunks = sw.div_ceil(LANES);
    // Whole vectors (within the column-sum stride), so no scalar remainder loop.
    let cw = (chunks * LANES + g.patch - 1).div_ceil(LANES) * LANES;
    update_colsums(g, f, x0, cw, y, colsum);
    match g.r {
        1 => minimum::<9>(g, chunks, colsum, win),
        _ => minimum::<25>(g, chunks, colsum, win),
    }
}

/// Running vertical sums of `|cur - prev_k(. - d)|` over the patch rows for every map,
/// `cw` columns from padded column `x0 + r`.
#[inline(always)]
fn update_colsums(
    g: &Geometry,
    f: &FrameSet<'_>,
    x0: usize,
    cw: usize,
    y: usize,
    colsum: &mut [u16],
) {
    let (patch, r, pw) = (g.patch, g.r, g.pw);
    let cur = f.frame(0);
    let cx = x0 + r;
    let ri = r as isize;
    let mut m = 0;
    for k in 1..=g.depth {
        let prev = f.frame(k);
        // Offsets in grid order (dy outer), without divisions.
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let col = &mut colsum[m * g.cstride..m * g.cstride + cw];
                m += 1;
                let px = (cx as isize - dx) as usize;
                if y == 0 {
                    col.fill(0);
                    for j in 0..patch {
                        let yy = r + j;
                        let py = (yy as isize - dy) as usize;
                        let a = &cur[yy * pw + cx..yy * pw + cx + cw];
                        let b = &prev[py * pw + px..py * pw + px + cw];
                        for ((c, &a), &b) in col.iter_mut().zip(a).zip(b) {
                            *c = c.wrapping_add(u16::from(a.abs_diff(b)));
                        }
                    }
                } else {
                    let yin = y + r + patch - 1;
                    let yout = y - 1 + r;
                    let pin = (yin as isize - dy) as usize;
                    let pout = (yout as isize - dy) as usize;
                    let ci = &cur[yin * pw + cx..yin * pw + cx + cw];
                    let pi = &prev[pin * pw + px..pin * pw + px + cw];
                    let co = &cur[yout * pw + cx..yout * pw + cx + cw];
                    let po = &prev[pout * pw + px..pout * pw + px + cw];
                    for i in 0..cw {
                        col[i] = col[i]
                            .wrapping_add(u16::from(ci[i].abs_diff(pi[i])))
                            .wrapping_sub(u16::from(co[i].abs_diff(po[i])));
                    }
                }
            }
        }
    }
}

#[inline(always)]
fn window(colsum: &[u16], at: usize) -> &[u16; 2 * LANES] {
    static ZERO: [u16; 2 * LANES] = [0; 2 * LANES];
    colsum[at..at + 2 * LANES].try_into().unwrap_or(&ZERO)
}

#[inline(always)]
fn load(s: &[u16], at: usize) -> [u16; LANES] {
    let mut a = [0u16; LANES];
    a.copy_from_slice(&s[at..at + LANES]);
    a
}

/// Per chunk of columns: the horizontal patch sums of every map, their minimum over the
/// grid of each delay and the running best delay with its grid (`N` grid offsets).
#[inline(always)]
fn minimum<const N: usize>(g: &Geometry, chunks: usize, colsum: &[u16], win: &mut RowWinner<'_>) {
    debug_assert_eq!(N, g.offsets);
    // At most 16 so the loads from the 32-wide windows are provably in bounds.
    let patch = g.patch.min(LANES);
    for c in 0..chunks {
        let c0 = c * LANES;
        let mut best = [u16::MAX; LANES];
        let mut delay = [0u16; LANES];
        let mut grid = [[0u16; LANES]; N];
        for k in 1..=g.depth {
            // The patch sums of the N maps of this delay, interleaved so the additions
            // of different maps are independent. Each map's columns are read as one
            // fixed 32-wide window (the stride is at least 16 past any chunk start).
            let base = (k - 1) * N * g.cstride + c0;
            let cols: [&[u16; 2 * LANES]; N] = std::array::from_fn(|oi| {
                let at = base + oi * g.cstride;
                window(colsum, at)
            });
            let mut sads = [[0u16; LANES]; N];
            for (s, col) in sads.iter_mut().zip(&cols) {
                *s = load(&col[..], 0);
            }
            for i in 1..patch {
                for (s, col) in sads.iter_mut().zip(&cols) {
                    let v = load(&col[..], i);
                    for l in 0..LANES {
                        s[l] = s[l].wrapping_add(v[l]);
                    }
                }
            }
            let mut mk = sads[0];
            for s in &sads[1..] {
                for l in 0..LANES {
                    mk[l] = mk[l].min(s[l]);
                }
            }
            let ku = k as u16;
            let mut mask = [0u16; LANES];
            for l in 0..LANES {
                mask[l] = 0u16.wrapping_sub(u16::from(mk[l] < best[l]));
                best[l] = best[l].min(mk[l]);
                delay[l] = (delay[l] & !mask[l]) | (ku & mask[l]);
            }
            for (gr, s) in grid.iter_mut().zip(&sads) {
                for l in 0..LANES {
                    gr[l] = (gr[l] & !mask[l]) | (s[l] & mask[l]);
                }
            }
        }
        win.delay[c0..c0 + LANES].copy_from_slice(&delay);
        for (oi, gr) in grid.iter().enumerate() {
            let at = oi * win.strip + c0;
            win.grid[at..at + LANES].copy_from_slice(gr);
        }
    }
}

/// The winner of padded-frame output pixel `(x, y)` by direct summation: its delay,
/// with the grid SADs at that delay written to `grid`, with the same tie rule as [`row_fast`] (the first
/// delay reaching the minimum).
#[cfg(test)]
pub(super) fn pixel_reference(
    g: &Geometry,
    f: &FrameSet<'_>,
    x: usize,
    y: usize,
    grid: &mut [u16],
) -> u16 {
    let cur = f.frame(0);
    let mut best = u16::MAX;
    let mut delay = 0u16;
    for k in 1..=g.depth {
        let prev = f.frame(k);
        let mut mk = u16::MAX;
        let mut sads = [0u16; 25];
        for (oi, s) in sads.iter_mut().enumerate().take(g.offsets) {
            let (dx, dy) = g.offset(oi);
            let mut sum = 0u32;
            for i in 0..g.patch {
                for j in 0..g.patch {
                    let (cy, cx) = (y + g.r + i, x + g.r + j);
                    let (py, px) = ((cy as isize - dy) as usize, (cx as isize - dx) as usize);
                    sum += u32::from(cur[cy * g.pw + cx].abs_diff(prev[py * g.pw + px]));
                }
            }
            *s = sum as u16;
            mk = mk.min(*s);
        }
        if mk < best {
            best = mk;
            delay = k as u16;
            grid[..g.offsets].copy_from_slice(&sads[..g.offsets]);
        }
    }
    delay
}
