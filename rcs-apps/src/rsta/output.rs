//! Samples a running RSTA hierarchy's blackboard for `rcs run`: the evaluator's figures,
//! the time series of the head against the true bearings, a frame with the detections
//! and the track box; writes `summary.json`'s content and the pictures.

use std::path::Path;
use std::sync::Arc;

use plotters::prelude::*;
use serde::Serialize;

use rcs_core::{Blackboard, Reader, Stamped};
use rcs_vision::image::Image;
use rcs_vision::imo::PixelBox;
use rcs_vision::picture::RgbImage;

use super::engage::{EngageMode, Engagement};
use super::eval::{EvalSample, RstaFigures};
use super::nodes::{ReportLog, RstaFrame, SAMPLE_HISTORY};
use super::track::DetectionSet;

/// Entry names an [`RstaRecorder`] reads (as wired in `examples/rsta_on_the_move.ron`).
#[derive(Clone, Debug)]
pub struct RstaEntries {
    /// The evaluator's figures.
    pub figures: String,
    /// The evaluator's per-frame samples.
    pub sample: String,
    /// The camera frames.
    pub frame: String,
    /// The detections.
    pub detections: String,
    /// The engagement.
    pub engagement: String,
    /// The mission's reports.
    pub reports: String,
}

impl Default for RstaEntries {
    fn default() -> Self {
        Self {
            figures: "rsta_figures".into(),
            sample: "eval_sample".into(),
            frame: "camera_frame".into(),
            detections: "detections".into(),
            engagement: "engagement".into(),
            reports: "reports".into(),
        }
    }
}

/// What an RSTA run measured (the deterministic part: `summary.json`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RstaSummary {
    /// The evaluator's figures.
    #[serde(flatten)]
    pub figures: RstaFigures,
    /// Simulated time, s.
    pub sim_time_s: f64,
    /// Targets the mission reported.
    pub reports: usize,
    /// Targets the engagement gave up after a loss.
    pub given_up: u32,
    /// Frames evaluated.
    pub frames: usize,
}

/// A frame kept for the picture.
#[derive(Clone, Debug)]
struct Snapshot {
    image: Image<u8>,
    detections: Vec<PixelBox>,
    track: Option<PixelBox>,
}

/// Samples a running RSTA hierarchy (module docs).
pub struct RstaRecorder {
    entries: RstaEntries,
    samples_reader: Reader<EvalSample>,
    history: Vec<Arc<Stamped<EvalSample>>>,
    last_seq: u64,
    /// The evaluator's samples, in order.
    pub samples: Vec<EvalSample>,
    snapshot: Option<Snapshot>,
}

impl std::fmt::Debug for RstaRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RstaRecorder")
            .field("entries", &self.entries)
            .field("samples", &self.samples.len())
            .finish()
    }
}

impl RstaRecorder {
    /// A recorder when `bb` holds the RSTA entries (an [`RstaFigures`] entry named
    /// `entries.figures`), else `None`.
    pub fn detect(bb: &Blackboard, entries: RstaEntries) -> Option<Self> {
        bb.reader::<RstaFigures>(&entries.figures).ok()?;
        let samples_reader = bb.reader::<EvalSample>(&entries.sample).ok()?;
        Some(Self {
            entries,
            samples_reader,
            history: Vec::with_capacity(SAMPLE_HISTORY),
            last_seq: 0,
            samples: Vec::new(),
            snapshot: None,
        })
    }

    /// Takes one sample: the evaluator's new samples (up to [`SAMPLE_HISTORY`] frames
    /// since the last call), and the frame when tracking. Call it every fraction of a
    /// second of hierarchy time (e.g. 0.25 s: fewer frames than the history holds).
    pub fn sample(&mut self, bb: &Blackboard) {
        self.samples_reader
            .history(SAMPLE_HISTORY, &mut self.history);
        for s in self.history.iter().rev() {
            if s.seq > self.last_seq {
                self.last_seq = s.seq;
                self.samples.push(s.value);
            }
        }
        self.history.clear();
        let tracking = bb
            .latest::<Engagement>(&self.entries.engagement)
            .ok()
            .flatten()
            .filter(|e| e.value.mode == EngageMode::Tracking);
        let Some(eng) = tracking else {
            return;
        };
        let frame = bb
            .latest::<RstaFrame>(&self.entries.frame)
            .ok()
            .flatten()
            .filter(|f| f.value.rendered);
        let dets = bb
            .latest::<DetectionSet>(&self.entries.detections)
            .ok()
            .flatten();
        if let Some(f) = frame {
            self.snapshot = Some(Snapshot {
                image: f.value.image.clone(),
                detections: dets
                    .map(|d| d.value.objects.iter().map(|o| o.bbox).collect())
                    .unwrap_or_default(),
                track: eng.value.target_box.map(|b| b.0),
            });
        }
    }

    /// The summary now.
    pub fn summary(&self, bb: &Blackboard, sim_time_s: f64) -> RstaSummary {
        let figures = bb
            .latest::<RstaFigures>(&self.entries.figures)
            .ok()
            .flatten()
            .map(|f| f.value.clone())
            .unwrap_or_default();
        let reports = bb
            .latest::<ReportLog>(&self.entries.reports)
            .ok()
            .flatten()
            .map_or(0, |r| r.value.reports.len());
        let given_up = bb
            .latest::<Engagement>(&self.entries.engagement)
            .ok()
            .flatten()
            .map_or(0, |e| e.value.given_up);
        RstaSummary {
            figures,
            sim_time_s,
            reports,
            given_up,
            frames: self.samples.len(),
        }
    }

    /// Writes `frame.png` (a frame while tracking, else the last one: detections in
    /// yellow, the track's box in red, the centring circle in green) and `head.png`
    /// (pan and tilt against time with the vehicles' true bearings) into `dir`.
    ///
    /// # Errors
    /// Missing entries or I/O errors, as text.
    pub fn write_pictures(&self, bb: &Blackboard, dir: &Path) -> Result<(), String> {
        let snap = match &self.snapshot {
            Some(s) => s.clone(),
            None => {
                let f = bb
                    .latest::<RstaFrame>(&self.entries.frame)
                    .map_err(|e| e.to_string())?
                    .ok_or("no camera frame written")?;
                let dets = bb
                    .latest::<DetectionSet>(&self.entries.detections)
                    .ok()
                    .flatten();
                Snapshot {
                    image: f.value.image.clone(),
                    detections: dets
                        .map(|d| d.value.objects.iter().map(|o| o.bbox).collect())
                        .unwrap_or_default(),
                    track: None,
                }
            }
        };
        frame_picture(&snap)
            .save(dir.join("frame.png"))
            .map_err(|e| e.to_string())?;
        head_plot(&self.samples, &dir.join("head.png"))
    }
}

fn frame_picture(s: &Snapshot) -> RgbImage {
    const SCALE: usize = 3;
    let (w, h) = s.image.size();
    let mut pic = RgbImage::new(w * SCALE, h * SCALE);
    for y in 0..h * SCALE {
        for x in 0..w * SCALE {
            let g = s.image.get(x / SCALE, y / SCALE);
            pic.set(x, y, [g, g, g]);
        }
    }
    let rect = |pic: &mut RgbImage, b: &PixelBox, rgb: [u8; 3]| {
        let (x0, y0) = ((b.x0 * SCALE) as isize, (b.y0 * SCALE) as isize);
        let (x1, y1) = (
            (b.x1 * SCALE + SCALE - 1) as isize,
            (b.y1 * SCALE + SCALE - 1) as isize,
        );
        for t in 0..2 {
            for x in x0..=x1 {
                pic.put(x, y0 + t, rgb);
                pic.put(x, y1 - t, rgb);
            }
            for y in y0..=y1 {
                pic.put(x0 + t, y, rgb);
                pic.put(x1 - t, y, rgb);
            }
        }
    };
    for d in &s.detections {
        rect(&mut pic, d, [255, 220, 0]);
    }
    if let Some(t) = &s.track {
        rect(&mut pic, t, [255, 40, 40]);
    }
    // The centring tolerance: 10% of the width around the centre.
    let (cx, cy) = ((w * SCALE) as f64 / 2.0, (h * SCALE) as f64 / 2.0);
    let r = 0.1 * (w * SCALE) as f64;
    for k in 0..360 {
        let a = (k as f64).to_radians();
        pic.put(
            (cx + r * a.cos()) as isize,
            (cy + r * a.sin()) as isize,
            [40, 220, 40],
        );
    }
    pic
}

fn register_font() -> Result<(), String> {
    static ONCE: std::sync::Once = std::sync::Once::new();
    let mut res = Ok(());
    ONCE.call_once(|| {
        res =
            plotters::style::register_font("sans-serif", FontStyle::Normal, ttf_noto_sans::REGULAR)
                .map_err(|_| "the embedded Noto Sans font does not load".to_string());
    });
    res
}

fn plot_err<E: std::fmt::Debug>(e: E) -> String {
    format!("drawing the head plot: {e:?}")
}

fn head_plot(samples: &[EvalSample], path: &Path) -> Result<(), String> {
    register_font()?;
    let (w, h) = (1000u32, 500u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let t1 = samples.last().map_or(1.0, |s| s.time_s).max(1e-3);
        let mut lo: f64 = -60.0;
        let mut hi: f64 = 60.0;
        for s in samples {
            for b in s.bearings.iter().flatten().filter(|b| b.2) {
                lo = lo.min(b.0.to_degrees());
                hi = hi.max(b.0.to_degrees());
            }
        }
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Head pan and tilt, and the vehicles' true bearings (in the field of regard)",
                ("sans-serif", 20),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(56)
            .build_cartesian_2d(0.0..t1, lo..hi)
            .map_err(plot_err)?;
        chart
            .configure_mesh()
            .x_desc("time (s)")
            .y_desc("angle (degrees)")
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 15))
            .draw()
            .map_err(plot_err)?;
        let colours = [
            RGBColor(230, 120, 0),
            RGBColor(150, 0, 200),
            RGBColor(0, 160, 150),
        ];
        for (i, c) in colours.iter().enumerate() {
            let pts: Vec<(f64, f64)> = samples
                .iter()
                .filter_map(|s| {
                    s.bearings[i]
                        .filter(|b| b.2)
                        .map(|b| (s.time_s, b.0.to_degrees()))
                })
                .collect();
            if pts.is_empty() {
                continue;
            }
            let c = *c;
            chart
                .draw_series(pts.iter().map(|&p| Circle::new(p, 1, c.filled())))
                .map_err(plot_err)?
                .label(format!("vehicle {i} true pan"))
                .legend(move |(x, y)| Circle::new((x + 10, y), 3, c.filled()));
        }
        let pan: Vec<(f64, f64)> = samples
            .iter()
            .map(|s| (s.time_s, s.head_rad.0.to_degrees()))
            .collect();
        let tilt: Vec<(f64, f64)> = samples
            .iter()
            .map(|s| (s.time_s, s.head_rad.1.to_degrees()))
            .collect();
        chart
            .draw_series(LineSeries::new(pan, BLUE.stroke_width(2)))
            .map_err(plot_err)?
            .label("head pan")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE.stroke_width(2)));
        chart
            .draw_series(LineSeries::new(tilt, GREEN.stroke_width(1)))
            .map_err(plot_err)?
            .label("head tilt")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN.stroke_width(1)));
        let tracked: Vec<(f64, f64)> = samples
            .iter()
            .filter(|s| s.tracked_vehicle.is_some())
            .map(|s| (s.time_s, lo + 1.0))
            .collect();
        chart
            .draw_series(tracked.iter().map(|&p| Circle::new(p, 1, RED.filled())))
            .map_err(plot_err)?
            .label("tracking a vehicle")
            .legend(|(x, y)| Circle::new((x + 10, y), 3, RED.filled()));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(plot_err)?;
        root.present().map_err(plot_err)?;
    }
    rcs_vision::io::save_rgb(path, w as usize, h as usize, &buf).map_err(|e| e.to_string())
}
