//! `phenotool aruco` on a saved camera image of an OpenCV-drawn board, with the real-hardware
//! config template's registry: the registered board in view is found with all its markers and
//! its pose is accepted; a bad board option is a clear error.

use std::process::Command;

fn phenotool() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_phenotool"));
    c.current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."));
    c
}

#[test]
fn registered_board_in_a_saved_image_is_found_and_posed() {
    let out = phenotool()
        .args([
            "aruco",
            "hal/tests/fixtures/aruco/grid4x4_oblique.png",
            "--config",
            "config/tm5-900-real.toml",
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let ids: Vec<u64> = v["markers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["id"].as_u64().unwrap())
        .collect();
    assert_eq!(ids, vec![6, 7, 8, 9, 10, 11]);
    let poses = v["board_poses"].as_array().unwrap();
    assert_eq!(poses.len(), 1, "{poses:?}");
    assert_eq!(poses[0]["board"], "marker 2 (row1-slot2)");
    assert_eq!(poses[0]["markers"], 6);
    assert_eq!(poses[0]["accepted"], true);
    // the fixture's true pose: 0.45 m in front (the template's distortion differs a little
    // from the undistorted fixture, so a few millimetres)
    let z = poses[0]["xyz_m"][2].as_f64().unwrap();
    assert!((z - 0.45).abs() < 0.005, "z {z}");
}

#[test]
fn a_malformed_board_option_is_refused_with_the_format() {
    let out = phenotool()
        .args([
            "aruco",
            "hal/tests/fixtures/aruco/grid4x4_oblique.png",
            "--board",
            "3,2,0.03",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("MARKERS_X,MARKERS_Y,MARKER_LENGTH_M,SEPARATION_M,FIRST_ID"),
        "{err}"
    );
}

#[test]
fn d435_snap_without_the_camera_names_the_missing_node() {
    let root = concat!(env!("CARGO_MANIFEST_DIR"), "/..");
    let template = std::fs::read_to_string(format!("{root}/config/tm5-900-real.toml")).unwrap();
    let cfg = template
        .replace("/dev/video4", "/nonexistent/phenobot-colour")
        .replace("/dev/video0", "/nonexistent/phenobot-depth");
    let dir = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("d435-snap-test");
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("real.toml");
    std::fs::write(&path, cfg).unwrap();
    let out = phenotool()
        .args(["d435", "snap", "--config"])
        .arg(&path)
        .arg("--out")
        .arg(dir.join("snap"))
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/phenobot-colour"), "{err}");
    assert!(
        !dir.join("snap").exists(),
        "nothing written without a camera"
    );
}
