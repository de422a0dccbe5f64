//! One simulated rig: the four devices sharing one world and one live state, plus the ground
//! truth handle for scoring (issue 5 "SimRig"). Build with [`SimRig::new`], hand the devices to
//! the control process (`into_parts`) and keep the [`SimTruth`] for evaluation.

use super::arm::SimArm;
use super::camera::{d435_intrinsics, SimDepthCamera};
use super::config::SimConfig;
use super::marker::SimMarkerDetector;
use super::mount::CameraMount;
use super::plant::PlantTruth;
use super::shared::SimShared;
use super::ugv::SimUgv;
use super::world::{MarkerEntry, PlantInstance, SimWorld};
use crate::types::Intrinsics;
use nalgebra::Isometry3;
use std::sync::Arc;

/// Read-only access to the world's ground truth and the live true state.
#[derive(Clone)]
pub struct SimTruth {
    pub world: Arc<SimWorld>,
    pub shared: Arc<SimShared>,
    pub mount: CameraMount,
}

impl SimTruth {
    pub fn plants(&self) -> &[PlantInstance] {
        self.world.plants()
    }
    pub fn truth(&self, plant: usize) -> Option<&PlantTruth> {
        self.world.truth(plant)
    }
    /// Marker registry `id -> plant, T_M_P` (ALGORITHMS.md §3.13).
    pub fn marker_registry(&self) -> &[MarkerEntry] {
        self.world.markers()
    }
    pub fn t_g_p(&self, plant: usize) -> Option<Isometry3<f64>> {
        self.world.plant(plant).map(|p| p.t_g_p)
    }
    /// Current true arm base pose `T_G_B = T_G_U * T_U_B`.
    pub fn t_g_b(&self) -> Isometry3<f64> {
        self.shared.t_g_u() * self.mount.t_u_b
    }
    /// Current true `T_B_P` of a plant (what marker localization should find).
    pub fn t_b_p(&self, plant: usize) -> Option<Isometry3<f64>> {
        Some(self.t_g_b().inverse() * self.t_g_p(plant)?)
    }
    /// Nominal hand-eye `T_F_C` the control process should be configured with.
    pub fn t_f_c_nominal(&self) -> Isometry3<f64> {
        self.mount.t_f_c_nominal
    }
    /// Current true camera pose in `{G}`.
    pub fn t_g_c(&self) -> Isometry3<f64> {
        self.mount
            .t_g_c_true(&self.shared.t_g_u(), &self.shared.q_rad.read())
    }
}

/// The four simulated devices plus the truth handle.
pub struct SimRig {
    pub arm: SimArm,
    pub ugv: SimUgv,
    pub camera: SimDepthCamera,
    pub markers: SimMarkerDetector,
    pub truth: SimTruth,
}

impl SimRig {
    /// Builds the world and the devices for `seed` (deterministic: same config + seed + same
    /// call sequence gives identical outputs).
    pub fn new(cfg: &SimConfig, seed: u64) -> SimRig {
        let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, seed));
        Self::with_world(cfg, world, seed)
    }

    /// Devices on an existing world (e.g. shared by several runs).
    pub fn with_world(cfg: &SimConfig, world: Arc<SimWorld>, seed: u64) -> SimRig {
        let shared = Arc::new(SimShared::new(cfg.arm.q_start_rad, cfg.ugv.start_xy_yaw));
        let mount = CameraMount::from_config(cfg);
        let arm = SimArm::new(shared.clone(), &cfg.arm);
        let ugv = SimUgv::new(shared.clone(), &cfg.ugv);
        let camera = SimDepthCamera::new(
            world.clone(),
            shared.clone(),
            mount.clone(),
            &cfg.camera,
            seed,
        );
        let markers = SimMarkerDetector::new(
            world.clone(),
            shared.clone(),
            mount.clone(),
            &cfg.markers,
            d435_intrinsics(&cfg.camera),
            cfg.camera.min_range_m,
            seed,
        );
        SimRig {
            arm,
            ugv,
            camera,
            markers,
            truth: SimTruth {
                world,
                shared,
                mount,
            },
        }
    }

    pub fn intrinsics(&self) -> Intrinsics {
        crate::traits::DepthCamera::intrinsics(&self.camera)
    }

    /// Steps the arm and the UGV to `now` (the camera and detector are evaluated on demand).
    pub fn step(&mut self, now: std::time::Duration) {
        use crate::traits::{Arm, Ugv};
        self.arm.step(now);
        self.ugv.step(now);
    }

    pub fn into_parts(self) -> (SimArm, SimUgv, SimDepthCamera, SimMarkerDetector, SimTruth) {
        (self.arm, self.ugv, self.camera, self.markers, self.truth)
    }
}
