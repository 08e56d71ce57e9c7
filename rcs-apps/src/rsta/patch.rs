//! Image-patch tracking of the engaged target: while the independent-motion detector is
//! intermittent (it needs a few frames of evidence after every saccade, and a vehicle
//! that the head pursues moves little against the scene), a template of the target cut
//! from a detection is searched each frame around the track's predicted position by
//! normalized cross-correlation. A good match is a detection (the target's position to
//! a fraction of a pixel), so pursuit keeps its measurements every frame.
//!
//! The template is cut from an independent-motion detection near the prediction (its
//! box, clamped in size, around its centroid) and is re-cut from the matched position
//! when the match weakens (the vehicle turns, its range changes). The patch alone keeps
//! a target at most `max_unconfirmed_s` after the detector last saw motion there: a
//! template that slid onto the terrain is not held as a target.
//!
//! ```
//! use rcs_apps::rsta::patch::{PatchParams, PatchTracker};
//! use rcs_vision::image::Image;
//!
//! let mut img = Image::<u8>::new(64, 48);
//! for y in 0..48 {
//!     for x in 0..64 {
//!         img.set(x, y, ((x * 37 + y * 91 + (x * y) % 13) % 251) as u8);
//!     }
//! }
//! let mut p = PatchTracker::new(PatchParams::default()).unwrap();
//! p.cut(&img.view(), 1, (30.0, 20.0), (12, 8), 0.0);
//! let m = p.search(&img.view(), 1, (33.0, 22.0)).unwrap();
//! // The integer peak is exact; the sub-pixel fit moves it by at most half a pixel.
//! assert!((m.x - 30.0).abs() <= 0.5 && (m.y - 20.0).abs() <= 0.5, "{m:?}");
//! ```

use serde::{Deserialize, Serialize};

use rcs_vision::image::ImageView;

use crate::sim::{SimError, check};

/// Largest template side, pixels.
pub const MAX_TEMPLATE: usize = 48;

/// Parameters of the [`PatchTracker`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PatchParams {
    /// Track the engaged target's patch at all (default off: with the example's
    /// detector settings it did not improve acquisition or centring on the seeds tried,
    /// and it held one false target longer).
    pub enabled: bool,
    /// Search this far either side of the predicted position, pixels.
    pub search_px: usize,
    /// A match needs at least this normalized correlation.
    pub min_ncc: f32,
    /// Below this correlation the template is re-cut at the match.
    pub refresh_ncc: f32,
    /// Template size limits, pixels (width, height): smallest.
    pub min_size_px: (usize, usize),
    /// Largest (at most [`MAX_TEMPLATE`]).
    pub max_size_px: (usize, usize),
    /// Pixels added around a detection's box for the template.
    pub margin_px: usize,
    /// A detection this close to the prediction (pixels) may seed the template.
    pub seed_gate_px: f64,
    /// The patch alone holds a target at most this long after the detector last saw
    /// it, s.
    pub max_unconfirmed_s: f64,
    /// Smallest grey-level standard deviation of a template (a flat patch is not
    /// tracked).
    pub min_std: f32,
}

impl Default for PatchParams {
    fn default() -> Self {
        Self {
            enabled: false,
            search_px: 10,
            min_ncc: 0.6,
            refresh_ncc: 0.85,
            min_size_px: (9, 7),
            max_size_px: (31, 21),
            margin_px: 1,
            seed_gate_px: 12.0,
            max_unconfirmed_s: 2.5,
            min_std: 4.0,
        }
    }
}

impl PatchParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.search_px >= 1 && self.search_px <= 64,
            "search_px",
            self.search_px as f64,
            "must be in 1..=64",
        )?;
        check(
            self.min_ncc > 0.0 && self.min_ncc < 1.0,
            "min_ncc",
            self.min_ncc as f64,
            "must be in (0, 1)",
        )?;
        check(
            self.refresh_ncc >= self.min_ncc && self.refresh_ncc <= 1.0,
            "refresh_ncc",
            self.refresh_ncc as f64,
            "must be in [min_ncc, 1]",
        )?;
        let (a, b) = (self.min_size_px, self.max_size_px);
        check(
            a.0 >= 3 && a.1 >= 3 && a.0 <= b.0 && a.1 <= b.1,
            "min_size_px",
            a.0 as f64,
            "must be at least 3x3 and no larger than max_size_px",
        )?;
        check(
            b.0 <= MAX_TEMPLATE && b.1 <= MAX_TEMPLATE,
            "max_size_px",
            b.0 as f64,
            "must be at most 48x48",
        )?;
        for (name, v) in [
            ("seed_gate_px", self.seed_gate_px),
            ("max_unconfirmed_s", self.max_unconfirmed_s),
        ] {
            check(v > 0.0 && v.is_finite(), name, v, "must be positive")?;
        }
        check(
            self.min_std >= 0.0 && self.min_std.is_finite(),
            "min_std",
            self.min_std as f64,
            "must be >= 0",
        )
    }
}

/// A match of the template.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchMatch {
    /// Template centre in the image, pixels (sub-pixel).
    pub x: f64,
    /// Template centre in the image, pixels.
    pub y: f64,
    /// Normalized correlation of the best position.
    pub ncc: f32,
    /// Template size (width, height).
    pub size: (usize, usize),
}

/// The template tracker of one target (module docs). Allocates nothing after
/// construction.
#[derive(Clone, Debug)]
pub struct PatchTracker {
    params: PatchParams,
    /// Zero-mean, unit-norm template, row-major `size.0 * size.1`.
    template: Vec<f32>,
    size: (usize, usize),
    /// Which track the template belongs to.
    id: Option<u32>,
    /// When the detector last confirmed the target, s.
    confirmed_s: f64,
    scores: Vec<f32>,
    patch: Vec<f32>,
}

impl PatchTracker {
    /// A tracker with no template.
    ///
    /// # Errors
    /// Bad parameters.
    pub fn new(params: PatchParams) -> Result<Self, SimError> {
        params.validate()?;
        let n = 2 * params.search_px + 1;
        Ok(Self {
            params,
            template: Vec::with_capacity(MAX_TEMPLATE * MAX_TEMPLATE),
            size: (0, 0),
            id: None,
            confirmed_s: 0.0,
            scores: Vec::with_capacity(n * n),
            patch: Vec::with_capacity(MAX_TEMPLATE * MAX_TEMPLATE),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &PatchParams {
        &self.params
    }

    /// The track the template belongs to.
    pub fn id(&self) -> Option<u32> {
        self.id
    }

    /// Drops the template.
    pub fn clear(&mut self) {
        self.id = None;
        self.size = (0, 0);
    }

    /// The detector saw the target at `t_s`.
    pub fn confirm(&mut self, t_s: f64) {
        self.confirmed_s = t_s;
    }

    /// Whether the template may still hold its target at `t_s` on its own.
    pub fn fresh(&self, t_s: f64) -> bool {
        self.id.is_some() && t_s - self.confirmed_s <= self.params.max_unconfirmed_s
    }

    /// Zero-mean, unit-norm copy of the `size` patch of `img` centred at integer
    /// `(cx, cy)` into `out`; `None` when it leaves the image or is too flat.
    fn normalized(
        img: &ImageView<'_, u8>,
        cx: isize,
        cy: isize,
        size: (usize, usize),
        min_std: f32,
        out: &mut Vec<f32>,
    ) -> Option<()> {
        let (w, h) = (size.0 as isize, size.1 as isize);
        let (x0, y0) = (cx - w / 2, cy - h / 2);
        if x0 < 0 || y0 < 0 || x0 + w > img.width() as isize || y0 + h > img.height() as isize {
            return None;
        }
        out.clear();
        let mut sum = 0.0f32;
        for y in 0..size.1 {
            let row = &img.row(y0 as usize + y)[x0 as usize..x0 as usize + size.0];
            for &v in row {
                let v = f32::from(v);
                sum += v;
                out.push(v);
            }
        }
        let n = out.len() as f32;
        let mean = sum / n;
        let mut ss = 0.0f32;
        for v in out.iter_mut() {
            *v -= mean;
            ss += *v * *v;
        }
        if (ss / n).sqrt() < min_std.max(1e-3) {
            return None;
        }
        let inv = 1.0 / ss.sqrt();
        for v in out.iter_mut() {
            *v *= inv;
        }
        Some(())
    }

    /// Cuts the template for track `id` from `img`: the box `size` (clamped into the
    /// limits, odd) around `centre`. Returns whether a template was taken (not when the
    /// patch leaves the image or is flat). `t_s` counts as a confirmation.
    pub fn cut(
        &mut self,
        img: &ImageView<'_, u8>,
        id: u32,
        centre: (f64, f64),
        size: (usize, usize),
        t_s: f64,
    ) -> bool {
        let p = &self.params;
        let odd = |v: usize| if v.is_multiple_of(2) { v + 1 } else { v };
        let size = (
            odd((size.0 + 2 * p.margin_px).clamp(p.min_size_px.0, p.max_size_px.0)),
            odd((size.1 + 2 * p.margin_px).clamp(p.min_size_px.1, p.max_size_px.1)),
        );
        let (cx, cy) = (centre.0.round() as isize, centre.1.round() as isize);
        if Self::normalized(img, cx, cy, size, p.min_std, &mut self.patch).is_none() {
            return false;
        }
        std::mem::swap(&mut self.template, &mut self.patch);
        self.size = size;
        self.id = Some(id);
        self.confirmed_s = t_s;
        true
    }

    /// Re-cuts the template, same size, at `centre` (the appearance changed); keeps the
    /// time of the last confirmation. Keeps the old template when the patch leaves the
    /// image or is flat.
    pub fn recut(&mut self, img: &ImageView<'_, u8>, centre: (f64, f64)) {
        if self.id.is_none() {
            return;
        }
        let (cx, cy) = (centre.0.round() as isize, centre.1.round() as isize);
        if Self::normalized(img, cx, cy, self.size, self.params.min_std, &mut self.patch).is_some()
        {
            std::mem::swap(&mut self.template, &mut self.patch);
        }
    }

    /// Searches the template of track `id` around `predicted` (pixels): the best match,
    /// when its correlation reaches `min_ncc`.
    pub fn search(
        &mut self,
        img: &ImageView<'_, u8>,
        id: u32,
        predicted: (f64, f64),
    ) -> Option<PatchMatch> {
        if self.id != Some(id) || self.size.0 == 0 {
            return None;
        }
        let r = self.params.search_px as isize;
        let n = (2 * r + 1) as usize;
        let (w, h) = (self.size.0 as isize, self.size.1 as isize);
        let (px, py) = (predicted.0.round() as isize, predicted.1.round() as isize);
        self.scores.clear();
        self.scores.resize(n * n, f32::NEG_INFINITY);
        let mut best = (f32::NEG_INFINITY, 0usize, 0usize);
        for j in 0..n {
            let cy = py - r + j as isize;
            let y0 = cy - h / 2;
            if y0 < 0 || y0 + h > img.height() as isize {
                continue;
            }
            for i in 0..n {
                let cx = px - r + i as isize;
                let x0 = cx - w / 2;
                if x0 < 0 || x0 + w > img.width() as isize {
                    continue;
                }
                // NCC against the zero-mean unit template: sum(t * v) / |v - mean|.
                let (mut s, mut sv, mut svv) = (0.0f32, 0.0f32, 0.0f32);
                for y in 0..self.size.1 {
                    let row = &img.row((y0 as usize) + y)[x0 as usize..x0 as usize + self.size.0];
                    let t = &self.template[y * self.size.0..(y + 1) * self.size.0];
                    for (&a, &b) in t.iter().zip(row) {
                        let v = f32::from(b);
                        s += a * v;
                        sv += v;
                        svv += v * v;
                    }
                }
                let m = (self.size.0 * self.size.1) as f32;
                let var = svv - sv * sv / m;
                let ncc = if var > 1e-3 { s / var.sqrt() } else { 0.0 };
                self.scores[j * n + i] = ncc;
                if ncc > best.0 {
                    best = (ncc, i, j);
                }
            }
        }
        let (ncc, i, j) = best;
        if ncc < self.params.min_ncc {
            return None;
        }
        // Sub-pixel: a parabola through the peak and its neighbours on each axis.
        let at = |i: usize, j: usize| self.scores[j * n + i];
        let fit = |l: f32, c: f32, r: f32| {
            let d = l - 2.0 * c + r;
            if l.is_finite() && r.is_finite() && d < -1e-6 {
                (0.5 * (l - r) / d).clamp(-0.5, 0.5) as f64
            } else {
                0.0
            }
        };
        let dx = if i > 0 && i + 1 < n {
            fit(at(i - 1, j), ncc, at(i + 1, j))
        } else {
            0.0
        };
        let dy = if j > 0 && j + 1 < n {
            fit(at(i, j - 1), ncc, at(i, j + 1))
        } else {
            0.0
        };
        Some(PatchMatch {
            x: (px - r + i as isize) as f64 + dx,
            y: (py - r + j as isize) as f64 + dy,
            ncc,
            size: self.size,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rcs_vision::image::Image;
    use rcs_vision::synthetic::SplitMix64;

    fn noise(w: usize, h: usize, seed: u64) -> Image<u8> {
        let mut rng = SplitMix64::new(seed);
        let mut img = Image::<u8>::new(w, h);
        for y in 0..h {
            for x in 0..w {
                img.set(x, y, rng.uniform(40.0, 200.0) as u8);
            }
        }
        img
    }

    #[test]
    fn finds_a_shifted_object_on_a_changed_background() {
        let bg = noise(80, 60, 1);
        let obj = noise(14, 8, 2);
        let paste = |at: (usize, usize), bg: &Image<u8>| {
            let mut img = bg.clone();
            for y in 0..8 {
                for x in 0..14 {
                    img.set(at.0 + x, at.1 + y, obj.get(x, y));
                }
            }
            img
        };
        let a = paste((30, 20), &bg);
        let mut p = PatchTracker::new(PatchParams::default()).unwrap();
        // Centre of the object: (30 + 6.5, 20 + 3.5); cut 14x8 (odd: 15x9 with margin).
        assert!(p.cut(&a.view(), 4, (37.0, 24.0), (12, 6), 0.0));
        // The object moved by (+5, -3) and the background changed.
        let b = paste((35, 17), &noise(80, 60, 3));
        let m = p.search(&b.view(), 4, (40.0, 20.0)).unwrap();
        assert!(
            (m.x - 42.0).abs() < 0.6 && (m.y - 21.0).abs() < 0.6,
            "{m:?}"
        );
        assert!(p.search(&b.view(), 5, (40.0, 20.0)).is_none());
        // Nothing like it: no match.
        assert!(
            p.search(&noise(80, 60, 9).view(), 4, (40.0, 20.0))
                .is_none()
        );
        // Freshness.
        assert!(p.fresh(2.0) && !p.fresh(3.0));
        p.clear();
        assert!(p.id().is_none());
    }
}
