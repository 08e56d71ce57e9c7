//! Synthetic outdoor sequences with exact ground truth, for stabilization and
//! independent-motion tests and for the RSTA simulator.
//!
//! The world: a textured ground plane (`z = 0`, z up), a band of textured hills at
//! infinity on the horizon under a plain sky, and one to three textured box vehicles
//! driving on the ground. A pinhole camera on a vehicle moves forward at a constant
//! speed, pans slowly, and shakes (pitch, yaw, roll and height), like a camera on a
//! vehicle driving cross-country. Every frame is a deterministic function of the seed
//! and the frame number, so any frame can be rendered on its own.
//!
//! Ground truth per frame: the camera pose (`world_from_camera`) and intrinsics, each
//! vehicle's pose, a label image (0 for the scene, `i + 1` for the pixels whose centre
//! sees vehicle `i`) and the vehicles' boxes ([`TruthObject`]). Textures are
//! mip-mapped, so distant ground does not alias.
//!
//! ```
//! use rcs_vision::image::Image;
//! use rcs_vision::outdoor::{OutdoorParams, OutdoorScene};
//!
//! let scene = OutdoorScene::new(OutdoorParams { width: 64, height: 64, seed: 3, ..Default::default() }).unwrap();
//! let mut frame = Image::<u8>::new(64, 64);
//! let mut labels = Image::<u8>::new(64, 64);
//! scene.render_into(0, &mut frame.view_mut(), &mut labels.view_mut()).unwrap();
//! let truth = scene.truth_objects(&labels.view());
//! assert!(truth.len() <= 3);
//! ```

use crate::error::{Result, VisionError};
use crate::image::{Image, ImageView, ImageViewMut, check_size};
use crate::synthetic::SplitMix64;

/// A 3-vector.
pub type Vec3 = [f64; 3];
/// A 3x3 matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut m = [[0.0; 3]; 3];
    for (i, row) in m.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    m
}

fn mat_vec(a: &Mat3, v: &Vec3) -> Vec3 {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

fn transpose(a: &Mat3) -> Mat3 {
    [
        [a[0][0], a[1][0], a[2][0]],
        [a[0][1], a[1][1], a[2][1]],
        [a[0][2], a[1][2], a[2][2]],
    ]
}

/// A rigid transform `p_target = rotation * p_source + translation`.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Pose3 {
    /// Rotation matrix, row-major.
    pub rotation: Mat3,
    /// Translation, metres.
    pub translation: Vec3,
}

impl Pose3 {
    /// Applies the transform to a point.
    pub fn apply(&self, p: &Vec3) -> Vec3 {
        let r = mat_vec(&self.rotation, p);
        [
            r[0] + self.translation[0],
            r[1] + self.translation[1],
            r[2] + self.translation[2],
        ]
    }

    /// The inverse transform.
    pub fn inverse(&self) -> Self {
        let rt = transpose(&self.rotation);
        let t = mat_vec(&rt, &self.translation);
        Self {
            rotation: rt,
            translation: [-t[0], -t[1], -t[2]],
        }
    }

    /// `self ∘ other`: first `other`, then `self`.
    pub fn compose(&self, other: &Self) -> Self {
        Self {
            rotation: mat_mul(&self.rotation, &other.rotation),
            translation: self.apply(&other.translation),
        }
    }
}

/// Pinhole intrinsics: `u = fx X/Z + cx`, `v = fy Y/Z + cy` in the camera frame (x right,
/// y down, z forward), pixel centres at integer coordinates.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Intrinsics {
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

/// The camera of one frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct CameraState {
    /// Camera frame (x right, y down, z forward) to world (x east, y north, z up).
    pub world_from_camera: Pose3,
    /// Intrinsics.
    pub intrinsics: Intrinsics,
}

impl CameraState {
    /// Projects a world point to pixel coordinates, or `None` behind the camera.
    pub fn project(&self, p: &Vec3) -> Option<(f64, f64)> {
        let c = self.world_from_camera.inverse().apply(p);
        (c[2] > 1e-6).then(|| {
            (
                self.intrinsics.focal_px * c[0] / c[2] + self.intrinsics.cx,
                self.intrinsics.focal_px * c[1] / c[2] + self.intrinsics.cy,
            )
        })
    }
}

/// A vehicle's state in one frame.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct VehicleState {
    /// Centre of the footprint on the ground (x, y), metres.
    pub position: [f64; 2],
    /// Heading, radians from +x towards +y.
    pub heading_rad: f64,
    /// Length, width, height, metres.
    pub size_m: [f64; 3],
    /// Speed, metres per frame.
    pub speed_m_per_frame: f64,
}

/// One vehicle as seen in a frame: its label and the bounding box of its pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
pub struct TruthObject {
    /// Vehicle index (label - 1).
    pub id: usize,
    /// Left column.
    pub x0: usize,
    /// Top row.
    pub y0: usize,
    /// Right column (inclusive).
    pub x1: usize,
    /// Bottom row (inclusive).
    pub y1: usize,
    /// Number of pixels.
    pub area: usize,
}

/// Parameters of a generated outdoor scenario.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OutdoorParams {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Camera height above the ground, metres.
    pub camera_height_m: f64,
    /// Downward pitch of the camera, degrees.
    pub pitch_deg: f64,
    /// Forward speed of the camera, metres per frame.
    pub speed_m_per_frame: f64,
    /// Slow pan (yaw rate), degrees per frame (positive turns right).
    pub pan_deg_per_frame: f64,
    /// Standard deviation of the rotational shake (pitch, yaw; roll half), degrees.
    pub shake_deg: f64,
    /// Standard deviation of the vertical bounce, metres.
    pub bounce_m: f64,
    /// Number of vehicles (0..=3).
    pub vehicles: usize,
    /// Slowest vehicle speed, metres per frame.
    pub vehicle_speed_min: f64,
    /// Fastest vehicle speed, metres per frame.
    pub vehicle_speed_max: f64,
    /// Nearest vehicle distance at the start, metres.
    pub vehicle_distance_min_m: f64,
    /// Farthest vehicle distance at the start, metres.
    pub vehicle_distance_max_m: f64,
    /// Standard deviation of sensor noise, grey levels.
    pub noise_sigma: f64,
    /// Seed: everything follows from it.
    pub seed: u64,
}

impl Default for OutdoorParams {
    fn default() -> Self {
        Self {
            width: 256,
            height: 256,
            hfov_deg: 50.0,
            camera_height_m: 2.5,
            pitch_deg: 4.0,
            speed_m_per_frame: 0.12,
            pan_deg_per_frame: 0.05,
            shake_deg: 0.3,
            bounce_m: 0.02,
            vehicles: 2,
            vehicle_speed_min: 0.15,
            vehicle_speed_max: 0.3,
            vehicle_distance_min_m: 25.0,
            vehicle_distance_max_m: 55.0,
            noise_sigma: 1.0,
            seed: 1,
        }
    }
}

impl OutdoorParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] naming the first bad parameter.
    pub fn validate(&self) -> Result<()> {
        let bad = |name: &'static str, value: f64, reason: &'static str| {
            Err(VisionError::InvalidParameter {
                name,
                value: value.to_string(),
                reason,
            })
        };
        if self.width < 8 || self.height < 8 || self.width > 8192 || self.height > 8192 {
            return bad(
                "width",
                self.width as f64,
                "frames must be 8..=8192 pixels a side",
            );
        }
        if !(self.hfov_deg > 5.0 && self.hfov_deg < 150.0) {
            return bad("hfov_deg", self.hfov_deg, "must be in 5..150");
        }
        if !(self.camera_height_m > 0.1 && self.camera_height_m < 100.0) {
            return bad(
                "camera_height_m",
                self.camera_height_m,
                "must be in 0.1..100",
            );
        }
        if !(self.pitch_deg > -30.0 && self.pitch_deg < 60.0) {
            return bad("pitch_deg", self.pitch_deg, "must be in -30..60");
        }
        for (name, v) in [
            ("speed_m_per_frame", self.speed_m_per_frame),
            ("shake_deg", self.shake_deg),
            ("bounce_m", self.bounce_m),
            ("noise_sigma", self.noise_sigma),
        ] {
            if !(v.is_finite() && (0.0..=100.0).contains(&v)) {
                return bad(name, v, "must be in 0..=100");
            }
        }
        if !self.pan_deg_per_frame.is_finite() || self.pan_deg_per_frame.abs() > 10.0 {
            return bad(
                "pan_deg_per_frame",
                self.pan_deg_per_frame,
                "must be in -10..=10",
            );
        }
        if self.vehicles > 3 {
            return bad("vehicles", self.vehicles as f64, "must be 0..=3");
        }
        if !(self.vehicle_speed_min > 0.0 && self.vehicle_speed_max >= self.vehicle_speed_min) {
            return bad(
                "vehicle_speed_min",
                self.vehicle_speed_min,
                "must be > 0 and <= vehicle_speed_max",
            );
        }
        if !(self.vehicle_distance_min_m >= 5.0
            && self.vehicle_distance_max_m >= self.vehicle_distance_min_m)
        {
            return bad(
                "vehicle_distance_min_m",
                self.vehicle_distance_min_m,
                "must be >= 5 and <= vehicle_distance_max_m",
            );
        }
        Ok(())
    }

    /// Sets one parameter from text (`--set KEY=VALUE`), then validates.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] for an unknown key or a bad value.
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        fn num<T: std::str::FromStr>(name: &'static str, v: &str) -> Result<T> {
            crate::error::parse_param(name, v, "not a valid number")
        }
        match key {
            "width" => self.width = num("width", value)?,
            "height" => self.height = num("height", value)?,
            "hfov_deg" => self.hfov_deg = num("hfov_deg", value)?,
            "camera_height_m" => self.camera_height_m = num("camera_height_m", value)?,
            "pitch_deg" => self.pitch_deg = num("pitch_deg", value)?,
            "speed_m_per_frame" => self.speed_m_per_frame = num("speed_m_per_frame", value)?,
            "pan_deg_per_frame" => self.pan_deg_per_frame = num("pan_deg_per_frame", value)?,
            "shake_deg" => self.shake_deg = num("shake_deg", value)?,
            "bounce_m" => self.bounce_m = num("bounce_m", value)?,
            "vehicles" => self.vehicles = num("vehicles", value)?,
            "vehicle_speed_min" => self.vehicle_speed_min = num("vehicle_speed_min", value)?,
            "vehicle_speed_max" => self.vehicle_speed_max = num("vehicle_speed_max", value)?,
            "vehicle_distance_min_m" => {
                self.vehicle_distance_min_m = num("vehicle_distance_min_m", value)?
            }
            "vehicle_distance_max_m" => {
                self.vehicle_distance_max_m = num("vehicle_distance_max_m", value)?
            }
            "noise_sigma" => self.noise_sigma = num("noise_sigma", value)?,
            "seed" => self.seed = num("seed", value)?,
            _ => {
                return Err(VisionError::InvalidParameter {
                    name: "key",
                    value: key.to_string(),
                    reason: "unknown outdoor scenario parameter",
                });
            }
        }
        self.validate()
    }
}

/// `x.floor()` without a libm call: exact for |x| < 2^52 (beyond, `x` is an integer
/// and `floor` is taken as is).
#[inline(always)]
fn floor_exact(x: f64) -> f64 {
    if x.abs() < 4.0e15 {
        let t = x as i64 as f64;
        t - f64::from(u8::from(t > x))
    } else {
        x.floor()
    }
}

/// `2^e` exactly, for `-1022 <= e <= 1023`.
#[inline(always)]
fn pow2(e: i64) -> f64 {
    f64::from_bits(((1023 + e) as u64) << 52)
}

/// `x.round().clamp(0.0, 255.0) as u8` without a libm call (the same for every `x`:
/// `round` is half away from zero, NaN gives 0).
#[inline(always)]
fn round_to_u8(x: f64) -> u8 {
    if x.is_nan() || x <= 0.0 {
        return 0;
    }
    if x >= 255.0 {
        return 255;
    }
    let t = x as u32;
    (t + u32::from(x - t as f64 >= 0.5)) as u8
}

/// `SplitMix64::normal` from its two uniforms: `u1` (already kept from 0) and `u2`.
#[inline(always)]
fn normal_exact(u1: f64, u2: f64) -> f64 {
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// [`normal_exact`] by polynomials, without libm: `ln` on the mantissa reduced to
/// `[sqrt(1/2), sqrt(2))` (series of `atanh`), `cos(2 pi u2)` by quadrant and Taylor
/// series on `[-pi/4, pi/4]`. Its error is below `NORMAL_FAST_ERROR` for every pair of
/// uniforms the generator gives (multiples of `2^-53`, `u1 >= 2^-1022`); the test
/// `normal_fast_error` measures it.
#[inline(always)]
fn normal_fast(u1: f64, u2: f64) -> f64 {
    // ln(u1) = e ln 2 + ln m, m in [sqrt(1/2), sqrt(2)).
    let bits = u1.to_bits();
    let mut e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let mut m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    // Halve m above sqrt(2) (one less in the exponent), without a branch: the
    // comparison goes either way at random.
    let big = u64::from(m > std::f64::consts::SQRT_2);
    m = f64::from_bits(m.to_bits() - (big << 52));
    e += big as i64;
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    // ln m = 2 atanh(s) = 2 (s + s^3/3 + ... + s^13/13); |s| < 0.172.
    let p = s2
        * (1.0 / 3.0
            + s2 * (1.0 / 5.0
                + s2 * (1.0 / 7.0 + s2 * (1.0 / 9.0 + s2 * (1.0 / 11.0 + s2 * (1.0 / 13.0))))));
    let ln = e as f64 * std::f64::consts::LN_2 + 2.0 * (s + s * p);
    let radius = (-2.0 * ln).sqrt();
    // cos(2 pi u2) = cos(q pi/2 + a), q the nearest quarter turn.
    let quarters = u2 * 4.0;
    let q = (quarters + 0.5) as i64;
    let a = (quarters - q as f64) * std::f64::consts::FRAC_PI_2;
    let a2 = a * a;
    // Taylor series to a^13 (sin) and a^14 (cos): the next terms are below 2e-14.
    let sin = a + a
        * a2
        * (-1.0 / 6.0
            + a2 * (1.0 / 120.0
                + a2 * (-1.0 / 5040.0
                    + a2 * (1.0 / 362_880.0
                        + a2 * (-1.0 / 39_916_800.0 + a2 * (1.0 / 6_227_020_800.0))))));
    let cos = 1.0
        + a2 * (-0.5
            + a2 * (1.0 / 24.0
                + a2 * (-1.0 / 720.0
                    + a2 * (1.0 / 40_320.0
                        + a2 * (-1.0 / 3_628_800.0
                            + a2 * (1.0 / 479_001_600.0 + a2 * (-1.0 / 87_178_291_200.0)))))));
    // Quarter turns 0..3: cos, -sin, -cos, sin (selected without a branch).
    let c = [cos, sin][(q & 1) as usize];
    let negative = ((q ^ (q >> 1)) & 1) as u64;
    radius * f64::from_bits(c.to_bits() ^ (negative << 63))
}

/// Bound on `|normal_fast - normal_exact|` (the measured error is below 1e-12): a
/// pixel whose value plus noise falls nearer than this (times sigma, plus a margin)
/// to a rounding step is computed with [`normal_exact`].
const NORMAL_FAST_ERROR: f64 = 1e-9;

/// A periodic, mip-mapped texture (levels of 2x2 box averages), sampled trilinearly.
#[derive(Clone, Debug)]
struct MipTexture {
    levels: Vec<Image<f32>>,
}

impl MipTexture {
    /// A `size x size` texture (size a power of two): a sum of sinusoids with integer
    /// wave numbers (so it tiles) between `k_lo` and `k_hi` cycles per tile, around
    /// `mean` with standard deviation about `contrast`.
    fn periodic(
        rng: &mut SplitMix64,
        size: usize,
        waves: usize,
        k_lo: f64,
        k_hi: f64,
        mean: f64,
        contrast: f64,
    ) -> Self {
        // The sampler masks coordinates by the size.
        debug_assert!(size.is_power_of_two());
        let tau = std::f64::consts::TAU;
        let mut comps = Vec::with_capacity(waves);
        for _ in 0..waves {
            let k = rng.uniform(k_lo, k_hi);
            let dir = rng.uniform(0.0, tau);
            let (kx, ky) = ((k * dir.cos()).round(), (k * dir.sin()).round());
            let amp = contrast * (2.0 / waves as f64).sqrt() * (k_lo / k.max(k_lo)).sqrt();
            comps.push((kx, ky, rng.uniform(0.0, tau), amp));
        }
        // Separable evaluation: sin(a x + b y + p) = sin(a x) cos(b y + p) + cos(a x) sin(b y + p).
        let n = size as f64;
        let mut base = Image::<f32>::new(size, size);
        for &(kx, ky, ph, amp) in &comps {
            let sx: Vec<(f64, f64)> = (0..size)
                .map(|x| (tau * kx * x as f64 / n).sin_cos())
                .collect();
            for y in 0..size {
                let (sy, cy) = (tau * ky * y as f64 / n + ph).sin_cos();
                let row = base.row_mut(y);
                for (o, &(s, c)) in row.iter_mut().zip(&sx) {
                    *o += (amp * (s * cy + c * sy)) as f32;
                }
            }
        }
        for p in base.as_mut_slice() {
            *p += mean as f32;
        }
        let mut levels = vec![base];
        while levels[levels.len() - 1].width() > 1 {
            let prev = &levels[levels.len() - 1];
            let s = prev.width() / 2;
            let next = Image::from_fn(s, s, |x, y| {
                0.25 * (prev.get(2 * x, 2 * y)
                    + prev.get(2 * x + 1, 2 * y)
                    + prev.get(2 * x, 2 * y + 1)
                    + prev.get(2 * x + 1, 2 * y + 1))
            });
            levels.push(next);
        }
        Self { levels }
    }

    /// Bilinear sample of one (periodic, power-of-two sized) level at (u, v) in its
    /// texels: `rem_euclid` by the size is a mask, `floor` a cast (both exact here).
    #[inline]
    fn bilinear(img: &Image<f32>, u: f64, v: f64) -> f64 {
        let n = img.width();
        let mask = n as i64 - 1;
        let (u, v) = (u - 0.5, v - 0.5);
        let (x0, y0) = (floor_exact(u), floor_exact(v));
        let (fx, fy) = (u - x0, v - y0);
        let xi = ((x0 as i64) & mask) as usize;
        let yi = ((y0 as i64) & mask) as usize;
        let x1 = (xi + 1) & mask as usize;
        let y1 = (yi + 1) & mask as usize;
        let data = img.as_slice();
        let (r0, r1) = (&data[yi * n..yi * n + n], &data[y1 * n..y1 * n + n]);
        let top = r0[xi] as f64 * (1.0 - fx) + r0[x1] as f64 * fx;
        let bot = r1[xi] as f64 * (1.0 - fx) + r1[x1] as f64 * fx;
        top * (1.0 - fy) + bot * fy
    }

    /// Sample at (u, v) in level-0 texels, with `footprint` texels per pixel: trilinear
    /// between the levels `log2(footprint)` falls between. No `log2` where the level is
    /// the first or the last (the value it would give is exact there).
    #[inline]
    fn sample(&self, u: f64, v: f64, footprint: f64) -> f64 {
        let last = self.levels.len() - 1;
        // `footprint.max(1.0).log2().min(last)`; NaN goes to level 0, as
        // `max` does.
        let lod = if footprint.is_nan() || footprint <= 1.0 {
            0.0
        } else if footprint >= pow2(last as i64) {
            last as f64
        } else {
            footprint.log2().min(last as f64)
        };
        // lod >= 0: the cast is the floor.
        let l0 = lod as usize;
        let l1 = (l0 + 1).min(last);
        let t = lod - l0 as f64;
        // Division by a power of two is the product with its exact inverse.
        let (i0, i1) = (pow2(-(l0 as i64)), pow2(-(l1 as i64)));
        let a = Self::bilinear(&self.levels[l0], u * i0, v * i0);
        if t <= 0.0 || l1 == l0 {
            return a;
        }
        let b = Self::bilinear(&self.levels[l1], u * i1, v * i1);
        a + t * (b - a)
    }

    fn mean(&self) -> f64 {
        self.levels[self.levels.len() - 1].get(0, 0) as f64
    }
}

#[derive(Clone, Debug)]
struct Vehicle {
    start: [f64; 2],
    heading: f64,
    speed: f64,
    turn_rate: f64,
    size: [f64; 3],
    texture: MipTexture,
}

/// One vehicle box prepared for a frame's rays: the camera centre in the box frame (x
/// along the heading, y left, z up), the slabs, and the pixel rows and columns its
/// projection can cover (a margin around the corners' projections; every pixel when a
/// corner is near or behind the camera plane).
struct BoxRay<'a> {
    texture: &'a MipTexture,
    label: u8,
    u_offset: f64,
    cos: f64,
    sin: f64,
    lo: Vec3,
    bounds: [(f64, f64); 3],
    rows: std::ops::Range<usize>,
    cols: std::ops::Range<usize>,
}

impl<'a> BoxRay<'a> {
    /// Vehicle `i` at `(x, y, heading)` seen by `cam`; `None` when it is wholly behind
    /// the camera.
    fn new(
        v: &'a Vehicle,
        i: usize,
        (bx, by, h): (f64, f64, f64),
        cam: &CameraState,
        width: usize,
        height: usize,
    ) -> Option<Self> {
        let (c, s) = (h.cos(), h.sin());
        let o = cam.world_from_camera.translation;
        let r = cam.world_from_camera.rotation;
        let (px, py) = (o[0] - bx, o[1] - by);
        let half = [v.size[0] / 2.0, v.size[1] / 2.0];
        let bounds = [(-half[0], half[0]), (-half[1], half[1]), (0.0, v.size[2])];
        // Project the corners: the rays that hit the box are those of the pixels in
        // their convex hull (all corners in front), none (all behind).
        let (mut all_front, mut any_front) = (true, false);
        let (mut u0, mut u1, mut v0, mut v1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for corner in 0..8 {
            let lx = if corner & 1 == 0 { -half[0] } else { half[0] };
            let ly = if corner & 2 == 0 { -half[1] } else { half[1] };
            let lz = if corner & 4 == 0 { 0.0 } else { v.size[2] };
            let p = [
                bx + c * lx - s * ly - o[0],
                by + s * lx + c * ly - o[1],
                lz - o[2],
            ];
            let cam_p: Vec3 =
                std::array::from_fn(|j| r[0][j] * p[0] + r[1][j] * p[1] + r[2][j] * p[2]);
            any_front |= cam_p[2] >= -0.05;
            if cam_p[2] < 0.05 {
                all_front = false;
                continue;
            }
            let u = cam.intrinsics.focal_px * cam_p[0] / cam_p[2] + cam.intrinsics.cx;
            let w = cam.intrinsics.focal_px * cam_p[1] / cam_p[2] + cam.intrinsics.cy;
            (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(w), v1.max(w));
        }
        if !any_front {
            return None;
        }
        // A pixel whose centre is within the hull is hit; 2 pixels of margin cover the
        // rounding of the two computations.
        let span = |lo: f64, hi: f64, n: usize| {
            let a = (lo - 2.0).max(0.0).min(n as f64) as usize;
            let b = (hi + 3.0).max(0.0).min(n as f64) as usize;
            a..b
        };
        let (rows, cols) = if all_front {
            (span(v0, v1, height), span(u0, u1, width))
        } else {
            (0..height, 0..width)
        };
        Some(Self {
            texture: &v.texture,
            label: i as u8 + 1,
            u_offset: 64.0 * i as f64,
            cos: c,
            sin: s,
            lo: [c * px + s * py, -s * px + c * py, o[2]],
            bounds,
            rows,
            cols,
        })
    }

    /// The ray along `d` (world, length `norm`) against the box, nearer than `best_t`:
    /// the entry distance and the shaded texture value there.
    #[inline]
    fn hit(&self, d: &Vec3, best_t: f64, norm: f64, f: f64) -> Option<(f64, f64)> {
        let (c, s, lo, bounds) = (self.cos, self.sin, &self.lo, &self.bounds);
        let ld = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
        let (mut t0, mut t1, mut axis) = (0.0f64, best_t, usize::MAX);
        for a in 0..3 {
            if ld[a].abs() < 1e-12 {
                if lo[a] < bounds[a].0 || lo[a] > bounds[a].1 {
                    return None;
                }
                continue;
            }
            let (mut ta, mut tb) = ((bounds[a].0 - lo[a]) / ld[a], (bounds[a].1 - lo[a]) / ld[a]);
            if ta > tb {
                std::mem::swap(&mut ta, &mut tb);
            }
            if ta > t0 {
                t0 = ta;
                axis = a;
            }
            t1 = t1.min(tb);
            if t0 > t1 {
                return None;
            }
        }
        if axis == usize::MAX || t0 >= best_t {
            return None;
        }
        let p = [lo[0] + t0 * ld[0], lo[1] + t0 * ld[1], lo[2] + t0 * ld[2]];
        let (u, w, shade) = match axis {
            0 => (p[1] + 10.0, p[2], 0.9),
            1 => (p[0], p[2], 1.0),
            _ => (p[0], p[1] + 5.0, 1.15),
        };
        let fp = t0 * norm / f * VEHICLE_TEXELS_PER_M;
        let value = shade
            * self.texture.sample(
                u * VEHICLE_TEXELS_PER_M + self.u_offset,
                w * VEHICLE_TEXELS_PER_M,
                fp,
            );
        Some((t0, value))
    }
}

const GROUND_TEXELS_PER_M: f64 = 32.0;
const SKYLINE_SAMPLES: usize = 4096;
const VEHICLE_TEXELS_PER_M: f64 = 48.0;

/// A generated outdoor scenario (module docs).
#[derive(Clone, Debug)]
pub struct OutdoorScene {
    params: OutdoorParams,
    ground: MipTexture,
    hills: MipTexture,
    skyline: Vec<f64>,
    shake: [Vec<(f64, f64, f64)>; 4],
    vehicles: Vec<Vehicle>,
    heading0: f64,
}

impl OutdoorScene {
    /// Generates the scenario.
    ///
    /// # Errors
    /// [`VisionError::InvalidParameter`] when the parameters do not validate.
    pub fn new(params: OutdoorParams) -> Result<Self> {
        params.validate()?;
        let mut rng = SplitMix64::new(params.seed ^ 0x5EED_0D00);
        let ground = MipTexture::periodic(&mut rng, 512, 40, 3.0, 120.0, 128.0, 30.0);
        let hills = MipTexture::periodic(&mut rng, 256, 24, 4.0, 60.0, 95.0, 28.0);
        // Ridge elevation (radians) of the hills, tabulated over the azimuth.
        let terms: Vec<(f64, f64, f64)> = (0..8)
            .map(|i| {
                let k = ((i + 1) as f64 * rng.uniform(1.0, 3.0)).round().max(1.0) * 4.0;
                (
                    k,
                    rng.uniform(0.0, std::f64::consts::TAU),
                    rng.uniform(0.3, 1.0) / (i + 1) as f64,
                )
            })
            .collect();
        let skyline = (0..=SKYLINE_SAMPLES)
            .map(|i| {
                let az = std::f64::consts::TAU * i as f64 / SKYLINE_SAMPLES as f64;
                let deg: f64 = terms
                    .iter()
                    .map(|&(k, ph, a)| a * (k * az + ph).sin())
                    .sum();
                (1.8 + deg).max(0.3).to_radians()
            })
            .collect();
        // Shake: sums of sinusoids (smooth wander) per axis: yaw, pitch, roll, height.
        let mut axis = || -> Vec<(f64, f64, f64)> {
            (0..5)
                .map(|_| {
                    (
                        std::f64::consts::TAU * rng.uniform(0.03, 0.45),
                        rng.uniform(0.0, std::f64::consts::TAU),
                        rng.uniform(0.5, 1.0),
                    )
                })
                .collect()
        };
        let shake = [axis(), axis(), axis(), axis()];
        let heading0 = rng.uniform(0.0, std::f64::consts::TAU);
        let (fwd, right) = (
            [heading0.cos(), heading0.sin()],
            [heading0.sin(), -heading0.cos()],
        );
        let half_fov = (params.hfov_deg / 2.0).to_radians();
        let mut vehicles: Vec<Vehicle> = Vec::new();
        let mut attempts = 0;
        while vehicles.len() < params.vehicles && attempts < 200 {
            attempts += 1;
            let dist = rng.uniform(params.vehicle_distance_min_m, params.vehicle_distance_max_m);
            let side = rng.uniform(-0.6, 0.6) * half_fov.tan() * dist;
            let pos = [
                fwd[0] * dist + right[0] * side,
                fwd[1] * dist + right[1] * side,
            ];
            // Mostly crossing the line of sight, towards the centre line.
            let dir = if side > 0.0 { -1.0 } else { 1.0 };
            let cross = heading0 - std::f64::consts::FRAC_PI_2 * dir + rng.uniform(-0.6, 0.6);
            let size = [
                rng.uniform(4.0, 7.0),
                rng.uniform(2.0, 2.6),
                rng.uniform(1.8, 2.8),
            ];
            if vehicles
                .iter()
                .any(|v| (v.start[0] - pos[0]).hypot(v.start[1] - pos[1]) < 10.0)
            {
                continue;
            }
            let mean = if rng.next_f64() < 0.5 {
                rng.uniform(60.0, 95.0)
            } else {
                rng.uniform(150.0, 175.0)
            };
            vehicles.push(Vehicle {
                start: pos,
                heading: cross,
                speed: rng.uniform(params.vehicle_speed_min, params.vehicle_speed_max),
                turn_rate: rng.uniform(-0.004, 0.004),
                size,
                texture: MipTexture::periodic(&mut rng, 256, 24, 2.0, 40.0, mean, 35.0),
            });
        }
        Ok(Self {
            params,
            ground,
            hills,
            skyline,
            shake,
            vehicles,
            heading0,
        })
    }

    fn ridge_at(&self, az: f64) -> f64 {
        let t =
            az.rem_euclid(std::f64::consts::TAU) / std::f64::consts::TAU * SKYLINE_SAMPLES as f64;
        let i = (t as usize).min(SKYLINE_SAMPLES - 1);
        let f = t - i as f64;
        self.skyline[i] + f * (self.skyline[i + 1] - self.skyline[i])
    }

    /// The parameters.
    pub fn params(&self) -> &OutdoorParams {
        &self.params
    }

    /// Frame size `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        (self.params.width, self.params.height)
    }

    /// Number of vehicles in the scene.
    pub fn vehicle_count(&self) -> usize {
        self.vehicles.len()
    }

    fn wander(terms: &[(f64, f64, f64)], k: f64) -> f64 {
        let norm: f64 = terms
            .iter()
            .map(|t| t.2 * t.2)
            .sum::<f64>()
            .sqrt()
            .max(1e-9);
        terms
            .iter()
            .map(|&(w, p, a)| a * (w * k + p).sin())
            .sum::<f64>()
            * std::f64::consts::SQRT_2
            / norm
    }

    /// The camera of frame `k`.
    pub fn camera(&self, k: usize) -> CameraState {
        let p = &self.params;
        let kf = k as f64;
        let shake = p.shake_deg.to_radians();
        let yaw = self.heading0
            - (p.pan_deg_per_frame.to_radians() * kf)
            - shake * Self::wander(&self.shake[0], kf);
        let pitch = p.pitch_deg.to_radians() + shake * Self::wander(&self.shake[1], kf);
        let roll = 0.5 * shake * Self::wander(&self.shake[2], kf);
        let height = p.camera_height_m + p.bounce_m * Self::wander(&self.shake[3], kf);
        // Forward motion along the base heading (the camera pans on its mount).
        let dist = p.speed_m_per_frame * kf;
        let pos = [
            self.heading0.cos() * dist,
            self.heading0.sin() * dist,
            height,
        ];
        // Camera axes in the world: forward f, right r, down d for the given angles.
        let (sy, cy) = yaw.sin_cos();
        let (sp, cp) = pitch.sin_cos();
        let (sr, cr) = roll.sin_cos();
        let f0 = [cy, sy, 0.0];
        let r0 = [sy, -cy, 0.0];
        let d0 = [0.0, 0.0, -1.0];
        // Pitch down about the right axis.
        let f1 = [
            f0[0] * cp + d0[0] * sp,
            f0[1] * cp + d0[1] * sp,
            f0[2] * cp + d0[2] * sp,
        ];
        let d1 = [
            d0[0] * cp - f0[0] * sp,
            d0[1] * cp - f0[1] * sp,
            d0[2] * cp - f0[2] * sp,
        ];
        // Roll about the forward axis (positive turns right towards down: clockwise).
        let r2 = [
            r0[0] * cr + d1[0] * sr,
            r0[1] * cr + d1[1] * sr,
            r0[2] * cr + d1[2] * sr,
        ];
        let d2 = [
            d1[0] * cr - r0[0] * sr,
            d1[1] * cr - r0[1] * sr,
            d1[2] * cr - r0[2] * sr,
        ];
        let rotation = [
            [r2[0], d2[0], f1[0]],
            [r2[1], d2[1], f1[1]],
            [r2[2], d2[2], f1[2]],
        ];
        let focal = p.width as f64 / 2.0 / (p.hfov_deg.to_radians() / 2.0).tan();
        CameraState {
            world_from_camera: Pose3 {
                rotation,
                translation: pos,
            },
            intrinsics: Intrinsics {
                focal_px: focal,
                cx: (p.width as f64 - 1.0) / 2.0,
                cy: (p.height as f64 - 1.0) / 2.0,
            },
        }
    }

    /// The vehicles in frame `k`.
    pub fn vehicles(&self, k: usize) -> impl Iterator<Item = VehicleState> + '_ {
        let kf = k as f64;
        self.vehicles.iter().map(move |v| {
            let (x, y, h) = Self::vehicle_at(v, kf);
            VehicleState {
                position: [x, y],
                heading_rad: h,
                size_m: v.size,
                speed_m_per_frame: v.speed,
            }
        })
    }

    fn vehicle_at(v: &Vehicle, k: f64) -> (f64, f64, f64) {
        let h = v.heading + v.turn_rate * k;
        if v.turn_rate.abs() < 1e-9 {
            let d = v.speed * k;
            return (
                v.start[0] + v.heading.cos() * d,
                v.start[1] + v.heading.sin() * d,
                h,
            );
        }
        let r = v.speed / v.turn_rate;
        (
            v.start[0] + r * (h.sin() - v.heading.sin()),
            v.start[1] - r * (h.cos() - v.heading.cos()),
            h,
        )
    }

    /// Renders frame `k` into `frame` and its vehicle labels into `labels` (0: scene,
    /// `i + 1`: vehicle `i`). Allocates nothing.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when a buffer is not the scene's size.
    pub fn render_into(
        &self,
        k: usize,
        frame: &mut ImageViewMut<'_, u8>,
        labels: &mut ImageViewMut<'_, u8>,
    ) -> Result<()> {
        self.render_camera_into(k, &self.camera(k), frame, labels)
    }

    /// Renders the scene as camera `cam` sees it, with the vehicles where they are in
    /// frame `k`, into `frame` and `labels` (as [`OutdoorScene::render_into`], which is
    /// this with the scene's own camera). The frame size is the scene's; `cam`'s
    /// intrinsics are used as given. Allocates nothing.
    ///
    /// # Errors
    /// [`VisionError::SizeMismatch`] when a buffer is not the scene's size.
    pub fn render_camera_into(
        &self,
        k: usize,
        cam: &CameraState,
        frame: &mut ImageViewMut<'_, u8>,
        labels: &mut ImageViewMut<'_, u8>,
    ) -> Result<()> {
        check_size("outdoor frame", self.size(), frame.size())?;
        check_size("outdoor labels", self.size(), labels.size())?;
        let (width, height) = self.size();
        let r = cam.world_from_camera.rotation;
        let o = cam.world_from_camera.translation;
        let f = cam.intrinsics.focal_px;
        let (cx, cy) = (cam.intrinsics.cx, cam.intrinsics.cy);
        let kf = k as f64;
        // Per-vehicle work done once per frame: the ray origin in the box frame, the
        // slabs, and the pixels the box can cover.
        let boxes: [Option<BoxRay<'_>>; 3] = std::array::from_fn(|i| {
            self.vehicles
                .get(i)
                .and_then(|v| BoxRay::new(v, i, Self::vehicle_at(v, kf), cam, width, height))
        });
        let mut rng = SplitMix64::new(
            self.params
                .seed
                .wrapping_mul(0x9E37_79B9)
                .wrapping_add(k as u64),
        );
        let sigma = self.params.noise_sigma;
        let noise_margin = NORMAL_FAST_ERROR * (1.0 + sigma) + 1e-9;
        let sky_top = 215.0;
        let hill_scale = 256.0 / std::f64::consts::TAU;
        let hill_fp = hill_scale / f * 4.0;
        let ground_mean = self.ground.mean();
        for y in 0..height {
            let out = frame.row_mut(y);
            let lab = labels.row_mut(y);
            // The ray direction is `r * ((x - cx) / f, (y - cy) / f, 1)`, summed in that
            // order: the row's term is the same along the row.
            let dcy = (y as f64 - cy) / f;
            let row_term = [r[0][1] * dcy, r[1][1] * dcy, r[2][1] * dcy];
            let in_row = boxes
                .each_ref()
                .map(|b| b.as_ref().filter(|b| b.rows.contains(&y)));
            for (x, (o_px, l_px)) in out.iter_mut().zip(lab.iter_mut()).enumerate() {
                let dcx = (x as f64 - cx) / f;
                let d = [
                    r[0][0] * dcx + row_term[0] + r[0][2],
                    r[1][0] * dcx + row_term[1] + r[1][2],
                    r[2][0] * dcx + row_term[2] + r[2][2],
                ];
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let mut best_t = f64::INFINITY;
                let mut label = 0u8;
                let mut value = 0.0;
                if d[2] < -1e-9 {
                    let t = -o[2] / d[2];
                    best_t = t;
                    let gx = o[0] + t * d[0];
                    let gy = o[1] + t * d[1];
                    // Footprint: distance per pixel, stretched by the grazing angle.
                    let dist = t * norm;
                    let grazing = (-d[2] / norm).max(1e-3);
                    let fp = dist / f / grazing.sqrt() * GROUND_TEXELS_PER_M;
                    value =
                        self.ground
                            .sample(gx * GROUND_TEXELS_PER_M, gy * GROUND_TEXELS_PER_M, fp);
                }
                for b in in_row.iter().flatten() {
                    if !b.cols.contains(&x) {
                        continue;
                    }
                    if let Some((t0, v)) = b.hit(&d, best_t, norm, f) {
                        best_t = t0;
                        label = b.label;
                        value = v;
                    }
                }
                if best_t.is_infinite() {
                    // Sky and hills at infinity, by direction.
                    let az = d[1].atan2(d[0]);
                    let el = (d[2] / norm).asin();
                    let ridge = self.ridge_at(az);
                    if el < ridge {
                        value = self.hills.sample(
                            az * hill_scale * 4.0,
                            el * hill_scale * 4.0,
                            hill_fp,
                        );
                    } else {
                        let e = (-el * 8.0).exp();
                        value = sky_top - 40.0 * e + 10.0 * (1.0 - e);
                    }
                } else if label == 0 && value == 0.0 {
                    value = ground_mean;
                }
                *o_px = if sigma > 0.0 {
                    // The draws of `rng.normal()`.
                    let u1 = rng.next_f64().max(f64::MIN_POSITIVE);
                    let u2 = rng.next_f64();
                    let q = value + sigma * normal_fast(u1, u2);
                    // Away from a rounding step the fast noise rounds as the exact one.
                    if (q - floor_exact(q) - 0.5).abs() > noise_margin {
                        round_to_u8(q)
                    } else {
                        round_to_u8(value + sigma * normal_exact(u1, u2))
                    }
                } else {
                    round_to_u8(value)
                };
                *l_px = label;
            }
        }
        Ok(())
    }

    /// Renders frame `k` into new images `(frame, labels)`.
    pub fn render(&self, k: usize) -> (Image<u8>, Image<u8>) {
        let (w, h) = self.size();
        let mut frame = Image::new(w, h);
        let mut labels = Image::new(w, h);
        // Sizes agree by construction.
        let _ = self.render_into(k, &mut frame.view_mut(), &mut labels.view_mut());
        (frame, labels)
    }

    /// The vehicles visible in a label image, with their boxes, ordered by id.
    pub fn truth_objects(&self, labels: &ImageView<'_, u8>) -> Vec<TruthObject> {
        truth_objects(labels)
    }
}

/// Boxes of the labelled regions of a label image (label `i + 1` is object `i`; 0 is
/// background), ordered by id.
pub fn truth_objects(labels: &ImageView<'_, u8>) -> Vec<TruthObject> {
    let mut objs: Vec<TruthObject> = Vec::new();
    for y in 0..labels.height() {
        for (x, &l) in labels.row(y).iter().enumerate() {
            if l == 0 {
                continue;
            }
            let id = l as usize - 1;
            match objs.iter_mut().find(|o| o.id == id) {
                Some(o) => {
                    o.x0 = o.x0.min(x);
                    o.x1 = o.x1.max(x);
                    o.y1 = y;
                    o.area += 1;
                }
                None => objs.push(TruthObject {
                    id,
                    x0: x,
                    y0: y,
                    x1: x,
                    y1: y,
                    area: 1,
                }),
            }
        }
    }
    objs.sort_by_key(|o| o.id);
    objs
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The renderer as it was before it was made fast (fifth session), pixel by pixel:
    /// the oracle the fast one must equal bit for bit.
    fn render_reference(
        scene: &OutdoorScene,
        k: usize,
        cam: &CameraState,
    ) -> (Image<u8>, Image<u8>) {
        fn sample_ref(t: &MipTexture, u: f64, v: f64, footprint: f64) -> f64 {
            fn bilinear(img: &Image<f32>, u: f64, v: f64) -> f64 {
                let n = img.width() as i64;
                let (u, v) = (u - 0.5, v - 0.5);
                let (x0, y0) = (u.floor(), v.floor());
                let (fx, fy) = (u - x0, v - y0);
                let xi = (x0 as i64).rem_euclid(n) as usize;
                let yi = (y0 as i64).rem_euclid(n) as usize;
                let x1 = (xi + 1) % n as usize;
                let y1 = (yi + 1) % n as usize;
                let top = img.get(xi, yi) as f64 * (1.0 - fx) + img.get(x1, yi) as f64 * fx;
                let bot = img.get(xi, y1) as f64 * (1.0 - fx) + img.get(x1, y1) as f64 * fx;
                top * (1.0 - fy) + bot * fy
            }
            let lod = footprint.max(1.0).log2().min((t.levels.len() - 1) as f64);
            let l0 = lod.floor() as usize;
            let l1 = (l0 + 1).min(t.levels.len() - 1);
            let w = lod - l0 as f64;
            let (s0, s1) = ((1u64 << l0) as f64, (1u64 << l1) as f64);
            let a = bilinear(&t.levels[l0], u / s0, v / s0);
            if w <= 0.0 || l1 == l0 {
                return a;
            }
            a + w * (bilinear(&t.levels[l1], u / s1, v / s1) - a)
        }
        let (width, height) = scene.size();
        let (mut frame, mut labels) = (
            Image::<u8>::new(width, height),
            Image::<u8>::new(width, height),
        );
        let (r, o, f) = (
            cam.world_from_camera.rotation,
            cam.world_from_camera.translation,
            cam.intrinsics.focal_px,
        );
        let mut rng = SplitMix64::new(
            scene
                .params
                .seed
                .wrapping_mul(0x9E37_79B9)
                .wrapping_add(k as u64),
        );
        for y in 0..height {
            for x in 0..width {
                let dc = [
                    (x as f64 - cam.intrinsics.cx) / f,
                    (y as f64 - cam.intrinsics.cy) / f,
                    1.0,
                ];
                let d = mat_vec(&r, &dc);
                let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                let (mut best_t, mut label, mut value) = (f64::INFINITY, 0u8, 0.0);
                if d[2] < -1e-9 {
                    let t = -o[2] / d[2];
                    best_t = t;
                    let fp = t * norm / f / (-d[2] / norm).max(1e-3).sqrt() * GROUND_TEXELS_PER_M;
                    value = sample_ref(
                        &scene.ground,
                        (o[0] + t * d[0]) * GROUND_TEXELS_PER_M,
                        (o[1] + t * d[1]) * GROUND_TEXELS_PER_M,
                        fp,
                    );
                }
                for (i, v) in scene.vehicles.iter().enumerate() {
                    let (bx, by, h) = OutdoorScene::vehicle_at(v, k as f64);
                    let (c, s) = (h.cos(), h.sin());
                    let (px, py) = (o[0] - bx, o[1] - by);
                    let lo = [c * px + s * py, -s * px + c * py, o[2]];
                    let ld = [c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]];
                    let bounds = [
                        (-v.size[0] / 2.0, v.size[0] / 2.0),
                        (-v.size[1] / 2.0, v.size[1] / 2.0),
                        (0.0, v.size[2]),
                    ];
                    let (mut t0, mut t1, mut axis, mut hit) = (0.0f64, best_t, usize::MAX, true);
                    for a in 0..3 {
                        if ld[a].abs() < 1e-12 {
                            if lo[a] < bounds[a].0 || lo[a] > bounds[a].1 {
                                hit = false;
                                break;
                            }
                            continue;
                        }
                        let (mut ta, mut tb) =
                            ((bounds[a].0 - lo[a]) / ld[a], (bounds[a].1 - lo[a]) / ld[a]);
                        if ta > tb {
                            std::mem::swap(&mut ta, &mut tb);
                        }
                        if ta > t0 {
                            t0 = ta;
                            axis = a;
                        }
                        t1 = t1.min(tb);
                        if t0 > t1 {
                            hit = false;
                            break;
                        }
                    }
                    if !hit || axis == usize::MAX || t0 >= best_t {
                        continue;
                    }
                    best_t = t0;
                    label = i as u8 + 1;
                    let p = [lo[0] + t0 * ld[0], lo[1] + t0 * ld[1], lo[2] + t0 * ld[2]];
                    let (u, w, shade) = match axis {
                        0 => (p[1] + 10.0, p[2], 0.9),
                        1 => (p[0], p[2], 1.0),
                        _ => (p[0], p[1] + 5.0, 1.15),
                    };
                    let fp = t0 * norm / f * VEHICLE_TEXELS_PER_M;
                    value = shade
                        * sample_ref(
                            &v.texture,
                            u * VEHICLE_TEXELS_PER_M + 64.0 * i as f64,
                            w * VEHICLE_TEXELS_PER_M,
                            fp,
                        );
                }
                if best_t.is_infinite() {
                    let az = d[1].atan2(d[0]);
                    let el = (d[2] / norm).asin();
                    if el < scene.ridge_at(az) {
                        let scale = 256.0 / std::f64::consts::TAU;
                        value = sample_ref(
                            &scene.hills,
                            az * scale * 4.0,
                            el * scale * 4.0,
                            scale / f * 4.0,
                        );
                    } else {
                        value = 215.0 - 40.0 * (-el * 8.0).exp() + 10.0 * (1.0 - (-el * 8.0).exp());
                    }
                } else if label == 0 && value == 0.0 {
                    value = scene.ground.mean();
                }
                let noise = if scene.params.noise_sigma > 0.0 {
                    scene.params.noise_sigma * rng.normal()
                } else {
                    0.0
                };
                frame.set(x, y, (value + noise).round().clamp(0.0, 255.0) as u8);
                labels.set(x, y, label);
            }
        }
        (frame, labels)
    }

    #[test]
    fn fast_renderer_equals_the_reference_on_random_poses() {
        let mut rng = SplitMix64::new(77);
        let (w, h) = (48, 36);
        for case in 0..24u64 {
            let scene = OutdoorScene::new(OutdoorParams {
                width: w,
                height: h,
                vehicles: 1 + case as usize % 3,
                noise_sigma: [0.0, 1.0, 3.0][case as usize % 3],
                seed: case,
                ..Default::default()
            })
            .unwrap();
            let k = rng.uniform(0.0, 200.0) as usize;
            // Around a vehicle, near and far, high and low, rolled, looking anywhere.
            let car = scene.vehicles(k).next().unwrap();
            let (az, dist) = (rng.uniform(0.0, 6.3), rng.uniform(4.0, 60.0));
            let eye = [
                car.position[0] + dist * az.cos(),
                car.position[1] + dist * az.sin(),
                rng.uniform(0.5, 12.0),
            ];
            let (yaw, pitch, roll) = (
                az + std::f64::consts::PI + rng.uniform(-0.6, 0.6),
                rng.uniform(-0.9, 0.4),
                rng.uniform(-0.3, 0.3),
            );
            let (sy, cy) = yaw.sin_cos();
            let (sp, cp) = pitch.sin_cos();
            let (sr, cr) = roll.sin_cos();
            let fwd = [cp * cy, cp * sy, sp];
            let right0 = [sy, -cy, 0.0];
            let down0 = [
                fwd[1] * right0[2] - fwd[2] * right0[1],
                fwd[2] * right0[0] - fwd[0] * right0[2],
                fwd[0] * right0[1] - fwd[1] * right0[0],
            ];
            let right: Vec3 = std::array::from_fn(|i| right0[i] * cr + down0[i] * sr);
            let down: Vec3 = std::array::from_fn(|i| down0[i] * cr - right0[i] * sr);
            let cam = CameraState {
                world_from_camera: Pose3 {
                    rotation: std::array::from_fn(|i| [right[i], down[i], fwd[i]]),
                    translation: eye,
                },
                intrinsics: Intrinsics {
                    focal_px: rng.uniform(20.0, 120.0),
                    cx: rng.uniform(10.0, 38.0),
                    cy: rng.uniform(8.0, 28.0),
                },
            };
            let (mut frame, mut labels) = (Image::<u8>::new(w, h), Image::<u8>::new(w, h));
            scene
                .render_camera_into(k, &cam, &mut frame.view_mut(), &mut labels.view_mut())
                .unwrap();
            let (want_frame, want_labels) = render_reference(&scene, k, &cam);
            assert_eq!(
                labels.as_slice(),
                want_labels.as_slice(),
                "labels, case {case}"
            );
            assert_eq!(
                frame.as_slice(),
                want_frame.as_slice(),
                "frame, case {case}"
            );
        }
    }

    #[test]
    fn normal_exact_is_the_generators_normal() {
        let mut a = SplitMix64::new(5);
        let mut b = a.clone();
        for _ in 0..10_000 {
            let u1 = b.next_f64().max(f64::MIN_POSITIVE);
            let u2 = b.next_f64();
            assert_eq!(a.normal().to_bits(), normal_exact(u1, u2).to_bits());
        }
    }

    #[test]
    fn normal_fast_error() {
        let ulp = 1.0 / (1u64 << 53) as f64;
        let mut u1s = vec![
            f64::MIN_POSITIVE,
            ulp,
            2.0 * ulp,
            0.5,
            0.5 - ulp,
            0.5 + ulp,
            1.0 - ulp,
            1.0 - 2.0 * ulp,
            0.25,
        ];
        u1s.extend(
            [0.5f64.sqrt(), 2.0f64.sqrt() / 4.0]
                .iter()
                .flat_map(|&m| [m - ulp, m, m + ulp]),
        );
        let mut u2s = vec![0.0, ulp, 1.0 - ulp];
        u2s.extend(
            (1..8).flat_map(|i| [i as f64 / 8.0 - ulp, i as f64 / 8.0, i as f64 / 8.0 + ulp]),
        );
        let mut rng = SplitMix64::new(9);
        for _ in 0..2000 {
            u1s.push(rng.next_f64().max(f64::MIN_POSITIVE));
            u2s.push(rng.next_f64());
        }
        let mut worst = 0.0f64;
        for &u1 in &u1s {
            for &u2 in u2s.iter().step_by(7).chain(&u2s[..24]) {
                worst = worst.max((normal_fast(u1, u2) - normal_exact(u1, u2)).abs());
            }
        }
        for _ in 0..200_000 {
            let (u1, u2) = (rng.next_f64().max(f64::MIN_POSITIVE), rng.next_f64());
            worst = worst.max((normal_fast(u1, u2) - normal_exact(u1, u2)).abs());
        }
        assert!(worst < NORMAL_FAST_ERROR / 100.0, "{worst:e}");
    }

    #[test]
    fn exact_helpers_equal_the_library() {
        let mut rng = SplitMix64::new(3);
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            2.5,
            254.5,
            254.49999999999997,
            255.0,
            255.5,
            0.49999999999999994,
            -1e-300,
            1e300,
            -1e300,
            4.5e15,
            -4.5e15,
            4.0e15 - 0.5,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        xs.extend((0..20_000).map(|_| rng.uniform(-300.0, 600.0)));
        xs.extend((0..2_000).map(|i| i as f64 * 0.5 - 300.0));
        for &x in &xs {
            assert_eq!(round_to_u8(x), x.round().clamp(0.0, 255.0) as u8, "{x}");
            if x.is_finite() {
                // Equal as numbers (the sign of a zero may differ; no caller sees it).
                assert_eq!(floor_exact(x), x.floor(), "{x}");
            }
        }
        for e in -60..60 {
            assert_eq!(pow2(e), 2f64.powi(e as i32));
        }
    }

    #[test]
    fn pose_algebra() {
        let scene = OutdoorScene::new(OutdoorParams::default()).unwrap();
        let c = scene.camera(5).world_from_camera;
        let p = [1.0, 2.0, 3.0];
        let q = c.inverse().apply(&c.apply(&p));
        assert!((0..3).all(|i| (p[i] - q[i]).abs() < 1e-9));
        let id = c.compose(&c.inverse());
        assert!((id.rotation[0][0] - 1.0).abs() < 1e-12 && id.translation[2].abs() < 1e-9);
    }

    #[test]
    fn camera_looks_forward_and_down() {
        let scene = OutdoorScene::new(OutdoorParams {
            shake_deg: 0.0,
            ..Default::default()
        })
        .unwrap();
        let cam = scene.camera(0);
        // A ground point far ahead projects near the horizon row, above the centre.
        let h = scene.heading0;
        let far = [1000.0 * h.cos(), 1000.0 * h.sin(), 0.0];
        let (u, v) = cam.project(&far).unwrap();
        assert!((u - cam.intrinsics.cx).abs() < 1.0, "{u}");
        let f = cam.intrinsics.focal_px;
        let expected = cam.intrinsics.cy - f * 4f64.to_radians().tan();
        assert!((v - expected).abs() < 1.0, "{v} vs {expected}");
    }
}
