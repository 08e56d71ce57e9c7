//! Camus correlation optical flow: a linear search over time instead of a quadratic
//! search over space (T. Camus, "Real-time quantized optical flow", 1997; the NIST
//! platform ran it at 9 Hz on 64x64 images with 10 frames).
//!
//! # Algorithm
//! For every pixel p of the newest frame t, a `patch_size` x `patch_size` template around
//! p is compared, by the sum of absolute differences (SAD), with the patches around
//! `p - d` in each of the previous frames `t - k`, `k = 1..=temporal_depth`, for every
//! offset `d` with `|dx|, |dy| <= search_radius`. The best match, at delay `k` with offset
//! `d`, says the pixel moved by `d` in `k` frames: velocity `d / k`. Motion finer than a
//! pixel per frame is measured by the delay at which it adds up to a whole pixel.
//!
//! The SADs are box sums of absolute-difference images: the vertical sums are running
//! sums (one row added, one row taken off per output row), so their cost does not grow
//! with the patch; the horizontal sums add `patch_size` shifted column sums. The minimum
//! over the maps is fused with the horizontal sums: per chunk of 16 columns only the best
//! delay and the SADs of its search grid are kept, never the SADs of all maps. Everything
//! is integer (u8 differences, u16 sums) in fixed-width lane arrays the compiler turns
//! into vector code (AVX2 when the CPU has it, chosen at run time), in strips of
//! [`STRIP_WIDTH`] columns so the column sums stay in L1 cache. On x86_64 with SSE4.1
//! a faster kernel (`camus/band.rs`) takes eight bands of rows as the vector lanes, over
//! a copy of each frame made once when it arrives that interleaves, per lane, the pixel
//! entering a patch column with the one leaving it, so the horizontal sums become
//! running sums too and one u8 difference updates a vertical sum (in strips of 320
//! columns, whose column sums stay in L2 cache). Where it runs, the
//! row kernels' frame ring and buffers are not allocated. A direct-summation reference
//! checks every fast path in the tests (bit-identical winners and flow).
//!
//! # Sub-pixel refinement, confidence, validity
//! The integer winner is refined per axis from the search grid at the winning delay. The
//! profile of an axis is the smallest SAD of each grid column (for x; row for y), so an
//! offset along the other axis, as oblique motion leaves at every delay, does not pull
//! the fit. A minimum inside the grid gets an equiangular (V-shaped) fit with its two
//! neighbours. A minimum on the edge (`|d| = search_radius`) has only its inner
//! neighbour on the far side: a V through the three outermost samples says whether the
//! displacement falls short of or beyond `d`, and the one-sided V through the two
//! nearest samples says how far (the SAD of a patch grows more slowly than linearly at
//! larger displacements, so the nearest samples are the reliable ones). That V's floor
//! is the other axis's share of the SADs (an axis's profile is taken at the other
//! axis's best offset, which misses by the other axis's residual, as oblique motion
//! leaves): half the difference of the other profile's neighbours when its minimum is
//! inside the grid, else zero.
//! The velocity is `(d + delta) / k` (times the subsampling factor), computed as one
//! rounded division of exact integers: the fits are kept as numerator and denominator.
//!
//! The confidence is `(mean - best) / mean` (computed as `(sum - n best) / sum`) of the SADs of the search grid at the winning
//! delay (0: flat, ambiguous; 1: a sharp, perfect match). A pixel whose best mean absolute
//! difference exceeds `max_mean_abs_diff` or whose confidence is below `min_confidence`
//! is marked invalid, not guessed. Near the border, patches use replicated edge pixels.
//!
//! # Time convention
//! The estimate is past-looking: it is the velocity of the pixels of the newest frame t,
//! measured from frames `t - S ..= t`, in pixels per frame with the sign of the motion (a
//! pixel at p in frame t was at `p - v k` in frame `t - k`). For constant motion this is
//! also the forward (Middlebury) flow of frame `t - 1`, with the same sign; `rcs flow
//! --reference N` reports it as the flow of frame N computed with frame N + 1 as the
//! newest frame (see [`Camus::compute`]).
//!
//! # Use
//! ```
//! use rcs_vision::camus::{Camus, CamusParams};
//! use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture};
//! use rcs_vision::Flow;
//!
//! let seq = SyntheticSequence::new(Texture::standard(1), Affine2::translation(0.25, 0.0), 48, 48);
//! let mut camus = Camus::new(CamusParams { temporal_depth: 8, ..CamusParams::default() }).unwrap();
//! let mut flow = Flow::new(0, 0);
//! for k in 0..9 {
//!     // Returns true once enough frames have been seen.
//!     let ready = camus.push(&seq.frame_u8(k).view(), &mut flow).unwrap();
//!     assert_eq!(ready, k == 8);
//! }
//! let (u, v) = flow.get(24, 24).unwrap();
//! assert!((u - 0.25).abs() < 0.05 && v.abs() < 0.05);
//! ```

use serde::Deserialize;

use crate::error::{Result, VisionError};
use crate::flow::Flow;
use crate::image::{Image, ImageView};

#[cfg(target_arch = "x86_64")]
mod band;
mod estimate;
mod sad;

use estimate::{Limits, RowOut};
use sad::{FrameSet, Geometry, RowWinner};

/// Largest temporal depth (number of past frames searched).
pub const MAX_TEMPORAL_DEPTH: usize = 10;
/// Largest spatial search radius.
pub const MAX_SEARCH_RADIUS: usize = 2;
/// Largest patch size (the u16 SAD sums hold up to 257 pixels of difference 255).
pub const MAX_PATCH_SIZE: usize = 15;
/// Largest subsampling factor.
pub const MAX_SUBSAMPLE: usize = 8;
/// Columns processed together; keeps the per-strip column sums in L1 cache (26 KB for
/// the default 3x3 search over 10 frames).
pub const STRIP_WIDTH: usize = 128;
/// Columns per strip of the band kernel (its column sums live in L2 cache; fewer strips
/// repeat fewer edge columns).
#[cfg(target_arch = "x86_64")]
const BAND_STRIP: usize = 320;

/// Parameters of [`Camus`]; the defaults are the paper's (7x7 template, 3x3 search, 10
/// frames).
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CamusParams {
    /// Side of the square SAD template, odd, 3..=15.
    pub patch_size: usize,
    /// Spatial search radius in pixels (1: a 3x3 search), 1..=2.
    pub search_radius: usize,
    /// Number of past frames searched, S, 1..=10.
    pub temporal_depth: usize,
    /// Frames are box-averaged by this factor (1..=8) before matching; the flow field is
    /// then `ceil(w / s) x ceil(h / s)`, its velocities in input pixels per frame.
    pub subsample: usize,
    /// Match threshold: a best match whose mean absolute difference per template pixel
    /// is above this (grey levels) leaves the pixel invalid.
    pub max_mean_abs_diff: f32,
    /// Pixels whose match confidence is below this (0..=1) are invalid.
    pub min_confidence: f32,
}

impl Default for CamusParams {
    fn default() -> Self {
        Self {
            patch_size: 7,
            search_radius: 1,
            temporal_depth: 10,
            subsample: 1,
            max_mean_abs_diff: 24.0,
            min_confidence: 0.05,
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

impl CamusParams {
    /// Checks every parameter's range.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming the first parameter out of range.
    pub fn validate(&self) -> Result<()> {
        if !(3..=MAX_PATCH_SIZE).contains(&self.patch_size) || self.patch_size.is_multiple_of(2) {
            return Err(invalid(
                "patch_size",
                self.patch_size,
                "must be odd and in 3..=15",
            ));
        }
        if !(1..=MAX_SEARCH_RADIUS).contains(&self.search_radius) {
            return Err(invalid(
                "search_radius",
                self.search_radius,
                "must be in 1..=2",
            ));
        }
        if !(1..=MAX_TEMPORAL_DEPTH).contains(&self.temporal_depth) {
            return Err(invalid(
                "temporal_depth",
                self.temporal_depth,
                "must be in 1..=10",
            ));
        }
        if !(1..=MAX_SUBSAMPLE).contains(&self.subsample) {
            return Err(invalid("subsample", self.subsample, "must be in 1..=8"));
        }
        if !(self.max_mean_abs_diff.is_finite() && self.max_mean_abs_diff >= 0.0) {
            return Err(invalid(
                "max_mean_abs_diff",
                self.max_mean_abs_diff,
                "must be finite and >= 0",
            ));
        }
        if !(0.0..=1.0).contains(&self.min_confidence) {
            return Err(invalid(
                "min_confidence",
                self.min_confidence,
                "must be in 0..=1",
            ));
        }
        Ok(())
    }

    /// Sets one parameter from text (`--set KEY=VALUE`), then validates; on error `self` is
    /// unchanged.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] for an unknown key, an unparsable value or a
    /// value out of range, naming the key.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        fn parse<T: std::str::FromStr>(name: &'static str, value: &str) -> Result<T> {
            crate::error::parse_param(name, value, "not a number of the right kind")
        }
        let mut next = self.clone();
        match key {
            "patch_size" => next.patch_size = parse("patch_size", value)?,
            "search_radius" => next.search_radius = parse("search_radius", value)?,
            "temporal_depth" => next.temporal_depth = parse("temporal_depth", value)?,
            "subsample" => next.subsample = parse("subsample", value)?,
            "max_mean_abs_diff" => next.max_mean_abs_diff = parse("max_mean_abs_diff", value)?,
            "min_confidence" => next.min_confidence = parse("min_confidence", value)?,
            _ => {
                return Err(VisionError::InvalidParameter {
                    name: "key",
                    value: key.to_string(),
                    reason: "unknown Camus parameter (patch_size, search_radius, \
                             temporal_depth, subsample, max_mean_abs_diff, min_confidence)",
                });
            }
        }
        next.validate()?;
        *self = next;
        Ok(())
    }
}

/// Camus correlation flow with its frame ring and reusable buffers.
///
/// Two ways to feed it:
/// - [`Camus::push`]: hand it each new frame; it subsamples, keeps its own ring of the
///   last `temporal_depth + 1` frames and writes a flow field once the ring is full.
/// - [`Camus::compute`]: hand it the newest frame and the previous ones (for callers that
///   keep their own history, such as a blackboard topic); no subsampling.
///
/// After the first call at a given size neither allocates.
#[derive(Clone, Debug)]
pub struct Camus {
    params: CamusParams,
    /// Matching resolution.
    width: usize,
    height: usize,
    pad: usize,
    padded_width: usize,
    padded_height: usize,
    /// Ring slots: S + 1 frames; `head` is the slot of the newest.
    slots: usize,
    /// The padded frames of the slots, or, when the band kernel keeps its own copies,
    /// one padded frame to build them from.
    ring: Vec<Vec<u8>>,
    head: usize,
    count: usize,
    small: Image<u8>,
    colsum: Vec<u16>,
    /// Per strip row: delay and grid SADs of each column (see `sad::RowWinner`).
    delay: Vec<u16>,
    grid: Vec<u16>,
    confidence: Image<f32>,
    /// The interleaved frames and buffers of the band kernel.
    #[cfg(target_arch = "x86_64")]
    bands: band::Bands,
}

impl Camus {
    /// A Camus estimator with validated parameters.
    ///
    /// # Errors
    /// As [`CamusParams::validate`].
    pub fn new(params: CamusParams) -> Result<Self> {
        params.validate()?;
        Ok(Self {
            params,
            width: 0,
            height: 0,
            pad: 0,
            padded_width: 0,
            padded_height: 0,
            slots: 0,
            ring: Vec::new(),
            head: 0,
            count: 0,
            small: Image::new(0, 0),
            colsum: Vec::new(),
            delay: Vec::new(),
            grid: Vec::new(),
            confidence: Image::new(0, 0),
            #[cfg(target_arch = "x86_64")]
            bands: band::Bands::default(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &CamusParams {
        &self.params
    }

    /// Frames needed before the first flow field: `temporal_depth + 1`.
    pub fn frames_needed(&self) -> usize {
        self.params.temporal_depth + 1
    }

    /// The size of the flow field for `width x height` input frames fed through
    /// [`Camus::push`] (`ceil` of the size over `subsample`).
    pub fn output_size(&self, width: usize, height: usize) -> (usize, usize) {
        let s = self.params.subsample;
        (width.div_ceil(s), height.div_ceil(s))
    }

    /// The confidence (0..=1) of each pixel of the last flow field.
    pub fn confidence(&self) -> &Image<f32> {
        &self.confidence
    }

    /// Forgets the frames seen so far (buffers are kept).
    pub fn reset(&mut self) {
        self.count = 0;
    }

    fn prepare(&mut self, width: usize, height: usize) {
        if (width, height) == (self.width, self.height) && !self.ring.is_empty() {
            return;
        }
        let p = &self.params;
        self.width = width;
        self.height = height;
        self.pad = p.patch_size / 2 + p.search_radius;
        self.padded_width = width + 2 * self.pad;
        self.padded_height = height + 2 * self.pad;
        let n = self.padded_width * self.padded_height + sad::FRAME_SLACK;
        self.slots = p.temporal_depth + 1;
        self.head = 0;
        self.count = 0;
        let geo = self.geometry();
        // The row kernels' frames and buffers only where they run (and in the tests,
        // which compare every kernel).
        let rows_kernel = !band_usable() || cfg!(test);
        let (plain, colsum, strip) = if rows_kernel {
            (self.slots, geo.colsum_len(), STRIP_WIDTH)
        } else {
            (1, 0, 0)
        };
        self.ring = vec![vec![0u8; n]; plain];
        self.colsum = vec![0; colsum];
        self.delay = vec![0; strip];
        self.grid = vec![0; geo.offsets * strip];
        self.confidence.resize(width, height);
        #[cfg(target_arch = "x86_64")]
        if band_usable() {
            self.bands = band::Bands::new(
                self.slots,
                height,
                self.padded_width,
                self.padded_height,
                &geo,
                BAND_STRIP,
            );
        }
    }

    fn check_frame(&self, what: &str, frame: &ImageView<'_, u8>) -> Result<()> {
        if frame.width() == 0 || frame.height() == 0 {
            return Err(VisionError::SizeMismatch {
                what: what.to_string(),
                expected_width: self.width.max(1),
                expected_height: self.height.max(1),
                width: frame.width(),
                height: frame.height(),
            });
        }
        Ok(())
    }

    fn store(&mut self, slot: usize, frame: &ImageView<'_, u8>) {
        let plain = slot % self.ring.len();
        pad_into(frame, &mut self.ring[plain], self.padded_width, self.pad);
        #[cfg(target_arch = "x86_64")]
        if band_usable() {
            self.bands.store(slot, &self.ring[plain]);
        }
    }

    /// Feeds the next frame. Once `temporal_depth + 1` frames have been seen, writes the
    /// flow of this newest frame into `out` (resized to [`Camus::output_size`], velocities
    /// in input pixels per frame) and returns `true`; before that returns `false` and
    /// leaves `out` alone. A frame of another size than the previous ones restarts the
    /// ring (and allocates once).
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] for an empty frame.
    pub fn push(&mut self, frame: &ImageView<'_, u8>, out: &mut Flow) -> Result<bool> {
        self.check_frame("Camus frame", frame)?;
        let (w, h) = self.output_size(frame.width(), frame.height());
        self.prepare(w, h);
        let slots = self.slots;
        self.head = (self.head + 1) % slots;
        let slot = self.head;
        if self.params.subsample > 1 {
            let mut small = std::mem::replace(&mut self.small, Image::new(0, 0));
            small.resize(w, h);
            box_downsample(frame, self.params.subsample, &mut small);
            self.store(slot, &small.view());
            self.small = small;
        } else {
            self.store(slot, frame);
        }
        self.count = (self.count + 1).min(slots);
        if self.count < slots {
            return Ok(false);
        }
        self.run(out, self.params.subsample as f32);
        Ok(true)
    }

    /// Computes the flow of `current` from the previous frames `past` (`past[0]` is frame
    /// t - 1, `past[k - 1]` frame t - k; at least `temporal_depth` of them, extra ones
    /// ignored), all at the matching resolution (`subsample` is not applied). Writes into
    /// `out`, resized to the frame size. The frames are copied into the internal ring.
    ///
    /// # Errors
    /// [`VisionError::TooFewFrames`] when `past` is shorter than `temporal_depth`;
    /// [`VisionError::SizeMismatch`] naming the frame whose size differs from `current`.
    pub fn compute(
        &mut self,
        current: &ImageView<'_, u8>,
        past: &[ImageView<'_, u8>],
        out: &mut Flow,
    ) -> Result<()> {
        let depth = self.params.temporal_depth;
        if past.len() < depth {
            return Err(VisionError::TooFewFrames {
                what: "Camus flow (temporal_depth past frames plus the current one)",
                needed: depth + 1,
                got: past.len() + 1,
            });
        }
        self.check_frame("Camus current frame", current)?;
        for (i, p) in past.iter().take(depth).enumerate() {
            if p.size() != current.size() {
                return Err(VisionError::SizeMismatch {
                    what: format!("Camus past frame t-{}", i + 1),
                    expected_width: current.width(),
                    expected_height: current.height(),
                    width: p.width(),
                    height: p.height(),
                });
            }
        }
        self.prepare(current.width(), current.height());
        let slots = self.slots;
        self.head = depth; // newest in the last slot; age a in slot depth - a
        self.store(depth, current);
        for (i, p) in past.iter().take(depth).enumerate() {
            self.store(depth - 1 - i, p);
        }
        self.count = slots;
        self.run(out, 1.0);
        Ok(())
    }

    fn slot_of_age(&self, age: usize) -> usize {
        let n = self.slots;
        (self.head + n - age) % n
    }

    fn geometry(&self) -> Geometry {
        let p = &self.params;
        Geometry::new(
            self.padded_width,
            p.patch_size,
            p.search_radius,
            p.temporal_depth,
            STRIP_WIDTH,
        )
    }

    fn run(&mut self, out: &mut Flow, scale: f32) {
        self.run_with(out, scale, Kernel::Fast);
    }

    fn run_with(&mut self, out: &mut Flow, scale: f32, kernel: Kernel) {
        let (w, h) = (self.width, self.height);
        out.resize(w, h);
        let p = &self.params;
        let max_sad = p.max_mean_abs_diff * (p.patch_size * p.patch_size) as f32;
        let min_conf = p.min_confidence;
        let depth = p.temporal_depth;
        let ages: [usize; MAX_TEMPORAL_DEPTH + 1] =
            std::array::from_fn(|a| if a <= depth { self.slot_of_age(a) } else { 0 });
        let geo = self.geometry();
        let limits = Limits {
            max_sad,
            min_conf,
            scale,
        };
        let frames = FrameSet {
            ring: &self.ring,
            ages: &ages,
        };
        #[cfg(target_arch = "x86_64")]
        if kernel == Kernel::Fast && band_usable() {
            let conf = &mut self.confidence;
            self.bands
                .run(&geo, &ages, (w, h), BAND_STRIP, limits, out, conf);
            return;
        }
        let colsum = &mut self.colsum[..];
        let mut x0 = 0;
        while x0 < w {
            let sw = STRIP_WIDTH.min(w - x0);
            for y in 0..h {
                let mut win = RowWinner {
                    delay: &mut self.delay,
                    grid: &mut self.grid,
                    strip: STRIP_WIDTH,
                };
                match kernel {
                    Kernel::Fast => sad::row_fast(&geo, &frames, x0, sw, y, colsum, &mut win),
                    #[cfg(test)]
                    Kernel::Rows => sad::row_fast(&geo, &frames, x0, sw, y, colsum, &mut win),
                    #[cfg(test)]
                    Kernel::Generic => sad::row_generic(&geo, &frames, x0, sw, y, colsum, &mut win),
                    #[cfg(test)]
                    Kernel::Reference => {
                        let mut g = [0u16; 25];
                        for j in 0..sw {
                            win.delay[j] = sad::pixel_reference(&geo, &frames, x0 + j, y, &mut g);
                            for (oi, &s) in g[..geo.offsets].iter().enumerate() {
                                win.grid[oi * STRIP_WIDTH + j] = s;
                            }
                        }
                    }
                }
                let row = RowOut {
                    u: &mut out.u.row_mut(y)[x0..x0 + sw],
                    v: &mut out.v.row_mut(y)[x0..x0 + sw],
                    valid: &mut out.valid.row_mut(y)[x0..x0 + sw],
                    conf: &mut self.confidence.row_mut(y)[x0..x0 + sw],
                };
                estimate::estimate_row(geo.side, &win, sw, limits, row);
            }
            x0 += sw;
        }
    }
}

/// Which SAD implementation [`Camus::run_with`] uses (the others only in tests).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Kernel {
    /// The band kernel where the CPU has it, else [`sad::row_fast`].
    Fast,
    /// [`sad::row_fast`], with run-time CPU dispatch (the row-chunk kernels).
    #[cfg(test)]
    Rows,
    /// [`sad::row_generic`] (baseline instruction set).
    #[cfg(test)]
    Generic,
    /// [`sad::pixel_reference`].
    #[cfg(test)]
    Reference,
}

/// Whether the band kernel runs on this CPU.
fn band_usable() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        band::usable()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// Copies `src` into a padded buffer (`pad` replicated pixels on each side).
fn pad_into(src: &ImageView<'_, u8>, dst: &mut [u8], pw: usize, pad: usize) {
    let (w, h) = src.size();
    let ph = h + 2 * pad;
    for yy in 0..ph {
        let sy = yy.saturating_sub(pad).min(h - 1);
        let row = src.row(sy);
        let out = &mut dst[yy * pw..(yy + 1) * pw];
        out[..pad].fill(row[0]);
        out[pad..pad + w].copy_from_slice(row);
        out[pad + w..].fill(row[w - 1]);
    }
}

/// Box-averages `src` by `s` into `dst` of size `ceil(w/s) x ceil(h/s)` (partial blocks
/// at the right and bottom average the pixels they have).
pub fn box_downsample(src: &ImageView<'_, u8>, s: usize, dst: &mut Image<u8>) {
    let (w, h) = src.size();
    let (dw, dh) = (w.div_ceil(s), h.div_ceil(s));
    dst.resize(dw, dh);
    for dy in 0..dh {
        let y0 = dy * s;
        let y1 = (y0 + s).min(h);
        for dx in 0..dw {
            let x0 = dx * s;
            let x1 = (x0 + s).min(w);
            let mut acc = 0u32;
            for y in y0..y1 {
                acc += src.row(y)[x0..x1]
                    .iter()
                    .map(|&p| u32::from(p))
                    .sum::<u32>();
            }
            let n = ((y1 - y0) * (x1 - x0)) as u32;
            dst.set(dx, dy, ((acc + n / 2) / n) as u8);
        }
    }
}

/// Sub-pixel displacement from the grid of SADs at the winning delay.
///
/// Per axis, the profile is the smallest SAD of each grid column (for x; of each row for
/// y), so an offset of the other axis does not shift the fit. With the minimum inside
/// the grid, an equiangular (V) fit of it and its two neighbours. With the minimum on the
/// edge of the grid (`|d| = r`) only the inner neighbour is on the far side: a V through
/// the three outermost samples (the slope taken from the arm holding two of them) says
/// whether the displacement falls short of or beyond `d`, and the one-sided V with a zero
/// floor gives how far (the two nearest samples alone, as the SAD of a patch grows more
/// slowly than linearly at larger displacements).
///
/// This scalar form is the definition; `estimate.rs` computes the same for 16 columns at
/// once (tested against it).
#[cfg(test)]
#[derive(Clone, Copy, Debug)]
struct GridFit {
    r: usize,
    side: usize,
    n: usize,
}

#[cfg(test)]
impl GridFit {
    fn new(r: usize) -> Self {
        let side = 2 * r + 1;
        Self {
            r,
            side,
            n: side * side,
        }
    }

    /// `(dx, dy, confidence)` from the grid SADs `g` (row-major, dy outer), each
    /// displacement as `(numerator, denominator)` (see [`GridFit::axis`]).
    #[inline]
    fn displacement(&self, g: &[f32]) -> ((f32, f32), (f32, f32), f32) {
        let (side, n) = (self.side, self.n);
        let g = &g[..n];
        let mut fx = [f32::INFINITY; 2 * MAX_SEARCH_RADIUS + 1];
        let mut fy = [f32::INFINITY; 2 * MAX_SEARCH_RADIUS + 1];
        let mut sum = 0.0f32;
        for (i, &s) in g.iter().enumerate() {
            let (ix, iy) = (i % side, i / side);
            fx[ix] = fx[ix].min(s);
            fy[iy] = fy[iy].min(s);
            sum += s;
        }
        let best = fx[..side].iter().copied().fold(f32::INFINITY, f32::min);
        // `(mean - best) / mean` with the mean's division folded in (exact integers).
        let conf = if sum > 0.0 {
            (sum - n as f32 * best) / sum
        } else {
            0.0
        };
        let (fx, fy) = (&fx[..side], &fy[..side]);
        (self.axis(fx, fy), self.axis(fy, fx), conf)
    }

    /// The share of the other axis in the SADs of an axis's profile, from that other
    /// axis's profile `other`: the profile of one axis is taken at the best offset of
    /// the other, which still misses the true position by the other axis's residual, so
    /// every sample holds that residual's SAD too. With the other minimum inside its
    /// grid, the V through it and its neighbours puts that share at `|minus - plus| / 2`
    /// (the minimum minus the V's vertex; at most the minimum). With it on the edge the
    /// share is unknown: zero.
    #[inline]
    fn floor(&self, other: &[f32]) -> f32 {
        let mut w = 0;
        for (i, &v) in other.iter().enumerate() {
            if v < other[w] {
                w = i;
            }
        }
        if w > 0 && w < 2 * self.r {
            (0.5 * (other[w - 1] - other[w + 1]).abs()).min(other[w])
        } else {
            0.0
        }
    }

    /// Sub-pixel position (grid units, centre 0) of the minimum of profile `f` (`other`:
    /// the other axis's profile), as a numerator and a positive denominator: `d + delta
    /// == num / den` exactly, with `delta` the fit's offset clamped to -0.5..=0.5. The
    /// velocity is then one rounded division, `num * scale / (den * k)` (all exact
    /// integers or halves in f32).
    #[inline]
    fn axis(&self, f: &[f32], other: &[f32]) -> (f32, f32) {
        let r = self.r;
        let mut w = 0;
        for (i, &v) in f.iter().enumerate() {
            if v < f[w] {
                w = i;
            }
        }
        let d = w as f32 - r as f32;
        let s0 = f[w];
        // `delta = num / den`, `den > 0`.
        let (num, den) = if w > 0 && w < 2 * r {
            v_fit(f[w - 1], s0, f[w + 1])
        } else {
            // On the edge: `dir` points outwards, `inner` is the neighbour inside.
            let (dir, inner, far) = if w == 0 {
                (-1.0, f[1], f[2])
            } else {
                (1.0, f[w - 1], f[w - 2])
            };
            // The one-sided V's floor is the other axis's share, not zero.
            let fl = self.floor(other);
            let e0 = s0 - fl;
            if e0 <= 0.0 || inner <= s0 {
                (0.0, 1.0)
            } else {
                // V through (far, inner, s0) at outward positions -1, 0, 1 from the
                // inner sample.
                let slope = far - inner;
                if slope > 0.0 && inner - s0 >= slope {
                    (dir * e0, inner - s0)
                } else {
                    (-dir * e0, inner + e0 - fl)
                }
            }
        };
        let half = 0.5 * den;
        (d * den + num.clamp(-half, half), den)
    }
}

/// Equiangular (V) fit of three equally spaced samples with the middle one smallest:
/// the offset of the minimum from the middle sample as `(numerator, denominator)`
/// (before clamping to -0.5..=0.5; `(0, 1)` for an exact match or a flat profile).
#[cfg(test)]
fn v_fit(minus: f32, mid: f32, plus: f32) -> (f32, f32) {
    let denom = 2.0 * (minus.max(plus) - mid);
    if mid > 0.0 && denom > 0.0 {
        (minus - plus, denom)
    } else {
        (0.0, 1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{Affine2, SyntheticSequence, Texture};

    #[test]
    fn params_validate_and_set() {
        let mut p = CamusParams::default();
        p.validate().unwrap();
        p.set("temporal_depth", "4").unwrap();
        assert_eq!(p.temporal_depth, 4);
        let e = p.set("temporal_depth", "11").unwrap_err().to_string();
        assert!(e.contains("temporal_depth"), "{e}");
        assert!(p.set("patch_size", "6").is_err());
        assert!(
            p.set("bogus", "1")
                .unwrap_err()
                .to_string()
                .contains("bogus")
        );
        assert!(
            p.set("subsample", "x")
                .unwrap_err()
                .to_string()
                .contains("subsample")
        );
    }

    #[test]
    fn static_scene_is_zero_flow() {
        let seq = SyntheticSequence::new(Texture::standard(3), Affine2::IDENTITY, 40, 30);
        let f = seq.frame_u8(0);
        let mut c = Camus::new(CamusParams {
            temporal_depth: 3,
            ..CamusParams::default()
        })
        .unwrap();
        let mut out = Flow::new(0, 0);
        c.compute(&f.view(), &[f.view(), f.view(), f.view()], &mut out)
            .unwrap();
        assert_eq!(out.size(), (40, 30));
        for y in 0..30 {
            for x in 0..40 {
                assert_eq!(out.get(x, y), Some((0.0, 0.0)), "({x},{y})");
            }
        }
    }

    #[test]
    fn integer_motion_is_found_exactly() {
        let seq = SyntheticSequence::new(
            Texture::standard(5),
            Affine2::translation(1.0, -1.0),
            40,
            36,
        );
        let mut c = Camus::new(CamusParams {
            temporal_depth: 2,
            ..CamusParams::default()
        })
        .unwrap();
        let mut out = Flow::new(0, 0);
        let frames: Vec<_> = (0..3).map(|k| seq.frame_u8(k)).collect();
        c.compute(
            &frames[2].view(),
            &[frames[1].view(), frames[0].view()],
            &mut out,
        )
        .unwrap();
        let (u, v) = out.get(20, 18).unwrap();
        assert!((u - 1.0).abs() < 0.1 && (v + 1.0).abs() < 0.1, "{u} {v}");
    }

    #[test]
    fn bad_inputs_are_errors() {
        let mut c = Camus::new(CamusParams {
            temporal_depth: 2,
            ..CamusParams::default()
        })
        .unwrap();
        let a = Image::<u8>::new(10, 10);
        let b = Image::<u8>::new(9, 10);
        let mut out = Flow::new(0, 0);
        assert!(matches!(
            c.compute(&a.view(), &[a.view()], &mut out),
            Err(VisionError::TooFewFrames { .. })
        ));
        let e = c
            .compute(&a.view(), &[a.view(), b.view()], &mut out)
            .unwrap_err();
        assert!(e.to_string().contains("t-2"), "{e}");
        let empty = Image::<u8>::new(0, 3);
        assert!(c.push(&empty.view(), &mut out).is_err());
    }

    /// Random frames, the fast SAD search (dispatched and baseline) against direct sums.
    fn compare_kernels(w: usize, h: usize, params: CamusParams, seed: u64) {
        use crate::synthetic::SplitMix64;
        let mut rng = SplitMix64::new(seed);
        let depth = params.temporal_depth;
        // Smooth-ish random frames (a random walk in x) so matches are not all ties.
        let frames: Vec<Image<u8>> = (0..=depth)
            .map(|_| {
                let mut acc = 128i32;
                Image::from_fn(w, h, |_, _| {
                    acc = (acc + (rng.next_u64() % 41) as i32 - 20).clamp(0, 255);
                    acc as u8
                })
            })
            .collect();
        let past: Vec<_> = frames[..depth].iter().rev().map(|f| f.view()).collect();
        let mut c = Camus::new(params).unwrap();
        let mut fast = Flow::new(0, 0);
        c.compute(&frames[depth].view(), &past, &mut fast).unwrap();
        let fast_conf = c.confidence().clone();
        #[cfg(target_arch = "x86_64")]
        if band_usable() {
            // The band kernel's SSE4.1 build too (the dispatch picks AVX2 here).
            c.bands.sse_only = true;
            let mut other = Flow::new(0, 0);
            c.run_with(&mut other, 1.0, Kernel::Fast);
            c.bands.sse_only = false;
            assert_eq!(fast, other, "{w}x{h} SSE4.1 {:?}", c.params());
            assert_eq!(&fast_conf, c.confidence(), "{w}x{h} SSE4.1");
        }
        for kernel in [Kernel::Rows, Kernel::Generic, Kernel::Reference] {
            let mut other = Flow::new(0, 0);
            c.run_with(&mut other, 1.0, kernel);
            assert_eq!(fast, other, "{w}x{h} {kernel:?} {:?}", c.params());
            assert_eq!(&fast_conf, c.confidence(), "{w}x{h} {kernel:?}");
        }
    }

    #[test]
    fn lane_estimator_matches_the_scalar_fit() {
        use crate::synthetic::SplitMix64;
        let mut rng = SplitMix64::new(7);
        for r in 1..=MAX_SEARCH_RADIUS {
            let fit = GridFit::new(r);
            let n = fit.n;
            for sw in [1, 5, 16, 33, 64] {
                let mut grid = vec![0u16; n * STRIP_WIDTH];
                let mut delay = vec![0u16; STRIP_WIDTH];
                for j in 0..STRIP_WIDTH {
                    delay[j] = 1 + (rng.next_u64() % 10) as u16;
                    // Small values make ties and zeros common.
                    let range = [3, 50, 3000][(rng.next_u64() % 3) as usize];
                    for oi in 0..n {
                        grid[oi * STRIP_WIDTH + j] = (rng.next_u64() % range) as u16;
                    }
                }
                let win = RowWinner {
                    delay: &mut delay,
                    grid: &mut grid,
                    strip: STRIP_WIDTH,
                };
                let lim = Limits {
                    max_sad: 1000.0,
                    min_conf: 0.1,
                    scale: 2.0,
                };
                for generic in [false, true] {
                    let (mut u, mut v, mut valid, mut conf) =
                        (vec![9.0; sw], vec![9.0; sw], vec![9; sw], vec![9.0; sw]);
                    let out = RowOut {
                        u: &mut u,
                        v: &mut v,
                        valid: &mut valid,
                        conf: &mut conf,
                    };
                    if generic {
                        estimate::estimate_generic(fit.side, &win, sw, lim, out);
                    } else {
                        estimate::estimate_row(fit.side, &win, sw, lim, out);
                    }
                    for j in 0..sw {
                        let g: Vec<f32> = (0..n)
                            .map(|oi| f32::from(win.grid[oi * STRIP_WIDTH + j]))
                            .collect();
                        let ((nx, qx), (ny, qy), c) = fit.displacement(&g);
                        let b = g.iter().copied().fold(f32::INFINITY, f32::min);
                        let ok = !(b > lim.max_sad || c < lim.min_conf);
                        let k = f32::from(win.delay[j]);
                        assert_eq!(conf[j], c, "r {r} column {j}: {g:?}");
                        assert_eq!(valid[j], u8::from(ok), "r {r} column {j}: {g:?}");
                        if ok {
                            assert_eq!(
                                (u[j], v[j]),
                                (nx * 2.0 / (qx * k), ny * 2.0 / (qy * k)),
                                "r {r} column {j}: {g:?}"
                            );
                        } else {
                            assert_eq!((u[j], v[j]), (0.0, 0.0));
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn fast_kernels_match_the_direct_sums() {
        let sizes = [
            (1, 1),
            (1, 9),
            (9, 1),
            (17, 5),
            (63, 3),
            (64, 4),
            (65, 7),
            (130, 3),
            // Several rows per band, so the running sums take rows off.
            (19, 41),
            (140, 26),
            // More than one strip of the band kernel.
            (333, 3),
        ];
        for (i, &(w, h)) in sizes.iter().enumerate() {
            compare_kernels(w, h, CamusParams::default(), i as u64);
        }
        for (i, (patch, r, depth)) in [(3, 1, 1), (5, 2, 3), (15, 2, 2), (9, 1, 10)]
            .into_iter()
            .enumerate()
        {
            let params = CamusParams {
                patch_size: patch,
                search_radius: r,
                temporal_depth: depth,
                ..CamusParams::default()
            };
            compare_kernels(37, 6, params.clone(), 100 + i as u64);
            compare_kernels(1, 4, params.clone(), 200 + i as u64);
            compare_kernels(23, 45, params, 300 + i as u64);
        }
    }

    #[test]
    fn subsampled_push_reports_input_pixels() {
        let seq = SyntheticSequence::new(
            Texture::new(9, 24, 0.01, 0.08),
            Affine2::translation(1.0, 0.0),
            64,
            48,
        );
        let mut c = Camus::new(CamusParams {
            temporal_depth: 4,
            subsample: 2,
            ..CamusParams::default()
        })
        .unwrap();
        let mut out = Flow::new(0, 0);
        let mut ready = false;
        for k in 0..5 {
            ready = c.push(&seq.frame_u8(k).view(), &mut out).unwrap();
        }
        assert!(ready);
        assert_eq!(out.size(), (32, 24));
        let (u, v) = out.get(16, 12).unwrap();
        assert!((u - 1.0).abs() < 0.15 && v.abs() < 0.15, "{u} {v}");
    }
}
