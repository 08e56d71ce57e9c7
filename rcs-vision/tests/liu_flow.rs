//! Behaviour of the Hermite filters, Liu's flow, Horn-Schunck and Lucas-Kanade on
//! synthetic sequences with exact ground truth.

use proptest::prelude::*;
use rcs_vision::Flow;
use rcs_vision::eval::evaluate;
use rcs_vision::hermite::{DERIVATIVES, FILTER_COUNT, HermiteBank};
use rcs_vision::horn_schunck::{self, HornSchunckParams};
use rcs_vision::image::Image;
use rcs_vision::liu::{self, Liu, LiuParams, MotionModel};
use rcs_vision::lucas_kanade::{self, LucasKanadeParams};
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture, add_noise};

fn out_images() -> Vec<Image<f32>> {
    (0..FILTER_COUNT).map(|_| Image::new(0, 0)).collect()
}

/// Applies all 20 filters to frames made by `f(x, y, t)` (t centred on 0).
fn filtered(
    f: impl Fn(f64, f64, f64) -> f64,
    support: usize,
    sigma: f32,
    frames: usize,
) -> Vec<Image<f32>> {
    let r = (frames / 2) as f64;
    let imgs: Vec<Image<f32>> = (0..frames)
        .map(|k| {
            Image::from_fn(24, 24, |x, y| {
                f(x as f64 - 12.0, y as f64 - 12.0, k as f64 - r) as f32
            })
        })
        .collect();
    let views: Vec<_> = imgs.iter().map(|i| i.view()).collect();
    let mut bank = HermiteBank::new(support, sigma, frames, 1.0).unwrap();
    let mut out = out_images();
    bank.apply_into(&views, u32::MAX, &mut out).unwrap();
    out
}

#[test]
fn every_filter_differentiates_cubic_polynomials() {
    // p = sum of monomials of total degree <= 3 with distinct coefficients; the filter of
    // order (a, b, c) must return d^a/dx^a d^b/dy^b d^c/dt^c of the smoothed p at 0, which
    // for degree <= 3 equals p's derivative plus the smoothing terms sigma^2/2 laplacian;
    // derivatives of total order >= 2 see no smoothing term, order 0/1 do.
    let c = |i: usize| 0.1 + 0.07 * i as f64;
    let monomials: Vec<[i32; 3]> = DERIVATIVES
        .iter()
        .map(|d| [d[0] as i32, d[1] as i32, d[2] as i32])
        .collect();
    let p = |x: f64, y: f64, t: f64| {
        monomials
            .iter()
            .enumerate()
            .map(|(i, m)| c(i) * x.powi(m[0]) * y.powi(m[1]) * t.powi(m[2]))
            .sum::<f64>()
    };
    let out = filtered(p, 7, 1.2, 5);
    for (k, d) in DERIVATIVES.iter().enumerate() {
        let total: u8 = d.iter().sum();
        if total < 2 {
            continue;
        }
        // Exact derivative at the origin: only the monomial equal to d survives, times d!.
        let fact = |n: u8| (1..=n as u32).product::<u32>() as f64;
        let expected = c(k) * fact(d[0]) * fact(d[1]) * fact(d[2]);
        let got = f64::from(out[k].get(12, 12));
        assert!(
            (got - expected).abs() < 1e-3 * (1.0 + expected.abs()),
            "{d:?}: {got} vs {expected}"
        );
    }
}

#[test]
fn first_order_filters_are_exact_on_quadratics_minus_smoothing() {
    // p = 3x + 2y - t + x^2: d/dx of the smoothed p at 0 is 3 (x^2 contributes 2x = 0).
    let out = filtered(|x, y, t| 3.0 * x + 2.0 * y - t + x * x, 5, 1.0, 5);
    assert!((out[1].get(12, 12) - 3.0).abs() < 1e-4);
    assert!((out[2].get(12, 12) - 2.0).abs() < 1e-4);
    assert!((out[3].get(12, 12) + 1.0).abs() < 1e-4);
    assert!((out[4].get(12, 12) - 2.0).abs() < 1e-4);
}

#[test]
fn filters_match_analytic_gaussian_derivatives() {
    // A wide Gaussian blob: derivatives of G_s0 * G_sigma = G_sqrt(s0^2 + sigma^2).
    let s0 = 4.0f64;
    let sigma = 1.0f64;
    let g = |x: f64, y: f64, _t: f64| 1000.0 * (-(x * x + y * y) / (2.0 * s0 * s0)).exp();
    let out = filtered(|x, y, t| g(x - 1.0, y + 0.5, t), 9, sigma as f32, 5);
    let s2 = s0 * s0 + sigma * sigma;
    let amp = 1000.0 * s0 * s0 / s2;
    // At (0, 0), relative to the blob centre (1, -0.5): x = -1, y = 0.5.
    let (x, y) = (-1.0f64, 0.5f64);
    let e = amp * (-(x * x + y * y) / (2.0 * s2)).exp();
    let dx = -x / s2 * e;
    let dxx = (x * x / s2 - 1.0) / s2 * e;
    let dxy = x * y / (s2 * s2) * e;
    let dxxx = (3.0 * x / (s2 * s2) - x * x * x / (s2 * s2 * s2)) * e;
    for (k, expected) in [(1usize, dx), (4, dxx), (5, dxy), (10, dxxx)] {
        let got = f64::from(out[k].get(12, 12));
        assert!(
            (got - expected).abs() < 0.02 * expected.abs().max(1.0),
            "filter {k}: {got} vs {expected}"
        );
    }
}

fn sequence(map: Affine2, size: usize, seed: u64) -> SyntheticSequence {
    SyntheticSequence::new(Texture::standard(seed), map, size, size)
}

fn run_liu(seq: &SyntheticSequence, params: &LiuParams, noise: f64) -> (Flow, Flow) {
    let n = params.frames as i64;
    let frames: Vec<Image<f32>> = (0..n)
        .map(|k| {
            let mut f = seq.frame(k - n / 2);
            if noise > 0.0 {
                add_noise(&mut f, noise, 100 + k as u64);
            }
            f
        })
        .collect();
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    (
        liu::estimate(params, &views, (n / 2) as usize).unwrap(),
        seq.flow(),
    )
}

/// AAE over the interior (borders excluded: the texture enters the image there).
fn interior_aae(est: &Flow, truth: &Flow, margin: usize) -> f64 {
    let (w, h) = truth.size();
    let mut t = truth.clone();
    for y in 0..h {
        for x in 0..w {
            if x < margin || y < margin || x + margin >= w || y + margin >= h {
                t.set_invalid(x, y);
            }
        }
    }
    evaluate(est, &t).unwrap().aae_deg
}

#[test]
fn recovers_translations_expansions_and_rotations() {
    let c = 24.0;
    // One scale with iterative refinement (warps), filters (third order) and window of
    // the paper's 5x5x5 scale (sigma 1), where the model's window moments matter most.
    let single = LiuParams {
        levels: 1,
        warps: 3,
        support: 5,
        order: 3,
        sigma: 1.0,
        window_radius: 2,
        window_sigma: 1.5,
        ..LiuParams::default()
    };
    let cases = [
        ("translation", Affine2::translation(0.6, -0.35), 0.5),
        ("expansion", Affine2::zoom_about(1.02, c, c), 0.8),
        ("rotation", Affine2::rotation_about(0.015, c, c), 1.0),
    ];
    for (name, map, bound) in cases {
        let seq = sequence(map, 48, 5);
        let (est, truth) = run_liu(&seq, &single, 0.0);
        let aae = interior_aae(&est, &truth, 6);
        println!("{name}: AAE {aae:.3} deg");
        assert!(aae < bound, "{name}: AAE {aae} deg");
    }
    // The expansion term itself on a pure zoom (translation plus expansion model).
    let seq = sequence(Affine2::zoom_about(1.02, c, c), 48, 6);
    let n = 5;
    let frames: Vec<Image<f32>> = (0..n).map(|k| seq.frame(k - 2)).collect();
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    // One pass, so the expansion term is the whole expansion.
    let mut l = Liu::new(LiuParams {
        levels: 1,
        warps: 1,
        support: 5,
        order: 3,
        sigma: 1.0,
        window_radius: 2,
        window_sigma: 1.5,
        ..LiuParams::default()
    })
    .unwrap();
    let mut flow = Flow::new(48, 48);
    l.compute_into(&views, 2, &mut flow).unwrap();
    let s = l.expansion().get(24, 24);
    assert!((s - 0.02).abs() < 0.004, "expansion {s}");
}

#[test]
fn affine_motion_with_noise_below_one_degree() {
    let map = Affine2([1.01, 0.008, -0.05, -0.006, 0.995, 0.1]);
    let seq = sequence(map, 64, 9);
    for model in [MotionModel::TranslationExpansion, MotionModel::Affine] {
        let params = LiuParams {
            model,
            ..LiuParams::default()
        };
        let (est, truth) = run_liu(&seq, &params, 1.0);
        let aae = interior_aae(&est, &truth, 6);
        println!("{model:?}: AAE {aae:.3} deg");
        assert!(aae < 1.0, "{model:?}: AAE {aae} deg");
        assert_eq!(est.density(), 1.0);
    }
}

#[test]
fn larger_motions_need_the_pyramid() {
    let seq = sequence(Affine2::translation(2.5, 1.5), 64, 12);
    let (est, truth) = run_liu(&seq, &LiuParams::default(), 0.0);
    let aae = interior_aae(&est, &truth, 8);
    assert!(aae < 1.0, "AAE {aae} deg");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]
    #[test]
    fn density_is_monotone_in_the_threshold(t1 in 0.0f32..1.0, t2 in 0.0f32..1.0, seed in 0u64..50) {
        // A texture with flat patches, so the confidence varies.
        let seq = SyntheticSequence::new(Texture::new(seed, 3, 0.01, 0.08), Affine2::translation(0.3, 0.2), 32, 32);
        let frames: Vec<Image<f32>> = (0..5).map(|k| seq.frame(k - 2)).collect();
        let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
        let (lo, hi) = if t1 <= t2 { (t1, t2) } else { (t2, t1) };
        let base = LiuParams { levels: 1, warps: 1, confidence_scale: 200.0, ..LiuParams::default() };
        let d = |t: f32| liu::estimate(&LiuParams { min_confidence: t, ..base.clone() }, &views, 2).unwrap().density();
        prop_assert!(d(lo) >= d(hi));
        prop_assert_eq!(d(0.0), 1.0);
    }
}

#[test]
fn horn_schunck_and_lucas_kanade_recover_translations() {
    let seq = sequence(Affine2::translation(0.5, -0.3), 48, 21);
    let frames: Vec<Image<f32>> = (0..5).map(|k| seq.frame(k - 2)).collect();
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let truth = seq.flow();
    let hs = horn_schunck::estimate(&HornSchunckParams::default(), &views).unwrap();
    let aae = interior_aae(&hs, &truth, 8);
    println!("HS AAE {aae:.3}");
    assert!(aae < 2.0, "HS AAE {aae}");
    let lk = lucas_kanade::estimate(&LucasKanadeParams::default(), &views).unwrap();
    let aae = interior_aae(&lk, &truth, 8);
    println!("LK AAE {aae:.3}, density {:.3}", lk.density());
    assert!(aae < 1.0, "LK AAE {aae}");
    // A flat image has no gradient: Lucas-Kanade gives no estimate there.
    let flat = vec![Image::filled(16, 16, 100.0f32); 5];
    let fv: Vec<_> = flat.iter().map(|f| f.view()).collect();
    assert_eq!(
        lucas_kanade::estimate(&LucasKanadeParams::default(), &fv)
            .unwrap()
            .density(),
        0.0
    );
}

#[test]
fn bad_input_is_an_error() {
    let a = Image::<f32>::new(16, 16);
    let b = Image::<f32>::new(15, 16);
    let p = LiuParams::default();
    assert!(liu::estimate(&p, &[a.view(); 4], 2).is_err());
    assert!(liu::estimate(&p, &[a.view(), a.view(), b.view(), a.view(), a.view()], 2).is_err());
    assert!(liu::estimate(&p, &[a.view(); 5], 7).is_err());
    let e = Image::<f32>::new(0, 0);
    assert!(liu::estimate(&p, &[e.view(); 5], 2).is_err());
    assert!(
        liu::estimate(
            &LiuParams {
                order: 4,
                ..p.clone()
            },
            &[a.view(); 5],
            2
        )
        .is_err()
    );
    assert!(horn_schunck::estimate(&HornSchunckParams::default(), &[a.view()]).is_err());
    assert!(lucas_kanade::estimate(&LucasKanadeParams::default(), &[a.view(), b.view()]).is_err());
    let mut hp = HornSchunckParams::default();
    assert!(hp.set("alpha", "-1").is_ok() && hp.validate().is_err());
    assert!(hp.set("bogus", "1").is_err());
}

#[test]
fn a_warmed_up_estimator_reuses_its_buffers() {
    let seq = sequence(Affine2::translation(0.4, 0.1), 32, 2);
    let frames: Vec<Image<f32>> = (0..7).map(|k| seq.frame(k - 3)).collect();
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    let mut l = Liu::new(LiuParams::default()).unwrap();
    let mut flow = Flow::new(32, 32);
    l.compute_into(&views[..5], 2, &mut flow).unwrap();
    let first = flow.clone();
    l.compute_into(&views[..5], 2, &mut flow).unwrap();
    assert_eq!(first, flow, "same input, same output");
    // The reference near the end: the window shifts inwards.
    l.compute_into(&views, 6, &mut flow).unwrap();
    assert_eq!(flow.density(), 1.0);
}
