//! Liu flow on the two Barron tree images (public data under `RCS_DATA`) moved by known
//! translations, zooms, rotations and affine maps (Keys cubic resampling, exact ground
//! truth): a check of the defaults on real texture other than RubberWhale. Skips with a
//! message when the data are absent.
//!
//! `cargo test -p rcs-vision --test liu_trees -- --ignored --nocapture` (RCS_DATA set;
//! LIU_SET=k=v,k=v overrides parameters).

mod liu_common;

use rcs_vision::liu::estimate;
use rcs_vision::synthetic::{Affine2, add_noise};

#[test]
#[ignore]
fn tree_images_under_known_motions() -> anyhow::Result<()> {
    let Some(dir) = liu_common::data_dir() else {
        return Ok(());
    };
    let params = liu_common::params_from_env()?;
    let n = params.frames;
    let c = 75.0;
    let motions = [
        ("translation (0.7, -0.4)", Affine2::translation(0.7, -0.4)),
        ("translation (2.1, 1.3)", Affine2::translation(2.1, 1.3)),
        ("zoom 1.02", Affine2::zoom_about(1.02, c, c)),
        (
            "rotation 1 deg",
            Affine2::rotation_about(1f64.to_radians(), c, c),
        ),
        ("affine", Affine2([1.01, 0.008, -0.3, -0.006, 0.995, 0.5])),
    ];
    let mut total = 0.0;
    let mut count = 0.0;
    for name in [
        "translating_tree/png/new2binarytreet.20.png",
        "diverging_tree/png/new2binarytreed.20.png",
    ] {
        let img = rcs_vision::io::load_gray_f32(dir.join(name))?;
        for (label, map) in &motions {
            let (mut frames, truth) = liu_common::warped_sequence(&img, *map, n);
            for (k, f) in frames.iter_mut().enumerate() {
                add_noise(f, 1.0, 40 + k as u64);
            }
            let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
            let flow = estimate(&params, &views, n / 2)?;
            let aae = liu_common::interior_aae(&flow, &truth, 10);
            println!("{name} {label}: AAE {aae:.3} deg");
            assert!(aae < 3.0, "{name} {label}: AAE {aae} deg");
            total += aae;
            count += 1.0;
        }
    }
    println!("mean AAE {:.3} deg", total / count);
    Ok(())
}
