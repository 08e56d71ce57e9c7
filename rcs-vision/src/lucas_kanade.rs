//! Lucas and Kanade's flow in the variant Barron, Fleet and Beauchemin (1994) evaluated:
//! Gaussian presmoothing (sigma 1.5 pixels, and in time where the frames allow),
//! derivatives by the 4-point central difference `(-1, 8, 0, -8, 1) / 12`, a weighted
//! least-squares fit of a constant velocity over a 5x5 window with the separable weights
//! `(0.0625, 0.25, 0.375, 0.25, 0.0625)`, and only the pixels where the smaller
//! eigenvalue of the normal matrix reaches `tau` (1.0) keep an estimate, so the density is
//! below 100%.
//!
//! [`BarronDerivatives`] is the shared front end of this module and
//! [`crate::horn_schunck`].

// Numeric kernels index several parallel buffers by pixel: index loops read clearer.
#![allow(clippy::needless_range_loop)]

use crate::error::{Result, VisionError};
use crate::flow::Flow;
use crate::hermite::{conv_h, conv_v};
use crate::image::{Image, ImageView, check_size};
use crate::kernels::gaussian_kernel;
use crate::liu::{check_positive, invalid, min_eigenvalue_2x2, parse_value};
use serde::Deserialize;

/// Barron's 4-point central difference in correlation order.
const DIFF5: [f32; 5] = [1.0 / 12.0, -8.0 / 12.0, 0.0, 8.0 / 12.0, -1.0 / 12.0];

/// Spatio-temporal presmoothing and first derivatives at the centre of a frame window.
#[derive(Clone, Debug)]
pub struct BarronDerivatives {
    smoothed: Vec<Image<f32>>,
    tmp: Image<f32>,
    centre: Image<f32>,
    /// Horizontal derivative at the window's centre time.
    pub ix: Image<f32>,
    /// Vertical derivative.
    pub iy: Image<f32>,
    /// Temporal derivative (grey levels per frame).
    pub it: Image<f32>,
}

impl Default for BarronDerivatives {
    fn default() -> Self {
        let img = || Image::new(0, 0);
        Self {
            smoothed: Vec::new(),
            tmp: img(),
            centre: img(),
            ix: img(),
            iy: img(),
            it: img(),
        }
    }
}

impl BarronDerivatives {
    /// Computes `ix`, `iy`, `it` of `frames` (2 or more of one size) after Gaussian
    /// smoothing of `sigma` pixels in space and `sigma_t` frames in time (0: none; time
    /// smoothing uses only the frames beyond the derivative's 5). With 5 frames or more the
    /// temporal derivative is the 4-point difference at the centre frame, with 3 or 4 the
    /// central difference, with 2 the forward difference (then the derivatives are those
    /// half-way between the frames).
    ///
    /// # Errors
    /// [`VisionError::TooFewFrames`], [`VisionError::SizeMismatch`],
    /// [`VisionError::InvalidParameter`] for a bad sigma.
    pub fn compute(
        &mut self,
        frames: &[ImageView<'_, f32>],
        sigma: f32,
        sigma_t: f32,
    ) -> Result<()> {
        if frames.len() < 2 {
            return Err(VisionError::TooFewFrames {
                what: "gradient flow",
                needed: 2,
                got: frames.len(),
            });
        }
        let size = frames[0].size();
        for (i, f) in frames.iter().enumerate() {
            if f.size() != size {
                check_size(&format!("frame {i}"), size, f.size())?;
            }
        }
        let (w, h) = size;
        if w == 0 || h == 0 {
            return Err(invalid(
                "frame size",
                format!("{w}x{h}"),
                "images must not be empty",
            ));
        }
        // Which frames and temporal kernels.
        let n = frames.len();
        let (deriv, first): (&[f32], usize) = if n >= 5 {
            (&DIFF5, 0)
        } else if n >= 3 {
            (&[-0.5, 0.0, 0.5], 0)
        } else {
            (&[-1.0, 1.0], 0)
        };
        let spare = n - deriv.len();
        let gt: Vec<f32> = if sigma_t > 0.0 && spare >= 2 {
            let full = gaussian_kernel(sigma_t)?;
            let r = (full.len() / 2).min(spare / 2);
            let mut k = full[full.len() / 2 - r..=full.len() / 2 + r].to_vec();
            let s: f32 = k.iter().sum();
            k.iter_mut().for_each(|c| *c /= s);
            k
        } else {
            vec![1.0]
        };
        // Combined kernels: smoothing for the centre, smoothing * difference for It.
        let used = deriv.len() + gt.len() - 1;
        let start = first + (n - used) / 2;
        let mut kt = vec![0.0f32; used];
        for (i, &g) in gt.iter().enumerate() {
            for (j, &d) in deriv.iter().enumerate() {
                kt[i + j] += g * d;
            }
        }
        let mut ks = vec![0.0f32; used];
        if deriv.len() == 2 {
            // Half-way between the two frames.
            for (i, &g) in gt.iter().enumerate() {
                ks[i] += 0.5 * g;
                ks[i + 1] += 0.5 * g;
            }
        } else {
            let off = deriv.len() / 2;
            for (i, &g) in gt.iter().enumerate() {
                ks[i + off] += g;
            }
        }
        let kspace = if sigma > 0.0 {
            gaussian_kernel(sigma)?
        } else {
            vec![1.0]
        };
        self.smoothed.resize_with(used, || Image::new(0, 0));
        self.tmp.resize(w, h);
        for (k, f) in frames[start..start + used].iter().enumerate() {
            let s = &mut self.smoothed[k];
            s.resize(w, h);
            for y in 0..h {
                s.row_mut(y).copy_from_slice(f.row(y));
            }
            conv_h(s.as_slice(), self.tmp.as_mut_slice(), w, h, &kspace);
            conv_v(self.tmp.as_slice(), s.as_mut_slice(), w, h, &kspace);
        }
        self.centre.resize(w, h);
        self.it.resize(w, h);
        self.centre.fill(0.0);
        self.it.fill(0.0);
        for (k, s) in self.smoothed.iter().enumerate() {
            for ((c, t), &p) in self
                .centre
                .as_mut_slice()
                .iter_mut()
                .zip(self.it.as_mut_slice())
                .zip(s.as_slice())
            {
                *c += ks[k] * p;
                *t += kt[k] * p;
            }
        }
        self.ix.resize(w, h);
        self.iy.resize(w, h);
        conv_h(self.centre.as_slice(), self.ix.as_mut_slice(), w, h, &DIFF5);
        conv_v(self.centre.as_slice(), self.iy.as_mut_slice(), w, h, &DIFF5);
        Ok(())
    }
}

/// Parameters of [`LucasKanade`]; `Default` is Barron et al.'s setting.
#[derive(Clone, Debug, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LucasKanadeParams {
    /// Spatial presmoothing, pixels (0: none).
    pub sigma: f32,
    /// Temporal presmoothing, frames (0: none).
    pub sigma_t: f32,
    /// Window radius, pixels; radius 2 uses Barron's 5-tap weights, other radii a
    /// binomial window.
    pub window_radius: usize,
    /// Eigenvalue threshold: pixels whose smaller eigenvalue is below it get no estimate.
    pub tau: f32,
}

impl Default for LucasKanadeParams {
    fn default() -> Self {
        Self {
            sigma: 1.5,
            sigma_t: 1.5,
            window_radius: 2,
            tau: 1.0,
        }
    }
}

impl LucasKanadeParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<()> {
        if !(self.sigma.is_finite() && self.sigma >= 0.0) {
            return Err(invalid("sigma", self.sigma, "must be finite and >= 0"));
        }
        if !(self.sigma_t.is_finite() && self.sigma_t >= 0.0) {
            return Err(invalid("sigma_t", self.sigma_t, "must be finite and >= 0"));
        }
        if !(1..=15).contains(&self.window_radius) {
            return Err(invalid(
                "window_radius",
                self.window_radius,
                "must be 1 to 15",
            ));
        }
        if !(self.tau.is_finite() && self.tau >= 0.0) {
            return Err(invalid("tau", self.tau, "must be finite and >= 0"));
        }
        Ok(())
    }

    /// Sets one parameter from text.
    ///
    /// # Errors
    /// [`VisionError::UnknownParameter`] or [`VisionError::InvalidParameter`].
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        match key {
            "sigma" => self.sigma = parse_value("sigma", value)?,
            "sigma_t" => self.sigma_t = parse_value("sigma_t", value)?,
            "window_radius" => self.window_radius = parse_value("window_radius", value)?,
            "tau" => self.tau = parse_value("tau", value)?,
            _ => {
                return Err(VisionError::UnknownParameter {
                    algorithm: "lucas_kanade",
                    key: key.to_string(),
                    known: "sigma, sigma_t, window_radius, tau",
                });
            }
        }
        Ok(())
    }
}

/// Lucas-Kanade flow with its buffers.
#[derive(Clone, Debug)]
pub struct LucasKanade {
    params: LucasKanadeParams,
    window: Vec<f32>,
    d: BarronDerivatives,
    prods: [Image<f32>; 5],
    sums: [Image<f32>; 5],
    tmp: Image<f32>,
}

impl LucasKanade {
    /// A Lucas-Kanade estimator.
    ///
    /// # Errors
    /// As [`LucasKanadeParams::validate`].
    pub fn new(params: LucasKanadeParams) -> Result<Self> {
        params.validate()?;
        let r = params.window_radius;
        let window = if r == 2 {
            vec![0.0625, 0.25, 0.375, 0.25, 0.0625]
        } else {
            // Binomial weights of length 2r + 1.
            let mut k = vec![1.0f32];
            for _ in 0..2 * r {
                let mut next = vec![0.0f32; k.len() + 1];
                for (i, &c) in k.iter().enumerate() {
                    next[i] += c;
                    next[i + 1] += c;
                }
                k = next;
            }
            let s: f32 = k.iter().sum();
            k.iter().map(|c| c / s).collect()
        };
        let img = || Image::new(0, 0);
        Ok(Self {
            params,
            window,
            d: BarronDerivatives::default(),
            prods: std::array::from_fn(|_| img()),
            sums: std::array::from_fn(|_| img()),
            tmp: img(),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &LucasKanadeParams {
        &self.params
    }

    /// The flow of the window's centre frame (see [`BarronDerivatives::compute`]) into
    /// `out`; pixels whose smaller eigenvalue is below `tau` are invalid.
    ///
    /// # Errors
    /// As [`BarronDerivatives::compute`].
    pub fn compute_into(&mut self, frames: &[ImageView<'_, f32>], out: &mut Flow) -> Result<()> {
        self.d
            .compute(frames, self.params.sigma, self.params.sigma_t)?;
        let (w, h) = self.d.ix.size();
        for p in self.prods.iter_mut().chain(self.sums.iter_mut()) {
            p.resize(w, h);
        }
        self.tmp.resize(w, h);
        let (ix, iy, it) = (
            self.d.ix.as_slice(),
            self.d.iy.as_slice(),
            self.d.it.as_slice(),
        );
        for i in 0..w * h {
            let (x, y, t) = (ix[i], iy[i], it[i]);
            self.prods[0].as_mut_slice()[i] = x * x;
            self.prods[1].as_mut_slice()[i] = x * y;
            self.prods[2].as_mut_slice()[i] = y * y;
            self.prods[3].as_mut_slice()[i] = x * t;
            self.prods[4].as_mut_slice()[i] = y * t;
        }
        for k in 0..5 {
            conv_h(
                self.prods[k].as_slice(),
                self.tmp.as_mut_slice(),
                w,
                h,
                &self.window,
            );
            conv_v(
                self.tmp.as_slice(),
                self.sums[k].as_mut_slice(),
                w,
                h,
                &self.window,
            );
        }
        out.resize(w, h);
        let tau = f64::from(self.params.tau);
        for y in 0..h {
            for x in 0..w {
                let i = y * w + x;
                let g = |k: usize| f64::from(self.sums[k].as_slice()[i]);
                let (a, b, c, p, q) = (g(0), g(1), g(2), g(3), g(4));
                let lmin = min_eigenvalue_2x2(a, b, c);
                let det = a * c - b * b;
                if lmin < tau || det.abs() < 1e-12 {
                    out.set_invalid(x, y);
                    continue;
                }
                let u = (-c * p + b * q) / det;
                let v = (b * p - a * q) / det;
                out.set(x, y, u as f32, v as f32);
            }
        }
        Ok(())
    }
}

/// One Lucas-Kanade estimate with fresh buffers (the flow of the centre frame).
///
/// # Errors
/// As [`LucasKanade::new`] and [`LucasKanade::compute_into`].
pub fn estimate(params: &LucasKanadeParams, frames: &[ImageView<'_, f32>]) -> Result<Flow> {
    let mut lk = LucasKanade::new(params.clone())?;
    let mut flow = Flow::new(0, 0);
    lk.compute_into(frames, &mut flow)?;
    Ok(flow)
}

/// Checks a positive parameter (re-exported helper for sibling modules).
pub(crate) fn positive(name: &'static str, v: f32) -> Result<()> {
    check_positive(name, v)
}
