//! Cross-check against OpenCV (`tools/aruco/make_fixtures.py`): camera views of boards OpenCV
//! drew, with the true pose they were warped by and what OpenCV's own ArUco detector and
//! solvePnP found. Our detector must find the same ids, its corners must lie no further from the
//! true corners than OpenCV's, and the board pose must be within 1.5 mm and 1 deg of the truth.

use hal::aruco::{
    estimate_board_pose, ArucoDetector, BoardLayout, DetectorParams, Dictionary, GrayImage,
};
use hal::types::Intrinsics;
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector2, Vector3};
use serde_json::Value;
use std::path::Path;

fn mat3(v: &Value) -> Matrix3<f64> {
    let r = |i: usize, j: usize| v[i][j].as_f64().unwrap();
    Matrix3::new(
        r(0, 0),
        r(0, 1),
        r(0, 2),
        r(1, 0),
        r(1, 1),
        r(1, 2),
        r(2, 0),
        r(2, 1),
        r(2, 2),
    )
}

fn vec3(v: &Value) -> Vector3<f64> {
    Vector3::new(
        v[0].as_f64().unwrap(),
        v[1].as_f64().unwrap(),
        v[2].as_f64().unwrap(),
    )
}

fn pose(v: &Value) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(vec3(&v["translation_m"])),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(mat3(
            &v["rotation"],
        ))),
    )
}

fn corners(v: &Value) -> Vec<Vector2<f64>> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|c| Vector2::new(c[0].as_f64().unwrap(), c[1].as_f64().unwrap()))
        .collect()
}

#[test]
fn our_detector_agrees_with_opencv_on_its_own_boards() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/aruco");
    for name in ["grid4x4_front", "grid4x4_oblique", "single6x6_turned"] {
        let meta: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{name}.json"))).unwrap(),
        )
        .unwrap();
        let img = GrayImage::read(&dir.join(format!("{name}.png"))).unwrap();
        let i = &meta["intrinsics"];
        let f = |k: &str| i[k].as_f64().unwrap();
        let intr = Intrinsics {
            width: f("width") as u32,
            height: f("height") as u32,
            fx: f("fx"),
            fy: f("fy"),
            cx: f("cx"),
            cy: f("cy"),
            distortion: [0.0; 5],
        };
        let layout: BoardLayout = serde_json::from_value(meta["layout"].clone()).unwrap();
        let dict = Dictionary::predefined(meta["dictionary"].as_str().unwrap()).unwrap();
        let det = ArucoDetector::new(dict, DetectorParams::default());
        let found = det.detect(&img);
        let mut ours: Vec<u32> = found.iter().map(|m| m.id).collect();
        let mut theirs: Vec<u32> = meta["opencv_ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        ours.sort();
        theirs.sort();
        assert_eq!(ours, theirs, "{name}: ids");
        let (mut our_worst, mut cv_worst) = (0.0f64, 0.0f64);
        for m in &found {
            let truth = corners(&meta["truth"]["corners_px"][m.id.to_string()]);
            let cv = corners(&meta["opencv_corners_px"][m.id.to_string()]);
            for ((o, c), t) in m.corners_px.iter().zip(&cv).zip(&truth) {
                our_worst = our_worst.max((o - t).norm());
                cv_worst = cv_worst.max((c - t).norm());
            }
        }
        eprintln!("{name}: worst corner error ours {our_worst:.3} px, OpenCV {cv_worst:.3} px");
        assert!(
            our_worst <= cv_worst.max(0.3),
            "{name}: ours {our_worst:.3} px, OpenCV {cv_worst:.3} px"
        );
        let truth = pose(&meta["truth"]);
        let p = estimate_board_pose(&layout, &found, &intr).unwrap();
        let cv = pose(&meta["opencv_pose"]);
        let e_mm = (p.t_c_m.translation.vector - truth.translation.vector).norm() * 1e3;
        let e_deg = p.t_c_m.rotation.angle_to(&truth.rotation).to_degrees();
        let cv_mm = (cv.translation.vector - truth.translation.vector).norm() * 1e3;
        let cv_deg = cv.rotation.angle_to(&truth.rotation).to_degrees();
        eprintln!(
            "{name}: pose error ours {e_mm:.3} mm {e_deg:.3} deg, OpenCV solvePnP {cv_mm:.3} mm {cv_deg:.3} deg"
        );
        assert!(
            e_mm < 1.5 && e_deg < 1.0,
            "{name}: {e_mm:.3} mm, {e_deg:.3} deg"
        );
    }
}
