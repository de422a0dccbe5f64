//! Simulated AgileX tracked UGV with protocol V2 semantics (issue 5; ARCHITECTURE.md "UGV"):
//! motion commands are accepted only after `EnableCanControl` (0x421 = 0x01) and in the Normal
//! vehicle state; the link repeats the last motion command (as `UgvLink` does every 20 ms) until
//! `Stop`; a vehicle-side watchdog zeroes the motion if no command arrived for `watchdog_s`
//! (500 ms) — simulate a dead link with [`SimUgv::set_link_stalled`]. E-stop injection latches
//! `EStop` until released *and* `ClearErrors` (0x441). Velocities ramp with the configured
//! accelerations; track odometry and the pose in `{G}` are integrated, the pose is published to
//! [`SimShared`] for the camera.

use super::config::UgvConfig;
use super::shared::SimShared;
use crate::traits::{DeviceError, Ugv};
use crate::types::{UgvCommand, UgvFeedback, VehicleState};
use std::sync::Arc;
use std::time::Duration;

pub struct SimUgv {
    shared: Arc<SimShared>,
    cfg: UgvConfig,
    state: VehicleState,
    control_mode: u8,
    target: (f64, f64),
    repeating: bool,
    link_stalled: bool,
    estop_pressed: bool,
    last_cmd: Option<Duration>,
    watchdog_trips: u32,
    v: f64,
    w: f64,
    pose: [f64; 3],
    odom: (f64, f64),
    now: Option<Duration>,
}

impl SimUgv {
    pub fn new(shared: Arc<SimShared>, cfg: &UgvConfig) -> Self {
        shared.ugv_xy_yaw.write(cfg.start_xy_yaw);
        SimUgv {
            shared,
            cfg: cfg.clone(),
            state: VehicleState::Normal,
            control_mode: 0,
            target: (0.0, 0.0),
            repeating: false,
            link_stalled: false,
            estop_pressed: false,
            last_cmd: None,
            watchdog_trips: 0,
            v: 0.0,
            w: 0.0,
            pose: cfg.start_xy_yaw,
            odom: (0.0, 0.0),
            now: None,
        }
    }

    /// Fault injection: the command link stops sending (process hang, bus fault).
    pub fn set_link_stalled(&mut self, stalled: bool) {
        self.link_stalled = stalled;
    }

    /// Fault injection: press (true) or release (false) the emergency stop.
    pub fn inject_estop(&mut self, pressed: bool) {
        self.estop_pressed = pressed;
        if pressed {
            self.state = VehicleState::EStop;
            self.v = 0.0;
            self.w = 0.0;
        }
    }

    /// True pose in `{G}`: x, y, yaw.
    pub fn pose_xy_yaw(&self) -> [f64; 3] {
        self.pose
    }

    /// How often the vehicle watchdog has stopped the vehicle.
    pub fn watchdog_trips(&self) -> u32 {
        self.watchdog_trips
    }

    fn ramp(cur: f64, target: f64, max_step: f64) -> f64 {
        cur + (target - cur).clamp(-max_step, max_step)
    }
}

impl Ugv for SimUgv {
    fn feedback(&self) -> Option<UgvFeedback> {
        let stamp = self.now?;
        Some(UgvFeedback {
            stamp,
            vehicle_state: self.state,
            control_mode: self.control_mode,
            battery_v: self.cfg.battery_v,
            error_bits: 0,
            linear_mps: self.v,
            angular_radps: self.w,
            odom_left_m: self.odom.0,
            odom_right_m: self.odom.1,
            rolling_gaps: 0,
        })
    }

    fn command(&mut self, cmd: UgvCommand) -> Result<(), DeviceError> {
        let now = self.now.unwrap_or_default();
        match cmd {
            UgvCommand::EnableCanControl => self.control_mode = 1,
            UgvCommand::Motion {
                linear_mps,
                angular_radps,
            } => {
                if self.control_mode != 1 {
                    return Err(DeviceError::Fault("UGV not in CAN command mode"));
                }
                if !linear_mps.is_finite() || !angular_radps.is_finite() {
                    return Err(DeviceError::Fault("non-finite UGV command"));
                }
                self.target = (
                    linear_mps.clamp(-self.cfg.max_linear_mps, self.cfg.max_linear_mps),
                    angular_radps.clamp(-self.cfg.max_angular_radps, self.cfg.max_angular_radps),
                );
                self.repeating = true;
                if !self.link_stalled {
                    self.last_cmd = Some(now);
                }
            }
            UgvCommand::Stop => {
                self.target = (0.0, 0.0);
                self.repeating = false;
                if !self.link_stalled {
                    self.last_cmd = Some(now);
                }
            }
            UgvCommand::ClearErrors => {
                if !self.estop_pressed {
                    self.state = VehicleState::Normal;
                }
            }
        }
        Ok(())
    }

    fn step(&mut self, now: Duration) {
        let dt = self
            .now
            .map_or(0.0, |t| now.saturating_sub(t).as_secs_f64());
        self.now = Some(self.now.map_or(now, |t| t.max(now)));
        let now = self.now.unwrap_or(now);
        if self.repeating && !self.link_stalled {
            self.last_cmd = Some(now);
        }
        let fresh = self
            .last_cmd
            .is_some_and(|t| now.saturating_sub(t).as_secs_f64() <= self.cfg.watchdog_s);
        let (tv, tw) = if self.state != VehicleState::Normal || self.control_mode != 1 {
            (0.0, 0.0)
        } else if !fresh {
            if self.v != 0.0 || self.w != 0.0 || self.target != (0.0, 0.0) {
                if self.target != (0.0, 0.0) {
                    self.watchdog_trips += 1;
                }
                self.target = (0.0, 0.0);
            }
            (0.0, 0.0)
        } else {
            self.target
        };
        if self.state == VehicleState::EStop {
            self.v = 0.0;
            self.w = 0.0;
        } else {
            self.v = Self::ramp(self.v, tv, self.cfg.accel_mps2 * dt);
            self.w = Self::ramp(self.w, tw, self.cfg.angular_accel_radps2 * dt);
        }
        let [x, y, yaw] = self.pose;
        let yaw_mid = yaw + 0.5 * self.w * dt;
        self.pose = [
            x + self.v * yaw_mid.cos() * dt,
            y + self.v * yaw_mid.sin() * dt,
            yaw + self.w * dt,
        ];
        let half = 0.5 * self.cfg.track_width_m * self.w;
        self.odom.0 += (self.v - half) * dt;
        self.odom.1 += (self.v + half) * dt;
        self.shared.ugv_xy_yaw.write(self.pose);
    }
}
