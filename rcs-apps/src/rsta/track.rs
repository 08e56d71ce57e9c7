//! The world model of the targets: detections in head and world angles, and tracks
//! built from them (association, an alpha-beta filter per angle, confirmation, coasting).
//!
//! Angles: a detection's *azimuth* is in the base's odometry frame (the base's odometry
//! yaw plus the head's pan plus the detection's offset in the image), so a target that
//! stands still in the world keeps its azimuth while the base turns: the gaze stabilizes
//! against the base's rotation by commanding `pan = azimuth - base yaw`. Tilt is relative
//! to the base (flat terrain). The tracker sees only what the controller may see: frames,
//! head angles, odometry.

use serde::{Deserialize, Serialize};

use rcs_motion::nodes::wrap_angle;
use rcs_vision::imo::{ImoDetections, PixelBox};

use crate::sim::{SimError, check};

/// Most detections kept per frame.
pub const MAX_DETECTIONS: usize = 16;
/// Most tracks kept.
pub const MAX_TRACKS: usize = 16;

/// One detected independently moving object.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Detection {
    /// Its box, pixels.
    pub bbox: PixelBox,
    /// Box centre relative to the principal point, pixels (x right, y down).
    pub offset_px: (f64, f64),
    /// Azimuth, odometry frame, rad.
    pub az_rad: f64,
    /// Tilt that centres it, rad.
    pub tilt_rad: f64,
    /// The detector's score.
    pub score: f32,
    /// Flagged pixels.
    pub area: usize,
    /// Found by the template tracker ([`super::patch`]), not by the motion detector.
    pub patch: bool,
}

/// The detections of one frame (the `detections` world-model entry).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct DetectionSet {
    /// Frame index.
    pub frame_index: u64,
    /// Capture time, s.
    pub time_s: f64,
    /// Head pan at capture, rad.
    pub pan_rad: f64,
    /// Head tilt at capture, rad.
    pub tilt_rad: f64,
    /// Base odometry yaw at capture, rad.
    pub yaw_rad: f64,
    /// Focal length, pixels.
    pub focal_px: f64,
    /// Frame size.
    pub size: (usize, usize),
    /// `true` when the frame was not used (the head was moving fast: a saccade).
    pub skipped: bool,
    /// The objects, strongest first.
    pub objects: Vec<Detection>,
}

impl DetectionSet {
    /// An empty set with room for [`MAX_DETECTIONS`].
    pub fn new() -> Self {
        Self {
            objects: Vec::with_capacity(MAX_DETECTIONS),
            ..Self::default()
        }
    }

    /// Fills the set from the detector's output for a frame taken at the given head
    /// angles and base yaw, keeping objects no larger than `max_area_fraction` of the
    /// frame. Allocates nothing once the set has its capacity.
    #[allow(clippy::too_many_arguments)]
    pub fn fill_from(
        &mut self,
        imo: &ImoDetections,
        frame_index: u64,
        time_s: f64,
        head: (f64, f64),
        yaw_rad: f64,
        focal_px: f64,
        size: (usize, usize),
        max_area_fraction: f64,
    ) {
        self.frame_index = frame_index;
        self.time_s = time_s;
        self.pan_rad = head.0;
        self.tilt_rad = head.1;
        self.yaw_rad = yaw_rad;
        self.focal_px = focal_px;
        self.size = size;
        self.skipped = false;
        self.objects.clear();
        let (cx, cy) = ((size.0 as f64 - 1.0) / 2.0, (size.1 as f64 - 1.0) / 2.0);
        let max_area = max_area_fraction * (size.0 * size.1) as f64;
        for o in imo.objects.iter() {
            if self.objects.len() >= MAX_DETECTIONS {
                break;
            }
            if o.bbox.area() as f64 > max_area {
                continue;
            }
            let (x, y) = centroid(imo, &o.bbox);
            let (x, y) = (x - cx, y - cy);
            let (dp, dt) = rcs_motion::gaze::image_offset_to_angles(x, y, focal_px);
            self.objects.push(Detection {
                bbox: o.bbox,
                offset_px: (x, y),
                az_rad: wrap_angle(yaw_rad + head.0 + dp),
                tilt_rad: head.1 + dt,
                score: o.score,
                area: o.area,
                patch: false,
            });
        }
    }
}

impl DetectionSet {
    /// The principal point of this set's frame, pixels.
    fn principal_point(&self) -> (f64, f64) {
        (
            (self.size.0 as f64 - 1.0) / 2.0,
            (self.size.1 as f64 - 1.0) / 2.0,
        )
    }

    /// Where a direction (azimuth in the odometry frame, tilt) falls in this set's frame,
    /// pixels; `None` when it is behind or far beside the camera.
    pub fn project(&self, az_rad: f64, tilt_rad: f64) -> Option<(f64, f64)> {
        let dp = wrap_angle(az_rad - self.yaw_rad - self.pan_rad);
        let dt = tilt_rad - self.tilt_rad;
        if dp.abs() > 1.3 || dt.abs() > 1.3 {
            return None;
        }
        let (cx, cy) = self.principal_point();
        // The inverse of `image_offset_to_angles`.
        Some((cx - self.focal_px * dp.tan(), cy - self.focal_px * dt.tan()))
    }

    /// Puts a detection centred at image position `(x, y)` with a box of `size` first
    /// (the template tracker's match: the best measurement of the frame).
    pub fn push_front_at(&mut self, x: f64, y: f64, size: (usize, usize), score: f32) {
        let (cx, cy) = self.principal_point();
        let (ox, oy) = (x - cx, y - cy);
        let (dp, dt) = rcs_motion::gaze::image_offset_to_angles(ox, oy, self.focal_px);
        let half = |c: f64, s: usize, max: usize| {
            let a = (c - (s / 2) as f64).round().max(0.0) as usize;
            (a.min(max - 1), (a + s - 1).min(max - 1))
        };
        let (x0, x1) = half(x, size.0, self.size.0.max(1));
        let (y0, y1) = half(y, size.1, self.size.1.max(1));
        if self.objects.len() >= MAX_DETECTIONS {
            self.objects.pop();
        }
        self.objects.insert(
            0,
            Detection {
                bbox: PixelBox { x0, y0, x1, y1 },
                offset_px: (ox, oy),
                az_rad: wrap_angle(self.yaw_rad + self.pan_rad + dp),
                tilt_rad: self.tilt_rad + dt,
                score,
                area: size.0 * size.1,
                patch: true,
            },
        );
    }
}

/// Merging of a vehicle's fragments ([`DetectionSet::merge_fragments`]): the detector
/// often flags a vehicle as several pieces (its leading and trailing edges, its top), and
/// which pieces it flags changes from frame to frame, so each piece's centre jumps by a
/// good part of the vehicle's length. Pieces whose union fits in a vehicle-sized box
/// are one detection. The box's size in pixels follows from the range, which the flat
/// ground gives from the union's bottom edge seen from the mast's height.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FragmentMerge {
    /// Merge (false: every piece is its own detection).
    pub enabled: bool,
    /// Height of the camera above the ground, m (the range from the bottom edge).
    pub camera_height_m: f64,
    /// Longest vehicle, m (the widest union merged, at its range).
    pub vehicle_length_m: f64,
    /// Tallest vehicle, m (the highest union merged, at its range).
    pub vehicle_height_m: f64,
    /// Slack on the union's size, pixels (the boxes' quantisation and the shake).
    pub margin_px: f64,
    /// The bottom edge is taken this far below the horizon at least, degrees (bounds
    /// the range of pieces at or above the horizon).
    pub min_depression_deg: f64,
}

impl Default for FragmentMerge {
    fn default() -> Self {
        Self {
            enabled: false,
            camera_height_m: 2.5,
            vehicle_length_m: 7.0,
            vehicle_height_m: 2.8,
            margin_px: 2.0,
            min_depression_deg: 0.5,
        }
    }
}

impl FragmentMerge {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        for (name, v) in [
            ("merge.camera_height_m", self.camera_height_m),
            ("merge.vehicle_length_m", self.vehicle_length_m),
            ("merge.vehicle_height_m", self.vehicle_height_m),
            ("merge.min_depression_deg", self.min_depression_deg),
        ] {
            check(v > 0.0 && v.is_finite(), name, v, "must be positive")?;
        }
        check(
            self.margin_px >= 0.0 && self.margin_px.is_finite(),
            "merge.margin_px",
            self.margin_px,
            "must be >= 0",
        )
    }
}

impl DetectionSet {
    /// The largest box `(width, height)`, pixels, a vehicle whose bottom edge is at image
    /// row `y1` can have ([`FragmentMerge`]).
    fn vehicle_box_px(&self, p: &FragmentMerge, y1: usize) -> (f64, f64) {
        let f = self.focal_px.max(1e-9);
        let (_, cy) = self.principal_point();
        let below = ((y1 as f64 - cy) / f).atan() - self.tilt_rad;
        let below = below.max(p.min_depression_deg.to_radians());
        let range = p.camera_height_m / below.tan();
        (
            f * p.vehicle_length_m / range + p.margin_px,
            f * p.vehicle_height_m / range + p.margin_px,
        )
    }

    /// Merges the detector's pieces of one vehicle ([`FragmentMerge`]): two detections
    /// whose union fits in a vehicle-sized box at the union's range become one, with the
    /// union's box, the summed area, the area-weighted centre and the larger score; the
    /// template tracker's detections are left alone. No allocation.
    pub fn merge_fragments(&mut self, p: &FragmentMerge) {
        if !p.enabled {
            return;
        }
        'again: loop {
            let n = self.objects.len();
            for i in 0..n {
                for j in i + 1..n {
                    let (a, b) = (&self.objects[i], &self.objects[j]);
                    if a.patch || b.patch {
                        continue;
                    }
                    let u = PixelBox {
                        x0: a.bbox.x0.min(b.bbox.x0),
                        y0: a.bbox.y0.min(b.bbox.y0),
                        x1: a.bbox.x1.max(b.bbox.x1),
                        y1: a.bbox.y1.max(b.bbox.y1),
                    };
                    let (w, h) = self.vehicle_box_px(p, u.y1);
                    if (u.x1 + 1 - u.x0) as f64 > w || (u.y1 + 1 - u.y0) as f64 > h {
                        continue;
                    }
                    let (wa, wb) = (a.area.max(1) as f64, b.area.max(1) as f64);
                    let x = (a.offset_px.0 * wa + b.offset_px.0 * wb) / (wa + wb);
                    let y = (a.offset_px.1 * wa + b.offset_px.1 * wb) / (wa + wb);
                    let (dp, dt) = rcs_motion::gaze::image_offset_to_angles(x, y, self.focal_px);
                    let merged = Detection {
                        bbox: u,
                        offset_px: (x, y),
                        az_rad: wrap_angle(self.yaw_rad + self.pan_rad + dp),
                        tilt_rad: self.tilt_rad + dt,
                        score: a.score.max(b.score),
                        area: a.area + b.area,
                        patch: false,
                    };
                    self.objects[i] = merged;
                    self.objects.remove(j);
                    continue 'again;
                }
            }
            break;
        }
    }
}

/// The centroid of the flagged pixels of the detector's mask inside `b` (the box's
/// centre when the mask is not the frame's size or empty there): steadier than the box
/// centre when a box takes in a few stray pixels.
fn centroid(imo: &ImoDetections, b: &PixelBox) -> (f64, f64) {
    let centre = ((b.x0 + b.x1) as f64 / 2.0, (b.y0 + b.y1) as f64 / 2.0);
    let m = &imo.mask;
    if b.x1 >= m.width() || b.y1 >= m.height() {
        return centre;
    }
    let (mut n, mut sx, mut sy) = (0usize, 0usize, 0usize);
    for y in b.y0..=b.y1 {
        for (i, &v) in m.row(y)[b.x0..=b.x1].iter().enumerate() {
            if v != 0 {
                n += 1;
                sx += b.x0 + i;
                sy += y;
            }
        }
    }
    if n == 0 {
        return centre;
    }
    (sx as f64 / n as f64, sy as f64 / n as f64)
}

/// A track's last box moved to where its prediction `(az, tilt)` falls in `d`'s frame,
/// widened by `margin` pixels each side, as `(x0, y0, x1, y1)`: `None` when the
/// prediction is outside the frame's reach.
fn predicted_box(
    k: &Track,
    d: &DetectionSet,
    az: f64,
    tilt: f64,
    margin: f64,
) -> Option<(f64, f64, f64, f64)> {
    let (px, py) = d.project(az, tilt)?;
    let (cx, cy) = d.principal_point();
    let b = &k.bbox;
    let (dx, dy) = (
        px - (k.image_offset_px.0 + cx),
        py - (k.image_offset_px.1 + cy),
    );
    Some((
        b.x0 as f64 + dx - margin,
        b.y0 as f64 + dy - margin,
        b.x1 as f64 + dx + margin,
        b.y1 as f64 + dy + margin,
    ))
}

/// Whether a box `(x0, y0, x1, y1)` (inclusive, pixels) overlaps a pixel box.
fn overlaps(a: &(f64, f64, f64, f64), b: &PixelBox) -> bool {
    a.0 <= b.x1 as f64 && b.x0 as f64 <= a.2 && a.1 <= b.y1 as f64 && b.y0 as f64 <= a.3
}

/// One tracked target (an entry of the `tracks` world-model entry).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct Track {
    /// Identifier, unique within a run.
    pub id: u32,
    /// Azimuth at `time_s`, odometry frame, rad.
    pub az_rad: f64,
    /// Azimuth rate, rad/s.
    pub az_rate_rad_s: f64,
    /// Tilt at `time_s`, rad.
    pub tilt_rad: f64,
    /// Tilt rate, rad/s.
    pub tilt_rate_rad_s: f64,
    /// Time of the estimate (capture time of the last frame used), s.
    pub time_s: f64,
    /// When first seen, s.
    pub first_seen_s: f64,
    /// When last associated with a detection, s.
    pub last_seen_s: f64,
    /// Detections associated.
    pub hits: u32,
    /// Consecutive frames it was expected in view and not seen.
    pub misses: u32,
    /// Hits over hits plus misses, in 0..=1.
    pub confidence: f32,
    /// Confirmed (seen on enough frames).
    pub confirmed: bool,
    /// The last detection's box, pixels, and the frame it was in.
    pub bbox: PixelBox,
    /// Frame of `bbox`.
    pub frame_index: u64,
    /// Largest distance of an associated detection from the track's prediction, over
    /// every hit after the first, rad (the consistency
    /// [`TrackerParams::quick_confirm_hits`] checks).
    pub max_residual_rad: f64,
    /// The last detection's centre relative to the principal point, pixels.
    pub image_offset_px: (f64, f64),
}

impl Track {
    /// Predicted (azimuth, tilt) at `t_s`.
    pub fn predict(&self, t_s: f64) -> (f64, f64) {
        let dt = t_s - self.time_s;
        (
            wrap_angle(self.az_rad + self.az_rate_rad_s * dt),
            self.tilt_rad + self.tilt_rate_rad_s * dt,
        )
    }
}

/// The `tracks` world-model entry.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct TrackSet {
    /// Time of the last update, s.
    pub time_s: f64,
    /// The tracks.
    pub tracks: Vec<Track>,
}

impl TrackSet {
    /// The track with `id`.
    pub fn get(&self, id: u32) -> Option<&Track> {
        self.tracks.iter().find(|t| t.id == id)
    }
}

/// Parameters of the [`Tracker`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerParams {
    /// Association gate, degrees (plus the prediction's growth with time).
    pub gate_deg: f64,
    /// Gate growth per second since last seen, degrees per second.
    pub gate_growth_deg_s: f64,
    /// Filter gain on the angle.
    pub alpha: f64,
    /// Filter gain on the rate.
    pub beta: f64,
    /// Largest azimuth rate a track may have, degrees per second.
    pub max_rate_deg_s: f64,
    /// Largest tilt rate a track may have, degrees per second (ground vehicles change
    /// elevation slowly).
    pub max_tilt_rate_deg_s: f64,
    /// Detections whose box's top edge is higher than this above the horizon are
    /// ignored, degrees: a ground vehicle seen from a mast about as high as the vehicle
    /// reaches the horizon at most; the hills behind it and the sky rise above it.
    pub max_elevation_deg: f64,
    /// Detections whose centre is higher than this above the horizon are ignored,
    /// degrees: a ground vehicle's centre is below the mast's height, so below the
    /// horizon of the flat terrain (the margin is for the mount's shake); spurs on the
    /// hills' edges sit above it.
    pub max_centre_elevation_deg: f64,
    /// Detections whose box comes this close to the frame's border are ignored, pixels
    /// (the detector's border artefacts; a vehicle entering the view is taken a few
    /// frames later).
    pub border_px: usize,
    /// Detections before a track is confirmed.
    pub confirm_hits: u32,
    /// A tentative track is confirmed after this many detections already when each one
    /// after the first fell within `quick_confirm_residual_deg` of its prediction (0:
    /// off): a target whose detections agree in position and motion is taken sooner,
    /// clutter that jumps is not.
    pub quick_confirm_hits: u32,
    /// Largest residual of a quick confirmation ([`Self::quick_confirm_hits`]), degrees.
    pub quick_confirm_residual_deg: f64,
    /// Consecutive in-view misses that drop a confirmed track.
    pub max_misses: u32,
    /// Consecutive in-view misses that drop a tentative (not yet confirmed) track: more
    /// lets a target whose detections come and go be confirmed, and clutter live longer.
    pub tentative_max_misses: u32,
    /// Association gate of a tentative track, degrees (plus the growth with time): its
    /// position rests on few detections, and the detector's boxes on a vehicle jitter
    /// by a few degrees from frame to frame.
    pub tentative_gate_deg: f64,
    /// A track unseen this long is dropped, s.
    pub max_coast_s: f64,
    /// Detections larger than this fraction of the frame are ignored.
    pub max_area_fraction: f64,
    /// Associate by box overlap too: a detection whose box overlaps the track's last
    /// box, moved to the track's prediction in this frame (and widened by
    /// `box_gate_margin_px`), is a candidate even outside the angular gate (the gate then
    /// grows with the target's size in the image). Candidates are still taken nearest
    /// first.
    pub box_gate: bool,
    /// Widening of the predicted box for [`Self::box_gate`], pixels each side.
    pub box_gate_margin_px: f64,
    /// Filter gain on the angle once a track is confirmed (`None`: `alpha`): smaller
    /// smooths the pursued target's position against the detections' jitter.
    pub confirmed_alpha: Option<f64>,
    /// Filter gain on the rate once a track is confirmed (`None`: `beta`).
    pub confirmed_beta: Option<f64>,
}

impl Default for TrackerParams {
    fn default() -> Self {
        Self {
            gate_deg: 3.0,
            gate_growth_deg_s: 8.0,
            alpha: 0.35,
            beta: 0.1,
            max_rate_deg_s: 40.0,
            max_tilt_rate_deg_s: 2.0,
            max_elevation_deg: 2.5,
            max_centre_elevation_deg: 0.5,
            border_px: 2,
            confirm_hits: 4,
            quick_confirm_hits: 0,
            quick_confirm_residual_deg: 1.0,
            max_misses: 8,
            tentative_max_misses: 2,
            tentative_gate_deg: 3.0,
            max_coast_s: 1.5,
            max_area_fraction: 0.2,
            box_gate: false,
            box_gate_margin_px: 1.0,
            confirmed_alpha: None,
            confirmed_beta: None,
        }
    }
}

impl TrackerParams {
    /// Checks every parameter.
    ///
    /// # Errors
    /// [`SimError::InvalidParameter`] naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        check(
            self.gate_deg > 0.0 && self.gate_deg < 90.0,
            "gate_deg",
            self.gate_deg,
            "must be in (0, 90)",
        )?;
        check(
            self.gate_growth_deg_s >= 0.0 && self.gate_growth_deg_s.is_finite(),
            "gate_growth_deg_s",
            self.gate_growth_deg_s,
            "must be >= 0",
        )?;
        check(
            self.tentative_gate_deg > 0.0 && self.tentative_gate_deg < 90.0,
            "tentative_gate_deg",
            self.tentative_gate_deg,
            "must be in (0, 90)",
        )?;
        check(
            self.alpha > 0.0 && self.alpha <= 1.0,
            "alpha",
            self.alpha,
            "must be in (0, 1]",
        )?;
        check(
            self.beta >= 0.0 && self.beta <= 1.0,
            "beta",
            self.beta,
            "must be in [0, 1]",
        )?;
        check(
            self.max_rate_deg_s > 0.0,
            "max_rate_deg_s",
            self.max_rate_deg_s,
            "must be positive",
        )?;
        check(
            self.max_tilt_rate_deg_s >= 0.0 && self.max_tilt_rate_deg_s.is_finite(),
            "max_tilt_rate_deg_s",
            self.max_tilt_rate_deg_s,
            "must be >= 0",
        )?;
        check(
            self.max_centre_elevation_deg.is_finite(),
            "max_centre_elevation_deg",
            self.max_centre_elevation_deg,
            "must be finite",
        )?;
        check(
            self.max_elevation_deg.is_finite(),
            "max_elevation_deg",
            self.max_elevation_deg,
            "must be finite",
        )?;
        check(
            self.confirm_hits >= 1,
            "confirm_hits",
            self.confirm_hits as f64,
            "must be at least 1",
        )?;
        check(
            self.quick_confirm_residual_deg >= 0.0 && self.quick_confirm_residual_deg.is_finite(),
            "quick_confirm_residual_deg",
            self.quick_confirm_residual_deg,
            "must be >= 0",
        )?;
        check(
            self.max_coast_s > 0.0,
            "max_coast_s",
            self.max_coast_s,
            "must be positive",
        )?;
        check(
            self.box_gate_margin_px >= 0.0 && self.box_gate_margin_px.is_finite(),
            "box_gate_margin_px",
            self.box_gate_margin_px,
            "must be >= 0",
        )?;
        if let Some(a) = self.confirmed_alpha {
            check(
                a > 0.0 && a <= 1.0,
                "confirmed_alpha",
                a,
                "must be in (0, 1]",
            )?;
        }
        if let Some(b) = self.confirmed_beta {
            check(
                (0.0..=1.0).contains(&b),
                "confirmed_beta",
                b,
                "must be in [0, 1]",
            )?;
        }
        check(
            self.max_area_fraction > 0.0 && self.max_area_fraction <= 1.0,
            "max_area_fraction",
            self.max_area_fraction,
            "must be in (0, 1]",
        )
    }

    /// The filter's gains (angle, rate) for a track.
    fn gains(&self, confirmed: bool) -> (f64, f64) {
        if confirmed {
            (
                self.confirmed_alpha.unwrap_or(self.alpha),
                self.confirmed_beta.unwrap_or(self.beta),
            )
        } else {
            (self.alpha, self.beta)
        }
    }
}

/// Builds and keeps tracks from detection sets (module docs). Allocates nothing after
/// construction.
#[derive(Clone, Debug)]
pub struct Tracker {
    params: TrackerParams,
    tracks: Vec<Track>,
    next_id: u32,
    pairs: Vec<(f64, usize, usize)>,
    used_track: Vec<bool>,
    used_det: Vec<bool>,
}

impl TrackerParams {
    /// Whether a detection may be a ground vehicle (elevation, distance from the border).
    fn plausible(&self, d: &DetectionSet, o: &Detection) -> bool {
        let b = self.border_px;
        let cy = (d.size.1 as f64 - 1.0) / 2.0;
        let top = d.tilt_rad - ((o.bbox.y0 as f64 - cy) / d.focal_px.max(1e-9)).atan();
        top <= self.max_elevation_deg.to_radians()
            && o.tilt_rad <= self.max_centre_elevation_deg.to_radians()
            && o.bbox.x0 >= b
            && o.bbox.y0 >= b
            && o.bbox.x1 + b < d.size.0
            && o.bbox.y1 + b < d.size.1
    }
}

impl Tracker {
    /// A tracker.
    ///
    /// # Errors
    /// Bad parameters.
    pub fn new(params: TrackerParams) -> Result<Self, SimError> {
        params.validate()?;
        Ok(Self {
            params,
            tracks: Vec::with_capacity(MAX_TRACKS),
            next_id: 1,
            pairs: Vec::with_capacity(MAX_TRACKS * MAX_DETECTIONS),
            used_track: Vec::with_capacity(MAX_TRACKS),
            used_det: Vec::with_capacity(MAX_DETECTIONS),
        })
    }

    /// The parameters.
    pub fn params(&self) -> &TrackerParams {
        &self.params
    }

    /// The tracks.
    pub fn tracks(&self) -> &[Track] {
        &self.tracks
    }

    /// Updates the tracks with one frame's detections.
    pub fn update(&mut self, d: &DetectionSet) {
        let t = d.time_s;
        let p = &self.params;
        if d.skipped && d.objects.is_empty() {
            self.tracks.retain(|k| t - k.last_seen_s <= p.max_coast_s);
            return;
        }
        // Candidate pairs within the gate, nearest first.
        self.pairs.clear();
        for (i, k) in self.tracks.iter().enumerate() {
            let (az, tilt) = k.predict(t);
            let base = if k.confirmed {
                p.gate_deg
            } else {
                p.tentative_gate_deg
            };
            let gate = (base + p.gate_growth_deg_s * (t - k.last_seen_s).max(0.0)).to_radians();
            let predicted = if p.box_gate {
                predicted_box(k, d, az, tilt, p.box_gate_margin_px)
            } else {
                None
            };
            for (j, o) in d.objects.iter().enumerate() {
                let dist = wrap_angle(o.az_rad - az).hypot(o.tilt_rad - tilt);
                if dist <= gate || predicted.is_some_and(|b| overlaps(&b, &o.bbox)) {
                    self.pairs.push((dist, i, j));
                }
            }
        }
        self.pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
        self.used_track.clear();
        self.used_track.resize(self.tracks.len(), false);
        self.used_det.clear();
        self.used_det.resize(d.objects.len(), false);
        for (j, o) in d.objects.iter().enumerate() {
            if !p.plausible(d, o) {
                self.used_det[j] = true;
            }
        }
        let max_rate = p.max_rate_deg_s.to_radians();
        let max_tilt_rate = p.max_tilt_rate_deg_s.to_radians();
        for &(_, i, j) in &self.pairs {
            if self.used_track[i] || self.used_det[j] {
                continue;
            }
            self.used_track[i] = true;
            self.used_det[j] = true;
            let k = &mut self.tracks[i];
            let o = &d.objects[j];
            let dt = (t - k.time_s).max(1e-3);
            let (az_p, tilt_p) = k.predict(t);
            let r_az = wrap_angle(o.az_rad - az_p);
            let r_tilt = o.tilt_rad - tilt_p;
            let (alpha, beta) = p.gains(k.confirmed);
            k.az_rad = wrap_angle(az_p + alpha * r_az);
            k.tilt_rad = tilt_p + alpha * r_tilt;
            k.az_rate_rad_s = (k.az_rate_rad_s + beta * r_az / dt).clamp(-max_rate, max_rate);
            k.tilt_rate_rad_s =
                (k.tilt_rate_rad_s + beta * r_tilt / dt).clamp(-max_tilt_rate, max_tilt_rate);
            k.time_s = t;
            k.last_seen_s = t;
            k.hits += 1;
            k.misses = 0;
            k.max_residual_rad = k.max_residual_rad.max(r_az.hypot(r_tilt));
            k.confirmed |= k.hits >= p.confirm_hits
                || (p.quick_confirm_hits > 0
                    && k.hits >= p.quick_confirm_hits
                    && k.max_residual_rad <= p.quick_confirm_residual_deg.to_radians());
            k.bbox = o.bbox;
            k.frame_index = d.frame_index;
            k.image_offset_px = o.offset_px;
        }
        // Misses: tracks expected in this frame's view and not seen.
        let half_w = (d.size.0 as f64 / 2.0 / d.focal_px.max(1e-9)).atan() * 0.9;
        let half_h = (d.size.1 as f64 / 2.0 / d.focal_px.max(1e-9)).atan() * 0.9;
        for (i, k) in self.tracks.iter_mut().enumerate() {
            if self.used_track[i] {
                continue;
            }
            let (az, tilt) = k.predict(t);
            let in_view = wrap_angle(az - d.yaw_rad - d.pan_rad).abs() < half_w
                && (tilt - d.tilt_rad).abs() < half_h;
            // A skipped frame (the detector did not run) is no evidence of absence.
            if in_view && !d.skipped {
                k.misses += 1;
            }
            k.confidence = k.hits as f32 / (k.hits + k.misses) as f32;
        }
        let (max_misses, tentative) = (p.max_misses, p.tentative_max_misses);
        self.tracks.retain(|k| {
            let limit = if k.confirmed { max_misses } else { tentative };
            k.misses <= limit && t - k.last_seen_s <= p.max_coast_s
        });
        for (j, o) in d.objects.iter().enumerate() {
            if self.used_det[j] || self.tracks.len() >= MAX_TRACKS {
                continue;
            }
            self.tracks.push(Track {
                id: self.next_id,
                az_rad: o.az_rad,
                az_rate_rad_s: 0.0,
                tilt_rad: o.tilt_rad,
                tilt_rate_rad_s: 0.0,
                time_s: t,
                first_seen_s: t,
                last_seen_s: t,
                hits: 1,
                misses: 0,
                confidence: 1.0,
                confirmed: p.confirm_hits <= 1,
                bbox: o.bbox,
                frame_index: d.frame_index,
                image_offset_px: o.offset_px,
                max_residual_rad: 0.0,
            });
            self.next_id += 1;
        }
        for k in &mut self.tracks {
            k.confidence = k.hits as f32 / (k.hits + k.misses) as f32;
        }
    }

    /// Copies the tracks into a world-model entry (no allocation once it has capacity).
    pub fn write_into(&self, time_s: f64, out: &mut TrackSet) {
        out.time_s = time_s;
        out.tracks.clear();
        out.tracks.extend_from_slice(&self.tracks);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(t: f64, az: &[f64]) -> DetectionSet {
        let mut d = DetectionSet::new();
        d.time_s = t;
        d.focal_px = 170.0;
        d.size = (160, 120);
        for &a in az {
            d.objects.push(Detection {
                az_rad: a,
                bbox: PixelBox {
                    x0: 70,
                    y0: 58,
                    x1: 90,
                    y1: 70,
                },
                ..Default::default()
            });
        }
        d
    }

    #[test]
    fn a_moving_target_is_confirmed_with_its_rate() {
        let mut tr = Tracker::new(TrackerParams::default()).unwrap();
        let rate = 5f64.to_radians();
        for k in 0..20 {
            let t = k as f64 * 0.05;
            tr.update(&set(t, &[0.1 + rate * t]));
        }
        let k = tr.tracks()[0];
        assert!(k.confirmed && k.hits == 20);
        assert!(
            (k.az_rate_rad_s - rate).abs() < 0.2f64.to_radians(),
            "{}",
            k.az_rate_rad_s
        );
        assert_eq!(tr.tracks().len(), 1);
    }

    #[test]
    fn a_target_seen_every_fourth_frame_is_confirmed_only_with_a_lenient_miss_limit() {
        let run = |tentative_max_misses| {
            let mut tr = Tracker::new(TrackerParams {
                tentative_max_misses,
                ..Default::default()
            })
            .unwrap();
            for k in 0..16 {
                let az: &[f64] = if k % 4 == 0 { &[0.1] } else { &[] };
                tr.update(&set(k as f64 * 0.05, az));
            }
            tr.tracks().iter().any(|t| t.confirmed)
        };
        assert!(!run(2));
        assert!(run(3));
    }

    #[test]
    fn consistent_detections_are_confirmed_quickly_and_jumpy_ones_are_not() {
        let run = |jump: f64| {
            let mut tr = Tracker::new(TrackerParams {
                quick_confirm_hits: 2,
                quick_confirm_residual_deg: 1.0,
                ..Default::default()
            })
            .unwrap();
            tr.update(&set(0.0, &[0.1]));
            tr.update(&set(0.05, &[0.1 + jump.to_radians()]));
            tr.tracks()[0].confirmed
        };
        assert!(run(0.5));
        assert!(!run(2.0));
        let mut tr = Tracker::new(TrackerParams::default()).unwrap();
        for k in 0..3 {
            tr.update(&set(k as f64 * 0.05, &[0.1]));
        }
        assert!(!tr.tracks()[0].confirmed, "off by default");
    }

    #[test]
    fn detections_centred_above_the_horizon_make_no_track() {
        let mut tr = Tracker::new(TrackerParams::default()).unwrap();
        for k in 0..8 {
            let mut d = set(k as f64 * 0.05, &[0.1]);
            d.objects[0].tilt_rad = 1f64.to_radians();
            tr.update(&d);
        }
        assert!(tr.tracks().is_empty(), "{:?}", tr.tracks());
        let mut d = set(0.5, &[0.1]);
        d.objects[0].tilt_rad = -1f64.to_radians();
        tr.update(&d);
        assert_eq!(tr.tracks().len(), 1);
    }

    #[test]
    fn an_unseen_target_in_view_is_dropped_and_clutter_is_not_confirmed() {
        let mut tr = Tracker::new(TrackerParams::default()).unwrap();
        for k in 0..6 {
            tr.update(&set(k as f64 * 0.05, &[0.0]));
        }
        // Clutter: a detection at a new place each frame never makes a confirmed track.
        for k in 6..30 {
            let spots = [0.3, -0.25, 0.2, -0.35, 0.35, -0.2];
            tr.update(&set(k as f64 * 0.05, &[spots[k % 6]]));
        }
        assert!(
            tr.tracks().iter().all(|k| !k.confirmed),
            "{:?}",
            tr.tracks()
        );
    }

    fn piece(
        d: &DetectionSet,
        x0: usize,
        y0: usize,
        x1: usize,
        y1: usize,
        area: usize,
    ) -> Detection {
        let (cx, cy) = d.principal_point();
        let (x, y) = ((x0 + x1) as f64 / 2.0 - cx, (y0 + y1) as f64 / 2.0 - cy);
        let (dp, dt) = rcs_motion::gaze::image_offset_to_angles(x, y, d.focal_px);
        Detection {
            bbox: PixelBox { x0, y0, x1, y1 },
            offset_px: (x, y),
            az_rad: dp,
            tilt_rad: dt,
            area,
            score: 0.2,
            ..Default::default()
        }
    }

    #[test]
    fn pieces_of_a_vehicle_merge_and_pieces_farther_apart_than_a_vehicle_do_not() {
        let mut d = set(0.0, &[]);
        // A vehicle at about 25 m: its bottom edge 5.7 deg below the horizon (17 px
        // below the centre); 7 m long there is about 48 px.
        d.objects.push(piece(&d, 60, 66, 66, 76, 40));
        d.objects.push(piece(&d, 90, 64, 96, 76, 20));
        // Far (at the horizon: a small window), far to the left of it: separate.
        d.objects.push(piece(&d, 5, 58, 9, 60, 10));
        let params = FragmentMerge {
            enabled: true,
            ..Default::default()
        };
        let mut off = d.clone();
        off.merge_fragments(&FragmentMerge::default());
        assert_eq!(off, d, "off by default");
        d.merge_fragments(&params);
        assert_eq!(d.objects.len(), 2, "{:?}", d.objects);
        let m = d.objects[0];
        assert_eq!(
            m.bbox,
            PixelBox {
                x0: 60,
                y0: 64,
                x1: 96,
                y1: 76
            }
        );
        assert_eq!(m.area, 60);
        // Area-weighted centre: two thirds of the way to the bigger piece.
        let (cx, _) = d.principal_point();
        assert!((m.offset_px.0 + cx - (63.0 * 2.0 + 93.0) / 3.0).abs() < 1e-9);
        assert!((m.az_rad + (m.offset_px.0 / d.focal_px).atan()).abs() < 1e-12);
        // Two pieces far apart at the same range stay two.
        let mut e = set(0.0, &[]);
        e.objects.push(piece(&e, 10, 66, 16, 76, 40));
        e.objects.push(piece(&e, 100, 66, 106, 76, 40));
        e.merge_fragments(&params);
        assert_eq!(e.objects.len(), 2);
    }

    #[test]
    fn the_box_gate_associates_a_jump_within_the_target_s_box() {
        let run = |box_gate| {
            let mut tr = Tracker::new(TrackerParams {
                box_gate,
                ..Default::default()
            })
            .unwrap();
            let wide = |t: f64, x0: usize, x1: usize| {
                let mut d = set(t, &[]);
                let p = piece(&d, x0, 60, x1, 76, 50);
                d.objects.push(p);
                d
            };
            for k in 0..4 {
                tr.update(&wide(k as f64 * 0.05, 50, 110));
            }
            // The detector now flags the vehicle's front only: 8 deg off the old centre,
            // inside the old box.
            for k in 4..8 {
                tr.update(&wide(k as f64 * 0.05, 96, 110));
            }
            tr.tracks().iter().map(|k| k.hits).max().unwrap_or(0)
        };
        assert_eq!(run(true), 8);
        assert_eq!(run(false), 4);
    }

    #[test]
    fn confirmed_tracks_take_their_own_gains() {
        let mut tr = Tracker::new(TrackerParams {
            confirm_hits: 1,
            confirmed_alpha: Some(0.1),
            confirmed_beta: Some(0.0),
            ..Default::default()
        })
        .unwrap();
        tr.update(&set(0.0, &[0.0]));
        tr.update(&set(0.05, &[0.01]));
        let k = tr.tracks()[0];
        assert!((k.az_rad - 0.001).abs() < 1e-12, "{}", k.az_rad);
        assert_eq!(k.az_rate_rad_s, 0.0);
        let bad = TrackerParams {
            confirmed_alpha: Some(0.0),
            ..Default::default()
        };
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("confirmed_alpha")
        );
    }
}
