//! Golden test of the outdoor renderer (`OutdoorScene::render_camera_into`): the
//! rendered frames and labels of a few scenes, poses and seeds are pinned bit for bit by
//! their hashes. IMO's F1 ground truth and every RSTA figure are computed on these
//! frames, so a faster renderer must give exactly the same pixels. The hashes were taken
//! from the renderer before it was optimised (sixth session); a change that alters them
//! changes the scenario, and every figure measured on it must be measured again.

use rcs_apps::rsta::world::{Scenario, ScenarioParams};
use rcs_vision::image::Image;
use rcs_vision::outdoor::{CameraState, Intrinsics, OutdoorParams, OutdoorScene, Pose3};

/// FNV-1a, 64 bits, over the frame and then the labels.
fn hash(frame: &Image<u8>, labels: &Image<u8>) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for &b in frame.as_slice().iter().chain(labels.as_slice()) {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn labelled(labels: &Image<u8>) -> usize {
    labels.as_slice().iter().filter(|&&l| l != 0).count()
}

/// A camera at `eye` looking at `target` (no roll), for a scene of `width` x `height`.
fn look_at(eye: [f64; 3], target: [f64; 3], width: usize, height: usize) -> CameraState {
    let norm = |v: [f64; 3]| {
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        [v[0] / n, v[1] / n, v[2] / n]
    };
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let f = norm([target[0] - eye[0], target[1] - eye[1], target[2] - eye[2]]);
    let r = norm(cross(f, [0.0, 0.0, 1.0]));
    let d = cross(f, r);
    CameraState {
        world_from_camera: Pose3 {
            rotation: [[r[0], d[0], f[0]], [r[1], d[1], f[1]], [r[2], d[2], f[2]]],
            translation: eye,
        },
        intrinsics: Intrinsics {
            focal_px: width as f64 / 2.0 / 25f64.to_radians().tan(),
            cx: (width as f64 - 1.0) / 2.0,
            cy: (height as f64 - 1.0) / 2.0,
        },
    }
}

/// The scene's own camera (what IMO's tests and `rcs synth` render), several seeds,
/// vehicle counts, noise on and off.
#[test]
fn scene_camera_frames_are_unchanged() {
    let cases: [(u64, usize, f64, usize, usize, u64); 5] = [
        (1, 2, 1.0, 0, 160, 0x48b1_83dd_36d8_db8f),
        (1, 2, 1.0, 37, 160, 0xb896_c776_f43f_80be),
        (7, 3, 0.0, 12, 128, 0x0b6b_1286_5f43_0403),
        (42, 1, 2.5, 90, 96, 0x1ca2_e48f_601a_2a2e),
        (5, 0, 1.0, 3, 64, 0xb047_21c6_d4b2_90f2),
    ];
    let mut got = Vec::new();
    for &(seed, vehicles, noise, k, size, _) in &cases {
        let scene = OutdoorScene::new(OutdoorParams {
            width: size,
            height: size * 3 / 4,
            vehicles,
            noise_sigma: noise,
            seed,
            ..Default::default()
        })
        .unwrap();
        let (frame, labels) = scene.render(k);
        got.push(hash(&frame, &labels));
    }
    let want: Vec<u64> = cases.iter().map(|c| c.5).collect();
    assert_eq!(got, want, "got {got:#018x?}");
}

/// Cameras placed by hand: close to a vehicle (its sides and top), looking up at the
/// hills and sky, straight down, and level with the horizon.
#[test]
fn hand_placed_cameras_are_unchanged() {
    let (w, h) = (160, 120);
    let scene = OutdoorScene::new(OutdoorParams {
        width: w,
        height: h,
        vehicles: 3,
        seed: 11,
        ..Default::default()
    })
    .unwrap();
    let k = 20;
    let cars: Vec<_> = scene.vehicles(k).collect();
    assert_eq!(cars.len(), 3);
    let mut cams = Vec::new();
    for (i, c) in cars.iter().enumerate() {
        let [x, y] = c.position;
        let a = 0.7 + 2.1 * i as f64;
        // From 9 m away and 6 m up: two sides and the top of the box.
        cams.push(look_at(
            [x + 9.0 * a.cos(), y + 9.0 * a.sin(), 6.0],
            [x, y, 1.0],
            w,
            h,
        ));
        // From 25 m away at 1.2 m: a side against the hills.
        cams.push(look_at(
            [x + 25.0 * a.sin(), y - 25.0 * a.cos(), 1.2],
            [x, y, 1.4],
            w,
            h,
        ));
    }
    let [x, y] = cars[0].position;
    cams.push(look_at([x, y - 40.0, 2.5], [x, y + 500.0, 60.0], w, h));
    cams.push(look_at([x + 0.3, y, 30.0], [x, y, 0.0], w, h));
    cams.push(look_at([0.0, 0.0, 2.5], [100.0, 10.0, 2.5], w, h));
    let want: [u64; 9] = [
        0xf3ec_a48a_4fff_680e,
        0xcc98_02e0_9290_49c1,
        0xf747_4b21_81c2_e0cd,
        0x8670_5edb_9ae0_b22a,
        0xe56e_5c9a_4b7a_3a37,
        0x2940_8fa9_3f5d_6b74,
        0xec72_f1c8_b6e1_4bb9,
        0x8900_0a70_31a1_58c9,
        0x58d9_b7e3_4743_a911,
    ];
    let (mut frame, mut labels) = (Image::<u8>::new(w, h), Image::<u8>::new(w, h));
    let mut got = Vec::new();
    let mut seen = Vec::new();
    for cam in &cams {
        scene
            .render_camera_into(k, cam, &mut frame.view_mut(), &mut labels.view_mut())
            .unwrap();
        got.push(hash(&frame, &labels));
        seen.push(labelled(&labels));
    }
    // The close-ups see their vehicle.
    for i in 0..3 {
        assert!(seen[2 * i] > 1000, "vehicle {i}: {seen:?}");
    }
    assert_eq!(got, want, "got {got:#018x?}");
}

/// The RSTA scenario's cameras (base pose, pan, tilt, shake) at the RON's settings.
#[test]
fn rsta_scenario_frames_are_unchanged() {
    let mut got = Vec::new();
    let mut seen = 0;
    for seed in [1u64, 108] {
        let s = Scenario::new(ScenarioParams {
            seed,
            ..Default::default()
        })
        .unwrap();
        let (w, h) = s.size();
        let (mut frame, mut labels) = (Image::<u8>::new(w, h), Image::<u8>::new(w, h));
        for (t, odom, pan, tilt) in [
            (0.0, [0.0, 0.0, 0.0], 0.0, 0.0),
            (3.3, [3.0, 0.4, 0.1], -0.45, -0.05),
            (12.05, [11.0, -1.5, -0.2], 0.5, 0.12),
            (30.0, [28.0, 2.0, 0.3], 0.2, -0.3),
        ] {
            let cam = s.camera(t, odom, pan, tilt);
            s.render_into(t, &cam, &mut frame.view_mut(), &mut labels.view_mut())
                .unwrap();
            got.push(hash(&frame, &labels));
            seen += labelled(&labels);
        }
    }
    let want: [u64; 8] = [
        0x3239_c101_7143_68de,
        0x9191_09dc_2d6a_ec4c,
        0xf32b_8386_b72f_4f72,
        0x53c7_cdd7_fa04_c7f3,
        0x488a_74c8_3297_e9ec,
        0xb172_c27a_d26b_7d75,
        0x334f_d323_e089_733f,
        0x8c44_2cec_0d7e_cbba,
    ];
    assert!(seen > 0, "no vehicle seen in any frame");
    assert_eq!(got, want, "got {got:#018x?}");
}
