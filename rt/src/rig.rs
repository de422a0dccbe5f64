//! Hardware selection (`hal = "sim" | "real" | "loopback"`): builds the devices the rt thread
//! and the camera thread talk to. `sim` builds the simulated greenhouse row of `hal::sim` (issue
//! 5); its marker registry comes from the simulated world (the boards it mounted), and its frames
//! carry per-point ground-truth organ labels in the label channel (evaluation only).
//! `loopback` ([`crate::loopback_rig`]) puts the real drivers between the mission and mock
//! peers that move the same simulated world; `real` ([`crate::real_rig`]) opens the D435, the ArUco
//! thread and the drivers of the robot itself.

use crate::camera_thread::FrameSource;
use crate::mission::params::{RegistryEntry, MAX_MARKERS};
use hal::sim::{
    CameraMount, SimArm, SimDepthCamera, SimMarkerDetector, SimShared, SimUgv, SimWorld,
};
use hal::traits::DeviceError;
use hal::{Arm, DepthCamera, FrameMeta, MarkerDetector, Ugv};
use nalgebra::Isometry3;
use planner::Cloud;
use std::sync::Arc;
use std::time::Duration;

/// Why a rig could not be built.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    #[error("camera: {0}")]
    Camera(String),
    #[error("driver: {0}")]
    Driver(String),
    #[error("the simulated world has no plant on the aisle side")]
    NoPlants,
    #[error("loopback rig: {0}")]
    Loopback(String),
}

/// Ground truth of one simulated plant (for the report's comparison).
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct PlantTruthSummary {
    pub marker_id: u32,
    pub plant_index: usize,
    pub height_m: f64,
    pub nodes: usize,
    pub leaf_count: usize,
}

/// The devices of one run.
pub struct Rig {
    pub arm: Box<dyn Arm>,
    pub ugv: Box<dyn Ugv>,
    pub detector: Box<dyn MarkerDetector>,
    pub camera: Box<dyn FrameSource>,
    pub registry: heapless::Vec<RegistryEntry, MAX_MARKERS>,
    /// Names of the plants (index = `RegistryEntry::plant_name_index`).
    pub plant_names: Vec<String>,
    /// Hand-eye the control process uses (sim: the nominal one of the mount).
    pub t_f_c: Isometry3<f64>,
    pub truth: Vec<PlantTruthSummary>,
    pub frame_points: usize,
    /// Driver counter sources (logged as `DriverCounters` records).
    pub counters: Vec<CounterSource>,
    /// Things that must outlive the run (the in-process mock peers of `hal = "loopback"`).
    pub guards: Vec<Box<dyn Send>>,
}

/// A named driver whose cumulative counters can be read from any thread.
pub struct CounterSource {
    pub driver: String,
    pub read: Box<dyn Fn() -> Vec<(String, u64)> + Send>,
}

impl std::fmt::Debug for CounterSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CounterSource")
            .field("driver", &self.driver)
            .finish()
    }
}

/// `(name, value)` pairs of a flat, serialisable counter snapshot.
pub fn counter_pairs(stats: &impl serde::Serialize) -> Vec<(String, u64)> {
    match serde_json::to_value(stats) {
        Ok(serde_json::Value::Object(m)) => m
            .into_iter()
            .filter_map(|(k, v)| v.as_u64().map(|n| (k, n)))
            .collect(),
        _ => Vec::new(),
    }
}

/// The simulated camera as a frame source that also writes ground-truth labels/instances.
pub struct SimCameraSource {
    cam: SimDepthCamera,
}

impl FrameSource for SimCameraSource {
    fn capture_into(&mut self, at: Duration, frame: &mut Cloud) -> Result<FrameMeta, DeviceError> {
        let cap = frame.limit().unwrap_or(self.cam.max_points());
        let mut res: Result<FrameMeta, DeviceError> = Err(DeviceError::NoData);
        let cam = &mut self.cam;
        frame.fill_with(cap, |pts, cols| {
            res = cam.capture(at, pts, cols);
            res.as_ref().map_or(0, |m| m.n_points)
        });
        let truth = self.cam.last_truth();
        if let Some(l) = frame.labels_mut() {
            for (o, t) in l.iter_mut().zip(truth.iter()) {
                *o = t.class as u8;
            }
        }
        if let Some(ins) = frame.instances_mut() {
            for (o, t) in ins.iter_mut().zip(truth.iter()) {
                *o = t.instance_id();
            }
        }
        res
    }
}

/// Builds the simulated rig from the hal sim config and a seed.
pub fn sim_rig(sim: &hal::sim::SimConfig, seed: u64, max_plants: usize) -> Result<Rig, RigError> {
    let shared = Arc::new(SimShared::new(sim.arm.q_start_rad, sim.ugv.start_xy_yaw));
    sim_rig_on(sim, seed, max_plants, shared)
}

/// [`sim_rig`] around a given [`SimShared`] (the loopback rig lets the mock peers move it).
pub fn sim_rig_on(
    sim: &hal::sim::SimConfig,
    seed: u64,
    max_plants: usize,
    shared: Arc<SimShared>,
) -> Result<Rig, RigError> {
    let world = Arc::new(SimWorld::new(&sim.world, &sim.plant, seed));
    sim_rig_in(sim, world, seed, max_plants, shared)
}

/// [`sim_rig_on`] in a world already built from `sim` and `seed` (the loopback rig also
/// renders the D435's frames from it).
pub fn sim_rig_in(
    sim: &hal::sim::SimConfig,
    world: Arc<SimWorld>,
    seed: u64,
    max_plants: usize,
    shared: Arc<SimShared>,
) -> Result<Rig, RigError> {
    let mount = CameraMount::from_config(sim);
    let arm = SimArm::new(shared.clone(), &sim.arm);
    let ugv = SimUgv::new(shared.clone(), &sim.ugv);
    let cam = SimDepthCamera::new(
        world.clone(),
        shared.clone(),
        mount.clone(),
        &sim.camera,
        seed ^ 0x0CA3,
    );
    let intr = cam.intrinsics();
    let frame_points = cam.max_points();
    let detector = SimMarkerDetector::new(
        world.clone(),
        shared.clone(),
        mount.clone(),
        &sim.markers,
        intr,
        sim.camera.min_range_m,
        seed ^ 0x3A4C,
    );
    let mut registry = heapless::Vec::new();
    let mut names = Vec::new();
    let mut truth = Vec::new();
    // Aisle-side plants in driving order (+x).
    let mut aisle: Vec<_> = world
        .plants()
        .iter()
        .enumerate()
        .filter(|(_, p)| p.side == 0)
        .collect();
    aisle.sort_by(|a, b| a.1.t_g_p.translation.x.total_cmp(&b.1.t_g_p.translation.x));
    for (i, p) in aisle.into_iter().take(max_plants.min(MAX_MARKERS)) {
        let Some(m) = world.marker(p.marker_id) else {
            continue;
        };
        let _ = registry.push(RegistryEntry {
            marker_id: m.id,
            plant_name_index: names.len() as u16,
            t_m_p: m.t_m_p,
            t_m_mprime: Isometry3::identity(),
        });
        names.push(format!("plant_{i:02}"));
        truth.push(PlantTruthSummary {
            marker_id: m.id,
            plant_index: i,
            height_m: p.truth.height_m,
            nodes: p.truth.node_count,
            leaf_count: p.truth.leaf_count,
        });
    }
    if registry.is_empty() {
        return Err(RigError::NoPlants);
    }
    Ok(Rig {
        arm: Box::new(arm),
        ugv: Box::new(ugv),
        detector: Box::new(detector),
        camera: Box::new(SimCameraSource { cam }),
        registry,
        plant_names: names,
        t_f_c: mount.t_f_c_nominal,
        truth,
        frame_points,
        counters: Vec::new(),
        guards: Vec::new(),
    })
}
