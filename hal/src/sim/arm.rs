//! Simulated TM5-900 (issue 5; ALGORITHMS.md §6.6): queued point-to-point joint moves with a
//! synchronised trapezoidal profile whose per-joint peak speed never exceeds
//! `speed_frac * TM5_900_MAX_SPEED_DEG_S`, `QueueTag`-style completion tags, `StopAndClearBuffer`,
//! pause/resume. The reported joint state is exact; the reported flange pose uses the *nominal*
//! DH model while the camera renders with the configured true model (FK error for ICP).
//! The true joints are published to [`SimShared`] on every `step`.

use super::config::ArmConfig;
use super::shared::SimShared;
use crate::kinematics::dh::TM5_900_MAX_SPEED_DEG_S;
use crate::kinematics::Tm5Kinematics;
use crate::traits::{Arm, DeviceError};
use crate::types::{ArmCommand, ArmState, Joints};
use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Duration;

#[derive(Clone, Copy, Debug)]
struct Motion {
    target: Joints,
    speed_frac: f64,
    tag: u32,
}

#[derive(Clone, Copy, Debug)]
struct Active {
    q0: Joints,
    dq: Joints,
    total_s: f64,
    ramp_s: f64,
    elapsed_s: f64,
    tag: u32,
}

/// Normalised trapezoid `s(t)` in [0, 1] with ramp `tr` and total time `tt`.
fn profile(t: f64, tt: f64, tr: f64) -> f64 {
    if t <= 0.0 {
        return 0.0;
    }
    if t >= tt {
        return 1.0;
    }
    let vp = 1.0 / (tt - tr);
    if t < tr {
        0.5 * vp / tr * t * t
    } else if t <= tt - tr {
        0.5 * vp * tr + vp * (t - tr)
    } else {
        1.0 - 0.5 * vp / tr * (tt - t) * (tt - t)
    }
}

pub struct SimArm {
    shared: Arc<SimShared>,
    kin_nominal: Tm5Kinematics,
    limits: [(f64, f64); 6],
    vmax_rad_s: [f64; 6],
    accel_time_s: f64,
    queue_len: usize,
    q: Joints,
    queue: VecDeque<Motion>,
    active: Option<Active>,
    paused: bool,
    error: bool,
    completed_tag: u32,
    now: Option<Duration>,
}

impl SimArm {
    pub fn new(shared: Arc<SimShared>, cfg: &ArmConfig) -> Self {
        let kin = Tm5Kinematics::default();
        let q = cfg.q_start_rad;
        shared.q_rad.write(q);
        SimArm {
            shared,
            limits: kin.limits_rad(),
            kin_nominal: kin,
            vmax_rad_s: TM5_900_MAX_SPEED_DEG_S.map(f64::to_radians),
            accel_time_s: cfg.accel_time_s.max(1e-3),
            queue_len: cfg.queue_len.max(1),
            q,
            queue: VecDeque::with_capacity(cfg.queue_len.max(1)),
            active: None,
            paused: false,
            error: false,
            completed_tag: 0,
            now: None,
        }
    }

    /// Fault injection: the controller reports an error (motion stops, commands are refused
    /// until cleared with `inject_error(false)`).
    pub fn inject_error(&mut self, on: bool) {
        self.error = on;
        if on {
            self.active = None;
            self.queue.clear();
        }
    }

    /// The exact joint angles.
    pub fn q(&self) -> Joints {
        self.q
    }

    fn start(&mut self, m: Motion) {
        let mut dq = [0.0; 6];
        let mut worst = 0.0f64;
        for i in 0..6 {
            dq[i] = m.target[i] - self.q[i];
            worst = worst.max(dq[i].abs() / (self.vmax_rad_s[i] * m.speed_frac));
        }
        if worst <= 0.0 {
            self.completed_tag = m.tag;
            return;
        }
        let ta = self.accel_time_s;
        let (total, ramp) = if worst >= ta {
            (worst + ta, ta)
        } else {
            let t = 2.0 * (worst * ta).sqrt();
            (t, 0.5 * t)
        };
        self.active = Some(Active {
            q0: self.q,
            dq,
            total_s: total,
            ramp_s: ramp,
            elapsed_s: 0.0,
            tag: m.tag,
        });
    }
}

impl Arm for SimArm {
    fn state(&self) -> Option<ArmState> {
        let stamp = self.now?;
        Some(ArmState {
            stamp,
            q_rad: self.q,
            t_b_f: self.kin_nominal.fk(&self.q),
            moving: self.active.is_some() && !self.paused,
            error: self.error,
            project_running: true,
            out_of_range: false,
            completed_tag: self.completed_tag,
            failed_tag: 0,
        })
    }

    fn command(&mut self, cmd: ArmCommand) -> Result<(), DeviceError> {
        match cmd {
            ArmCommand::MoveJoints {
                target_rad,
                speed_frac,
                tag,
            } => {
                if self.error {
                    return Err(DeviceError::Fault("arm in error state"));
                }
                if !(speed_frac > 0.0 && speed_frac <= 1.0) {
                    return Err(DeviceError::Fault("speed_frac outside (0, 1]"));
                }
                for (q, (lo, hi)) in target_rad.iter().zip(self.limits.iter()) {
                    if !q.is_finite() || q < lo || q > hi {
                        return Err(DeviceError::Fault("joint target outside the limits"));
                    }
                }
                if self.queue.len() >= self.queue_len {
                    return Err(DeviceError::MailboxFull);
                }
                self.queue.push_back(Motion {
                    target: target_rad,
                    speed_frac,
                    tag,
                });
            }
            ArmCommand::StopAndClear => {
                self.active = None;
                self.queue.clear();
                self.paused = false;
            }
            ArmCommand::Pause => self.paused = true,
            ArmCommand::Resume => self.paused = false,
        }
        Ok(())
    }

    fn step(&mut self, now: Duration) {
        let dt = self
            .now
            .map_or(0.0, |t| now.saturating_sub(t).as_secs_f64());
        self.now = Some(self.now.map_or(now, |t| t.max(now)));
        if self.active.is_none() && !self.paused {
            if let Some(m) = self.queue.pop_front() {
                self.start(m);
            }
        }
        if let (Some(a), false) = (self.active.as_mut(), self.paused) {
            a.elapsed_s += dt;
            let s = profile(a.elapsed_s, a.total_s, a.ramp_s);
            for i in 0..6 {
                self.q[i] = a.q0[i] + a.dq[i] * s;
            }
            if a.elapsed_s >= a.total_s {
                self.completed_tag = a.tag;
                self.active = None;
                if let Some(m) = self.queue.pop_front() {
                    self.start(m);
                }
            }
        }
        self.shared.q_rad.write(self.q);
    }
}
