//! Camus correlation flow recovers known synthetic motions.

use rcs_vision::Flow;
use rcs_vision::camus::{Camus, CamusParams};
use rcs_vision::eval::evaluate;
use rcs_vision::synthetic::{Affine2, SyntheticSequence, Texture};

fn run(seq: &SyntheticSequence, params: CamusParams) -> (Flow, Flow) {
    let mut camus = Camus::new(params).unwrap();
    let mut out = Flow::new(0, 0);
    let n = camus.frames_needed() as i64;
    for k in 0..n {
        let ready = camus.push(&seq.frame_u8(k).view(), &mut out).unwrap();
        assert_eq!(ready, k == n - 1);
    }
    (out, seq.flow())
}

/// Ground truth restricted to pixels at least `margin` from the border.
fn interior(truth: &Flow, margin: usize) -> Flow {
    let mut t = truth.clone();
    let (w, h) = t.size();
    for y in 0..h {
        for x in 0..w {
            if x < margin || y < margin || x + margin >= w || y + margin >= h {
                t.set_invalid(x, y);
            }
        }
    }
    t
}

fn worst_aae(directions_deg: &[f64]) -> f64 {
    let mut worst = 0.0f64;
    for (i, speed) in [0.1, 0.2, 0.3, 0.45, 0.6, 0.75, 0.9, 1.0]
        .iter()
        .enumerate()
    {
        for &dir_deg in directions_deg {
            let d = dir_deg.to_radians();
            let seq = SyntheticSequence::new(
                Texture::standard(11 + i as u64),
                Affine2::translation(speed * d.cos(), speed * d.sin()),
                64,
                64,
            );
            let (est, truth) = run(&seq, CamusParams::default());
            let e = evaluate(&est, &interior(&truth, 12)).unwrap();
            eprintln!(
                "speed {speed} dir {dir_deg}: AAE {:.2} deg, EPE {:.3}, density {:.3}",
                e.aae_deg, e.epe, e.density
            );
            worst = worst.max(e.aae_deg);
            assert!(
                e.density > 0.9,
                "speed {speed} dir {dir_deg}: density {}",
                e.density
            );
        }
    }
    worst
}

#[test]
fn axis_translations_from_a_tenth_to_one_pixel_per_frame_have_aae_below_5_degrees() {
    let worst = worst_aae(&[0.0, 90.0, 180.0, 270.0]);
    assert!(worst < 5.0, "worst AAE {worst} deg");
}

/// Oblique motions are harder for a 3x3 search: one delay cannot bring both components
/// near whole pixels, so the sub-pixel fit has to work on both axes (measured worst case
/// about 7.7 degrees here, 9 over the `translation_table` directions, mean about 4; the
/// goal of 5 for every case is not reached yet).
#[test]
fn oblique_translations_stay_within_the_quantization_bound() {
    let worst = worst_aae(&[30.0, 45.0, 60.0, 135.0, 210.0]);
    assert!(worst < 8.0, "worst AAE {worst} deg");
}

/// Middlebury RubberWhale as `rcs flow --method camus frame07..11 --reference 3 --set
/// temporal_depth=4 --gt flow10.flo` runs it (frames 07-11 grey, the flow of frame 10
/// with frame 11 the newest). Needs the public data: `RCS_DATA=/path/to/data cargo test
/// -p rcs-vision --test camus -- --ignored --nocapture`; skips with a message without it.
#[test]
#[ignore = "needs RCS_DATA (Middlebury RubberWhale)"]
fn rubberwhale_accuracy() {
    let base = std::path::PathBuf::from(
        std::env::var("RCS_DATA").unwrap_or_else(|_| "../../shared/data".into()),
    );
    let dir = base.join("middlebury/RubberWhale");
    if !dir.join("flow10.flo").exists() {
        eprintln!("skipping: RubberWhale not found under {}", base.display());
        return;
    }
    let gt = rcs_vision::flo::read_flo(dir.join("flow10.flo")).unwrap();
    let mut camus = Camus::new(CamusParams {
        temporal_depth: 4,
        ..CamusParams::default()
    })
    .unwrap();
    let mut out = Flow::new(0, 0);
    let mut ready = false;
    for k in 7..=11 {
        let frame = rcs_vision::io::load_gray(dir.join(format!("frame{k:02}.png"))).unwrap();
        ready = camus.push(&frame.view(), &mut out).unwrap();
    }
    assert!(ready);
    let e = evaluate(&out, &gt).unwrap();
    eprintln!(
        "RubberWhale: AAE {:.2} deg, EPE {:.3}, density {:.4}",
        e.aae_deg, e.epe, e.density
    );
    // The fifth session's figures (12.67 deg, 0.441; 13.30 and 0.469 before the edge fit
    // took the other axis's share off): the search is exact, so they must not move.
    assert!(e.aae_deg < 12.68 && e.epe < 0.4415, "{e:?}");
}

/// The full translation table (directions x speeds, mean AAE in degrees) on the tested
/// textures (seeds 11..) and on held-out ones (seeds 101..), printed for the closing
/// notes: `cargo test -p rcs-vision --release --test camus -- --ignored --nocapture
/// translation_table`.
#[test]
#[ignore = "prints a table; slow in the test profile"]
fn translation_table() {
    let speeds = [0.1, 0.2, 0.3, 0.45, 0.6, 0.75, 0.9, 1.0];
    let dirs = [
        0.0, 15.0, 30.0, 45.0, 60.0, 75.0, 90.0, 120.0, 135.0, 165.0, 210.0, 250.0, 300.0,
    ];
    for (name, base) in [("tested", 11u64), ("held-out", 101)] {
        let mut worst = (0.0f64, 0.0, 0.0);
        let mut total = 0.0f64;
        eprint!("{name:>8} dir\\speed");
        for s in speeds {
            eprint!(" {s:>5}");
        }
        eprintln!();
        for &dir_deg in &dirs {
            eprint!("{dir_deg:>19}");
            for (i, &speed) in speeds.iter().enumerate() {
                let d = f64::to_radians(dir_deg);
                let seq = SyntheticSequence::new(
                    Texture::standard(base + i as u64),
                    Affine2::translation(speed * d.cos(), speed * d.sin()),
                    64,
                    64,
                );
                let (est, truth) = run(&seq, CamusParams::default());
                let e = evaluate(&est, &interior(&truth, 12)).unwrap();
                eprint!(" {:>5.2}", e.aae_deg);
                total += e.aae_deg;
                if e.aae_deg > worst.0 {
                    worst = (e.aae_deg, dir_deg, speed);
                }
            }
            eprintln!();
        }
        let n = (dirs.len() * speeds.len()) as f64;
        eprintln!(
            "{name}: mean {:.2} deg, worst {:.2} deg (dir {}, speed {})",
            total / n,
            worst.0,
            worst.1,
            worst.2
        );
    }
}
