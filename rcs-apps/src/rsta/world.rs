//! The RSTA scenario: a seeded outdoor world (rcs-vision's [`OutdoorScene`]: textured
//! terrain, hills on the horizon, one to three vehicles driving and turning on the
//! ground), a robot base driving over it, and a camera on the base's pan/tilt head.
//!
//! Frames: the world is the outdoor scene's (x east, y north, z up). The base's odometry
//! frame starts at the world origin turned by a seeded `world_from_odom_yaw` (so the
//! vehicles start somewhere around the robot, not necessarily in front of it). The head
//! is on a mast `camera_height_m` above the ground; pan turns left (counter-clockwise
//! seen from above), tilt looks up, as in rcs-motion. The camera pose of a frame is
//! `world_from_base * base_from_head(pan, tilt) * shake`, the shake a seeded sum of
//! sinusoids (the mount's vibration) in yaw, pitch and roll.
//!
//! Ground truth per frame ([`FrameTruth`]): each vehicle's bearing in head angles (the
//! pan and tilt that would centre it), its range, whether it is in the field of regard
//! (the head's pan/tilt range widened by half the field of view, within
//! `for_range_m`), and its box in the image. Only the evaluator reads it; the controller
//! never does.
//!
//! ```
//! use rcs_apps::rsta::world::{Scenario, ScenarioParams};
//! use rcs_vision::image::Image;
//!
//! let s = Scenario::new(ScenarioParams { width: 64, height: 48, ..Default::default() }).unwrap();
//! let mut frame = Image::<u8>::new(64, 48);
//! let mut labels = Image::<u8>::new(64, 48);
//! let odom = [0.0, 0.0, 0.0];
//! let cam = s.camera(0.0, odom, 0.1, 0.0);
//! s.render_into(0.0, &cam, &mut frame.view_mut(), &mut labels.view_mut()).unwrap();
//! let truth = s.truth(0.0, odom, &cam, &labels.view());
//! assert_eq!(truth.vehicles.iter().flatten().count(), s.vehicle_count());
//! ```

use serde::{Deserialize, Serialize};

use rcs_vision::image::{ImageView, ImageViewMut};
use rcs_vision::imo::PixelBox;
use rcs_vision::outdoor::{CameraState, Intrinsics, OutdoorParams, OutdoorScene, Pose3};
use rcs_vision::synthetic::SplitMix64;

use crate::sim::{SimError, check};

/// Most vehicles in a scenario.
pub const MAX_VEHICLES: usize = 3;

/// Parameters of a [`Scenario`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScenarioParams {
    /// Frame width, pixels.
    pub width: usize,
    /// Frame height, pixels.
    pub height: usize,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Vehicles' positions advance at this many frames per second (the scene's clock).
    pub frame_rate_hz: f64,
    /// Number of target vehicles (1..=3).
    pub vehicles: usize,
    /// Slowest vehicle, m/s.
    pub vehicle_speed_min_m_s: f64,
    /// Fastest vehicle, m/s.
    pub vehicle_speed_max_m_s: f64,
    /// Nearest vehicle at the start, m.
    pub vehicle_distance_min_m: f64,
    /// Farthest vehicle at the start, m.
    pub vehicle_distance_max_m: f64,
    /// Largest turn of the odometry frame against the world, degrees (seeded in
    /// `+-` this): how far off the robot's start heading the vehicles may be.
    pub start_yaw_spread_deg: f64,
    /// Height of the head (camera) above the ground, m.
    pub camera_height_m: f64,
    /// Standard deviation of the mount's rotational vibration (yaw and pitch; roll
    /// half), degrees.
    pub shake_deg: f64,
    /// Sensor noise, grey levels.
    pub noise_sigma: f64,
    /// Pan range of the head, degrees (min, max): with half the field of view, the
    /// field of regard.
    pub pan_range_deg: (f64, f64),
    /// Tilt range of the head, degrees (min, max).
    pub tilt_range_deg: (f64, f64),
    /// Vehicles farther than this are not in the field of regard, m.
    pub for_range_m: f64,
    /// Seed: everything follows from it.
    pub seed: u64,
    /// Frames taken while the head turns faster than this (pan or tilt) are not
    /// rendered, degrees per second (`None`: every frame is): the controller skips them
    /// (the `rsta_imo` node's `skip_rate_deg_s`; keep the two equal), and rendering is
    /// most of a run's time. Their ground truth projects the vehicles' boxes instead of
    /// reading rendered labels ([`Scenario::truth_projected`]).
    pub render_skip_rate_deg_s: Option<f64>,
}

impl Default for ScenarioParams {
    fn default() -> Self {
        Self {
            width: 160,
            height: 120,
            hfov_deg: 50.0,
            frame_rate_hz: 20.0,
            vehicles: 2,
            vehicle_speed_min_m_s: 2.0,
            vehicle_speed_max_m_s: 4.0,
            vehicle_distance_min_m: 25.0,
            vehicle_distance_max_m: 50.0,
            start_yaw_spread_deg: 60.0,
            camera_height_m: 2.5,
            shake_deg: 0.15,
            noise_sigma: 1.0,
            pan_range_deg: (-30.0, 30.0),
            tilt_range_deg: (-20.0, 20.0),
            for_range_m: 120.0,
            seed: 1,
            render_skip_rate_deg_s: None,
        }
    }
}

impl ScenarioParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad parameter.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            (1..=MAX_VEHICLES).contains(&self.vehicles),
            "vehicles",
            self.vehicles as f64,
            "must be 1..=3",
        )?;
        check(
            self.frame_rate_hz > 0.0 && self.frame_rate_hz <= 1000.0,
            "frame_rate_hz",
            self.frame_rate_hz,
            "must be in (0, 1000]",
        )?;
        check(
            self.vehicle_speed_min_m_s > 0.0
                && self.vehicle_speed_max_m_s >= self.vehicle_speed_min_m_s,
            "vehicle_speed_min_m_s",
            self.vehicle_speed_min_m_s,
            "must be > 0 and <= vehicle_speed_max_m_s",
        )?;
        check(
            self.start_yaw_spread_deg.is_finite()
                && (0.0..=180.0).contains(&self.start_yaw_spread_deg),
            "start_yaw_spread_deg",
            self.start_yaw_spread_deg,
            "must be in 0..=180",
        )?;
        check(
            self.camera_height_m > 0.1 && self.camera_height_m < 100.0,
            "camera_height_m",
            self.camera_height_m,
            "must be in 0.1..100",
        )?;
        check(
            self.shake_deg.is_finite() && (0.0..=5.0).contains(&self.shake_deg),
            "shake_deg",
            self.shake_deg,
            "must be in 0..=5",
        )?;
        let (p0, p1) = self.pan_range_deg;
        check(
            p0.is_finite() && p1.is_finite() && p0 < p1 && p0 >= -180.0 && p1 <= 180.0,
            "pan_range_deg",
            p0,
            "must be (min, max) with -180 <= min < max <= 180",
        )?;
        let (t0, t1) = self.tilt_range_deg;
        check(
            t0.is_finite() && t1.is_finite() && t0 < t1 && t0 >= -90.0 && t1 <= 90.0,
            "tilt_range_deg",
            t0,
            "must be (min, max) with -90 <= min < max <= 90",
        )?;
        check(
            self.for_range_m > 0.0,
            "for_range_m",
            self.for_range_m,
            "must be positive",
        )?;
        if let Some(r) = self.render_skip_rate_deg_s {
            check(
                r > 0.0 && r.is_finite(),
                "render_skip_rate_deg_s",
                r,
                "must be positive",
            )?;
        }
        self.outdoor().validate().map_err(vision_err)
    }

    /// The outdoor scene's parameters (a still camera there: this scenario moves its own).
    fn outdoor(&self) -> OutdoorParams {
        OutdoorParams {
            width: self.width,
            height: self.height,
            hfov_deg: self.hfov_deg,
            camera_height_m: self.camera_height_m,
            pitch_deg: 0.0,
            speed_m_per_frame: 0.0,
            pan_deg_per_frame: 0.0,
            shake_deg: 0.0,
            bounce_m: 0.0,
            vehicles: self.vehicles,
            vehicle_speed_min: self.vehicle_speed_min_m_s / self.frame_rate_hz,
            vehicle_speed_max: self.vehicle_speed_max_m_s / self.frame_rate_hz,
            vehicle_distance_min_m: self.vehicle_distance_min_m,
            vehicle_distance_max_m: self.vehicle_distance_max_m,
            noise_sigma: self.noise_sigma,
            seed: self.seed,
        }
    }

    /// The vertical field of view, radians.
    pub fn vfov_rad(&self) -> f64 {
        let f = self.focal_px();
        2.0 * (self.height as f64 / 2.0 / f).atan()
    }

    /// The focal length, pixels.
    pub fn focal_px(&self) -> f64 {
        self.width as f64 / 2.0 / (self.hfov_deg.to_radians() / 2.0).tan()
    }

    /// The field of regard in head angles: `((pan_min, pan_max), (tilt_min, tilt_max))`,
    /// radians: the head's range widened by half the field of view.
    pub fn field_of_regard(&self) -> ((f64, f64), (f64, f64)) {
        let hh = self.hfov_deg.to_radians() / 2.0;
        let hv = self.vfov_rad() / 2.0;
        (
            (
                self.pan_range_deg.0.to_radians() - hh,
                self.pan_range_deg.1.to_radians() + hh,
            ),
            (
                self.tilt_range_deg.0.to_radians() - hv,
                self.tilt_range_deg.1.to_radians() + hv,
            ),
        )
    }
}

fn vision_err(e: rcs_vision::VisionError) -> SimError {
    SimError::Vision(e.to_string())
}

/// One vehicle's ground truth in one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct VehicleTruth {
    /// Vehicle index.
    pub id: usize,
    /// Pan that would centre the vehicle (rad, base frame).
    pub pan_rad: f64,
    /// Tilt that would centre it (rad).
    pub tilt_rad: f64,
    /// Range from the head, m.
    pub range_m: f64,
    /// In the field of regard (angles within it, range within `for_range_m`).
    pub in_for: bool,
    /// Its box in the image, when some of its pixels are seen.
    pub bbox: Option<PixelBox>,
    /// Its pixels in the image.
    pub area: usize,
    /// Where its centre projects (pixels), when in front of the camera.
    pub image_xy: Option<(f64, f64)>,
}

/// Ground truth of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct FrameTruth {
    /// Scene time, s.
    pub time_s: f64,
    /// Each vehicle (index = id), `None` past the scenario's count.
    pub vehicles: [Option<VehicleTruth>; MAX_VEHICLES],
}

/// The scenario (module docs).
#[derive(Clone, Debug)]
pub struct Scenario {
    params: ScenarioParams,
    scene: OutdoorScene,
    world_from_odom_yaw: f64,
    /// Shake terms per axis (yaw, pitch, roll): (angular frequency rad/s, phase, weight).
    shake: [[(f64, f64, f64); 4]; 3],
}

impl Scenario {
    /// Generates the scenario.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] or [`SimError::Vision`] for bad parameters.
    pub fn new(params: ScenarioParams) -> Result<Self, SimError> {
        params.validate()?;
        let scene = OutdoorScene::new(params.outdoor()).map_err(vision_err)?;
        // The scene's camera looks along its start heading: the vehicles are around it.
        let r = scene.camera(0).world_from_camera.rotation;
        let heading0 = r[1][2].atan2(r[0][2]);
        let mut rng = SplitMix64::new(params.seed ^ 0x5257_A000);
        let spread = params.start_yaw_spread_deg.to_radians();
        let world_from_odom_yaw = heading0 + rng.uniform(-spread, spread);
        let tau = std::f64::consts::TAU;
        let shake = std::array::from_fn(|_| {
            std::array::from_fn(|_| {
                (
                    tau * rng.uniform(0.7, 6.0),
                    rng.uniform(0.0, tau),
                    rng.uniform(0.5, 1.0),
                )
            })
        });
        Ok(Self {
            params,
            scene,
            world_from_odom_yaw,
            shake,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &ScenarioParams {
        &self.params
    }

    /// Number of vehicles.
    pub fn vehicle_count(&self) -> usize {
        self.scene.vehicle_count()
    }

    /// Frame size `(width, height)`.
    pub fn size(&self) -> (usize, usize) {
        self.scene.size()
    }

    /// The yaw of the odometry frame in the world, rad.
    pub fn world_from_odom_yaw(&self) -> f64 {
        self.world_from_odom_yaw
    }

    /// The scene frame index at time `t_s` (the vehicles move frame by frame).
    pub fn scene_frame(&self, t_s: f64) -> usize {
        (t_s.max(0.0) * self.params.frame_rate_hz).round() as usize
    }

    fn wander(terms: &[(f64, f64, f64); 4], t: f64) -> f64 {
        let norm = terms
            .iter()
            .map(|x| x.2 * x.2)
            .sum::<f64>()
            .sqrt()
            .max(1e-9);
        terms
            .iter()
            .map(|&(w, p, a)| a * (w * t + p).sin())
            .sum::<f64>()
            * std::f64::consts::SQRT_2
            / norm
    }

    /// The mount's shake at `t_s`: (yaw, pitch, roll), radians.
    pub fn shake(&self, t_s: f64) -> (f64, f64, f64) {
        let s = self.params.shake_deg.to_radians();
        (
            s * Self::wander(&self.shake[0], t_s),
            s * Self::wander(&self.shake[1], t_s),
            0.5 * s * Self::wander(&self.shake[2], t_s),
        )
    }

    /// World position (x, y) and yaw of the base for an odometry pose `[x, y, theta]`.
    pub fn world_base(&self, odom: [f64; 3]) -> (f64, f64, f64) {
        let (s, c) = self.world_from_odom_yaw.sin_cos();
        (
            c * odom[0] - s * odom[1],
            s * odom[0] + c * odom[1],
            self.world_from_odom_yaw + odom[2],
        )
    }

    /// The camera at `t_s` for the base at odometry pose `odom` (`[x, y, theta]`) and the
    /// head at `pan_rad`, `tilt_rad`, shake included.
    pub fn camera(&self, t_s: f64, odom: [f64; 3], pan_rad: f64, tilt_rad: f64) -> CameraState {
        let (x, y, yaw) = self.world_base(odom);
        let (sy, sp, sr) = self.shake(t_s);
        let az = yaw + pan_rad + sy;
        let el = tilt_rad + sp;
        let (sa, ca) = az.sin_cos();
        let (se, ce) = el.sin_cos();
        let f = [ce * ca, ce * sa, se];
        let r0 = [sa, -ca, 0.0];
        // down = forward x right.
        let d0 = [
            f[1] * r0[2] - f[2] * r0[1],
            f[2] * r0[0] - f[0] * r0[2],
            f[0] * r0[1] - f[1] * r0[0],
        ];
        let (sro, cro) = sr.sin_cos();
        let r = [0, 1, 2].map(|i| r0[i] * cro + d0[i] * sro);
        let d = [0, 1, 2].map(|i| d0[i] * cro - r0[i] * sro);
        let p = &self.params;
        CameraState {
            world_from_camera: Pose3 {
                rotation: [[r[0], d[0], f[0]], [r[1], d[1], f[1]], [r[2], d[2], f[2]]],
                translation: [x, y, p.camera_height_m],
            },
            intrinsics: Intrinsics {
                focal_px: p.focal_px(),
                cx: (p.width as f64 - 1.0) / 2.0,
                cy: (p.height as f64 - 1.0) / 2.0,
            },
        }
    }

    /// Renders what `cam` sees at `t_s` into `frame`, the vehicles' labels (0 scene,
    /// `i + 1` vehicle `i`) into `labels`. Allocates nothing.
    ///
    /// # Errors
    /// [`SimError::Vision`] when a buffer is not the scenario's size.
    pub fn render_into(
        &self,
        t_s: f64,
        cam: &CameraState,
        frame: &mut ImageViewMut<'_, u8>,
        labels: &mut ImageViewMut<'_, u8>,
    ) -> Result<(), SimError> {
        self.scene
            .render_camera_into(self.scene_frame(t_s), cam, frame, labels)
            .map_err(vision_err)
    }

    /// The ground truth at `t_s` for the base at `odom`, the camera `cam` and the labels
    /// it rendered.
    pub fn truth(
        &self,
        t_s: f64,
        odom: [f64; 3],
        cam: &CameraState,
        labels: &ImageView<'_, u8>,
    ) -> FrameTruth {
        let mut out = self.bearings(t_s, odom, cam);
        for o in rcs_vision::outdoor::truth_objects(labels) {
            if let Some(Some(v)) = out.vehicles.get_mut(o.id) {
                v.bbox = Some(PixelBox {
                    x0: o.x0,
                    y0: o.y0,
                    x1: o.x1,
                    y1: o.y1,
                });
                v.area = o.area;
            }
        }
        out
    }

    /// The ground truth at `t_s` of a frame that was not rendered: as [`Self::truth`],
    /// each vehicle's box the image box of its eight corners (clipped to the frame; no
    /// occlusion) and its area that box's.
    pub fn truth_projected(&self, t_s: f64, odom: [f64; 3], cam: &CameraState) -> FrameTruth {
        let mut out = self.bearings(t_s, odom, cam);
        let (w, h) = self.size();
        for (i, v) in self
            .scene
            .vehicles(self.scene_frame(t_s))
            .enumerate()
            .take(MAX_VEHICLES)
        {
            let (s, c) = v.heading_rad.sin_cos();
            let (hl, hw) = (v.size_m[0] / 2.0, v.size_m[1] / 2.0);
            let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            let mut behind = false;
            for k in 0..8 {
                let a = if k & 1 == 0 { hl } else { -hl };
                let b = if k & 2 == 0 { hw } else { -hw };
                let z = if k & 4 == 0 { 0.0 } else { v.size_m[2] };
                let p = [
                    v.position[0] + c * a - s * b,
                    v.position[1] + s * a + c * b,
                    z,
                ];
                match cam.project(&p) {
                    Some((x, y)) => {
                        (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
                    }
                    None => behind = true,
                }
            }
            let (wf, hf) = (w as f64 - 1.0, h as f64 - 1.0);
            if behind || x1 < 0.0 || y1 < 0.0 || x0 > wf || y0 > hf {
                continue;
            }
            let px = |v: f64, max: f64| v.clamp(0.0, max).round() as usize;
            let b = PixelBox {
                x0: px(x0, wf),
                y0: px(y0, hf),
                x1: px(x1, wf),
                y1: px(y1, hf),
            };
            if let Some(Some(t)) = out.vehicles.get_mut(i) {
                t.bbox = Some(b);
                t.area = b.area();
            }
        }
        out
    }

    /// The truth without the image: bearings, ranges, field of regard, projections.
    fn bearings(&self, t_s: f64, odom: [f64; 3], cam: &CameraState) -> FrameTruth {
        let (bx, by, yaw) = self.world_base(odom);
        let (s, c) = yaw.sin_cos();
        let ((p0, p1), (t0, t1)) = self.params.field_of_regard();
        let mut out = FrameTruth {
            time_s: t_s,
            vehicles: [None; MAX_VEHICLES],
        };
        for (i, v) in self
            .scene
            .vehicles(self.scene_frame(t_s))
            .enumerate()
            .take(MAX_VEHICLES)
        {
            let (dx, dy) = (v.position[0] - bx, v.position[1] - by);
            let (fx, fy) = (c * dx + s * dy, -s * dx + c * dy);
            let dz = v.size_m[2] / 2.0 - self.params.camera_height_m;
            let horiz = fx.hypot(fy);
            let pan = fy.atan2(fx);
            let tilt = dz.atan2(horiz);
            let range = horiz.hypot(dz);
            out.vehicles[i] = Some(VehicleTruth {
                id: i,
                pan_rad: pan,
                tilt_rad: tilt,
                range_m: range,
                in_for: pan >= p0
                    && pan <= p1
                    && tilt >= t0
                    && tilt <= t1
                    && range <= self.params.for_range_m,
                bbox: None,
                area: 0,
                image_xy: cam.project(&[v.position[0], v.position[1], v.size_m[2] / 2.0]),
            });
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rcs_vision::image::Image;

    fn small() -> ScenarioParams {
        ScenarioParams {
            width: 96,
            height: 72,
            shake_deg: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn looking_at_a_vehicle_centres_it() {
        let s = Scenario::new(small()).unwrap();
        let odom = [0.0, 0.0, 0.0];
        let cam = s.camera(0.0, odom, 0.0, 0.0);
        let (w, h) = s.size();
        let mut labels = Image::<u8>::new(w, h);
        let truth = s.truth(0.0, odom, &cam, &labels.view());
        let v = truth.vehicles[0].unwrap();
        // Turn the head to the vehicle's bearing: it projects to the image centre.
        let cam = s.camera(0.0, odom, v.pan_rad, v.tilt_rad);
        let (x, y) = cam
            .project(&{
                let vs = s.scene.vehicles(0).next().unwrap();
                [vs.position[0], vs.position[1], vs.size_m[2] / 2.0]
            })
            .unwrap();
        assert!((x - cam.intrinsics.cx).abs() < 1e-6, "{x}");
        assert!((y - cam.intrinsics.cy).abs() < 1e-6, "{y}");
        let mut frame = Image::<u8>::new(w, h);
        s.render_into(0.0, &cam, &mut frame.view_mut(), &mut labels.view_mut())
            .unwrap();
        let t = s.truth(0.0, odom, &cam, &labels.view());
        let b = t.vehicles[0].unwrap().bbox.expect("vehicle seen");
        let (cx, cy) = ((b.x0 + b.x1) as f64 / 2.0, (b.y0 + b.y1) as f64 / 2.0);
        assert!((cx - cam.intrinsics.cx).abs() < 4.0, "{cx}");
        assert!((cy - cam.intrinsics.cy).abs() < 6.0, "{cy}");
    }

    #[test]
    fn projected_truth_boxes_agree_with_the_rendered_ones() {
        let s = Scenario::new(small()).unwrap();
        let (w, h) = s.size();
        let (mut frame, mut labels) = (Image::<u8>::new(w, h), Image::<u8>::new(w, h));
        let odom = [0.0, 0.0, 0.0];
        let mut seen = 0;
        for (k, pan) in [(0usize, 0.0), (20, 0.05), (40, -0.05)] {
            let t = k as f64 / 20.0;
            let aim = s.truth(t, odom, &s.camera(t, odom, 0.0, 0.0), &labels.view());
            let v = aim.vehicles[0].unwrap();
            let cam = s.camera(t, odom, v.pan_rad + pan, v.tilt_rad);
            s.render_into(t, &cam, &mut frame.view_mut(), &mut labels.view_mut())
                .unwrap();
            let rendered = s.truth(t, odom, &cam, &labels.view());
            let projected = s.truth_projected(t, odom, &cam);
            for (a, b) in rendered.vehicles.iter().zip(&projected.vehicles) {
                let (Some(a), Some(b)) = (a, b) else { continue };
                assert_eq!(
                    (a.pan_rad, a.tilt_rad, a.in_for),
                    (b.pan_rad, b.tilt_rad, b.in_for)
                );
                let (Some(ra), Some(rb)) = (a.bbox, b.bbox) else {
                    continue;
                };
                seen += 1;
                let c = |r: PixelBox| ((r.x0 + r.x1) as f64 / 2.0, (r.y0 + r.y1) as f64 / 2.0);
                let ((ax, ay), (bx, by)) = (c(ra), c(rb));
                assert!(
                    (ax - bx).abs() <= 2.0 && (ay - by).abs() <= 2.0,
                    "{ra:?} {rb:?}"
                );
            }
        }
        assert!(seen >= 3, "{seen}");
    }

    #[test]
    fn pan_turns_left_and_base_yaw_adds() {
        let s = Scenario::new(small()).unwrap();
        let a = s.camera(0.0, [0.0, 0.0, 0.3], 0.2, 0.0);
        let b = s.camera(0.0, [0.0, 0.0, 0.5], 0.0, 0.0);
        for i in 0..3 {
            for j in 0..3 {
                let d = a.world_from_camera.rotation[i][j] - b.world_from_camera.rotation[i][j];
                assert!(d.abs() < 1e-12);
            }
        }
        // A point to the left of the optical axis needs positive pan.
        let cam = s.camera(0.0, [0.0, 0.0, 0.0], 0.0, 0.0);
        let f = cam.world_from_camera.rotation;
        let o = cam.world_from_camera.translation;
        let fwd = [f[0][2], f[1][2]];
        let left = [-fwd[1], fwd[0]];
        let p = [
            o[0] + 10.0 * fwd[0] + 3.0 * left[0],
            o[1] + 10.0 * fwd[1] + 3.0 * left[1],
            o[2],
        ];
        let (x, _) = cam.project(&p).unwrap();
        assert!(x < cam.intrinsics.cx);
    }

    #[test]
    fn deterministic_and_validated() {
        let a = Scenario::new(small()).unwrap();
        let b = Scenario::new(small()).unwrap();
        assert_eq!(a.world_from_odom_yaw(), b.world_from_odom_yaw());
        assert_eq!(a.shake(1.3), b.shake(1.3));
        let bad = ScenarioParams {
            vehicles: 0,
            ..small()
        };
        assert!(
            Scenario::new(bad)
                .unwrap_err()
                .to_string()
                .contains("vehicles")
        );
    }
}
