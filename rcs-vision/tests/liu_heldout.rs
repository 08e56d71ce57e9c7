//! One table of Liu's accuracy for a parameter setting: RubberWhale (public data under
//! `RCS_DATA`), the Barron tree images under known motions, the synthetic affine case of
//! `liu_flow` and held-out synthetic sequences (other seeds, sizes and motions, noise 1),
//! so a speed change can be checked against every figure at once.
//!
//! `LIU_SET=k=v,k=v cargo test --release -p rcs-vision --test liu_heldout -- --ignored
//! --nocapture` (the data-dependent rows are left out with a message when the data are
//! absent); `LIU_PRESET=fast` starts from a named preset.

mod liu_common;

use rcs_vision::Flow;
use rcs_vision::eval::evaluate;
use rcs_vision::image::Image;
use rcs_vision::liu::{LiuParams, MotionModel, estimate};
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture, add_noise};

fn synthetic_aae(params: &LiuParams, map: Affine2, size: usize, seed: u64) -> f64 {
    let seq = SyntheticSequence::new(Texture::standard(seed), map, size, size);
    let n = params.frames as i64;
    let frames: Vec<Image<f32>> = (0..n)
        .map(|k| {
            let mut f = seq.frame(k - n / 2);
            add_noise(&mut f, 1.0, 100 + k as u64 + 7 * seed);
            f
        })
        .collect();
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let est: Flow = match estimate(params, &views, (n / 2) as usize) {
        Ok(f) => f,
        Err(_) => return f64::NAN,
    };
    liu_common::interior_aae(&est, &seq.flow(), 6)
}

#[test]
#[ignore]
fn accuracy_table() -> anyhow::Result<()> {
    let params = liu_common::params_from_env()?;
    if let Some((frames, gt)) = liu_common::rubberwhale() {
        let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
        let e = evaluate(&estimate(&params, &views, 2)?, &gt)?;
        println!("RubberWhale AAE {:.3} deg, EPE {:.3}", e.aae_deg, e.epe);
    }
    if let Some(dir) = liu_common::data_dir() {
        let n = params.frames;
        let c = 75.0;
        let motions = [
            Affine2::translation(0.7, -0.4),
            Affine2::translation(2.1, 1.3),
            Affine2::zoom_about(1.02, c, c),
            Affine2::rotation_about(1f64.to_radians(), c, c),
            Affine2([1.01, 0.008, -0.3, -0.006, 0.995, 0.5]),
        ];
        let (mut total, mut count) = (0.0, 0.0);
        for name in [
            "translating_tree/png/new2binarytreet.20.png",
            "diverging_tree/png/new2binarytreed.20.png",
        ] {
            let img = rcs_vision::io::load_gray_f32(dir.join(name))?;
            for map in &motions {
                let (mut frames, truth) = liu_common::warped_sequence(&img, *map, n);
                for (k, f) in frames.iter_mut().enumerate() {
                    add_noise(f, 1.0, 40 + k as u64);
                }
                let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
                let flow = estimate(&params, &views, n / 2)?;
                total += liu_common::interior_aae(&flow, &truth, 10);
                count += 1.0;
            }
        }
        println!("trees mean AAE {:.3} deg", total / count);
    }
    // The case of liu_flow's affine_motion_with_noise_below_one_degree.
    let map = Affine2([1.01, 0.008, -0.05, -0.006, 0.995, 0.1]);
    for model in [MotionModel::TranslationExpansion, MotionModel::Affine] {
        let p = LiuParams {
            model,
            ..params.clone()
        };
        let seq = SyntheticSequence::new(Texture::standard(9), map, 64, 64);
        let n = p.frames as i64;
        let frames: Vec<Image<f32>> = (0..n)
            .map(|k| {
                let mut f = seq.frame(k - n / 2);
                add_noise(&mut f, 1.0, 100 + k as u64);
                f
            })
            .collect();
        let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
        let est = estimate(&p, &views, (n / 2) as usize)?;
        println!(
            "synthetic affine {model:?}: AAE {:.3} deg",
            liu_common::interior_aae(&est, &seq.flow(), 6)
        );
    }
    // Held out: seeds, sizes and motions no default was chosen on.
    let cases = [
        (Affine2::translation(0.45, 0.3), 64, 21),
        (Affine2([0.99, -0.01, 0.4, 0.012, 1.005, -0.2]), 64, 22),
        (
            Affine2::similarity_about(1.015, 0.01, 0.3, -0.5, 48.0, 48.0),
            96,
            23,
        ),
        (Affine2::translation(-1.8, 1.1), 96, 24),
        (Affine2::rotation_about(0.02, 40.0, 40.0), 80, 25),
        (Affine2::zoom_about(0.985, 50.0, 30.0), 100, 26),
    ];
    let mut sum = 0.0;
    for (k, (map, size, seed)) in cases.iter().enumerate() {
        let aae = synthetic_aae(&params, *map, *size, *seed);
        println!("held-out synthetic {k} ({size}x{size}, seed {seed}): AAE {aae:.3} deg");
        sum += aae;
    }
    println!(
        "held-out synthetic mean AAE {:.3} deg",
        sum / cases.len() as f64
    );
    Ok(())
}
