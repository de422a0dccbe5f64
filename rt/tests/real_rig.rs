//! The production `hal = "real"` rig: without the camera present the run is refused with the
//! missing V4L2 node named, before the TM5-900 driver connects (a listener on 127.0.0.1
//! standing in for the controller sees no connection) and before anything moves; against the
//! mock peers it runs a mission with a still camera, and phenotypes a simulated plant through
//! the D435 / ArUco path with frames rendered from the simulated world.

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

/// The production `hal = "real"` rig walks a simulated plant with nothing simulated above the
/// camera's bytes: the D435's YUYV and Z16 frames are rendered from the simulated greenhouse at
/// the pose the mock peers hold (`hil_tests::sim_d435`), the board is found by the production
/// ArUco thread in the rendered pixels (the world draws it as a DICT_4X4_50 marker) during the
/// drive and the sweep, the closer view's poses are averaged, Stage 1 / Stage 2 captures go
/// through the production Z16 -> cloud conversion, and the arm and UGV are the real drivers
/// against the mocks on 127.0.0.1 (which move the simulated world's arm and UGV). The plant
/// must be phenotyped, and its height must agree with the simulated world's truth.
#[test]
fn the_real_rig_phenotypes_a_simulated_plant_through_its_camera_path() {
    use hil_tests::mock_tm::{MockTm, MockTmConfig, MockTmExtras};
    use hil_tests::mock_ugv::{MockUgv, MockUgvConfig, MockUgvExtras};
    use hil_tests::sim_d435::{SimD435Stream, SimStreamKind};
    use hil_tests::FaultPlan;
    use rt::config::{CanTransportKind, ClockKind, PoseConfig};
    use rt::flightlog::FlightLogReader;
    use std::sync::Arc;

    let file = concat!(env!("CARGO_MANIFEST_DIR"), "/../config/loopback.toml");
    let mut cfg = load(file).unwrap();
    cfg.hal = HalKind::Real;
    assert_eq!(cfg.clock, ClockKind::Real);
    cfg.sim.seed = 2;
    cfg.mission.max_plants = 1;
    cfg.mission.write_clouds = false;
    cfg.executor.rt.sched_fifo = false;
    cfg.executor.rt.mlockall = false;
    cfg.watchdogs.ugv_feedback.limit_ms = 400;
    cfg.watchdogs.arm_state.limit_ms = 1000;
    cfg.executor.bare_sleep_baseline_ticks = 200;
    // the simulated world behind the mocks, and the true camera mount the frames are rendered
    // through (the config carries the nominal hand-eye, as on the robot)
    let sim = rt::setup::hal_sim_config(&cfg);
    let world = Arc::new(hal::sim::SimWorld::new(
        &sim.world,
        &sim.plant,
        cfg.sim.seed,
    ));
    let mount = hal::sim::CameraMount::from_config(&sim);
    let shared = Arc::new(hal::sim::SimShared::new(
        sim.arm.q_start_rad,
        sim.ugv.start_xy_yaw,
    ));
    let tm = MockTm::spawn_with(
        MockTmConfig {
            q0_deg: sim.arm.q_start_rad.map(f64::to_degrees),
            unit_id: cfg.tm.modbus_unit_id,
            ..Default::default()
        },
        FaultPlan::default(),
        MockTmExtras {
            sim_shared: Some(shared.clone()),
        },
    )
    .unwrap();
    let ugv = MockUgv::spawn_with(
        MockUgvConfig {
            start_xy_yaw: sim.ugv.start_xy_yaw,
            ..Default::default()
        },
        FaultPlan::default(),
        MockUgvExtras {
            sim_shared: Some(shared.clone()),
        },
    )
    .unwrap();
    cfg.tm.modbus_addr = tm.modbus_addr;
    cfg.tm.listen_node_addr = tm.listen_addr;
    cfg.can.transport = CanTransportKind::Cannelloni;
    cfg.can.cannelloni_local = "127.0.0.1:0".parse().unwrap();
    cfg.can.cannelloni_remote = ugv.addr.unwrap();

    // the camera as the simulated one: its resolution and intrinsics for both streams
    let intr = hal::sim::d435_intrinsics(&sim.camera);
    let ic = rt::config::IntrinsicsConfig {
        width: intr.width,
        height: intr.height,
        fx: intr.fx,
        fy: intr.fy,
        cx: intr.cx,
        cy: intr.cy,
        distortion: [0.0; 5],
    };
    cfg.camera.intrinsics = ic;
    cfg.camera.d435.depth_intrinsics = ic;
    cfg.camera.t_ccolor_cdepth = PoseConfig::IDENTITY;
    cfg.camera.d435.depth_scale_m = 0.001;
    cfg.camera.d435.depth_range_m = [sim.camera.min_range_m, sim.camera.max_range_m];
    cfg.camera.aruco.dictionary = hal::sim::world::BOARD_DICTIONARY.into();
    // every colour frame is a render of the world: 15 fps keeps that to a fraction of a core
    // (the ArUco thread detects at 2 x detection_hz = 6 Hz either way)
    cfg.camera.fps = 15;
    let iso_pose = |t: &nalgebra::Isometry3<f64>| {
        let q = t.rotation.coords;
        PoseConfig {
            xyz_m: t.translation.vector.into(),
            rpy_deg: None,
            quat_xyzw: Some([q.x, q.y, q.z, q.w]),
        }
    };
    cfg.camera.t_f_c = iso_pose(&mount.t_f_c_nominal);
    // the registry as a grower would write it: the aisle-side boards in driving order
    let mut aisle: Vec<_> = world.plants().iter().filter(|p| p.side == 0).collect();
    aisle.sort_by(|a, b| a.t_g_p.translation.x.total_cmp(&b.t_g_p.translation.x));
    let plant = aisle[0].clone();
    let m = *world.marker(plant.marker_id).unwrap();
    cfg.markers = vec![rt::config::MarkerEntry {
        id: m.id,
        plant: "plant_00".into(),
        t_m_p: iso_pose(&m.t_m_p),
        t_m_mprime: PoseConfig::IDENTITY,
        board: Some(hal::aruco::BoardLayout::single(m.id, m.size_m)),
    }];
    cfg.pools.frame_capacity_points = intr.width * intr.height;
    cfg.validate()
        .expect("the real-rig config of the simulated row is valid");
    let truth = rt::rig::PlantTruthSummary {
        marker_id: m.id,
        plant_index: 0,
        height_m: plant.truth.height_m,
        nodes: plant.truth.node_count,
        leaf_count: plant.truth.leaf_count,
    };

    let dir = common::out_dir("real-rig-sim-camera");
    let mut req = RunRequest::new(cfg, dir);
    let cam_cfg = sim.camera.clone();
    let world_r = world.clone();
    req.rig_factory = Some(Box::new(move |cfg, clock| {
        let world = world_r;
        let stream = |kind, seed| {
            SimD435Stream::new(
                kind,
                world.clone(),
                shared.clone(),
                mount.clone(),
                &cam_cfg,
                cfg.camera.fps,
                seed,
            )
        };
        let colour = stream(SimStreamKind::Colour, 11);
        let depth = stream(SimStreamKind::Depth, 12);
        let d435 = rt::real_rig::d435_on(cfg, clock.clone(), colour, depth)?;
        let mut rig = rt::real_rig::real_rig_on(cfg, clock, d435)?;
        rig.truth = vec![truth];
        rig.guards.push(Box::new((tm, ugv)));
        Ok(rig)
    }));
    let t0 = std::time::Instant::now();
    let res = run(req, Box::new(|l: &str| eprintln!("{l}"))).expect("the mission runs to its end");
    let all = FlightLogReader::read_all(&res.log_path).unwrap();
    assert!(all.errors.is_empty(), "{:?}", all.errors);
    let last = |driver: &str, name: &str| last_counter(&all.records, driver, name);
    let p = &res.report.plants[0];
    eprintln!(
        "{:.1} s: aruco frames {} with boards {}, d435 colour {} depth {}; plant {:?} height {:?} \
         truth {:.3}, nodes {:?}, eta {:?} -> {:?}, viewpoints {:?}",
        t0.elapsed().as_secs_f64(),
        last("aruco", "frames"),
        last("aruco", "frames_with_boards"),
        last("d435", "color_frames"),
        last("d435", "depth_frames"),
        p.status,
        p.height_m,
        plant.truth.height_m,
        p.nodes,
        p.eta_sp_stage1,
        p.eta_sp_final,
        p.viewpoints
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
    let h = p.height_m.unwrap();
    assert!(
        (h - plant.truth.height_m).abs() <= 0.02,
        "height {h:.3} m vs the world's {:.3} m",
        plant.truth.height_m
    );
    assert_eq!(res.report.ended, "end_of_row");
}
