//! Helpers shared by the Liu, Horn-Schunck and Lucas-Kanade behaviour tests.
#![allow(dead_code)]

use rcs_vision::Flow;
use rcs_vision::image::Image;
use std::path::PathBuf;

/// The public data folder, or `None` (with a printed message) when absent.
pub fn data_dir() -> Option<PathBuf> {
    let dir =
        PathBuf::from(std::env::var("RCS_DATA").unwrap_or_else(|_| "../../shared/data".into()));
    if dir.join("middlebury/RubberWhale/flow10.flo").exists() {
        Some(dir)
    } else {
        println!(
            "skipping: RubberWhale not found under RCS_DATA={}",
            dir.display()
        );
        None
    }
}

/// RubberWhale frames 08-12 (grey, as `rcs flow` loads them) and the ground truth of
/// frame 10.
pub fn rubberwhale() -> Option<(Vec<Image<f32>>, Flow)> {
    let dir = data_dir()?.join("middlebury/RubberWhale");
    let frames = (8..=12)
        .map(|k| rcs_vision::io::load_gray_f32(dir.join(format!("frame{k:02}.png"))))
        .collect::<Result<Vec<_>, _>>()
        .ok()?;
    let gt = rcs_vision::flo::read_flo(dir.join("flow10.flo")).ok()?;
    Some((frames, gt))
}

/// Keys cubic interpolation (a = -0.5) of `img` at (x, y), replicated borders.
fn sample_cubic(img: &Image<f32>, x: f64, y: f64) -> f32 {
    let (w, h) = img.size();
    let k = |t: f64| {
        let t = t.abs();
        if t < 1.0 {
            (1.5 * t - 2.5) * t * t + 1.0
        } else if t < 2.0 {
            ((-0.5 * t + 2.5) * t - 4.0) * t + 2.0
        } else {
            0.0
        }
    };
    let (x0, y0) = (x.floor(), y.floor());
    let mut acc = 0.0;
    for j in -1..=2 {
        let yy = (y0 as isize + j).clamp(0, h as isize - 1) as usize;
        let wy = k(y - (y0 + j as f64));
        for i in -1..=2 {
            let xx = (x0 as isize + i).clamp(0, w as isize - 1) as usize;
            acc += wy * k(x - (x0 + i as f64)) * f64::from(img.get(xx, yy));
        }
    }
    acc as f32
}

/// `n` frames (odd) of `img` moved by `next_from_prev` per frame, the middle one being
/// `img` itself, and the exact flow of the middle frame.
pub fn warped_sequence(
    img: &Image<f32>,
    next_from_prev: rcs_vision::synthetic::Affine2,
    n: usize,
) -> (Vec<Image<f32>>, Flow) {
    let (w, h) = img.size();
    let c = (n / 2) as i64;
    let frames = (0..n as i64)
        .map(|k| {
            // frame_k(p) = img(M^-(k - c) p).
            let back = next_from_prev.power(-(k - c)).unwrap_or(next_from_prev);
            Image::from_fn(w, h, |x, y| {
                let (sx, sy) = back.apply(x as f64, y as f64);
                sample_cubic(img, sx, sy)
            })
        })
        .collect();
    let flow = Flow::from_fn(w, h, |x, y| {
        let (nx, ny) = next_from_prev.apply(x as f64, y as f64);
        ((nx - x as f64) as f32, (ny - y as f64) as f32)
    });
    (frames, flow)
}

/// AAE in degrees over the pixels at least `margin` from the border.
pub fn interior_aae(est: &Flow, truth: &Flow, margin: usize) -> f64 {
    let (w, h) = truth.size();
    let mut t = truth.clone();
    for y in 0..h {
        for x in 0..w {
            if x < margin || y < margin || x + margin >= w || y + margin >= h {
                t.set_invalid(x, y);
            }
        }
    }
    rcs_vision::eval::evaluate(est, &t).map_or(f64::NAN, |e| e.aae_deg)
}

/// Parameters from the defaults and `LIU_SET=k=v,k=v`.
pub fn params_from_env() -> anyhow::Result<rcs_vision::liu::LiuParams> {
    // LIU_PRESET=name starts from a named preset (LIU_SET applies on top).
    let mut params = match std::env::var("LIU_PRESET") {
        Ok(name) => rcs_vision::liu::LiuParams::preset(&name)?,
        Err(_) => rcs_vision::liu::LiuParams::default(),
    };
    if let Ok(extra) = std::env::var("LIU_SET") {
        for kv in extra.split(',').filter(|s| !s.is_empty()) {
            let (k, v) = kv
                .split_once('=')
                .ok_or_else(|| anyhow::anyhow!("bad LIU_SET entry {kv}"))?;
            params.set(k, v)?;
        }
    }
    Ok(params)
}
