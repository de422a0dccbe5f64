//! `phenobot calibrate hand-eye SAMPLES`: solves `T_F_C` from recorded (flange pose, board
//! pose) pairs (ALGORITHMS.md §3.2, AX = XB, `planner::calib::hand_eye_park_martin`) and prints
//! the result with per-pair residuals.
//!
//! Samples file: one sample per line, 14 numbers separated by spaces or commas:
//! `T_B_F` as `x y z qx qy qz qw` (metres, quaternion (x,y,z,w)) then `T_C_T` the same way.
//! Blank lines and lines starting with `#` are ignored.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use planner::calib::hand_eye::{hand_eye_park_martin, HandEyeConfig, HandEyeSample};
use std::path::Path;

/// A malformed samples file or a failed solve.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("line {line}: {msg}")]
    Parse { line: usize, msg: String },
    #[error("{0}")]
    Solve(#[from] planner::calib::hand_eye::HandEyeError),
}

fn pose(v: &[f64]) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(v[6], v[3], v[4], v[5]);
    let n = q.norm();
    if n.is_nan() || n <= 1e-9 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// Parses the samples text (see module docs).
pub fn parse_samples(text: &str) -> Result<Vec<HandEyeSample>, CalibrateError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let vals: Result<Vec<f64>, _> = line
            .split(|c: char| c == ',' || c.is_whitespace())
            .filter(|s| !s.is_empty())
            .map(str::parse::<f64>)
            .collect();
        let vals = vals.map_err(|e| CalibrateError::Parse {
            line: i + 1,
            msg: format!("not a number ({e})"),
        })?;
        if vals.len() != 14 || vals.iter().any(|v| !v.is_finite()) {
            return Err(CalibrateError::Parse {
                line: i + 1,
                msg: format!("expected 14 finite numbers, got {}", vals.len()),
            });
        }
        let (Some(t_b_f), Some(t_c_t)) = (pose(&vals[..7]), pose(&vals[7..])) else {
            return Err(CalibrateError::Parse {
                line: i + 1,
                msg: "zero quaternion".into(),
            });
        };
        out.push(HandEyeSample { t_b_f, t_c_t });
    }
    Ok(out)
}

/// Reads, solves and formats the result.
pub fn hand_eye_file(path: &Path) -> Result<String, CalibrateError> {
    let text = std::fs::read_to_string(path)?;
    let samples = parse_samples(&text)?;
    let r = hand_eye_park_martin(&samples, &HandEyeConfig::default())?;
    let t = r.t_f_c.translation.vector;
    let (rr, rp, ry) = r.t_f_c.rotation.euler_angles();
    let q = r.t_f_c.rotation.coords;
    let mut s = format!(
        "T_F_C: xyz_m = [{:.6}, {:.6}, {:.6}]  rpy_deg = [{:.4}, {:.4}, {:.4}]  quat_xyzw = [{:.6}, {:.6}, {:.6}, {:.6}]\n",
        t.x, t.y, t.z, rr.to_degrees(), rp.to_degrees(), ry.to_degrees(), q.x, q.y, q.z, q.w
    );
    s.push_str(&format!(
        "samples {} | motion pairs used {} | rms rotation {:.4} deg | rms translation {:.3} mm\n",
        samples.len(),
        r.pairs_used,
        r.rms_rotation_rad.to_degrees(),
        r.rms_translation_m * 1e3
    ));
    for (k, p) in r.residuals.iter().enumerate() {
        s.push_str(&format!("  pair {k}: {p:?}\n"));
    }
    Ok(s)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn malformed_lines_name_the_line() {
        let e = parse_samples("# c\n1 2 3\n").unwrap_err();
        assert!(matches!(e, CalibrateError::Parse { line: 2, .. }), "{e}");
        let e = parse_samples("0 0 0 0 0 0 0  0 0 0 0 0 0 1\n").unwrap_err();
        assert!(e.to_string().contains("zero quaternion"));
        let ok = parse_samples("0 0 0 0 0 0 1, 0 0 0.5 0 0 0 1\n").unwrap();
        assert_eq!(ok.len(), 1);
    }
}
