//! ArUco detection and board pose on synthetic camera images (`hal::aruco::render`): ids,
//! corners against the projected true corners, and `T_C_M` against the rendering pose.

use hal::aruco::pose::project;
use hal::aruco::render::{render_board, Scene};
use hal::aruco::{estimate_board_pose, ArucoDetector, BoardLayout, DetectorParams, Dictionary};
use hal::types::Intrinsics;
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};

/// The D435 colour stream at 640 x 360 (the config's 1280 x 720 intrinsics halved), with its
/// distortion.
fn d435() -> Intrinsics {
    Intrinsics {
        width: 640,
        height: 360,
        fx: 618.96828422 / 2.0,
        fy: 616.90351154 / 2.0,
        cx: 665.64380579 / 2.0,
        cy: 359.47544161 / 2.0,
        distortion: [-0.0342, 0.02167, -0.0000686, 0.00706, -0.011],
    }
}

/// Board facing the camera at `dist_m`, turned by `yaw`/`pitch`/`roll` (rad), offset `dx`/`dy`.
fn pose(dist_m: f64, dx: f64, dy: f64, roll: f64, pitch: f64, yaw: f64) -> Isometry3<f64> {
    // {M} z out of the face towards the camera: the camera looks along -z_M
    let face = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
    Isometry3::from_parts(
        Translation3::new(dx, dy, dist_m),
        UnitQuaternion::from_euler_angles(pitch, yaw, roll) * face,
    )
}

fn angle_deg(a: &Isometry3<f64>, b: &Isometry3<f64>) -> f64 {
    a.rotation.angle_to(&b.rotation).to_degrees()
}

#[test]
fn a_single_marker_is_found_with_its_id_and_corners() {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let det = ArucoDetector::new(dict.clone(), DetectorParams::default());
    let intr = d435();
    for (id, t) in [
        (0u32, pose(0.4, 0.0, 0.0, 0.0, 0.0, 0.0)),
        (7, pose(0.5, 0.05, -0.03, 0.7, 0.3, -0.4)),
        (49, pose(0.3, -0.04, 0.02, -2.0, -0.5, 0.2)),
    ] {
        let layout = BoardLayout::single(id, 0.05);
        let img = render_board(&dict, &layout, &intr, &t, &Scene::default());
        let found = det.detect(&img);
        assert_eq!(found.len(), 1, "id {id}: {found:?}");
        assert_eq!(found[0].id, id);
        let truth = layout
            .corners_m(id)
            .unwrap()
            .map(|c| project(&intr, &(t * c)).unwrap());
        for (k, (c, t)) in found[0].corners_px.iter().zip(&truth).enumerate() {
            let e = (c - t).norm();
            assert!(e < 0.3, "id {id} corner {k}: {e:.3} px off");
        }
    }
}

#[test]
fn board_poses_over_random_views_are_within_a_millimetre_and_a_degree() {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let det = ArucoDetector::new(dict.clone(), DetectorParams::default());
    let intr = d435();
    let layout = BoardLayout {
        markers_x: 3,
        markers_y: 2,
        marker_length_m: 0.03,
        separation_m: 0.008,
        first_id: 10,
    };
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (mut worst_mm, mut worst_deg, mut found_all) = (0.0f64, 0.0f64, 0);
    let n = 12;
    for k in 0..n {
        let t = pose(
            rng.gen_range(0.3..0.6),
            rng.gen_range(-0.05..0.05),
            rng.gen_range(-0.03..0.03),
            rng.gen_range(-3.1..3.1),
            rng.gen_range(-0.5..0.5),
            rng.gen_range(-0.5..0.5),
        );
        let scene = Scene {
            seed: k,
            ..Scene::default()
        };
        let img = render_board(&dict, &layout, &intr, &t, &scene);
        let found = det.detect(&img);
        let ids: Vec<u32> = found.iter().map(|m| m.id).collect();
        assert!(
            ids.iter().all(|id| layout.contains(*id)),
            "view {k}: foreign ids {ids:?}"
        );
        if ids.len() == 6 {
            found_all += 1;
        }
        let p = estimate_board_pose(&layout, &found, &intr).unwrap();
        let e_mm = (p.t_c_m.translation.vector - t.translation.vector).norm() * 1e3;
        worst_mm = worst_mm.max(e_mm);
        worst_deg = worst_deg.max(angle_deg(&p.t_c_m, &t));
        assert!(p.rms_px < 0.5, "view {k}: rms {:.3} px", p.rms_px);
    }
    assert!(
        found_all >= n - 1,
        "all six markers found in {found_all} of {n} views"
    );
    assert!(worst_mm < 1.0, "worst position error {worst_mm:.3} mm");
    assert!(worst_deg < 1.0, "worst rotation error {worst_deg:.3} deg");
}

#[test]
fn empty_noisy_and_tiny_images_give_no_marker_and_no_panic() {
    let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
    let det = ArucoDetector::new(dict.clone(), DetectorParams::default());
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let mut noise = hal::aruco::GrayImage::new(320, 240, 0);
    for v in noise.data.iter_mut() {
        *v = rng.gen();
    }
    assert!(det.detect(&noise).is_empty());
    assert!(det
        .detect(&hal::aruco::GrayImage::new(320, 240, 128))
        .is_empty());
    assert!(det.detect(&hal::aruco::GrayImage::new(3, 2, 0)).is_empty());
    // a board far away (below min_side_px) is not reported
    let intr = d435();
    let img = render_board(
        &dict,
        &BoardLayout::single(3, 0.02),
        &intr,
        &pose(2.5, 0.0, 0.0, 0.0, 0.0, 0.0),
        &Scene::default(),
    );
    assert!(det.detect(&img).is_empty());
    assert_eq!(
        estimate_board_pose(&BoardLayout::single(3, 0.02), &[], &intr),
        Err(hal::aruco::ArucoError::BoardNotSeen)
    );
}

mod malformed {
    use hal::aruco::{ArucoDetector, DetectorParams, Dictionary, GrayImage};
    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        /// Whatever bytes arrive as an image file or a dictionary, the answer is a value or a
        /// typed error, never a panic.
        #[test]
        fn image_and_dictionary_readers_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let mut pgm = b"P5".to_vec();
            pgm.extend_from_slice(&bytes);
            let _ = GrayImage::from_pgm(&pgm);
            let _ = GrayImage::from_png(&bytes);
            let _ = Dictionary::parse(&String::from_utf8_lossy(&bytes));
        }

        /// Any image of any size and content: detection returns (ids from the dictionary only).
        #[test]
        fn detection_on_arbitrary_images_never_panics(
            w in 0usize..48, h in 0usize..48, seed in any::<u64>(), bad_len in any::<bool>()
        ) {
            let dict = Dictionary::predefined("DICT_4X4_50").unwrap();
            let det = ArucoDetector::new(dict, DetectorParams { min_side_px: 4.0, ..DetectorParams::default() });
            let mut img = GrayImage::new(w, h, 0);
            let mut x = seed | 1;
            for v in img.data.iter_mut() {
                x ^= x << 13; x ^= x >> 7; x ^= x << 17;
                *v = if x % 3 == 0 { 20 } else { 230 };
            }
            if bad_len {
                img.data.truncate(img.data.len() / 2);
            }
            for m in det.detect(&img) {
                prop_assert!(m.id < 50);
            }
        }
    }
}
