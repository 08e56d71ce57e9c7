//! `rcs stabilize`: stabilize an image sequence and report inter-frame fidelity.

use anyhow::{Context, Result, bail};
use rcs_vision::VisionError;
use rcs_vision::image::Image;
use rcs_vision::io;
use rcs_vision::stabilize::{StabilizeParams, Stabilizer, itf_psnr};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Where a vision command's frames come from: image files, or an image topic of an MCAP
/// log (`--mcap FILE --topic T`: a ROS 2 `sensor_msgs/msg/Image` or Foxglove raw image
/// channel, mono8/rgb8/bgr8/mono16, read as 8-bit grey in log-time order).
#[derive(clap::Args, Debug)]
pub struct FrameInput {
    /// Input frames (PNG, PGM, PPM or PNM, read as 8-bit grey) in time order, or folders
    /// holding them.
    #[arg(value_name = "FRAME", required_unless_present = "mcap")]
    pub frames: Vec<PathBuf>,
    /// Read the frames from this MCAP log instead (with --topic).
    #[arg(
        long,
        value_name = "FILE.mcap",
        requires = "topic",
        conflicts_with = "frames"
    )]
    pub mcap: Option<PathBuf>,
    /// The image topic of --mcap, e.g. /camera/image.
    #[arg(long, value_name = "TOPIC", requires = "mcap")]
    pub topic: Option<String>,
}

impl FrameInput {
    /// The frames and their names (the files, or `frame_00000.png`... for a log's
    /// frames, the names outputs are written under); at least `min` frames, all of one
    /// size.
    pub fn load(&self, min: usize, what: &str) -> Result<(Vec<PathBuf>, Vec<Image<u8>>)> {
        let (Some(log), Some(topic)) = (&self.mcap, &self.topic) else {
            let paths = expand_frames(&self.frames)?;
            let frames = read_sequence(&paths, min, what)?;
            return Ok((paths, frames));
        };
        let grays = rcs_log::ros::read_gray_frames(log, topic, rcs_log::ReadLimits::default())
            .with_context(|| format!("reading images of {topic} from {}", log.display()))?;
        if grays.len() < min {
            bail!(
                "{what} needs at least {min} frames, topic {topic} of {} has {}",
                log.display(),
                grays.len()
            );
        }
        let mut frames: Vec<Image<u8>> = Vec::with_capacity(grays.len());
        let mut names = Vec::with_capacity(grays.len());
        for (k, g) in grays.into_iter().enumerate() {
            let (w, h, t) = (g.width as usize, g.height as usize, g.log_time_ns);
            let f = Image::from_vec(w, h, g.data)?;
            if let Some(first) = frames.first()
                && first.size() != f.size()
            {
                bail!(
                    "{topic} frame {k} (log time {t} ns) is {w}x{h}, but the first is {}x{}: all frames must have the same size",
                    first.width(),
                    first.height()
                );
            }
            frames.push(f);
            names.push(PathBuf::from(format!("frame_{k:05}.png")));
        }
        Ok((names, frames))
    }
}

/// Stabilize FRAME... into DIR (same file names).
#[derive(clap::Args, Debug)]
pub struct Args {
    /// The frames.
    #[command(flatten)]
    pub input: FrameInput,
    /// Output folder for the stabilized frames.
    #[arg(long)]
    pub out: PathBuf,
    /// Start from a named parameter set: `paper` (the default: causal low-pass path,
    /// intended motion passes) or `itf` (lock to the first frame with OpenCV-style
    /// black borders: the configuration compared with OpenCV on inter-frame
    /// fidelity). `--set` applies on top.
    #[arg(long, value_name = "NAME", default_value = "paper")]
    pub preset: String,
    /// Set a stabilization parameter (repeatable), e.g. `--set smoothing=lock`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// Print the figures and per-frame transforms as JSON.
    #[arg(long)]
    pub json: bool,
}

/// Expands folders into their sorted image files ([`io::list_sequence`]).
pub fn expand_frames(inputs: &[PathBuf]) -> Result<Vec<PathBuf>> {
    io::list_sequence(inputs).map_err(|e| match e {
        VisionError::Format { path, .. } => anyhow::anyhow!(
            "no frames (PNG, PGM, PPM or PNM files) in folder {}",
            path.display()
        ),
        e => e.into(),
    })
}

/// Reads an image file as 8-bit grey ([`io::load_gray`]).
pub fn read_gray(path: &Path) -> Result<Image<u8>> {
    Ok(io::load_gray(path)?)
}

/// Writes an 8-bit grey image ([`io::save_gray`]; the format follows the extension).
pub fn write_gray(path: &Path, img: &Image<u8>) -> Result<()> {
    Ok(io::save_gray(path, &img.view())?)
}

/// Reads all frames, checking that there are at least `min` and that sizes agree.
pub fn read_sequence(paths: &[PathBuf], min: usize, what: &str) -> Result<Vec<Image<u8>>> {
    if paths.len() < min {
        bail!("{what} needs at least {min} frames, got {}", paths.len());
    }
    let mut frames: Vec<Image<u8>> = Vec::with_capacity(paths.len());
    for p in paths {
        let f = read_gray(p)?;
        if let Some(first) = frames.first()
            && first.size() != f.size()
        {
            bail!(
                "frame {} is {}x{}, but the first frame {} is {}x{}: all frames must have the same size",
                p.display(),
                f.width(),
                f.height(),
                paths[0].display(),
                first.width(),
                first.height()
            );
        }
        frames.push(f);
    }
    Ok(frames)
}

/// Parses `KEY=VALUE`.
pub fn split_set(s: &str) -> Result<(&str, &str)> {
    s.split_once('=')
        .with_context(|| format!("--set {s}: expected KEY=VALUE"))
}

/// Median of a list (0 when empty).
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(|a, b| a.partial_cmp(b).unwrap_or(std::cmp::Ordering::Equal));
    v[v.len() / 2]
}

/// Runs the subcommand.
pub fn run(args: Args) -> Result<ExitCode> {
    let mut params = StabilizeParams::preset(&args.preset)?;
    for s in &args.set {
        let (k, v) = split_set(s)?;
        params.set(k, v)?;
    }
    let (paths, frames) = args.input.load(2, "stabilize")?;
    let (w, h) = frames[0].size();
    let mut stab = Stabilizer::new(params)?;
    let mut outs: Vec<Image<u8>> = (0..frames.len()).map(|_| Image::new(w, h)).collect();
    let mut reports = Vec::with_capacity(frames.len());
    let mut times = Vec::with_capacity(frames.len());
    let mut scratch = Image::new(w, h);
    for f in &frames {
        let t = std::time::Instant::now();
        let r = stab.process(&f.view(), &mut scratch.view_mut())?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
        if let Some(r) = r {
            std::mem::swap(&mut outs[r.index as usize], &mut scratch);
            reports.push(r);
        }
    }
    loop {
        let t = std::time::Instant::now();
        let r = stab.finish(&mut scratch.view_mut())?;
        let Some(r) = r else { break };
        if let Some(last) = times.last_mut() {
            *last += t.elapsed().as_secs_f64() * 1e3;
        }
        std::mem::swap(&mut outs[r.index as usize], &mut scratch);
        reports.push(r);
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    for (p, o) in paths.iter().zip(&outs) {
        let name = p.file_name().context("frame path has no file name")?;
        let mut target = args.out.join(name);
        target.set_extension("png");
        write_gray(&target, o)?;
    }
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let itf_in = itf_psnr(&views, 0.7).unwrap_or(f64::NAN);
    let views: Vec<_> = outs.iter().map(|f| f.view()).collect();
    let itf_out = itf_psnr(&views, 0.7).unwrap_or(f64::NAN);
    let ms = median(&mut times.clone());
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let lost = reports
        .iter()
        .filter(|r| r.quality == rcs_vision::stabilize::Quality::Lost)
        .count();
    if args.json {
        let transforms: Vec<_> = reports
            .iter()
            .map(|r| {
                let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
                let (dx, dy) = r.prev_from_cur.translation_at(cx, cy);
                serde_json::json!({
                    "index": r.index,
                    "file": paths[r.index as usize].file_name().map(|n| n.to_string_lossy().into_owned()),
                    "prev_from_cur": r.prev_from_cur,
                    "centre_shift_px": [dx, dy],
                    "angle_deg": r.prev_from_cur.angle().to_degrees(),
                    "scale": r.prev_from_cur.scale(),
                    "out_from_in": r.out_from_in,
                    "matches": r.matches,
                    "inliers": r.inliers,
                    "quality": r.quality,
                })
            })
            .collect();
        let j = serde_json::json!({
            "frames": frames.len(),
            "preset": args.preset,
            "width": w,
            "height": h,
            "ms_per_frame": ms,
            "ms_per_frame_mean": mean,
            "itf_psnr_in": itf_in,
            "itf_psnr_out": itf_out,
            "lost": lost,
            "transforms": transforms,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        println!(
            "stabilized {} frames {w}x{h} into {}: {ms:.3} ms/frame (median), ITF {itf_in:.2} dB -> {itf_out:.2} dB, {lost} re-anchored",
            frames.len(),
            args.out.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}
