//! The production `hal = "real"` rig: without the camera present the run is refused with the
//! missing V4L2 node named, before the TM5-900 driver connects (a listener on 127.0.0.1
//! standing in for the controller sees no connection) and before anything moves; against the
//! mock peers it runs a mission with a still camera; and its camera side (`hal = "loopback"`
//! with `sim.camera_stream = "d435_frames"`) phenotypes a simulated plant from D435 frames
//! rendered from the simulated world.

mod common;

use rt::config::{load, HalKind};
use rt::rig::RigError;
use rt::run::{run, RunError, RunRequest};
use std::net::TcpListener;
use std::time::Duration;

#[test]
fn a_missing_d435_refuses_the_run_before_any_driver_connects() {
    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/tm5-900-real.toml"
    ));
    let mut cfg = load(path).unwrap();
    assert_eq!(cfg.hal, HalKind::Real);
    let tm = TcpListener::bind("127.0.0.1:0").unwrap();
    tm.set_nonblocking(true).unwrap();
    let addr = tm.local_addr().unwrap();
    cfg.tm.modbus_addr = addr;
    cfg.tm.listen_node_addr = addr;
    let dir = common::out_dir("real-no-camera");
    cfg.camera.d435.color_device = dir.join("no-video-colour");
    cfg.camera.d435.depth_device = dir.join("no-video-depth");
    let r = run(RunRequest::new(cfg, dir.clone()), Box::new(|_: &str| {}));
    match r {
        Err(RunError::Rig(RigError::Camera(msg))) => {
            assert!(msg.contains("no-video-colour"), "{msg}")
        }
        Err(e) => panic!("expected a camera error, got {e}"),
        Ok(_) => panic!("a run without a camera must not start"),
    }
    std::thread::sleep(Duration::from_millis(100));
    assert!(
        tm.accept().is_err(),
        "the arm driver must not connect when the camera is missing"
    );
}

/// The last logged value of a driver's counter (0 when never logged).
fn last_counter(records: &[rt::flightlog::Record], driver: &str, name: &str) -> u64 {
    records
        .iter()
        .filter_map(|r| match r {
            rt::flightlog::Record::DriverCounters(d) if d.driver == driver => {
                d.counters.iter().find(|c| c.0 == name).map(|c| c.1)
            }
            _ => None,
        })
        .next_back()
        .unwrap_or(0)
}

/// Frames played forever at a fixed period (a camera looking at a still scene).
struct Still {
    frame: Vec<u8>,
    period: Duration,
}

impl hal::d435::FrameStream for Still {
    fn describe(&self) -> String {
        "still scene".into()
    }
    fn frame_bytes(&self) -> usize {
        self.frame.len()
    }
    fn next(&mut self, _t: Duration, out: &mut [u8]) -> Result<(), hal::d435::StreamError> {
        std::thread::sleep(self.period);
        out.copy_from_slice(&self.frame);
        Ok(())
    }
}

/// The production `hal = "real"` rig (`real_rig_on`: the D435 path, the ArUco thread, the TM5-900
/// driver, the UGV link over cannelloni) against the hil_tests mock peers on 127.0.0.1 and a
/// camera that sees a still scene: the registered board 0.4 m ahead in the colour stream and a
/// grey wall in the depth stream. The mission drives, stops at the board, sweeps, averages the
/// ArUco thread's poses, relocates and ends the row with the plant's status recorded (~25 s of
/// real time). Stage 1 captures are not reached here (the still board puts the plant sideways);
/// the depth path is covered in `hal/tests/d435_streams.rs`.
#[test]
fn the_real_rig_runs_a_mission_against_mock_peers_and_a_still_camera() {
    use hal::aruco::render::{render_board, Scene};
    use hil_tests::{FaultPlan, MockTm, MockTmConfig, MockUgv, MockUgvConfig};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use rt::config::CanTransportKind;
    use rt::flightlog::FlightLogReader;

    let path = std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/tm5-900-real.toml"
    ));
    let mut cfg = load(path).unwrap();
    let q0 = cfg.safety.travel_pose_deg;
    let tm = MockTm::spawn(
        MockTmConfig {
            q0_deg: q0,
            ..Default::default()
        },
        FaultPlan::default(),
    )
    .unwrap();
    let ugv = MockUgv::spawn(MockUgvConfig::default(), FaultPlan::default()).unwrap();
    cfg.tm.modbus_addr = tm.modbus_addr;
    cfg.tm.listen_node_addr = tm.listen_addr;
    cfg.can.transport = CanTransportKind::Cannelloni;
    cfg.can.cannelloni_local = "127.0.0.1:0".parse().unwrap();
    cfg.can.cannelloni_remote = ugv.addr.unwrap();
    cfg.executor.rt.sched_fifo = false;
    cfg.executor.rt.mlockall = false;
    cfg.executor.rt.rt_cpus = vec![];
    cfg.executor.rt.other_cpus = vec![];
    cfg.mission.max_plants = 1;
    cfg.mission.max_duration_s = 60;
    cfg.mission.row_length_m = 0.6;
    // a small camera keeps rendering and conversion quick
    cfg.camera.intrinsics.width = 424;
    cfg.camera.intrinsics.height = 240;
    cfg.camera.intrinsics.fx = 206.3;
    cfg.camera.intrinsics.fy = 205.6;
    cfg.camera.intrinsics.cx = 211.9;
    cfg.camera.intrinsics.cy = 119.8;
    cfg.camera.intrinsics.distortion = [0.0; 5];
    cfg.camera.d435.depth_intrinsics.width = 212;
    cfg.camera.d435.depth_intrinsics.height = 120;
    cfg.camera.d435.depth_intrinsics.fx = 105.0;
    cfg.camera.d435.depth_intrinsics.fy = 105.0;
    cfg.camera.d435.depth_intrinsics.cx = 106.0;
    cfg.camera.d435.depth_intrinsics.cy = 60.0;
    let board = cfg.markers[0].board.unwrap();
    let dict = cfg.camera.aruco.detector().unwrap().dictionary;
    let t_c_m = Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 0.4),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI + 0.2, 0.1, 0.0),
    );
    let grey = render_board(
        &dict,
        &board,
        &cfg.camera.intrinsics.to_hal(),
        &t_c_m,
        &Scene::default(),
    );
    let yuyv: Vec<u8> = grey.data.iter().flat_map(|&g| [g, 128]).collect();
    let wall_mm = 600u16.to_le_bytes();
    let z16: Vec<u8> = (0..212 * 120).flat_map(|_| wall_mm).collect();

    let dir = common::out_dir("real-rig-still");
    let mut req = RunRequest::new(cfg, dir);
    req.rig_factory = Some(Box::new(move |cfg, clock| {
        let colour = Still {
            frame: yuyv,
            period: Duration::from_millis(33),
        };
        let depth = Still {
            frame: z16,
            period: Duration::from_millis(33),
        };
        let d435 = rt::real_rig::d435_on(cfg, clock.clone(), colour, depth)?;
        let mut rig = rt::real_rig::real_rig_on(cfg, clock, d435)?;
        rig.guards.push(Box::new((tm, ugv)));
        Ok(rig)
    }));
    let res = run(req, Box::new(|l: &str| eprintln!("{l}"))).expect("the mission runs to its end");
    let all = FlightLogReader::read_all(&res.log_path).unwrap();
    assert!(all.errors.is_empty(), "{:?}", all.errors);
    let last = |driver: &str, name: &str| last_counter(&all.records, driver, name);
    eprintln!(
        "aruco frames {} with boards {}, d435 colour {} depth {}, plants {:?}",
        last("aruco", "frames"),
        last("aruco", "frames_with_boards"),
        last("d435", "color_frames"),
        last("d435", "depth_frames"),
        res.records
            .iter()
            .map(|r| format!("{:?}", r.status))
            .collect::<Vec<_>>()
    );
    assert!(
        last("d435", "color_frames") > 0,
        "colour frames reached the hub"
    );
    assert!(
        last("aruco", "frames_with_boards") > 0,
        "the board was decoded and posed"
    );
    // one plant, localised from the ArUco thread's poses (not `no_marker` / `not_seen`); with a
    // still camera the board's frame turns with the arm, so the plant lies sideways and its
    // head-on views are out of reach: that is recorded as the plant's status and the row ends
    assert_eq!(res.records.len(), 1);
    let status = format!("{:?}", res.records[0].status);
    assert!(
        !status.contains("NoMarker") && !status.contains("NotSeen"),
        "{status}"
    );
    assert!(
        all.records
            .iter()
            .any(|r| matches!(r, rt::flightlog::Record::Summary(_))),
        "the flight log closed normally"
    );
}

/// `hal = "loopback"` with `sim.camera_stream = "d435_frames"` (the user-facing mode): the real
/// drivers against the mock peers, and the camera side of `hal = "real"` — the D435's YUYV /
/// Z16 frames rendered from the simulated greenhouse at the pose the mocks hold
/// (`hil_tests::sim_d435`), the production colour thread and Z16 -> cloud conversion
/// (`hal::d435`), the production ArUco thread decoding the board from the rendered pixels (the
/// world draws it as a DICT_4X4_50 marker) on the drive and the sweep. The plant must be
/// phenotyped and its height agree with the world's truth; the ArUco thread and the D435 path
/// must have done the work (their counters in the flight log).
#[test]
fn the_real_camera_path_phenotypes_a_simulated_plant() {
    use rt::config::{ClockKind, SimCameraStream};
    use rt::flightlog::FlightLogReader;

    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/loopback.toml");
    let mut cfg = load(file).unwrap();
    assert_eq!((cfg.hal, cfg.clock), (HalKind::Loopback, ClockKind::Real));
    cfg.sim.camera_stream = SimCameraStream::D435Frames;
    // every colour frame is a render of the world: 15 fps keeps that to a fraction of a core
    // (the ArUco thread detects at 2 x detection_hz = 6 Hz either way)
    cfg.camera.fps = 15;
    // the thesis's sweep (~4.8 deg/s over 180 deg) is 37 s of each marker search; at 3x the
    // ArUco thread still sees the board in ~20 frames of the sweep, and CI waits a minute less
    cfg.localization.sweep_speed_frac = 0.09;
    cfg.sim.seed = 2;
    cfg.mission.max_plants = 1;
    // RR_CLOUDS=1 keeps the run's PLY clouds (under target/tmp) for a look at what was measured
    cfg.mission.write_clouds = std::env::var("RR_CLOUDS").is_ok();
    cfg.executor.rt.sched_fifo = false;
    cfg.executor.rt.mlockall = false;
    cfg.watchdogs.ugv_feedback.limit_ms = 400;
    cfg.watchdogs.arm_state.limit_ms = 1000;
    cfg.executor.bare_sleep_baseline_ticks = 200;
    cfg.validate()
        .expect("loopback.toml with d435_frames is valid");
    let dir = common::out_dir("real-camera-path");
    let t0 = std::time::Instant::now();
    let res = run(
        RunRequest::new(cfg, dir),
        Box::new(|l: &str| eprintln!("{l}")),
    )
    .expect("the mission runs to its end");
    let all = FlightLogReader::read_all(&res.log_path).unwrap();
    assert!(all.errors.is_empty(), "{:?}", all.errors);
    let last = |driver: &str, name: &str| last_counter(&all.records, driver, name);
    let p = &res.report.plants[0];
    let truth = p
        .truth
        .as_ref()
        .expect("the simulated world's truth")
        .height_m;
    eprintln!(
        "{:.1} s: aruco frames {} with boards {}, d435 colour {} depth {}; plant {:?} height \
         {:?} truth {truth:.3}, nodes {:?}, eta {:?} -> {:?}, T_B_P {:?}",
        t0.elapsed().as_secs_f64(),
        last("aruco", "frames"),
        last("aruco", "frames_with_boards"),
        last("d435", "color_frames"),
        last("d435", "depth_frames"),
        p.status,
        p.height_m,
        p.nodes,
        p.eta_sp_stage1,
        p.eta_sp_final,
        p.t_b_p,
    );
    assert!(
        last("aruco", "frames_with_boards") >= 10,
        "the board was decoded and posed"
    );
    assert!(
        last("d435", "depth_frames") >= 3,
        "Stage 1 captured through the D435 path"
    );
    assert_eq!(res.report.plants.len(), 1);
    assert_eq!(
        p.status,
        rt::report::PlantOutcome::Done,
        "the plant is phenotyped"
    );
    // the plant frame from the averaged ArUco poses is upright (the simulated arm and UGV
    // carry no kinematic error by default): a wrong board pose would tilt it
    let t = p.t_b_p.expect("T_B_P");
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        t[6], t[3], t[4], t[5],
    ));
    let tilt_deg = (q * nalgebra::Vector3::z())
        .z
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    // Measured over 12 runs: 0.1-0.4 deg after the usual two relocations, 0.62 deg once when the
    // first stop needed none (a busier machine, a different closer view of the one 10 cm
    // marker); a wrong corner order, colour intrinsics or extrinsic tilts it by degrees.
    assert!(tilt_deg < 1.0, "plant frame tilted {tilt_deg:.2} deg");
    // Heights measured here (2-core VM, 5 runs): 0.6067, 0.6076, 0.6082, 0.6087 m and once
    // 0.671 m for the world's 0.607 m — a leaf of the far-side plant above this one's top that
    // the neighbour-leaf rule kept in that run's cloud (the Stage-1 views see it at 0.659 m in
    // every run; real-time stop positions change the cloud a little). With the 3x sweep (6 runs):
    // 0.6052-0.6089 m and once 0.633 m. So the bound catches a
    // broken camera path (depth scale, frames, board pose), not the segmentation's accuracy,
    // which the simulated rows measure (rt/tests/sim_row.rs).
    let h = p.height_m.unwrap();
    assert!(
        (h - truth).abs() <= 0.08,
        "height {h:.3} m vs the world's {truth:.3} m"
    );
    // the D435 path carries no organ labels: no organ accuracy, no visible-node truth (the
    // pool's label buffers are never written by it)
    assert_eq!(p.organ_accuracy, None);
    assert_eq!(p.truth.as_ref().and_then(|t| t.nodes_seen), None);
    assert_eq!(res.report.ended, "end_of_row");
}
