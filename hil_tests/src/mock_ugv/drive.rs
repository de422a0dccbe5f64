//! The mock UGV's drive model: a tracked (differential) vehicle that follows the commanded
//! linear / angular speed with bounded acceleration; track odometry in mm (0x311) and a planar
//! pose for tests. Track width and limits are those of an AgileX Bunker-class vehicle.

/// Drive parameters.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriveParams {
    /// Distance between the track centres, m.
    pub track_width_m: f64,
    pub max_linear_mps: f64,
    pub max_angular_radps: f64,
    pub max_linear_accel_mps2: f64,
    pub max_angular_accel_radps2: f64,
}

impl Default for DriveParams {
    fn default() -> Self {
        DriveParams {
            track_width_m: 0.555,
            max_linear_mps: 1.5,
            max_angular_radps: 1.0,
            max_linear_accel_mps2: 1.0,
            max_angular_accel_radps2: 2.0,
        }
    }
}

/// Integrated vehicle state.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DriveState {
    pub linear_mps: f64,
    pub angular_radps: f64,
    pub odom_left_m: f64,
    pub odom_right_m: f64,
    pub x_m: f64,
    pub y_m: f64,
    pub yaw_rad: f64,
}

fn approach(v: f64, target: f64, max_step: f64) -> f64 {
    v + (target - v).clamp(-max_step, max_step)
}

impl DriveState {
    /// Advances by `dt_s` towards the commanded speeds (clamped to the vehicle limits).
    pub fn step(
        &mut self,
        p: &DriveParams,
        cmd_linear_mps: f64,
        cmd_angular_radps: f64,
        dt_s: f64,
    ) {
        let tv = cmd_linear_mps.clamp(-p.max_linear_mps, p.max_linear_mps);
        let tw = cmd_angular_radps.clamp(-p.max_angular_radps, p.max_angular_radps);
        self.linear_mps = approach(self.linear_mps, tv, p.max_linear_accel_mps2 * dt_s);
        self.angular_radps = approach(self.angular_radps, tw, p.max_angular_accel_radps2 * dt_s);
        let half = 0.5 * p.track_width_m * self.angular_radps;
        self.odom_left_m += (self.linear_mps - half) * dt_s;
        self.odom_right_m += (self.linear_mps + half) * dt_s;
        let mid_yaw = self.yaw_rad + 0.5 * self.angular_radps * dt_s;
        self.x_m += self.linear_mps * mid_yaw.cos() * dt_s;
        self.y_m += self.linear_mps * mid_yaw.sin() * dt_s;
        self.yaw_rad += self.angular_radps * dt_s;
    }

    pub fn is_stopped(&self) -> bool {
        self.linear_mps == 0.0 && self.angular_radps == 0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accelerates_then_cruises_straight() {
        let p = DriveParams::default();
        let mut s = DriveState::default();
        for _ in 0..100 {
            s.step(&p, 0.5, 0.0, 0.02); // 2 s
        }
        assert!((s.linear_mps - 0.5).abs() < 1e-12);
        // 0.5 s ramp (0.125 m) + 1.5 s cruise (0.75 m)
        assert!((s.x_m - 0.875).abs() < 0.011, "x = {}", s.x_m);
        assert!((s.odom_left_m - s.odom_right_m).abs() < 1e-12);
        for _ in 0..50 {
            s.step(&p, 0.0, 0.0, 0.02);
        }
        assert!(s.is_stopped());
    }

    #[test]
    fn turning_splits_the_tracks() {
        let p = DriveParams::default();
        let mut s = DriveState::default();
        for _ in 0..100 {
            s.step(&p, 0.0, 0.5, 0.02);
        }
        assert!(s.odom_right_m > 0.0 && s.odom_left_m < 0.0);
        assert!((s.odom_right_m + s.odom_left_m).abs() < 1e-9);
    }
}
