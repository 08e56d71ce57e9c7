//! Vision alone on simulated frames: the divergence of an approached wall is positive and
//! grows as the wall nears; a receding wall's is negative.

use rcs_apps::indoor::{CamusDivergence, DivergenceSource, VisionParams};
use rcs_apps::sim::{Camera, CameraParams, Pose2, World, WorldParams};
use rcs_vision::image::Image;

/// Drives the camera straight along +y from `y0` at `speed` m/s for `seconds`, at 10 Hz,
/// towards the gauntlet's far wall (y = 7; nothing in between on x = -0.9 after y = 4.5);
/// returns the mean divergence of the middle third of the columns, per fresh field.
fn central_divergence(y0: f64, speed: f64, seconds: f64) -> Vec<f32> {
    let world = World::gauntlet(&WorldParams::default());
    let mut cam = Camera::new(CameraParams::default()).unwrap();
    let hz = 10.0;
    let mut src = CamusDivergence::new(VisionParams {
        frame_hz: hz,
        every_frames: 1,
        ..VisionParams::default()
    })
    .unwrap();
    let mut frame = Image::<u8>::new(64, 64);
    let mut out = Vec::new();
    let mut pose = Pose2::new(-0.9, y0, std::f64::consts::FRAC_PI_2);
    for k in 0..(seconds * hz) as usize {
        cam.render_into(&world, pose, 0.0, &mut frame).unwrap();
        if src.push_frame(&frame, k as f64 / hz).unwrap() {
            let d = src.divergence();
            let mid: f32 = (22..42).map(|x| d.get(x, 0)).sum::<f32>() / 20.0;
            out.push(mid);
        }
        pose = pose.integrate(speed, 0.0, 1.0 / hz);
    }
    out
}

#[test]
fn an_approached_wall_diverges_and_a_receding_one_converges() {
    // From 2.3 m to 0.9 m of the wall (camera 0.1 m ahead of the centre).
    let approach = central_divergence(4.6, 0.2, 7.0);
    assert!(approach.len() > 40);
    let early: f32 = approach[..10].iter().sum::<f32>() / 10.0;
    let late: f32 = approach[approach.len() - 10..].iter().sum::<f32>() / 10.0;
    // Truth: 2 v / Z is 0.17/s at 2.3 m and 0.44/s at 0.9 m.
    assert!(early > 0.0 && late > early, "early {early}, late {late}");
    let recede = central_divergence(5.8, -0.2, 7.0);
    let mean: f32 = recede.iter().sum::<f32>() / recede.len() as f32;
    assert!(mean < 0.0, "receding mean {mean}");
}

/// The split fit reads a uniform expansion like the full fit, and ignores an occlusion
/// edge (a step in u) that the full fit reads as a divergence spike.
#[test]
fn the_split_fit_ignores_occlusion_edges() {
    use rcs_apps::indoor::band_divergence_fit_into;
    use rcs_vision::Flow;
    let (mut div, mut valid) = (Image::new(0, 0), Image::new(0, 0));
    // Uniform expansion about column 20: u = 0.02 (x - 20), so 2 du/dx = 0.04.
    let expansion = Flow::from_fn(40, 12, |x, _| (0.02 * (x as f32 - 20.0), 0.0));
    for split in [false, true] {
        band_divergence_fit_into(&expansion, 2, 5, true, split, &mut div, &mut valid);
        for x in 0..40 {
            assert_eq!(valid.get(x, 0), 1);
            assert!((div.get(x, 0) - 0.04).abs() < 1e-5, "split {split} x {x}");
        }
    }
    // A near obstacle (u = -0.6) left of column 20 against a far background (u = -0.1).
    let edge = Flow::from_fn(40, 12, |x, _| (if x < 20 { -0.6 } else { -0.1 }, 0.0));
    band_divergence_fit_into(&edge, 2, 5, true, false, &mut div, &mut valid);
    let full = (15..25).map(|x| div.get(x, 0)).fold(0.0f32, f32::max);
    assert!(full > 0.1, "the full fit sees a spike: {full}");
    band_divergence_fit_into(&edge, 2, 5, true, true, &mut div, &mut valid);
    for x in 0..40 {
        assert!(div.get(x, 0).abs() < 1e-5, "x {x}: {}", div.get(x, 0));
    }
}
