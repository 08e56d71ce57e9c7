//! The stabilizer on the handheld clip under `RCS_DATA` (skipped when absent): lock
//! mode must raise the inter-frame fidelity well above the input's.
//!
//! It doubles as a sweep for development: `STAB_DIRS` (colon-separated frame folders,
//! default the clip) and `STAB_CONFIGS` (configurations separated by `;`, each a
//! comma-separated list of `KEY=VALUE`, where `preset=NAME` starts from that
//! preset, default `smoothing=lock;preset=itf`) print the ITF of
//! every configuration on every folder and the processing time per frame
//! (`STAB_OUT=DIR` also writes each run's frames to `DIR/FOLDER-K`, K the
//! configuration's position in the list):
//!
//! `STAB_CONFIGS='preset=itf;preset=itf,strips=16' cargo test --release -p
//! rcs-vision --test stabilize_clip -- --nocapture`

use rcs_vision::image::Image;
use rcs_vision::io::{list_sequence, load_gray};
use rcs_vision::stabilize::{StabilizeParams, Stabilizer, itf_psnr};
use std::path::PathBuf;

fn load(dir: &PathBuf) -> Vec<Image<u8>> {
    let paths = list_sequence(std::slice::from_ref(dir)).expect("frames");
    paths.iter().map(|p| load_gray(p).expect("frame")).collect()
}

/// ITF in and out (central 70%), the number of re-anchored frames and the median
/// processing time per frame (ms); the frames are written to `out` when given.
fn run(
    frames: &[Image<u8>],
    params: &StabilizeParams,
    out_dir: Option<PathBuf>,
) -> (f64, f64, usize, f64) {
    let (w, h) = frames[0].size();
    let mut stab = Stabilizer::new(params.clone()).expect("params");
    let mut outs: Vec<Image<u8>> = vec![Image::new(w, h); frames.len()];
    let mut out = Image::new(w, h);
    let mut lost = 0;
    let mut keep = |r: rcs_vision::stabilize::StabilizedFrame, out: &Image<u8>| {
        lost += usize::from(r.quality == rcs_vision::stabilize::Quality::Lost);
        outs[r.index as usize] = out.clone();
    };
    let mut times = Vec::with_capacity(frames.len());
    for f in frames {
        let t = std::time::Instant::now();
        let r = stab.process(&f.view(), &mut out.view_mut()).expect("frame");
        times.push(t.elapsed().as_secs_f64() * 1e3);
        if let Some(r) = r {
            keep(r, &out);
        }
    }
    while let Some(r) = stab.finish(&mut out.view_mut()).expect("finish") {
        keep(r, &out);
    }
    if let Some(dir) = out_dir {
        std::fs::create_dir_all(&dir).expect("STAB_OUT");
        for (k, o) in outs.iter().enumerate() {
            let path = dir.join(format!("frame{k:03}.png"));
            rcs_vision::io::save_gray(&path, &o.view()).expect("write");
        }
    }
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let itf_in = itf_psnr(&views, 0.7).expect("itf");
    let views: Vec<_> = outs.iter().map(|f| f.view()).collect();
    let itf_out = itf_psnr(&views, 0.7).expect("itf");
    times.sort_by(f64::total_cmp);
    (itf_in, itf_out, lost, times[times.len() / 2])
}

#[test]
fn lock_mode_stabilizes_the_handheld_clip() {
    let Ok(root) = std::env::var("RCS_DATA") else {
        eprintln!("RCS_DATA not set: skipping the handheld clip test");
        return;
    };
    let clip = PathBuf::from(root).join("video/handheld_shaky/frames_gray");
    if !clip.is_dir() {
        eprintln!("{} not found: skipping", clip.display());
        return;
    }
    let dirs: Vec<PathBuf> = std::env::var("STAB_DIRS")
        .map(|s| s.split(':').map(PathBuf::from).collect())
        .unwrap_or_else(|_| vec![clip.clone()]);
    let configs =
        std::env::var("STAB_CONFIGS").unwrap_or_else(|_| "smoothing=lock;preset=itf".into());
    for dir in &dirs {
        let frames = load(dir);
        for (k, config) in configs.split(';').enumerate() {
            let mut p = StabilizeParams::default();
            for kv in config.split(',').filter(|s| !s.is_empty()) {
                let (k, v) = kv.split_once('=').expect("KEY=VALUE");
                if k == "preset" {
                    p = StabilizeParams::preset(v).expect("preset");
                } else {
                    p.set(k, v).expect("parameter");
                }
            }
            let out_dir = std::env::var("STAB_OUT").ok().map(|o| {
                let name = dir
                    .file_name()
                    .map_or("clip".into(), |n| n.to_string_lossy());
                PathBuf::from(o).join(format!("{name}-{k}"))
            });
            let (itf_in, itf_out, lost, ms) = run(&frames, &p, out_dir);
            println!(
                "{}: [{config}] itf {itf_in:.3} -> {itf_out:.3} dB, {lost} lost, {ms:.3} ms/frame",
                dir.display()
            );
            if *dir == clip && (config == "smoothing=lock" || config == "preset=itf") {
                // The input is about 26.5 dB; a good similarity stabilizer gets above 36.
                assert!(itf_out > itf_in + 9.0, "itf {itf_in} -> {itf_out}");
                assert_eq!(lost, 0);
            }
        }
    }
}
