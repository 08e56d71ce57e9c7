//! Liu flow on Middlebury RubberWhale (frames 08-12, ground truth of frame 10) with the
//! default parameters (five frames). Needs the public data under `RCS_DATA`; skips with a
//! message when it is absent.

mod liu_common;

use rcs_vision::eval::evaluate;
use rcs_vision::liu::estimate;

// About 1 s in the test profile: run with `cargo test -p rcs-vision --test liu_rubberwhale
// -- --ignored --nocapture` (RCS_DATA set). LIU_SET=k=v,k=v overrides parameters.
#[test]
#[ignore]
fn rubberwhale_aae_at_full_density() -> anyhow::Result<()> {
    let Some((frames, gt)) = liu_common::rubberwhale() else {
        return Ok(());
    };
    let params = liu_common::params_from_env()?;
    let views: Vec<_> = frames.iter().map(|f| f.view()).collect();
    // Frames 08-12: frame 10 is the third; a shorter window is centred on it.
    let t0 = std::time::Instant::now();
    let flow = estimate(&params, &views, 2)?;
    let e = evaluate(&flow, &gt)?;
    println!(
        "RubberWhale: AAE {:.3} deg (std {:.3}), EPE {:.3}, density {:.3}, {:.0} ms (test profile)",
        e.aae_deg,
        e.aae_std_deg,
        e.epe,
        e.density,
        t0.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!(e.density, 1.0);
    // The target: 5.0 deg (the defaults measure 4.99).
    assert!(e.aae_deg <= 5.0, "AAE {} deg", e.aae_deg);
    Ok(())
}
