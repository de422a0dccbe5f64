//! `mock-tm`: a TM5-900 peer (issue 7 "Mock peers") — Modbus TCP status server and Listen Node
//! TCP server over one simulated arm (motion queue at the vendor speed limits, FK pose published
//! to the registers with `hal::kinematics::Tm5Kinematics::fk`), with a scripted fault plan.
//!
//! Runs on its own thread (a current-thread tokio runtime); usable in-process through
//! [`MockTm::spawn`] or as the `mock-tm` binary.

pub mod arm_model;
mod listen_node;
mod modbus;
pub mod script;

use crate::fault_plan::{Fault, FaultEvent, FaultPlan, FaultSchedule};
use crate::stats::MockTmStats;
use crate::MockError;
use arm_model::{ArmModel, MotionRecord};
use hal::kinematics::Tm5Kinematics;
use hal::tm::registers::StatusBlock;
use hal::Joints;
use nalgebra::{Isometry3, Translation3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Mock TM configuration (TOML-able; every field has a default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MockTmConfig {
    /// Modbus TCP bind address (loopback only; port 0 = ephemeral).
    pub modbus_addr: SocketAddr,
    /// Listen Node bind address (loopback only; port 0 = ephemeral).
    pub listen_addr: SocketAddr,
    /// Modbus unit id the server answers.
    pub unit_id: u8,
    /// Initial joints, degrees.
    pub q0_deg: [f64; 6],
    /// Tool centre point in the flange frame, mm (registers 7025-7036).
    pub tool_offset_mm: [f64; 3],
    /// Motion model step, ms (the registers refresh at this rate).
    pub sim_period_ms: u64,
    /// The TMflow project is running (discrete input 7202) at start.
    pub project_running: bool,
    /// The flow sits in the Listen Node at start (else `$TMSCT` gets CPERR F1).
    pub in_listen_node: bool,
    /// Also push `$TMSTA,..,01,TAG,true` when a QueueTag completes (besides answering queries).
    pub push_tag_notifications: bool,
    /// Listen Node name reported by `$TMSTA` 00.
    pub listen_node_name: String,
}

impl Default for MockTmConfig {
    fn default() -> Self {
        MockTmConfig {
            modbus_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            listen_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            unit_id: 1,
            q0_deg: [0.0; 6],
            tool_offset_mm: [0.0; 3],
            sim_period_ms: 4,
            project_running: true,
            in_listen_node: true,
            push_tag_notifications: false,
            listen_node_name: "Listen1".to_string(),
        }
    }
}

impl MockTmConfig {
    pub fn validate(&self) -> Result<(), MockError> {
        for (key, a) in [
            ("modbus_addr", self.modbus_addr),
            ("listen_addr", self.listen_addr),
        ] {
            if !a.ip().is_loopback() {
                return Err(MockError::Config(format!(
                    "{key} = {a}: the mock binds loopback addresses only"
                )));
            }
        }
        if !(1..=100).contains(&self.sim_period_ms) {
            return Err(MockError::Config(format!(
                "sim_period_ms = {}: must be in 1..=100",
                self.sim_period_ms
            )));
        }
        Ok(())
    }
}

/// How the mock answered one `$TMSCT`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScriptOutcome {
    Ok,
    Error,
    Cperr(u8),
    /// Executed, but the reply was swallowed by a drop fault.
    ReplyDropped,
    /// Executed, the reply was damaged.
    ReplyCorrupted,
}

/// One received `$TMSCT` (the mock's audit trail).
#[derive(Clone, Debug, PartialEq)]
pub struct ScriptRecord {
    /// Since the mock started.
    pub t: Duration,
    pub id: String,
    pub script: String,
    pub outcome: ScriptOutcome,
}

/// State shared by the mock's tasks.
#[derive(Debug)]
pub(crate) struct TmShared {
    pub arm: ArmModel,
    pub status: StatusBlock,
    pub project_running: bool,
    pub in_listen_node: bool,
    /// Controller error flag set by the handle.
    pub error_latched: bool,
    /// Error bit as published (latched or an `arm_error` fault).
    pub error_now: bool,
    /// Coils 7104, 7105.
    pub coils: [bool; 2],
    pub scripts: Vec<ScriptRecord>,
    /// PTP motions queued, per `$TMSCT` script id (a duplicate shows as a count > 1).
    pub motions_by_script: BTreeMap<u32, u32>,
    /// PTP motions queued by scripts carrying `QueueTag(tag)`, per tag.
    pub motions_by_tag: BTreeMap<u32, u32>,
}

fn status_of(kin: &Tm5Kinematics, tool: &Isometry3<f64>, q: &Joints) -> StatusBlock {
    let pose = |t: &Isometry3<f64>| -> [f32; 6] {
        let p = t.translation.vector * 1000.0;
        // TM reports rx, ry, rz with R = Rz(rz) Ry(ry) Rx(rx).
        let (rx, ry, rz) = t.rotation.euler_angles();
        [
            p.x as f32,
            p.y as f32,
            p.z as f32,
            rx.to_degrees() as f32,
            ry.to_degrees() as f32,
            rz.to_degrees() as f32,
        ]
    };
    let flange = kin.fk(q);
    StatusBlock {
        pose_flange: pose(&flange),
        joints_deg: q.map(|v| v.to_degrees() as f32),
        pose_tool: pose(&(flange * tool)),
    }
}

/// Spawner of mock TM peers.
#[derive(Debug)]
pub struct MockTm;

/// Optional in-process extras (not TOML): where the true joints are mirrored.
#[derive(Clone, Debug, Default)]
pub struct MockTmExtras {
    /// Every model step writes the true joints to `q_rad` (the loopback rig's simulated camera
    /// and marker detector look through the mock arm). The mock is then its only writer.
    pub sim_shared: Option<Arc<hal::sim::SimShared>>,
}

/// A running mock TM. Dropping it shuts the mock down.
#[derive(Debug)]
pub struct MockTmHandle {
    pub modbus_addr: SocketAddr,
    pub listen_addr: SocketAddr,
    pub stats: Arc<MockTmStats>,
    pub faults: Arc<FaultSchedule>,
    shared: Arc<Mutex<TmShared>>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

fn bind(addr: SocketAddr) -> Result<std::net::TcpListener, MockError> {
    let l = std::net::TcpListener::bind(addr).map_err(|source| MockError::Bind { addr, source })?;
    l.set_nonblocking(true)
        .map_err(|source| MockError::Bind { addr, source })?;
    Ok(l)
}

impl MockTm {
    /// Binds both servers (so the addresses are known on return) and starts the mock thread.
    pub fn spawn(cfg: MockTmConfig, plan: FaultPlan) -> Result<MockTmHandle, MockError> {
        Self::spawn_with(cfg, plan, MockTmExtras::default())
    }

    /// [`MockTm::spawn`] with in-process extras.
    pub fn spawn_with(
        cfg: MockTmConfig,
        plan: FaultPlan,
        extras: MockTmExtras,
    ) -> Result<MockTmHandle, MockError> {
        cfg.validate()?;
        plan.validate()
            .map_err(|e| MockError::Config(e.to_string()))?;
        let modbus_l = bind(cfg.modbus_addr)?;
        let listen_l = bind(cfg.listen_addr)?;
        let modbus_addr = modbus_l.local_addr().map_err(MockError::Io)?;
        let listen_addr = listen_l.local_addr().map_err(MockError::Io)?;
        let start = Instant::now();
        let faults = Arc::new(FaultSchedule::new(&plan, start));
        let stats = Arc::new(MockTmStats::default());
        let kin = Tm5Kinematics::default();
        let tool = Isometry3::from_parts(
            Translation3::new(
                cfg.tool_offset_mm[0] * 1e-3,
                cfg.tool_offset_mm[1] * 1e-3,
                cfg.tool_offset_mm[2] * 1e-3,
            ),
            nalgebra::UnitQuaternion::identity(),
        );
        let q0 = cfg.q0_deg.map(f64::to_radians);
        let shared = Arc::new(Mutex::new(TmShared {
            arm: ArmModel::new(q0),
            status: status_of(&kin, &tool, &q0),
            project_running: cfg.project_running,
            in_listen_node: cfg.in_listen_node,
            error_latched: false,
            error_now: false,
            coils: [false; 2],
            scripts: Vec::new(),
            motions_by_script: BTreeMap::new(),
            motions_by_tag: BTreeMap::new(),
        }));
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .map_err(MockError::Io)?;
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let (tag_tx, _) = tokio::sync::broadcast::channel(64);
        let ln_ctx = listen_node::LnCtx {
            shared: shared.clone(),
            faults: faults.clone(),
            stats: stats.clone(),
            start,
            name: cfg.listen_node_name.clone(),
            tag_events: tag_tx.clone(),
            push_tags: cfg.push_tag_notifications,
        };
        let (sh, fa, st) = (shared.clone(), faults.clone(), stats.clone());
        let period = Duration::from_millis(cfg.sim_period_ms);
        let unit_id = cfg.unit_id;
        let thread = std::thread::Builder::new()
            .name("mock-tm".into())
            .spawn(move || {
                rt.block_on(async move {
                    let modbus = tokio::spawn(modbus::serve(
                        modbus_l,
                        sh.clone(),
                        fa.clone(),
                        st,
                        unit_id,
                        std::future::pending(),
                    ));
                    let ln = tokio::spawn(listen_node::serve(listen_l, ln_ctx));
                    let sim = tokio::spawn(sim_loop(
                        sh,
                        fa,
                        kin,
                        tool,
                        period,
                        tag_tx,
                        extras.sim_shared,
                    ));
                    let _ = stop_rx.await;
                    modbus.abort();
                    ln.abort();
                    sim.abort();
                });
                // Dropping the runtime cancels every connection task.
                drop(rt);
            })
            .map_err(MockError::Io)?;
        Ok(MockTmHandle {
            modbus_addr,
            listen_addr,
            stats,
            faults,
            shared,
            stop: Some(stop_tx),
            thread: Some(thread),
        })
    }
}

async fn sim_loop(
    shared: Arc<Mutex<TmShared>>,
    faults: Arc<FaultSchedule>,
    kin: Tm5Kinematics,
    tool: Isometry3<f64>,
    period: Duration,
    tags: tokio::sync::broadcast::Sender<u32>,
    mirror: Option<Arc<hal::sim::SimShared>>,
) {
    let mut tick = tokio::time::interval(period);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last = Instant::now();
    loop {
        tick.tick().await;
        let now = Instant::now();
        let dt = now - last;
        last = now;
        let arm_error = faults
            .active(now, |f| matches!(f, Fault::ArmError))
            .is_some();
        let done = {
            let mut g = shared.lock().unwrap_or_else(|e| e.into_inner());
            g.arm.step(dt);
            let q = g.arm.joints();
            g.status = status_of(&kin, &tool, &q);
            if let Some(m) = &mirror {
                m.q_rad.write(q);
            }
            g.error_now = g.error_latched || arm_error;
            g.arm.drain_completed_tags()
        };
        for t in done {
            let _ = tags.send(t);
        }
    }
}

impl MockTmHandle {
    fn lock(&self) -> std::sync::MutexGuard<'_, TmShared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }
    /// The instant fault-plan times are measured from.
    pub fn started_at(&self) -> Instant {
        self.faults.start()
    }
    pub fn joints_rad(&self) -> Joints {
        self.lock().arm.joints()
    }
    pub fn moving(&self) -> bool {
        self.lock().arm.moving()
    }
    pub fn paused(&self) -> bool {
        self.lock().arm.paused()
    }
    pub fn completed_tag(&self) -> u32 {
        self.lock().arm.completed_tag()
    }
    pub fn queue_len(&self) -> usize {
        self.lock().arm.queue_len()
    }
    /// Every motion the arm started, in order.
    pub fn motions(&self) -> Vec<MotionRecord> {
        self.lock().arm.motions().to_vec()
    }
    /// PTP motions queued per `$TMSCT` script id (only executed scripts appear).
    pub fn motions_by_script(&self) -> BTreeMap<u32, u32> {
        self.lock().motions_by_script.clone()
    }
    /// PTP motions queued per `QueueTag` of their script (only executed scripts appear).
    pub fn motions_by_tag(&self) -> BTreeMap<u32, u32> {
        self.lock().motions_by_tag.clone()
    }
    /// Script ids and tags whose motion was queued more than once (empty = no duplicate).
    pub fn duplicated_motions(&self) -> Vec<(&'static str, u32, u32)> {
        let g = self.lock();
        let by_id = g.motions_by_script.iter().map(|(k, v)| ("script", *k, *v));
        let by_tag = g.motions_by_tag.iter().map(|(k, v)| ("tag", *k, *v));
        by_id.chain(by_tag).filter(|(_, _, n)| *n > 1).collect()
    }
    /// Every `$TMSCT` received, in order.
    pub fn scripts(&self) -> Vec<ScriptRecord> {
        self.lock().scripts.clone()
    }
    /// Latches (or clears) the controller error bit (discrete input 7201).
    pub fn set_error(&self, on: bool) {
        self.lock().error_latched = on;
    }
    pub fn set_project_running(&self, on: bool) {
        let mut g = self.lock();
        g.project_running = on;
        if on {
            g.in_listen_node = true;
        }
    }
    /// Adds a fault active from now; returns the activation instant.
    pub fn inject(&self, ev: FaultEvent) -> Instant {
        self.faults.inject_now(ev).1
    }
    /// Stops the mock and waits for its thread.
    pub fn shutdown(mut self) {
        self.stop_now();
    }
    fn stop_now(&mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for MockTmHandle {
    fn drop(&mut self) {
        self.stop_now();
    }
}
