//! Diagnostics of the fill-in's inputs (ignored; prints): the guide's intensity range and
//! the confidence distribution of the last pass, on RubberWhale and the bench's frames.
//!
//! `RCS_DATA=... cargo test --release -p rcs-vision --test liu_fill_stats -- --ignored --nocapture`

mod liu_common;

use rcs_vision::Flow;
use rcs_vision::image::Image;
use rcs_vision::liu::Liu;
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture};

fn report(label: &str, frames: &[Image<f32>]) -> anyhow::Result<()> {
    let params = liu_common::params_from_env()?;
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let (w, h) = frames[0].size();
    let mut liu = Liu::new(params)?;
    let mut flow = Flow::new(w, h);
    liu.compute_into(&views, 2, &mut flow)?;
    let g = frames[2].as_slice();
    let (lo, hi) = g
        .iter()
        .fold((f32::MAX, f32::MIN), |(a, b), &v| (a.min(v), b.max(v)));
    let c = liu.confidence().as_slice();
    let edges = [0.5f32, 0.9, 0.95, 0.99, 0.999];
    let shares: Vec<String> = edges
        .iter()
        .map(|&e| {
            let k = c.iter().filter(|&&x| x < e).count();
            format!("<{e}: {:.1}%", 100.0 * k as f64 / c.len() as f64)
        })
        .collect();
    println!(
        "{label} {w}x{h}: intensity {lo:.1}..{hi:.1}; confidence {}",
        shares.join(", ")
    );
    Ok(())
}

fn bench_frames(w: usize, h: usize) -> Vec<Image<f32>> {
    let seq = SyntheticSequence::new(
        Texture::standard(4),
        Affine2::similarity_about(1.01, 0.01, 0.7, -0.4, w as f64 / 2.0, h as f64 / 2.0),
        w,
        h,
    );
    (0..5).map(|k| seq.frame(k - 2)).collect()
}

#[test]
#[ignore]
fn fill_inputs() -> anyhow::Result<()> {
    if let Some((frames, _)) = liu_common::rubberwhale() {
        report("RubberWhale", &frames)?;
    }
    report("bench", &bench_frames(316, 252))?;
    report("bench", &bench_frames(64, 64))?;
    Ok(())
}
