//! Replay camera: record simulated frames to a folder, play them back through DepthCamera.

use hal::replay::{parse_frames_csv, write_frame, FramesCsv, ReplayCamera};
use hal::sim::{view_pose, SimConfig, SimRig, View};
use hal::traits::DeviceError;
use hal::DepthCamera;
use nalgebra::Point3;
use std::time::Duration;

#[test]
fn recorded_sim_frames_replay_identically() {
    let mut cfg = SimConfig::default();
    cfg.camera.width = 160;
    cfg.camera.height = 90;
    let mut rig = SimRig::new(&cfg, 2);
    let dir = std::env::temp_dir().join(format!("phenobot_replay_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let n = rig.camera.max_points();
    let mut csv = FramesCsv::new();
    let mut recorded = Vec::new();
    for (k, view) in [View::HeadOn, View::Side, View::Top]
        .into_iter()
        .enumerate()
    {
        let mut pts = vec![Point3::origin(); n];
        let mut cols = vec![[0u8; 3]; n];
        let pose = view_pose(&rig.truth.world, 1, view).unwrap();
        let m = rig.camera.render_from(&pose, &mut pts, &mut cols).unwrap();
        pts.truncate(m);
        cols.truncate(m);
        let file = format!("frame_{k:03}.ply");
        write_frame(&dir, &file, &pts, &cols).unwrap();
        let q = [0.1 * k as f64, -0.5, 1.0, 0.0, 1.5, -0.25];
        csv.push(&file, 1.5 + k as f64, &q);
        recorded.push((pts, cols, q));
    }
    csv.write(&dir).unwrap();
    let intr = rig.intrinsics();
    let mut cam = ReplayCamera::open(&dir, intr, false).unwrap();
    assert_eq!(cam.len(), 3);
    let mut pts = vec![Point3::origin(); cam.max_points()];
    let mut cols = vec![[0u8; 3]; cam.max_points()];
    for (k, (p, c, q)) in recorded.iter().enumerate() {
        let meta = cam
            .capture(Duration::from_millis(k as u64), &mut pts, &mut cols)
            .unwrap();
        assert_eq!(meta.n_points, p.len());
        assert_eq!(&pts[..p.len()], &p[..]);
        assert_eq!(&cols[..p.len()], &c[..]);
        assert_eq!(cam.last_joints(), Some(*q));
        assert_eq!(cam.last_frame().unwrap().stamp_s, 1.5 + k as f64);
    }
    assert_eq!(
        cam.capture(Duration::ZERO, &mut pts, &mut cols),
        Err(DeviceError::NoData)
    );
    assert_eq!(cam.intrinsics(), intr);
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn bad_folders_are_typed_errors() {
    let intr = hal::sim::d435_intrinsics(&SimConfig::default().camera);
    assert!(
        ReplayCamera::open(std::path::Path::new("/nonexistent/phenobot"), intr, false).is_err()
    );
    assert!(parse_frames_csv("file,stamp_s,q1,q2,q3,q4,q5,q6\na.ply,1,2,3\n").is_err());
    assert!(parse_frames_csv("a.ply,x,0,0,0,0,0,0\n").is_err());
    assert!(parse_frames_csv("../a.ply,0,0,0,0,0,0,0\n").is_err());
    assert_eq!(
        parse_frames_csv("file,stamp_s,q1,q2,q3,q4,q5,q6\na.ply,1,0,0,0,0,0,0.5\n")
            .unwrap()
            .len(),
        1
    );
}
