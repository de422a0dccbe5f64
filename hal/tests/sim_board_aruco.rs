//! The simulated world's boards are real ArUco markers: a colour image rendered from the world
//! (`SimDepthCamera::render_color_from`) is decoded by the production detector (`hal::aruco`)
//! and its board pose is the world's `T_C_M` within 1.5 mm / 0.5 deg, so the `hal = "real"`
//! camera path can walk the simulated row (`sim.camera_stream = "d435_frames"`,
//! `rt/tests/real_rig.rs`).

use hal::aruco::{estimate_board_pose, ArucoDetector, BoardLayout, DetectorParams, Dictionary};
use hal::sim::views::look_at;
use hal::sim::{d435_intrinsics, CameraMount, SimConfig, SimDepthCamera, SimShared, SimWorld};
use nalgebra::{Point3, Vector3};
use std::sync::Arc;

#[test]
fn rendered_boards_decode_with_the_world_pose() {
    let mut cfg = SimConfig::default();
    cfg.camera.width = 848;
    cfg.camera.height = 480;
    let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, 3));
    let shared = Arc::new(SimShared::new(cfg.arm.q_start_rad, cfg.ugv.start_xy_yaw));
    let mut cam = SimDepthCamera::new(
        world.clone(),
        shared,
        CameraMount::from_config(&cfg),
        &cfg.camera,
        1,
    );
    let intr = d435_intrinsics(&cfg.camera);
    let det = ArucoDetector::new(
        Dictionary::predefined(hal::sim::world::BOARD_DICTIONARY).unwrap(),
        DetectorParams::default(),
    );
    let (w, h) = (cfg.camera.width as usize, cfg.camera.height as usize);
    let mut rgb = vec![[0u8; 3]; w * h];
    let (mut boards, mut decoded) = (0, 0);
    for m in world.markers().iter().filter(|m| {
        world.plant(m.plant).is_some_and(|p| p.side == 0) // aisle side, seen from the lane
    }) {
        boards += 1;
        let c = Point3::from(m.t_g_m.translation.vector);
        // from the lane side (-y), above and in front, as the sweep sees it; a low leaf may
        // cover the board from one eye point, so three along the row
        for dx in [0.05, -0.08, 0.15] {
            let eye = c + Vector3::new(dx, -0.30, 0.28);
            let t_g_c = look_at(&eye, &c, &Vector3::z());
            cam.render_color_from(&t_g_c, &mut rgb, [96, 100, 104])
                .unwrap();
            let grey = hal::aruco::GrayImage::from_rgb(w, h, &rgb).unwrap();
            // SIM_BOARD_DUMP=DIR saves every rendered view as PGM
            if let Ok(d) = std::env::var("SIM_BOARD_DUMP") {
                std::fs::write(format!("{d}/board{}_{dx}.pgm", m.id), grey.to_pgm()).unwrap();
            }
            let found = det.detect(&grey);
            // every id read is a board of the world (no misread codes)
            for f in &found {
                assert!(world.marker(f.id).is_some(), "id {} is no board", f.id);
            }
            if !found.iter().any(|f| f.id == m.id) {
                continue;
            }
            let pose = estimate_board_pose(&BoardLayout::single(m.id, m.size_m), &found, &intr)
                .unwrap_or_else(|e| panic!("board {}: {e}", m.id));
            let truth = t_g_c.inverse() * m.t_g_m;
            let e_mm = (pose.t_c_m.translation.vector - truth.translation.vector).norm() * 1e3;
            let e_deg = pose.t_c_m.rotation.angle_to(&truth.rotation).to_degrees();
            eprintln!(
                "board {} from dx {dx}: {e_mm:.2} mm, {e_deg:.2} deg, rms {:.2} px",
                m.id, pose.rms_px
            );
            assert!(
                e_mm < 1.5 && e_deg < 0.5,
                "board {}: {e_mm:.2} mm {e_deg:.2} deg",
                m.id
            );
            decoded += 1;
            break;
        }
    }
    assert!(boards >= 4, "{boards} aisle-side boards");
    assert!(
        decoded + 1 >= boards,
        "{decoded} of {boards} boards decoded"
    );
}
