//! `rcs flow`: optical flow of an image sequence, with timing and evaluation.
//!
//! Adding a method: a variant of [`Method`] (its `--method` value), its name in
//! [`Method::name`], and one match arm in [`compute_flow`].

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use rcs_vision::camus::{Camus, CamusParams};
use rcs_vision::flow::Flow;
use rcs_vision::horn_schunck::{self, HornSchunckParams};
use rcs_vision::image::Image;
use rcs_vision::liu::{self, LiuParams};
use rcs_vision::lucas_kanade::{self, LucasKanadeParams};
use rcs_vision::{eval, flo, picture};

const LONG_ABOUT: &str = "\
Computes the optical flow of one frame of an image sequence (PNG, PGM or PPM files, or
folders of them, in time order, or an image topic of an MCAP log with --mcap FILE --topic T;
colour is converted to grey) and optionally compares it
with ground truth, saves it as Middlebury .flo and as a colour-wheel picture, and times it.

The reported flow is that of frame N = --reference (0-based; default: the second-to-last
frame) in the Middlebury forward convention: the flow at a pixel of frame N points to where
that pixel is in frame N+1, in pixels per frame, u right and v down.

Temporal methods look into the past. Camus searches backwards from its newest frame: with
temporal depth S it uses frames N+1-S ..= N+1, frame N+1 being the newest. Its estimate is
the velocity of the pixels of frame N+1 measured against the S previous frames (a pixel at
p in frame N+1 was at p - k v in frame N+1-k). Under constant motion that velocity is the
forward flow of frame N with the same sign (no sign change): it is reported unchanged as
the flow of frame N. (It is sampled at the pixels of frame N+1; the difference is the
displacement of one frame, below a pixel for the motions Camus measures.) So Camus needs
N >= S - 1 and N + 1 < number of frames.

The gradient methods (liu, horn_schunck, lucas_kanade) use a window of frames centred on
frame N (liu: its `frames` parameter, 5 by default; Horn-Schunck and Lucas-Kanade: up to 5,
or frames N and N+1 alone when N is the first frame); their estimate is the flow of frame N
itself.

Method parameters are set with --set KEY=VALUE (repeatable). Camus: patch_size (7),
search_radius (1), temporal_depth (10), subsample (1), max_mean_abs_diff (24),
min_confidence (0.05). With subsample s > 1 the flow is computed on s-times smaller frames
and enlarged (nearest pixel) to the frame size. Liu: --preset fast starts from about half
the CPU time of the defaults, at some accuracy (see rcs_vision::liu::LiuParams::fast).";

/// Flow methods.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Camus correlation flow: SAD template matched over a small spatial search in each
    /// of the previous frames.
    Camus,
    /// Liu et al.'s Hermite-polynomial gradient flow (window centred on the reference).
    Liu,
    /// Horn-Schunck in Barron et al.'s variant (window centred on the reference).
    #[value(name = "horn_schunck")]
    HornSchunck,
    /// Lucas-Kanade in Barron et al.'s variant, with its eigenvalue threshold (density
    /// below 100%; window centred on the reference).
    #[value(name = "lucas_kanade")]
    LucasKanade,
}

impl Method {
    /// The `--method` name.
    pub fn name(self) -> &'static str {
        match self {
            Method::Camus => "camus",
            Method::Liu => "liu",
            Method::HornSchunck => "horn_schunck",
            Method::LucasKanade => "lucas_kanade",
        }
    }
}

/// Arguments of `rcs flow`.
#[derive(clap::Args, Debug)]
#[command(after_long_help = LONG_ABOUT)]
pub struct Args {
    /// Flow method.
    #[arg(long, value_enum, default_value = "camus")]
    pub method: Method,
    /// A method parameter, KEY=VALUE (repeatable), e.g. --set temporal_depth=4.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// A named parameter set to start from, before `--set` (liu: default or fast).
    #[arg(long, value_name = "NAME")]
    pub preset: Option<String>,
    /// The frames: image files (or folders of them) in time order, or `--mcap FILE
    /// --topic T`.
    #[command(flatten)]
    pub input: crate::stabilize::FrameInput,
    /// Frame whose forward flow is reported, 0-based (default: the second-to-last).
    #[arg(long, value_name = "N")]
    pub reference: Option<usize>,
    /// Ground-truth flow (.flo) of the reference frame: report AAE, EPE and density.
    #[arg(long, value_name = "FILE.flo")]
    pub gt: Option<PathBuf>,
    /// Save the flow as Middlebury .flo.
    #[arg(long, value_name = "FLOW.flo")]
    pub out: Option<PathBuf>,
    /// Save the flow as a colour-wheel PNG.
    #[arg(long, value_name = "FLOW.png")]
    pub picture: Option<PathBuf>,
    /// Run K times and report the median time.
    #[arg(long, value_name = "K", default_value_t = 1)]
    pub repeat: usize,
    /// Print one JSON object (method, width, height, ms_per_frame, and aae_deg,
    /// aae_std_deg, epe, density with --gt).
    #[arg(long)]
    pub json: bool,
}

/// Splits `--set` strings into (key, value) pairs.
fn parse_sets(sets: &[String]) -> Result<Vec<(String, String)>> {
    sets.iter()
        .map(|s| match s.split_once('=') {
            Some((k, v)) if !k.trim().is_empty() => Ok((k.trim().to_string(), v.to_string())),
            _ => bail!("--set {s:?}: expected KEY=VALUE"),
        })
        .collect()
}

/// The flow of frame `reference` (forward convention) by `method`, with the method's
/// parameters from `preset` (None: the defaults), then set from `sets`. `names` name the
/// frames in errors.
pub fn compute_flow(
    method: Method,
    preset: Option<&str>,
    sets: &[(String, String)],
    frames: &[Image<u8>],
    names: &[PathBuf],
    reference: usize,
) -> Result<Flow> {
    let last = frames.len().saturating_sub(1);
    if reference >= last {
        bail!(
            "--reference {reference}: the flow of frame N needs frame N+1, and the last frame \
             is {last} ({})",
            names
                .get(last)
                .map_or(String::new(), |p| p.display().to_string())
        );
    }
    if let Some(p) = preset
        && method != Method::Liu
        && p != "default"
    {
        bail!(
            "--preset {p}: {} has no presets (only liu does)",
            method.name()
        );
    }
    match method {
        Method::Camus => camus_flow(sets, frames, names, reference),
        Method::Liu => {
            let mut params = match preset {
                Some(p) => LiuParams::preset(p).context("--preset")?,
                None => LiuParams::default(),
            };
            apply_sets(sets, |k, v| params.set(k, v))?;
            let t = params.frames;
            let (start, end) = centred_window(t, reference, frames.len(), names, "liu")?;
            let views = as_f32(&frames[start..end]);
            let views: Vec<_> = views.iter().map(|f| f.view()).collect();
            Ok(liu::estimate(&params, &views, reference - start)?)
        }
        Method::HornSchunck => {
            let mut params = HornSchunckParams::default();
            apply_sets(sets, |k, v| params.set(k, v))?;
            let (start, end) = gradient_window(reference, frames.len());
            let views = as_f32(&frames[start..end]);
            let views: Vec<_> = views.iter().map(|f| f.view()).collect();
            Ok(horn_schunck::estimate(&params, &views)?)
        }
        Method::LucasKanade => {
            let mut params = LucasKanadeParams::default();
            apply_sets(sets, |k, v| params.set(k, v))?;
            let (start, end) = gradient_window(reference, frames.len());
            let views = as_f32(&frames[start..end]);
            let views: Vec<_> = views.iter().map(|f| f.view()).collect();
            Ok(lucas_kanade::estimate(&params, &views)?)
        }
    }
}

/// Applies `--set` pairs through a parameter struct's `set`.
fn apply_sets(
    sets: &[(String, String)],
    mut set: impl FnMut(&str, &str) -> rcs_vision::Result<()>,
) -> Result<()> {
    for (k, v) in sets {
        set(k, v).with_context(|| format!("--set {k}={v}"))?;
    }
    Ok(())
}

fn as_f32(frames: &[Image<u8>]) -> Vec<Image<f32>> {
    frames.iter().map(Image::to_f32).collect()
}

/// The `t` frames centred on `reference` (Liu's window).
fn centred_window(
    t: usize,
    reference: usize,
    n: usize,
    names: &[PathBuf],
    method: &str,
) -> Result<(usize, usize)> {
    let r = t / 2;
    if reference < r || reference + r >= n {
        bail!(
            "{method} with a {t}-frame window needs {r} frames before and after the reference \
             frame {reference} ({}), and there are {n} frames; give more frames or \
             --set frames=3",
            names
                .get(reference)
                .map_or(String::new(), |p| p.display().to_string())
        );
    }
    Ok((reference - r, reference + r + 1))
}

/// The widest window of at most 5 frames centred on `reference`; with no frame before
/// it, the pair (reference, reference + 1) (forward difference). Barron's derivative
/// uses 5 frames where they exist.
fn gradient_window(reference: usize, n: usize) -> (usize, usize) {
    let r = reference.min(n - 1 - reference).min(2);
    if r == 0 {
        (reference, reference + 2)
    } else {
        (reference - r, reference + r + 1)
    }
}

fn camus_flow(
    sets: &[(String, String)],
    frames: &[Image<u8>],
    names: &[PathBuf],
    reference: usize,
) -> Result<Flow> {
    let mut params = CamusParams::default();
    for (k, v) in sets {
        params.set(k, v).with_context(|| format!("--set {k}={v}"))?;
    }
    let depth = params.temporal_depth;
    let newest = reference + 1;
    if newest < depth {
        bail!(
            "camus with temporal_depth {depth} needs {} frames ending at frame {newest} ({}), \
             but only {} frames come up to it; give more frames, a later --reference, or \
             --set temporal_depth={}",
            depth + 1,
            names[newest].display(),
            newest + 1,
            newest
        );
    }
    let mut camus = Camus::new(params)?;
    let mut out = Flow::new(0, 0);
    let mut ready = false;
    for f in &frames[newest - depth..=newest] {
        ready = camus.push(&f.view(), &mut out)?;
    }
    if !ready {
        bail!("camus produced no flow (internal frame count)");
    }
    let (w, h) = frames[reference].size();
    if out.size() == (w, h) {
        return Ok(out);
    }
    let s = camus.params().subsample;
    let mut full = Flow::new(w, h);
    for y in 0..h {
        for x in 0..w {
            match out.get(x / s, y / s) {
                Some((u, v)) => full.set(x, y, u, v),
                None => full.set_invalid(x, y),
            }
        }
    }
    Ok(full)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n == 0 {
        0.0
    } else if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn check_gt(path: &Path, truth: &Flow, size: (usize, usize)) -> Result<()> {
    if truth.size() != size {
        bail!(
            "{}: ground truth is {}x{} but the frames are {}x{}",
            path.display(),
            truth.width(),
            truth.height(),
            size.0,
            size.1
        );
    }
    Ok(())
}

/// Runs `rcs flow`.
pub fn run(args: Args) -> Result<ExitCode> {
    if args.repeat == 0 {
        bail!("--repeat must be at least 1");
    }
    let sets = parse_sets(&args.set)?;
    let (names, frames) = args.input.load(0, "flow")?;
    if frames.len() < 2 {
        bail!(
            "flow needs at least 2 frames, got {} ({})",
            frames.len(),
            names
                .iter()
                .map(|p| p.display().to_string())
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    let size = frames[0].size();
    let reference = args.reference.unwrap_or(frames.len() - 2);
    // Read the ground truth first: a bad file fails before any work.
    let truth = match &args.gt {
        Some(p) => {
            let t = flo::read_flo(p)?;
            check_gt(p, &t, size)?;
            Some(t)
        }
        None => None,
    };
    let mut times = Vec::with_capacity(args.repeat);
    let mut flow = Flow::new(0, 0);
    for _ in 0..args.repeat {
        let t0 = Instant::now();
        flow = compute_flow(
            args.method,
            args.preset.as_deref(),
            &sets,
            &frames,
            &names,
            reference,
        )?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let ms = median(times);
    let errors = truth
        .as_ref()
        .map(|t| eval::evaluate(&flow, t))
        .transpose()?;
    if let Some(p) = &args.out {
        flo::write_flo(p, &flow)?;
    }
    if let Some(p) = &args.picture {
        picture::flow_to_rgb(&flow, None).save(p)?;
    }
    if args.json {
        let mut obj = serde_json::json!({
            "method": args.method.name(),
            "width": size.0,
            "height": size.1,
            "reference": reference,
            "ms_per_frame": ms,
            "preset": args.preset.as_deref().unwrap_or("default"),
        });
        if let Some(e) = &errors {
            obj["aae_deg"] = e.aae_deg.into();
            obj["aae_std_deg"] = e.aae_std_deg.into();
            obj["epe"] = e.epe.into();
            obj["density"] = e.density.into();
        }
        println!("{obj}");
    } else {
        println!(
            "{} flow of frame {reference} ({}), {}x{}: {ms:.3} ms per field (median of {}), \
             density {:.3}",
            args.method.name(),
            names[reference].display(),
            size.0,
            size.1,
            args.repeat,
            flow.density()
        );
        if let Some(e) = &errors {
            println!(
                "against ground truth: AAE {:.3} deg (std {:.3}), EPE {:.4} px, density {:.3}",
                e.aae_deg, e.aae_std_deg, e.epe, e.density
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
