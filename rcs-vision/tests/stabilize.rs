//! Behaviour tests of the stabilizer on synthetic shaken sequences with known motion.

use rcs_vision::image::Image;
use rcs_vision::stabilize::{
    MotionEstimator, Quality, Similarity, Smoothing, StabilizeParams, Stabilizer, itf_psnr,
};
use rcs_vision::synthetic::{SplitMix64, Texture};

/// Frame whose pixel p shows the texture at `texture_from_frame(p)`.
fn render(tex: &Texture, texture_from_frame: &Similarity, w: usize, h: usize) -> Image<u8> {
    Image::from_fn(w, h, |x, y| {
        let (u, v) = texture_from_frame.apply(x as f64, y as f64);
        tex.sample(u, v).round().clamp(0.0, 255.0) as u8
    })
}

/// A purely shaking camera: each frame is the texture under a random similarity
/// about the centre (up to `shift` px, `angle_deg` degrees, 1% scale).
fn shaken(
    seed: u64,
    n: usize,
    w: usize,
    h: usize,
    shift: f64,
    angle_deg: f64,
) -> (Vec<Image<u8>>, Vec<Similarity>) {
    let tex = Texture::standard(seed);
    let mut rng = SplitMix64::new(seed + 100);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut frames = Vec::new();
    let mut poses = Vec::new();
    for k in 0..n {
        let pose = if k == 0 {
            Similarity::IDENTITY
        } else {
            Similarity::about(
                1.0 + rng.uniform(-0.01, 0.01),
                rng.uniform(-angle_deg, angle_deg).to_radians(),
                rng.uniform(-shift, shift),
                rng.uniform(-shift, shift),
                cx,
                cy,
            )
        };
        frames.push(render(&tex, &pose, w, h));
        poses.push(pose);
    }
    (frames, poses)
}

#[test]
fn estimated_transforms_match_the_truth() {
    let (w, h) = (256, 256);
    let (frames, poses) = shaken(11, 12, w, h, 8.0, 2.0);
    let mut est = MotionEstimator::new(StabilizeParams::default()).unwrap();
    assert!(est.estimate(&frames[0].view()).unwrap().is_none());
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut worst = (0.0f64, 0.0f64);
    for k in 1..frames.len() {
        let m = est.estimate(&frames[k].view()).unwrap().expect("tracked");
        // Frame pixel p shows texture at pose_k(p): prev_from_cur = pose_{k-1}^-1 ∘ pose_k.
        let truth = poses[k - 1].inverse().compose(&poses[k]);
        let (ex, ey) = m.prev_from_cur.apply(cx, cy);
        let (tx, ty) = truth.apply(cx, cy);
        let dt = (ex - tx).hypot(ey - ty);
        let da = (m.prev_from_cur.angle() - truth.angle()).abs().to_degrees();
        worst = (worst.0.max(dt), worst.1.max(da));
        assert!(m.inliers >= 20, "frame {k}: {} inliers", m.inliers);
    }
    assert!(worst.0 < 0.1, "translation error {} px", worst.0);
    assert!(worst.1 < 0.05, "angle error {} deg", worst.1);
}

#[test]
fn locked_output_of_a_shaking_sequence_is_near_constant() {
    let (w, h) = (192, 160);
    let (frames, _) = shaken(5, 10, w, h, 6.0, 1.5);
    let p = StabilizeParams {
        smoothing: Smoothing::Lock,
        ..Default::default()
    };
    let mut stab = Stabilizer::new(p).unwrap();
    let mut outs = Vec::new();
    for f in &frames {
        let mut out = Image::new(w, h);
        let r = stab
            .process(&f.view(), &mut out.view_mut())
            .unwrap()
            .unwrap();
        assert_ne!(r.quality, Quality::Lost);
        outs.push(out);
    }
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let itf_in = itf_psnr(&views, 0.7).unwrap();
    let views: Vec<_> = outs.iter().map(|f| f.view()).collect();
    let itf_out = itf_psnr(&views, 0.7).unwrap();
    assert!(itf_out > 35.0, "itf out {itf_out} dB (in {itf_in})");
    assert!(itf_out > itf_in + 15.0, "itf out {itf_out} dB, in {itf_in}");
}

#[test]
fn low_pass_and_window_reduce_shake_and_window_lags() {
    let (w, h) = (160, 128);
    let (frames, _) = shaken(8, 14, w, h, 5.0, 1.0);
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let itf_in = itf_psnr(&views, 0.7).unwrap();
    for mode in [Smoothing::LowPass, Smoothing::Window] {
        let p = StabilizeParams {
            smoothing: mode,
            window_lag_frames: 3,
            ..Default::default()
        };
        let mut stab = Stabilizer::new(p).unwrap();
        let mut outs = Vec::new();
        let mut out = Image::new(w, h);
        for (k, f) in frames.iter().enumerate() {
            if let Some(r) = stab.process(&f.view(), &mut out.view_mut()).unwrap() {
                assert_eq!(r.index as usize, k - stab.lag_frames());
                outs.push(out.clone());
            }
        }
        while let Some(r) = stab.finish(&mut out.view_mut()).unwrap() {
            assert_eq!(r.index as usize, outs.len());
            outs.push(out.clone());
        }
        assert_eq!(outs.len(), frames.len());
        let views: Vec<_> = outs.iter().map(|f| f.view()).collect();
        let itf_out = itf_psnr(&views, 0.7).unwrap();
        assert!(
            itf_out > itf_in + 3.0,
            "{mode:?}: itf out {itf_out}, in {itf_in}"
        );
    }
}

#[test]
fn a_pan_passes_through_the_low_pass() {
    // Steady pan of 2 px per frame: after the filter settles, the correction is small.
    let (w, h) = (160, 128);
    let tex = Texture::standard(21);
    let mut stab = Stabilizer::new(StabilizeParams::default()).unwrap();
    let mut out = Image::new(w, h);
    let mut last = None;
    for k in 0..50 {
        let f = render(&tex, &Similarity::new(1.0, 0.0, 2.0 * k as f64, 0.0), w, h);
        last = stab.process(&f.view(), &mut out.view_mut()).unwrap();
    }
    let r = last.unwrap();
    let (dx, dy) = r.out_from_in.translation_at(80.0, 64.0);
    assert!(
        dx.hypot(dy) < 1.0,
        "correction after a steady pan: {dx}, {dy}"
    );
    assert!((r.prev_from_cur.tx - 2.0).abs() < 0.1);
}

#[test]
fn tracking_loss_re_anchors() {
    let (w, h) = (128, 128);
    let a = render(&Texture::standard(1), &Similarity::IDENTITY, w, h);
    let b = render(&Texture::standard(2), &Similarity::IDENTITY, w, h);
    let p = StabilizeParams {
        smoothing: Smoothing::Lock,
        ..Default::default()
    };
    let mut stab = Stabilizer::new(p).unwrap();
    let mut out = Image::new(w, h);
    stab.process(&a.view(), &mut out.view_mut()).unwrap();
    let r = stab
        .process(&b.view(), &mut out.view_mut())
        .unwrap()
        .unwrap();
    assert_eq!(r.quality, Quality::Lost);
    assert_eq!(r.out_from_in, Similarity::IDENTITY);
    assert_eq!(out, b);
}

#[test]
fn bad_input_is_a_clear_error() {
    let mut stab = Stabilizer::new(StabilizeParams::default()).unwrap();
    let a = Image::<u8>::new(96, 96);
    let b = Image::<u8>::new(96, 80);
    let mut out = Image::new(96, 96);
    stab.process(&a.view(), &mut out.view_mut()).unwrap();
    let e = stab
        .process(&b.view(), &mut Image::new(96, 80).view_mut())
        .unwrap_err();
    assert!(e.to_string().contains("frame 1"), "{e}");
    let e = stab
        .process(&a.view(), &mut Image::new(10, 10).view_mut())
        .unwrap_err();
    assert!(e.to_string().contains("output"), "{e}");
    let mut tiny = Stabilizer::new(StabilizeParams::default()).unwrap();
    let t = Image::<u8>::new(12, 12);
    let e = tiny
        .process(&t.view(), &mut Image::new(12, 12).view_mut())
        .unwrap_err();
    assert!(e.to_string().contains("too small"), "{e}");
}

#[test]
fn direct_refinement_keeps_the_transforms_exact() {
    let (w, h) = (256, 256);
    let (frames, poses) = shaken(12, 8, w, h, 8.0, 2.0);
    let p = StabilizeParams {
        direct_iterations: 3,
        ..Default::default()
    };
    let mut est = MotionEstimator::new(p).unwrap();
    assert!(est.estimate(&frames[0].view()).unwrap().is_none());
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    for k in 1..frames.len() {
        let m = est.estimate(&frames[k].view()).unwrap().expect("tracked");
        let truth = poses[k - 1].inverse().compose(&poses[k]);
        let (ex, ey) = m.prev_from_cur.apply(cx, cy);
        let (tx, ty) = truth.apply(cx, cy);
        assert!((ex - tx).hypot(ey - ty) < 0.1, "frame {k}");
        let da = (m.prev_from_cur.angle() - truth.angle()).abs().to_degrees();
        assert!(da < 0.05, "frame {k}: angle error {da} deg");
    }
}

#[test]
fn border_hold_fills_uncovered_pixels_from_the_previous_output() {
    let (w, h) = (160, 128);
    let (frames, _) = shaken(6, 8, w, h, 6.0, 1.0);
    let run = |hold: bool| {
        let p = StabilizeParams {
            smoothing: Smoothing::Lock,
            border_hold: hold,
            ..Default::default()
        };
        let mut stab = Stabilizer::new(p).unwrap();
        let mut outs = Vec::new();
        for f in &frames {
            let mut out = Image::new(w, h);
            stab.process(&f.view(), &mut out.view_mut()).unwrap();
            outs.push(out);
        }
        outs
    };
    let (black, held) = (run(false), run(true));
    for (k, (b, o)) in black.iter().zip(&held).enumerate().skip(1) {
        // Where the black-bordered output is covered, both agree; elsewhere the held
        // output shows what the previous held output showed there.
        let mut uncovered = 0;
        for y in 0..h {
            for x in 0..w {
                if b.get(x, y) == 0 && o.get(x, y) != 0 {
                    uncovered += 1;
                    assert_eq!(o.get(x, y), held[k - 1].get(x, y), "frame {k} at {x},{y}");
                }
            }
        }
        assert!(uncovered > 0 || k > 1, "frame {k}: nothing uncovered");
    }
    let itf = |o: &[Image<u8>]| itf_psnr(&o.iter().map(|f| f.view()).collect::<Vec<_>>(), 1.0);
    assert!(itf(&held).unwrap() > itf(&black).unwrap() + 1.0);
}

#[test]
fn the_accumulated_path_does_not_drift() {
    // Lock mode composes every inter-frame estimate into the path: a small bias per
    // frame (in scale above all, which grows the black borders) would add up.
    let (w, h) = (256, 160);
    let tex = Texture::standard(31);
    let mut rng = SplitMix64::new(38);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let mut est = MotionEstimator::new(StabilizeParams::itf()).unwrap();
    let (mut path, mut pose) = (Similarity::IDENTITY, Similarity::IDENTITY);
    for k in 0..24 {
        if k > 0 {
            let d = Similarity::about(
                1.0,
                rng.uniform(-0.3, 0.3).to_radians(),
                rng.uniform(-4.0, 4.0),
                rng.uniform(-4.0, 4.0),
                cx,
                cy,
            );
            pose = pose.compose(&d);
        }
        let frame = render(&tex, &pose, w, h);
        if let Some(m) = est.estimate(&frame.view()).unwrap() {
            path = path.compose(&m.prev_from_cur);
        } else {
            assert_eq!(k, 0, "frame {k} lost");
        }
    }
    let (ex, ey) = path.translation_at(cx, cy);
    let (tx, ty) = pose.translation_at(cx, cy);
    assert!((path.scale() - 1.0).abs() < 1e-3, "scale {}", path.scale());
    let da = (path.angle() - pose.angle()).to_degrees();
    assert!(da.abs() < 0.1, "angle drift {da} deg");
    assert!(
        (ex - tx).hypot(ey - ty) < 0.3,
        "centre drift {ex} {ey} vs {tx} {ty}"
    );
}
