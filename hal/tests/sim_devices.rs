//! Simulated arm, UGV and marker detector: speed limits, tags, watchdog, e-stop, noise model.

use hal::kinematics::dh::TM5_900_MAX_SPEED_DEG_S;
use hal::sim::views::look_at;
use hal::sim::{SimConfig, SimRig};
use hal::{Arm, ArmCommand, Ugv, UgvCommand, VehicleState};
use nalgebra::{Point3, Vector3};
use std::time::Duration;

fn ms(t: u64) -> Duration {
    Duration::from_millis(t)
}

#[test]
fn sim_arm_respects_speed_limits_and_reports_tags() {
    let cfg = SimConfig::default();
    let mut rig = SimRig::new(&cfg, 1);
    let arm = &mut rig.arm;
    arm.step(ms(0));
    let q0 = arm.state().unwrap().q_rad;
    let target = [0.5, -0.2, 1.0, -1.0, 1.2, 2.0];
    let frac = 0.5;
    arm.command(ArmCommand::MoveJoints {
        target_rad: target,
        speed_frac: frac,
        tag: 7,
    })
    .unwrap();
    let mut prev = q0;
    let mut peak = [0.0f64; 6];
    let mut done_at = None;
    for k in 1..20000u64 {
        arm.step(ms(k));
        let s = arm.state().unwrap();
        for i in 0..6 {
            let v = (s.q_rad[i] - prev[i]).abs() / 1e-3;
            peak[i] = peak[i].max(v);
            assert!(
                v <= TM5_900_MAX_SPEED_DEG_S[i].to_radians() * frac * (1.0 + 1e-6),
                "joint {i} at {v} rad/s"
            );
        }
        prev = s.q_rad;
        if s.completed_tag == 7 {
            done_at = Some(k);
            assert!(!s.moving);
            break;
        }
        assert!(s.moving);
    }
    assert!(done_at.is_some(), "motion never completed");
    assert_eq!(arm.state().unwrap().q_rad, target);
    // the limiting joint actually reached its speed cap (trapezoid, not a crawl)
    let cap_hit = (0..6).any(|i| peak[i] > 0.95 * TM5_900_MAX_SPEED_DEG_S[i].to_radians() * frac);
    assert!(cap_hit, "{peak:?}");
    // out-of-range targets and bad speeds are refused
    assert!(arm
        .command(ArmCommand::MoveJoints {
            target_rad: [0.0, 0.0, 3.0, 0.0, 0.0, 0.0],
            speed_frac: 0.5,
            tag: 8
        })
        .is_err());
    assert!(arm
        .command(ArmCommand::MoveJoints {
            target_rad: target,
            speed_frac: 0.0,
            tag: 8
        })
        .is_err());
}

#[test]
fn sim_arm_pause_resume_and_stop_and_clear() {
    let mut rig = SimRig::new(&SimConfig::default(), 1);
    let arm = &mut rig.arm;
    arm.step(ms(0));
    let q0 = arm.state().unwrap().q_rad;
    let mut t1 = q0;
    t1[0] += 1.0;
    arm.command(ArmCommand::MoveJoints {
        target_rad: t1,
        speed_frac: 0.2,
        tag: 1,
    })
    .unwrap();
    arm.command(ArmCommand::MoveJoints {
        target_rad: q0,
        speed_frac: 0.2,
        tag: 2,
    })
    .unwrap();
    for k in 1..=500 {
        arm.step(ms(k));
    }
    let mid = arm.state().unwrap().q_rad;
    assert!(mid[0] > q0[0]);
    arm.command(ArmCommand::Pause).unwrap();
    for k in 501..=1500 {
        arm.step(ms(k));
    }
    assert_eq!(arm.state().unwrap().q_rad, mid, "paused arm moved");
    assert!(!arm.state().unwrap().moving);
    arm.command(ArmCommand::Resume).unwrap();
    arm.step(ms(1600));
    assert!(arm.state().unwrap().q_rad[0] > mid[0]);
    arm.command(ArmCommand::StopAndClear).unwrap();
    let stopped = arm.state().unwrap().q_rad;
    for k in 1601..=8000 {
        arm.step(ms(k));
    }
    let s = arm.state().unwrap();
    assert_eq!(s.q_rad, stopped);
    assert_eq!(s.completed_tag, 0, "cleared motions must not complete");
    // the camera sees the true joints
    assert_eq!(rig.truth.shared.q_rad.read(), stopped);
}

#[test]
fn sim_ugv_needs_can_mode_drives_and_watchdog_stops_it() {
    let cfg = SimConfig::default();
    let mut rig = SimRig::new(&cfg, 1);
    let ugv = &mut rig.ugv;
    ugv.step(ms(0));
    assert!(ugv
        .command(UgvCommand::Motion {
            linear_mps: 0.3,
            angular_radps: 0.0
        })
        .is_err());
    ugv.command(UgvCommand::EnableCanControl).unwrap();
    ugv.command(UgvCommand::Motion {
        linear_mps: 0.3,
        angular_radps: 0.0,
    })
    .unwrap();
    for k in 1..=3000 {
        ugv.step(ms(k));
    }
    let fb = ugv.feedback().unwrap();
    assert!((fb.linear_mps - 0.3).abs() < 1e-9);
    // 0.6 s ramp at 0.5 m/s^2 then cruise: 0.09 + 0.3 * 2.4 = 0.81 m
    assert!((fb.odom_left_m - 0.81).abs() < 0.01, "{}", fb.odom_left_m);
    let x = ugv.pose_xy_yaw()[0];
    assert!((x - (cfg.ugv.start_xy_yaw[0] + 0.81)).abs() < 0.01);
    // the link dies: the vehicle keeps the command for 500 ms, then stops
    ugv.set_link_stalled(true);
    for k in 3001..=3450 {
        ugv.step(ms(k));
    }
    assert!((ugv.feedback().unwrap().linear_mps - 0.3).abs() < 1e-9);
    for k in 3451..=4200 {
        ugv.step(ms(k));
    }
    assert_eq!(
        ugv.feedback().unwrap().linear_mps,
        0.0,
        "watchdog did not stop the UGV"
    );
    assert_eq!(ugv.watchdog_trips(), 1);
    // e-stop latches until released and cleared
    ugv.set_link_stalled(false);
    ugv.command(UgvCommand::Motion {
        linear_mps: 0.3,
        angular_radps: 0.0,
    })
    .unwrap();
    for k in 4201..=5500 {
        ugv.step(ms(k));
    }
    assert!(ugv.feedback().unwrap().linear_mps > 0.29);
    ugv.inject_estop(true);
    ugv.step(ms(5501));
    let fb = ugv.feedback().unwrap();
    assert_eq!(fb.vehicle_state, VehicleState::EStop);
    assert_eq!(fb.linear_mps, 0.0);
    ugv.command(UgvCommand::ClearErrors).unwrap();
    ugv.step(ms(5600));
    assert_eq!(ugv.feedback().unwrap().vehicle_state, VehicleState::EStop);
    ugv.inject_estop(false);
    ugv.command(UgvCommand::ClearErrors).unwrap();
    ugv.step(ms(5700));
    assert_eq!(ugv.feedback().unwrap().vehicle_state, VehicleState::Normal);
}

/// Camera pose looking at a board from its −y side, pitched down 30°, at distance `d`.
fn board_view(rig: &SimRig, plant: usize, d: f64) -> nalgebra::Isometry3<f64> {
    let m = rig.truth.world.markers()[plant];
    let c = Point3::from(m.t_g_m.translation.vector);
    let eye = c + Vector3::new(
        0.0,
        -d * 30f64.to_radians().cos(),
        d * 30f64.to_radians().sin(),
    );
    look_at(&eye, &c, &Vector3::z())
}

#[test]
fn marker_noise_matches_the_configured_model() {
    let cfg = SimConfig::default();
    let mut rig = SimRig::new(&cfg, 9);
    // A board whose line of sight from both test views is clear (whether a leaf hides a board
    // from this fixed 30° view depends on the seeded plant geometry, not on the noise model).
    let mut probe = heapless::Vec::new();
    let plant = (0..cfg.world.slots_per_side)
        .find(|&i| {
            [1.1, 0.5].iter().all(|&d| {
                rig.markers
                    .detect_from(&board_view(&rig, i, d), ms(0), &mut probe);
                probe.iter().any(|m| m.id == i as u32 + 1)
            })
        })
        .expect("no aisle-side board is visible from the test views");
    for d in [1.1, 0.5] {
        let pose = board_view(&rig, plant, d);
        let truth = pose.inverse() * rig.truth.world.markers()[plant].t_g_m;
        let n = 2000;
        let mut samples = Vec::with_capacity(n);
        let mut rot = Vec::with_capacity(n);
        let mut out = heapless::Vec::new();
        for k in 0..n {
            rig.markers.detect_from(&pose, ms(k as u64), &mut out);
            let det = out
                .iter()
                .find(|m| m.id == plant as u32 + 1)
                .expect("board not detected");
            samples.push(det.t_c_m.translation.vector - truth.translation.vector);
            rot.push((det.t_c_m.rotation * truth.rotation.inverse()).scaled_axis());
        }
        // rotation noise: per-axis std of the error's scaled axis vs the configured model
        let sr = cfg.markers.sigma_rot_ref_rad * (d / cfg.markers.ref_distance_m).powi(2);
        for ax in 0..3 {
            let std = (rot.iter().map(|r| r[ax].powi(2)).sum::<f64>() / n as f64).sqrt();
            eprintln!(
                "plant {plant} d={d} rot axis {ax}: std/model = {:.4}",
                std / sr
            );
            assert!(
                (std / sr - 1.0).abs() < 0.1,
                "d={d} rot axis {ax}: {std} vs {sr}"
            );
        }
        let mean: Vector3<f64> = samples.iter().sum::<Vector3<f64>>() / n as f64;
        let sigma = rig.markers.sigma_pos_m(d);
        for ax in 0..3 {
            let var = samples
                .iter()
                .map(|s| (s[ax] - mean[ax]).powi(2))
                .sum::<f64>()
                / (n - 1) as f64;
            let std = var.sqrt();
            eprintln!(
                "plant {plant} d={d} pos axis {ax}: std/model = {:.4}",
                std / sigma
            );
            assert!(
                (std / sigma - 1.0).abs() < 0.1,
                "d={d} axis {ax}: std {std} vs model {sigma}"
            );
        }
        let bias = rig.markers.bias_m(plant, d);
        assert!((mean - bias).norm() < 4.0 * sigma / (n as f64).sqrt() * 3f64.sqrt());
    }
    // Table 7.7 calibration: ~2 mm far (1.1 m), ~0.4 mm close (0.5 m)
    assert!((rig.markers.sigma_pos_m(1.1) - 0.002).abs() < 1e-12);
    assert!((rig.markers.sigma_pos_m(0.5) - 0.0004).abs() < 0.00005);
}

#[test]
fn markers_need_to_face_the_camera_and_false_negatives_are_seeded() {
    let mut cfg = SimConfig::default();
    cfg.markers.false_negative_prob = 0.3;
    let mut rig = SimRig::new(&cfg, 4);
    let plant = 2;
    let mut out = heapless::Vec::new();
    // from below the foam plane the board faces away
    let m = rig.truth.world.markers()[plant];
    let c = Point3::from(m.t_g_m.translation.vector);
    let below = look_at(&(c + Vector3::new(0.0, -0.5, -0.1)), &c, &Vector3::z());
    rig.markers.detect_from(&below, ms(0), &mut out);
    assert!(out.iter().all(|d| d.id != m.id));
    let pose = board_view(&rig, plant, 0.6);
    let mut seen = 0;
    for k in 0..1000 {
        rig.markers.detect_from(&pose, ms(k), &mut out);
        seen += out.iter().filter(|d| d.id == m.id).count();
    }
    let rate = 1.0 - seen as f64 / 1000.0;
    assert!((rate - 0.3).abs() < 0.05, "false negative rate {rate}");
    // the registry is consistent: T_G_P = T_G_M * T_M_P
    let p = rig.truth.t_g_p(plant).unwrap();
    let q = m.t_g_m * m.t_m_p;
    assert!((p.translation.vector - q.translation.vector).norm() < 1e-12);
    assert!(p.rotation.angle_to(&q.rotation) < 1e-12);
}

#[test]
fn world_is_deterministic_per_seed() {
    let cfg = SimConfig::default();
    let a = hal::sim::SimWorld::new(&cfg.world, &cfg.plant, 21);
    let b = hal::sim::SimWorld::new(&cfg.world, &cfg.plant, 21);
    let c = hal::sim::SimWorld::new(&cfg.world, &cfg.plant, 22);
    assert_eq!(a.plants().len(), 14);
    for i in 0..a.plants().len() {
        assert_eq!(a.truth(i), b.truth(i));
    }
    assert_ne!(a.truth(0), c.truth(0));
}
