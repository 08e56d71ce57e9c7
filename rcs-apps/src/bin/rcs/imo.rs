//! `rcs imo`: independent-motion detection on an image sequence.

use anyhow::{Context, Result, bail};
use rcs_vision::imo::{DetectionScore, ImoDetections, ImoDetector, ImoParams, PixelBox};
use rcs_vision::outdoor::truth_objects;
use std::path::PathBuf;
use std::process::ExitCode;

use crate::stabilize::{FrameInput, median, read_sequence, split_set, write_gray};

/// Detect independently moving objects in FRAME...
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The frames.
    #[command(flatten)]
    pub input: FrameInput,
    /// Folder of per-frame truth masks (`mask*.png`, 0 background, each other value one
    /// object), in frame order: report precision, recall and F1 at IoU >= 0.5.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Output folder: a mask PNG per frame (input names) and `boxes.json`.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Truth objects smaller than this many pixels are not counted.
    #[arg(long, default_value_t = 60)]
    pub min_truth_area: usize,
    /// Set a detector parameter (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the figures as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<ExitCode> {
    let mut params = ImoParams::default();
    for s in &args.set {
        let (k, v) = split_set(s)?;
        params.set(k, v)?;
    }
    let (paths, frames) = args.input.load(2, "imo")?;
    let truth = match &args.truth {
        None => None,
        Some(dir) => {
            let mut masks: Vec<PathBuf> = std::fs::read_dir(dir)
                .with_context(|| format!("reading truth folder {}", dir.display()))?
                .flatten()
                .map(|e| e.path())
                .filter(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("mask") && n.ends_with(".png"))
                })
                .collect();
            masks.sort();
            if masks.len() != frames.len() {
                bail!(
                    "truth folder {} has {} mask*.png files for {} frames",
                    dir.display(),
                    masks.len(),
                    frames.len()
                );
            }
            Some(read_sequence(&masks, 1, "truth")?)
        }
    };
    let mut det = ImoDetector::new(params)?;
    let mut out = ImoDetections::new();
    let mut times = Vec::new();
    let mut score = DetectionScore::default();
    let mut per_frame = Vec::new();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    for (k, f) in frames.iter().enumerate() {
        let t = std::time::Instant::now();
        det.process(&f.view(), &mut out)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        let boxes: Vec<PixelBox> = out.objects.iter().map(|o| o.bbox).collect();
        if let Some(truth) = &truth
            && k > 0
        {
            let t: Vec<PixelBox> = truth_objects(&truth[k].view())
                .iter()
                .filter(|o| o.area >= args.min_truth_area)
                .map(|o| PixelBox {
                    x0: o.x0,
                    y0: o.y0,
                    x1: o.x1,
                    y1: o.y1,
                })
                .collect();
            score.add(&boxes, &t, 0.5);
        }
        if let Some(dir) = &args.out {
            let name = paths[k]
                .file_name()
                .context("frame path has no file name")?;
            let mut target = dir.join(name);
            target.set_extension("png");
            write_gray(&target, &out.mask)?;
        }
        per_frame.push(serde_json::json!({
            "frame": k,
            "file": paths[k].file_name().map(|n| n.to_string_lossy().into_owned()),
            "foe": out.foe,
            "objects": out.objects,
        }));
    }
    if let Some(dir) = &args.out {
        std::fs::write(
            dir.join("boxes.json"),
            serde_json::to_string_pretty(&per_frame)?,
        )
        .with_context(|| format!("writing {}", dir.join("boxes.json").display()))?;
    }
    let ms = median(&mut times[1..].to_vec());
    if args.json {
        let mut j = serde_json::json!({
            "frames": frames.len(),
            "ms_per_frame": ms,
            "detections": per_frame,
        });
        if truth.is_some() {
            j["precision"] = score.precision().into();
            j["recall"] = score.recall().into();
            j["f1"] = score.f1().into();
            j["counts"] = serde_json::to_value(score)?;
        }
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        print!("{} frames, {ms:.3} ms/frame (median)", frames.len());
        if truth.is_some() {
            print!(
                ", precision {:.3} recall {:.3} f1 {:.3}",
                score.precision(),
                score.recall(),
                score.f1()
            );
        }
        println!();
    }
    Ok(ExitCode::SUCCESS)
}
