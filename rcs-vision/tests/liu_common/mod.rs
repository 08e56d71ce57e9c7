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
