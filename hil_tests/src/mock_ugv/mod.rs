//! `mock-ugv`: an AgileX protocol-V2 UGV peer (issue 7 "Mock peers") over cannelloni UDP (or a
//! SocketCAN interface such as `vcan0` when present). Frames and datagrams are built and parsed
//! with `hal::ugv::agilex` and `hal::ugv::cannelloni` (issue 4):
//!
//! - 0x421 control mode (standby / CAN), 0x441 clear errors, 0x111 motion commands, accepted
//!   only in CAN mode and in the normal vehicle state; the vehicle stops itself when no 0x111
//!   arrived for `watchdog_ms` (500 ms).
//! - Every `feedback_period_ms` (20 ms): 0x211 system state (rolling count), 0x221 motion
//!   state, 0x311 odometry, from the [`drive`] model, in one cannelloni datagram.
//! - Faults on [`Channel::Can`]: stall (no feedback), disconnect (peer dies: silent, deaf, and
//!   back in standby with zero speed when it returns), drop / delay / corrupt feedback
//!   datagrams (wrong DLC, unknown id, bad version, bad length, truncated, garbage); e-stop
//!   and error bits windows.
//!
//! Feedback goes to `peer_addr`, or (when unset) to the source of the newest datagram.

pub mod drive;

use crate::fault_plan::{Channel, Corruption, Fault, FaultEvent, FaultPlan, FaultSchedule};
use crate::stats::MockUgvStats;
use crate::MockError;
use drive::{DriveParams, DriveState};
use hal::ugv::agilex::{
    AgxMessage, DecodeError, Motion, Odometry, SystemState, VehicleStateCode, MODE_CAN,
    MODE_STANDBY,
};
use hal::ugv::cannelloni;
use hal::ugv::frame::CanFrame;
use hal::ugv::transport::CanTransport;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

/// Mock UGV configuration (TOML-able; every field has a default).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MockUgvConfig {
    /// cannelloni UDP bind address (loopback only; port 0 = ephemeral).
    pub bind_addr: SocketAddr,
    /// Where feedback goes; `None` = the sender of the newest datagram.
    pub peer_addr: Option<SocketAddr>,
    /// Use this SocketCAN interface (e.g. `vcan0`) instead of UDP.
    pub socketcan_iface: Option<String>,
    pub feedback_period_ms: u64,
    /// Vehicle-side command watchdog (protocol: 500 ms).
    pub watchdog_ms: u64,
    pub battery_v: f64,
    /// Start in CAN control mode (the real vehicle starts in standby).
    pub start_in_can_mode: bool,
    /// Initial pose in the greenhouse frame `{G}`: x m, y m, yaw rad.
    pub start_xy_yaw: [f64; 3],
    pub drive: DriveParams,
}

impl Default for MockUgvConfig {
    fn default() -> Self {
        MockUgvConfig {
            bind_addr: SocketAddr::from(([127, 0, 0, 1], 0)),
            peer_addr: None,
            socketcan_iface: None,
            feedback_period_ms: 20,
            watchdog_ms: 500,
            battery_v: 26.4,
            start_in_can_mode: false,
            start_xy_yaw: [0.0; 3],
            drive: DriveParams::default(),
        }
    }
}

impl MockUgvConfig {
    pub fn validate(&self) -> Result<(), MockError> {
        if !self.bind_addr.ip().is_loopback() {
            return Err(MockError::Config(format!(
                "bind_addr = {}: the mock binds loopback addresses only",
                self.bind_addr
            )));
        }
        if let Some(p) = self.peer_addr {
            if !p.ip().is_loopback() {
                return Err(MockError::Config(format!(
                    "peer_addr = {p}: loopback addresses only"
                )));
            }
        }
        if !(1..=1000).contains(&self.feedback_period_ms) {
            return Err(MockError::Config(format!(
                "feedback_period_ms = {}: must be in 1..=1000",
                self.feedback_period_ms
            )));
        }
        if self.watchdog_ms == 0 {
            return Err(MockError::Config("watchdog_ms must be >= 1".into()));
        }
        Ok(())
    }
}

/// One 0x111 the vehicle received (the mock's audit trail).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionCmdRecord {
    /// Arrival, since the mock started.
    pub t: Duration,
    /// Arrival instant (for latency measurements).
    pub at: Instant,
    pub linear_mps: f64,
    pub angular_radps: f64,
    /// The vehicle obeyed it (CAN mode, normal state, alive).
    pub accepted: bool,
}

/// Vehicle snapshot for tests.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UgvSnapshot {
    pub vehicle_state: VehicleStateCode,
    pub control_mode: u8,
    pub error_bits: u16,
    pub cmd_linear_mps: f64,
    pub cmd_angular_radps: f64,
    pub drive: DriveState,
    pub rolling_count: u8,
    pub alive: bool,
}

#[derive(Debug)]
struct UgvShared {
    mode: u8,
    state: VehicleStateCode,
    latched_error_bits: u16,
    latched_estop: bool,
    error_bits: u16,
    cmd: (f64, f64),
    last_cmd: Option<Instant>,
    drive: DriveState,
    rolling: u8,
    alive: bool,
    commands: Vec<MotionCmdRecord>,
}

enum Bus {
    Udp {
        sock: UdpSocket,
        fixed_peer: Option<SocketAddr>,
        peer: Option<SocketAddr>,
        seq: u8,
    },
    Can(Box<dyn CanTransport>),
}

/// Spawner of mock UGVs.
#[derive(Debug)]
pub struct MockUgv;

/// Optional in-process extras (not TOML).
#[derive(Clone, Debug, Default)]
pub struct MockUgvExtras {
    /// Every tick writes the true pose to `ugv_xy_yaw` (the loopback rig's simulated camera
    /// rides on the mock vehicle). The mock is then its only writer.
    pub sim_shared: Option<Arc<hal::sim::SimShared>>,
}

/// A running mock UGV. Dropping it shuts the mock down.
#[derive(Debug)]
pub struct MockUgvHandle {
    /// The cannelloni UDP address (the driver's remote); `None` on SocketCAN.
    pub addr: Option<SocketAddr>,
    pub stats: Arc<MockUgvStats>,
    pub faults: Arc<FaultSchedule>,
    shared: Arc<Mutex<UgvShared>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl MockUgv {
    pub fn spawn(cfg: MockUgvConfig, plan: FaultPlan) -> Result<MockUgvHandle, MockError> {
        Self::spawn_with(cfg, plan, MockUgvExtras::default())
    }

    /// [`MockUgv::spawn`] with in-process extras.
    pub fn spawn_with(
        cfg: MockUgvConfig,
        plan: FaultPlan,
        extras: MockUgvExtras,
    ) -> Result<MockUgvHandle, MockError> {
        cfg.validate()?;
        plan.validate()
            .map_err(|e| MockError::Config(e.to_string()))?;
        let (bus, addr) = match &cfg.socketcan_iface {
            Some(iface) => {
                let t = hal::ugv::transport::SocketCan::open(iface).map_err(|e| {
                    MockError::Config(format!("socketcan interface {iface} unavailable: {e}"))
                })?;
                (Bus::Can(Box::new(t)), None)
            }
            None => {
                let sock = UdpSocket::bind(cfg.bind_addr).map_err(|source| MockError::Bind {
                    addr: cfg.bind_addr,
                    source,
                })?;
                let a = sock.local_addr().map_err(MockError::Io)?;
                (
                    Bus::Udp {
                        sock,
                        fixed_peer: cfg.peer_addr,
                        peer: cfg.peer_addr,
                        seq: 0,
                    },
                    Some(a),
                )
            }
        };
        let start = Instant::now();
        let faults = Arc::new(FaultSchedule::new(&plan, start));
        let stats = Arc::new(MockUgvStats::default());
        let shared = Arc::new(Mutex::new(UgvShared {
            mode: if cfg.start_in_can_mode {
                MODE_CAN
            } else {
                MODE_STANDBY
            },
            state: VehicleStateCode::Normal,
            latched_error_bits: 0,
            latched_estop: false,
            error_bits: 0,
            cmd: (0.0, 0.0),
            last_cmd: None,
            drive: DriveState {
                x_m: cfg.start_xy_yaw[0],
                y_m: cfg.start_xy_yaw[1],
                yaw_rad: cfg.start_xy_yaw[2],
                ..DriveState::default()
            },
            rolling: 0,
            alive: true,
            commands: Vec::new(),
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let mut peer = Peer {
            cfg,
            bus,
            start,
            faults: faults.clone(),
            stats: stats.clone(),
            shared: shared.clone(),
            delayed: VecDeque::new(),
            mirror: extras.sim_shared,
        };
        let stop2 = stop.clone();
        let thread = std::thread::Builder::new()
            .name("mock-ugv".into())
            .spawn(move || peer.run(&stop2))
            .map_err(MockError::Io)?;
        Ok(MockUgvHandle {
            addr,
            stats,
            faults,
            shared,
            stop,
            thread: Some(thread),
        })
    }
}

struct Peer {
    cfg: MockUgvConfig,
    bus: Bus,
    start: Instant,
    faults: Arc<FaultSchedule>,
    stats: Arc<MockUgvStats>,
    shared: Arc<Mutex<UgvShared>>,
    /// Delayed feedback datagrams (release instant, bytes).
    delayed: VecDeque<(Instant, Vec<u8>)>,
    mirror: Option<Arc<hal::sim::SimShared>>,
}

fn is_dead(f: &Fault) -> bool {
    matches!(
        f,
        Fault::Disconnect {
            channel: Channel::Can
        }
    )
}

impl Peer {
    fn lock(&self) -> std::sync::MutexGuard<'_, UgvShared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn run(&mut self, stop: &AtomicBool) {
        let period = Duration::from_millis(self.cfg.feedback_period_ms);
        let mut next_tick = Instant::now() + period;
        let mut last_tick = Instant::now();
        let mut buf = [0u8; 2048];
        while !stop.load(Ordering::Acquire) {
            let now = Instant::now();
            let wait = next_tick
                .saturating_duration_since(now)
                .min(Duration::from_millis(5))
                .max(Duration::from_micros(200));
            self.receive(wait, &mut buf);
            let now = Instant::now();
            self.release_delayed(now);
            if now >= next_tick {
                let dt = now - last_tick;
                last_tick = now;
                self.tick(now, dt);
                next_tick += period;
                if next_tick < now {
                    let late = now - next_tick;
                    let skipped = 1 + late.as_nanos() / period.as_nanos();
                    self.stats.feedback_periods_skipped.add(skipped as u64);
                    next_tick = now + period;
                }
            }
        }
    }

    fn receive(&mut self, wait: Duration, buf: &mut [u8]) {
        let mut frames: Vec<Result<CanFrame, ()>> = Vec::new();
        match &mut self.bus {
            Bus::Udp {
                sock,
                fixed_peer,
                peer,
                ..
            } => {
                let _ = sock.set_read_timeout(Some(wait));
                let Ok((n, from)) = sock.recv_from(buf) else {
                    return;
                };
                self.stats.datagrams_rx.inc();
                if fixed_peer.is_none() {
                    *peer = Some(from);
                }
                match cannelloni::decode_datagram(&buf[..n]) {
                    Err(_) => {
                        self.stats.datagrams_bad.inc();
                        return;
                    }
                    Ok((_h, it)) => {
                        for r in it {
                            frames.push(r.map_err(|_| ()));
                        }
                    }
                }
            }
            Bus::Can(t) => match t.recv(wait) {
                Ok(Some(f)) => frames.push(Ok(f)),
                Ok(None) => return,
                Err(_) => frames.push(Err(())),
            },
        }
        let now = Instant::now();
        let dead = self.faults.active(now, is_dead).is_some();
        for f in frames {
            let Ok(f) = f else {
                self.stats.datagrams_bad.inc();
                continue;
            };
            self.stats.frames_rx.inc();
            match AgxMessage::decode(&f) {
                Ok(m) if dead => self.record_while_dead(m, now),
                Ok(m) => self.handle(m, now),
                Err(DecodeError::UnknownId(_)) => self.stats.frames_unknown.inc(),
                Err(_) => self.stats.datagrams_bad.inc(),
            }
        }
    }

    /// A dead vehicle obeys nothing, but the audit trail keeps what was sent to it.
    fn record_while_dead(&mut self, m: AgxMessage, now: Instant) {
        if let AgxMessage::MotionCommand(mc) = m {
            self.stats.motion_cmds.inc();
            let t = now - self.start;
            self.lock().commands.push(MotionCmdRecord {
                t,
                at: now,
                linear_mps: mc.linear_mps(),
                angular_radps: mc.angular_radps(),
                accepted: false,
            });
        }
    }

    fn handle(&mut self, m: AgxMessage, now: Instant) {
        let t = now - self.start;
        let stats = self.stats.clone();
        let mut g = self.lock();
        match m {
            AgxMessage::ModeCommand(b) => {
                stats.mode_cmds.inc();
                if b == MODE_CAN {
                    g.mode = MODE_CAN;
                } else if b == MODE_STANDBY {
                    g.mode = MODE_STANDBY;
                    g.cmd = (0.0, 0.0);
                }
            }
            AgxMessage::ClearErrors(_) => {
                stats.clear_error_cmds.inc();
                g.latched_error_bits = 0;
            }
            AgxMessage::MotionCommand(mc) => {
                stats.motion_cmds.inc();
                let accepted = g.mode == MODE_CAN && g.state == VehicleStateCode::Normal;
                let (v, w) = (mc.linear_mps(), mc.angular_radps());
                if accepted {
                    g.cmd = (v, w);
                    g.last_cmd = Some(now);
                } else if !mc.is_zero() {
                    stats.motion_cmds_ignored.inc();
                }
                g.commands.push(MotionCmdRecord {
                    t,
                    at: now,
                    linear_mps: v,
                    angular_radps: w,
                    accepted,
                });
            }
            // Feedback ids sent to the vehicle: ignore (another node's traffic).
            _ => {}
        }
    }

    fn tick(&mut self, now: Instant, dt: Duration) {
        let dead = self.faults.active(now, is_dead).is_some();
        let estop_fault = self
            .faults
            .active(now, |f| matches!(f, Fault::EStop))
            .is_some();
        let fault_bits = match self
            .faults
            .active(now, |f| matches!(f, Fault::ErrorBits { .. }))
        {
            Some(Fault::ErrorBits { bits }) => bits,
            _ => 0,
        };
        let params = self.cfg.drive;
        let watchdog = Duration::from_millis(self.cfg.watchdog_ms);
        let battery_dv = (self.cfg.battery_v * 10.0).round().clamp(0.0, 65535.0) as u16;
        let stats = self.stats.clone();
        let (sys, motion, odo) = {
            let mut g = self.lock();
            if dead {
                // Powered off: stops, forgets CAN mode and its rolling count.
                g.alive = false;
                g.mode = MODE_STANDBY;
                g.cmd = (0.0, 0.0);
                g.last_cmd = None;
                g.drive.linear_mps = 0.0;
                g.drive.angular_radps = 0.0;
                g.rolling = 0;
                return self.stall_tick();
            }
            g.alive = true;
            g.error_bits = g.latched_error_bits | fault_bits;
            g.state = if estop_fault || g.latched_estop {
                VehicleStateCode::EStop
            } else if g.error_bits != 0 {
                VehicleStateCode::Exception
            } else {
                VehicleStateCode::Normal
            };
            if g.state != VehicleStateCode::Normal {
                g.cmd = (0.0, 0.0);
            }
            if let Some(last) = g.last_cmd {
                if now - last > watchdog && g.cmd != (0.0, 0.0) {
                    g.cmd = (0.0, 0.0);
                    stats.watchdog_trips.inc();
                }
            }
            let (v, w) = g.cmd;
            g.drive.step(&params, v, w, dt.as_secs_f64());
            if let Some(m) = &self.mirror {
                m.ugv_xy_yaw
                    .write([g.drive.x_m, g.drive.y_m, g.drive.yaw_rad]);
            }
            let sys = SystemState {
                vehicle_state: g.state,
                control_mode: g.mode,
                battery_dv,
                error_bits: g.error_bits,
                rolling_count: g.rolling,
            };
            g.rolling = g.rolling.wrapping_add(1);
            let motion = Motion::from_si(g.drive.linear_mps, g.drive.angular_radps);
            let odo = Odometry {
                left_mm: (g.drive.odom_left_m * 1000.0).round() as i32,
                right_mm: (g.drive.odom_right_m * 1000.0).round() as i32,
            };
            (sys, motion, odo)
        };
        if self
            .faults
            .active(now, |f| {
                matches!(
                    f,
                    Fault::Stall {
                        channel: Channel::Can
                    }
                )
            })
            .is_some()
        {
            return self.stall_tick();
        }
        let mut frames = vec![
            AgxMessage::SystemState(sys).encode(),
            AgxMessage::MotionState(motion).encode(),
            AgxMessage::Odometry(odo).encode(),
        ];
        let fault = self.faults.take(Channel::Can, now, |f| {
            matches!(f, Fault::Drop { .. } | Fault::Corrupt { .. })
        });
        let mut post: Option<Corruption> = None;
        match fault {
            Some(Fault::Drop { .. }) => {
                self.stats.feedback_dropped.inc();
                return;
            }
            Some(Fault::Corrupt { corruption, .. }) => {
                self.stats.feedback_corrupted.inc();
                match corruption {
                    Corruption::WrongDlc => frames[0].len = 6,
                    Corruption::UnknownId => {
                        if let Ok(f) = CanFrame::new_standard(0x5A5, &[0xA5; 8]) {
                            frames.push(f);
                        }
                    }
                    c => post = Some(c),
                }
            }
            _ => {}
        }
        self.send(&frames, post, now);
    }

    fn stall_tick(&self) {
        self.stats.feedback_stalled_ticks.inc();
    }

    fn send(&mut self, frames: &[CanFrame], post: Option<Corruption>, now: Instant) {
        let delay = match self.faults.active(now, |f| {
            matches!(
                f,
                Fault::Delay {
                    channel: Channel::Can,
                    ..
                }
            )
        }) {
            Some(Fault::Delay { delay_ms, .. }) => Some(Duration::from_millis(delay_ms)),
            _ => None,
        };
        match &mut self.bus {
            Bus::Udp { seq, .. } => {
                let mut out = [0u8; cannelloni::DEFAULT_MAX_DATAGRAM];
                let Ok(n) = cannelloni::encode_datagram(*seq, frames, &mut out) else {
                    return;
                };
                *seq = seq.wrapping_add(1);
                let mut bytes = out[..n].to_vec();
                match post {
                    Some(Corruption::BadVersion) => bytes[0] = 3,
                    Some(Corruption::Truncated) => bytes.truncate(n.saturating_sub(5)),
                    Some(Corruption::BadLength) => {
                        // First frame's len byte (after the 5-byte header and 4-byte id).
                        if let Some(b) = bytes.get_mut(cannelloni::HEADER_LEN + 4) {
                            *b = 0x0F;
                        }
                    }
                    Some(_) => {
                        for (i, b) in bytes.iter_mut().enumerate() {
                            *b = (i as u8).wrapping_mul(71).wrapping_add(0x3C);
                        }
                    }
                    None => {}
                }
                match delay {
                    Some(d) => self.delayed.push_back((now + d, bytes)),
                    None => self.send_raw(&bytes),
                }
            }
            Bus::Can(t) => {
                for f in frames {
                    let _ = t.send(f);
                }
                self.stats.feedback_datagrams_tx.inc();
            }
        }
    }

    fn send_raw(&self, bytes: &[u8]) {
        if let Bus::Udp {
            sock,
            peer: Some(p),
            ..
        } = &self.bus
        {
            if sock.send_to(bytes, p).is_ok() {
                self.stats.feedback_datagrams_tx.inc();
            }
        }
    }

    fn release_delayed(&mut self, now: Instant) {
        while self.delayed.front().is_some_and(|(t, _)| *t <= now) {
            if let Some((_, b)) = self.delayed.pop_front() {
                self.send_raw(&b);
            }
        }
    }
}

impl MockUgvHandle {
    fn lock(&self) -> std::sync::MutexGuard<'_, UgvShared> {
        self.shared.lock().unwrap_or_else(|e| e.into_inner())
    }
    pub fn started_at(&self) -> Instant {
        self.faults.start()
    }
    pub fn snapshot(&self) -> UgvSnapshot {
        let g = self.lock();
        UgvSnapshot {
            vehicle_state: g.state,
            control_mode: g.mode,
            error_bits: g.error_bits,
            cmd_linear_mps: g.cmd.0,
            cmd_angular_radps: g.cmd.1,
            drive: g.drive,
            rolling_count: g.rolling,
            alive: g.alive,
        }
    }
    /// Every 0x111 received, in order.
    pub fn commands(&self) -> Vec<MotionCmdRecord> {
        self.lock().commands.clone()
    }
    /// Latches error bits (cleared by 0x441).
    pub fn set_error_bits(&self, bits: u16) {
        self.lock().latched_error_bits = bits;
    }
    /// Latches / releases the e-stop button.
    pub fn set_estop(&self, on: bool) {
        self.lock().latched_estop = on;
    }
    /// Adds a fault active from now; returns the activation instant.
    pub fn inject(&self, ev: FaultEvent) -> Instant {
        self.faults.inject_now(ev).1
    }
    pub fn shutdown(mut self) {
        self.stop_now();
    }
    fn stop_now(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for MockUgvHandle {
    fn drop(&mut self) {
        self.stop_now();
    }
}
