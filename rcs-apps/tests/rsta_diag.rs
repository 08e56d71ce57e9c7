//! A tuning aid, not a CI check (ignored): runs the RSTA example on one seed and prints,
//! per vehicle, where its acquisition went (in the field of regard, in view, detected,
//! a confirmed track on it, pursued) and the engagement's mode changes, from the ground
//! truth. Run it with
//! `RSTA_SEED=3 RSTA_SECONDS=120 cargo test --release -p rcs-apps --test rsta_diag -- --ignored --nocapture`;
//! `RSTA_FILE=path.ron` runs another hierarchy file, `RSTA_EVENTS=1` prints the mode
//! changes. At the end, over every vehicle of every seed run, the median and worst of
//! each segment of the acquisition's timeline (field of regard -> in view -> first
//! detection -> confirmed track -> pursuit).

use std::collections::VecDeque;

use rcs_apps::rsta::engage::{EngageMode, Engagement};
use rcs_apps::rsta::eval::RstaFigures;
use rcs_apps::rsta::nodes::RstaTruth;
use rcs_apps::rsta::track::{DetectionSet, TrackSet};
use rcs_apps::rsta::world::MAX_VEHICLES;
use rcs_core::{Registry, SimExecutor, load_str};
use rcs_motion::nodes::wrap_angle;

#[derive(Default, Debug, Clone, Copy)]
struct Vehicle {
    index: usize,
    t_for: Option<f64>,
    t_view: Option<f64>,
    t_det: Option<f64>,
    t_conf: Option<f64>,
    t_acq: Option<f64>,
    frames_for: usize,
    frames_view: usize,
    frames_det: usize,
    frames_track: usize,
    frames_centred: usize,
    err_sum: f64,
    area_sum: usize,
    range_sum: f64,
}

fn env<T: std::str::FromStr>(k: &str, d: T) -> T {
    std::env::var(k)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(d)
}

#[test]
#[ignore]
fn rsta_diagnose_one_seed() {
    let seconds: f64 = env("RSTA_SECONDS", 120.0);
    let events = std::env::var("RSTA_EVENTS").is_ok();
    let text = match std::env::var("RSTA_FILE") {
        Ok(p) => std::fs::read_to_string(p).unwrap(),
        Err(_) => include_str!("../../examples/rsta_on_the_move.ron").to_string(),
    };
    // `RSTA_SEEDS=1,2,3` runs several seeds (one table line each at the end).
    let seeds: Vec<u64> = match std::env::var("RSTA_SEEDS") {
        Ok(s) => s.split(',').filter_map(|x| x.trim().parse().ok()).collect(),
        Err(_) => vec![env("RSTA_SEED", 1)],
    };
    let mut lines = Vec::new();
    let mut timelines = Vec::new();
    for &seed in &seeds {
        let t0 = std::time::Instant::now();
        let (f, vs) = diagnose(seed, seconds, &text, events);
        timelines.extend(vs.into_iter().map(|v| (seed, v)));
        lines.push(format!(
            "seed {seed:4}: targets {} acquired {} tta {:?} centred {:.2} false {} tracking {:.1} s head err {:.2} est err {:.2} wall {:.1} s",
            f.targets,
            f.acquired,
            f.time_to_acquire_s
                .iter()
                .map(|x| (x * 100.0).round() / 100.0)
                .collect::<Vec<_>>(),
            f.centered_fraction,
            f.false_tracks,
            f.tracking_s,
            f.mean_head_error_deg,
            f.mean_estimate_error_deg,
            t0.elapsed().as_secs_f64()
        ));
    }
    println!("---");
    for l in &lines {
        println!("{l}");
    }
    segments(&timelines);
}

/// When a vehicle reached a stage of its acquisition, s.
type Stage = fn(&Vehicle) -> Option<f64>;

/// The acquisition timeline's segments over every vehicle that entered the field of
/// regard: median and worst of each, and how many vehicles stopped before its end.
fn segments(vs: &[(u64, Vehicle)]) {
    let stages: [(&str, Stage); 5] = [
        ("for", |v| v.t_for),
        ("view", |v| v.t_view),
        ("det", |v| v.t_det),
        ("conf", |v| v.t_conf),
        ("acq", |v| v.t_acq),
    ];
    println!(
        "--- segments over {} vehicles (s: median, worst [seed.vehicle]; stopped: reached the start, not the end)",
        vs.len()
    );
    for w in stages
        .windows(2)
        .chain(std::iter::once(&[stages[0], stages[4]][..]))
    {
        let (a, b) = (w[0], w[1]);
        let mut d: Vec<(f64, String)> = vs
            .iter()
            .filter_map(|(s, v)| Some(((b.1)(v)? - (a.1)(v)?, format!("{s}.{}", v.index))))
            .collect();
        let stopped = vs
            .iter()
            .filter(|(_, v)| (a.1)(v).is_some() && (b.1)(v).is_none())
            .map(|(s, v)| format!("{s}.{}", v.index))
            .collect::<Vec<_>>();
        d.sort_by(|x, y| x.0.total_cmp(&y.0));
        let median = d.get(d.len() / 2).map_or(f64::NAN, |x| x.0);
        let worst = d.last().map_or((f64::NAN, String::new()), |x| x.clone());
        let within2 = d.iter().filter(|x| x.0 <= 2.0).count();
        println!(
            "{:>4} -> {:<4}: n {:2} median {:6.2} worst {:6.2} [{}] <=2 s {:2} stopped {:?}",
            a.0,
            b.0,
            d.len(),
            median,
            worst.0,
            worst.1,
            within2,
            stopped
        );
    }
}

fn diagnose(seed: u64, seconds: f64, text: &str, events: bool) -> (RstaFigures, Vec<Vehicle>) {
    // `RSTA_TRACE=i`: every frame vehicle i is in view, the detections and tracks
    // relative to it (degrees, pan/tilt).
    let trace: Option<usize> = std::env::var("RSTA_TRACE")
        .ok()
        .and_then(|v| v.parse().ok());
    let mut r = Registry::with_builtins();
    rcs_motion::nodes::register(&mut r).unwrap();
    rcs_apps::rsta::nodes::register_with(
        &mut r,
        rcs_apps::rsta::nodes::RstaOverrides { seed: Some(seed) },
    )
    .unwrap();
    let h = load_str(text, Some("rsta.ron"), &r).unwrap();
    let mut sim = SimExecutor::new(h);
    let bb = sim.blackboard();
    let mut truth_r = bb.reader::<RstaTruth>("truth").unwrap();
    let mut det_r = bb.reader::<DetectionSet>("detections").unwrap();
    let mut trk_r = bb.reader::<TrackSet>("tracks").unwrap();
    let mut eng_r = bb.reader::<Engagement>("engagement").unwrap();
    let mut fig_r = bb.reader::<RstaFigures>("rsta_figures").unwrap();
    let mut recent: VecDeque<RstaTruth> = VecDeque::new();
    let mut v = [Vehicle::default(); MAX_VEHICLES];
    let mut last_mode = (EngageMode::Standing, None);
    let mut false_dets = 0usize;
    // Scores of plausible detections (centre below the horizon) on and off vehicles.
    let mut scores_on: Vec<f32> = Vec::new();
    let mut scores_off: Vec<f32> = Vec::new();
    let mut dets_total = 0usize;
    let mut frames = 0usize;
    let mut skipped = 0usize;
    let mut false_conf_frames = 0usize;
    let steps = (seconds * 2000.0) as u64;
    let mut eng = Engagement::default();
    for _ in 0..steps {
        sim.step();
        if let Some(e) = eng_r.read_changed() {
            eng = e.value;
        }
        if let Some(t) = truth_r.read_changed() {
            let t = t.value;
            recent.push_back(t);
            if recent.len() > 8 {
                recent.pop_front();
            }
            for (i, vt) in t.truth.vehicles.iter().enumerate() {
                let Some(vt) = vt else { continue };
                if vt.in_for {
                    v[i].frames_for += 1;
                    v[i].t_for.get_or_insert(t.truth.time_s);
                }
                if vt.area >= 6 && vt.in_for {
                    v[i].frames_view += 1;
                    v[i].area_sum += vt.area;
                    v[i].range_sum += vt.range_m;
                    v[i].t_view.get_or_insert(t.truth.time_s);
                }
            }
            if eng.mode == EngageMode::Tracking {
                let (pan, tilt) = eng.target_head_rad;
                let best = t
                    .truth
                    .vehicles
                    .iter()
                    .flatten()
                    .map(|x| {
                        (
                            x.id,
                            wrap_angle(x.pan_rad - pan).hypot(x.tilt_rad - tilt),
                            x,
                        )
                    })
                    .min_by(|a, b| a.1.total_cmp(&b.1));
                if let Some((id, e, x)) = best.filter(|b| b.1 < 8f64.to_radians()) {
                    v[id].frames_track += 1;
                    v[id].err_sum += e.to_degrees();
                    v[id].t_acq.get_or_insert(t.truth.time_s);
                    if let Some(b) = x.bbox {
                        let (w, h) = t.size;
                        let cx = (b.x0 + b.x1) as f64 / 2.0 - (w as f64 - 1.0) / 2.0;
                        let cy = (b.y0 + b.y1) as f64 / 2.0 - (h as f64 - 1.0) / 2.0;
                        if cx.hypot(cy) <= 0.1 * w as f64 {
                            v[id].frames_centred += 1;
                        }
                    }
                }
            }
            let matched = if eng.mode == EngageMode::Tracking || eng.mode == EngageMode::Acquiring {
                let (pan, tilt) = eng.target_head_rad;
                t.truth
                    .vehicles
                    .iter()
                    .flatten()
                    .map(|x| (x.id, wrap_angle(x.pan_rad - pan).hypot(x.tilt_rad - tilt)))
                    .filter(|b| b.1 < 8f64.to_radians())
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|b| b.0)
            } else {
                None
            };
            if events && (eng.mode, matched) != last_mode {
                println!(
                    "{:7.2} {:?} target {:?} vehicle {:?} head {:.1} {:.1} est {:.1}",
                    t.truth.time_s,
                    eng.mode,
                    eng.target_id,
                    matched,
                    t.head_rad.0.to_degrees(),
                    t.head_rad.1.to_degrees(),
                    eng.target_head_rad.0.to_degrees()
                );
            }
            last_mode = (eng.mode, matched);
        }
        if let Some(d) = det_r.read_changed() {
            let d = d.value.clone();
            frames += 1;
            if d.skipped {
                skipped += 1;
            }
            if let Some(t) = recent
                .iter()
                .find(|t| (t.truth.time_s - d.time_s).abs() < 1e-9)
            {
                for o in &d.objects {
                    dets_total += 1;
                    let (ox, oy) = (
                        (o.bbox.x0 + o.bbox.x1) as f64 / 2.0,
                        (o.bbox.y0 + o.bbox.y1) as f64 / 2.0,
                    );
                    let mut on = false;
                    for (i, vt) in t.truth.vehicles.iter().enumerate() {
                        let Some(b) = vt.and_then(|x| x.bbox) else {
                            continue;
                        };
                        if ox + 3.0 >= b.x0 as f64
                            && ox <= b.x1 as f64 + 3.0
                            && oy + 3.0 >= b.y0 as f64
                            && oy <= b.y1 as f64 + 3.0
                        {
                            on = true;
                            if vt.is_some_and(|x| x.in_for) {
                                v[i].t_det.get_or_insert(d.time_s);
                                v[i].frames_det += 1;
                            }
                        }
                    }
                    if o.tilt_rad < 0.5f64.to_radians() {
                        if on {
                            scores_on.push(o.score);
                        } else {
                            scores_off.push(o.score);
                        }
                    }
                    if !on {
                        false_dets += 1;
                    }
                }
                if let (Some(i), Some(k)) = (trace, trk_r.read())
                    && let Some(Some(vt)) = t.truth.vehicles.get(i)
                    && vt.area >= 6
                {
                    let near: Vec<String> = d
                        .objects
                        .iter()
                        .map(|o| {
                            let dp = wrap_angle(o.az_rad - d.yaw_rad - vt.pan_rad).to_degrees();
                            format!("{dp:.1}/{:.1}", (o.tilt_rad - vt.tilt_rad).to_degrees())
                        })
                        .collect();
                    let tr: Vec<String> = k
                        .value
                        .tracks
                        .iter()
                        .map(|k| {
                            let (az, tilt) = k.predict(d.time_s);
                            let dp = wrap_angle(az - d.yaw_rad - vt.pan_rad).to_degrees();
                            format!(
                                "#{} {dp:.1}/{:.1} h{} m{}{}",
                                k.id,
                                (tilt - vt.tilt_rad).to_degrees(),
                                k.hits,
                                k.misses,
                                if k.confirmed { " C" } else { "" }
                            )
                        })
                        .collect();
                    println!(
                        "{:6.2} {:?} skip {} veh pan {:.1} tilt {:.1} area {} | dets {near:?} | tracks {tr:?}",
                        d.time_s,
                        eng.mode,
                        d.skipped,
                        vt.pan_rad.to_degrees(),
                        vt.tilt_rad.to_degrees(),
                        vt.area
                    );
                }
                if let Some(k) = trk_r.read() {
                    for k in k.value.tracks.iter().filter(|k| k.confirmed) {
                        let (az, tilt) = k.predict(d.time_s);
                        let pan = wrap_angle(az - d.yaw_rad);
                        let near = t.truth.vehicles.iter().flatten().find(|x| {
                            wrap_angle(x.pan_rad - pan).hypot(x.tilt_rad - tilt) < 4f64.to_radians()
                        });
                        match near {
                            Some(x) if x.in_for => {
                                v[x.id].t_conf.get_or_insert(d.time_s);
                            }
                            Some(_) => {}
                            None => false_conf_frames += 1,
                        }
                    }
                }
            }
        }
    }
    let f = fig_r.read().unwrap().value.clone();
    println!("seed {seed}: {f:?}");
    println!(
        "frames {frames} skipped {skipped} detections {dets_total} off-vehicle {false_dets}, confirmed-track-frames off vehicles {false_conf_frames}"
    );
    for (name, v) in [("on", &mut scores_on), ("off", &mut scores_off)] {
        v.sort_by(|a, b| a.total_cmp(b));
        let q = |f: f64| {
            v.get(((v.len() as f64 - 1.0) * f) as usize)
                .copied()
                .unwrap_or(0.0)
        };
        println!(
            "plausible scores {name}: n {} p10 {:.2} p50 {:.2} p90 {:.2} p99 {:.2}",
            v.len(),
            q(0.1),
            q(0.5),
            q(0.9),
            q(0.99)
        );
    }
    let rel = |a: Option<f64>, b: Option<f64>| match (a, b) {
        (Some(a), Some(b)) => format!("{:6.2}", a - b),
        _ => "     -".into(),
    };
    for (i, x) in v.iter_mut().enumerate() {
        x.index = i;
        if x.t_for.is_none() {
            continue;
        }
        println!(
            "vehicle {i}: for at {:6.2}; view {} det {} conf {} acq {} (rel. to FOR) | frames for {} view {} det {} track {} centred {} mean err {:.2} | in view: area {} range {:.0} m",
            x.t_for.unwrap_or(0.0),
            rel(x.t_view, x.t_for),
            rel(x.t_det, x.t_for),
            rel(x.t_conf, x.t_for),
            rel(x.t_acq, x.t_for),
            x.frames_for,
            x.frames_view,
            x.frames_det,
            x.frames_track,
            x.frames_centred,
            x.err_sum / x.frames_track.max(1) as f64,
            x.area_sum / x.frames_view.max(1),
            x.range_sum / x.frames_view.max(1) as f64
        );
    }
    (f, v.into_iter().filter(|x| x.t_for.is_some()).collect())
}
