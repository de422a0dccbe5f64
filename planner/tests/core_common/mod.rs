//! Shared fixtures of the core tests and benches: the synthetic plant-like cloud of issue 2 §5
//! (1.5 m stem, petioles, 20 leaves, 1 mm noise) built with `planner::synth`, and known motions.
#![allow(dead_code)]

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use planner::synth::{SynthPlant, SynthPlantParams};
use planner::Cloud;

/// The issue-2 benchmark plant with `points` points and `noise_m` Gaussian noise.
pub fn bench_plant(points: usize, noise_m: f64, seed: u64) -> Cloud {
    SynthPlant::generate(&SynthPlantParams::issue2_benchmark(points, noise_m), seed).cloud
}

/// A rigid motion of `angle_deg` about a tilted axis and `shift_m` along another direction.
pub fn motion(angle_deg: f64, shift_m: f64) -> Isometry3<f64> {
    let axis = nalgebra::Unit::new_normalize(Vector3::new(0.3, -0.5, 0.81));
    let dir = Vector3::new(0.6, 0.7, -0.39).normalize();
    Isometry3::from_parts(
        Translation3::from(dir * shift_m),
        UnitQuaternion::from_axis_angle(&axis, angle_deg.to_radians()),
    )
}

/// Rotation angle (deg) and translation norm (m) of `a^-1 b`.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (d.rotation.angle().to_degrees(), d.translation.vector.norm())
}

/// `cloud` moved by `t`.
pub fn moved(cloud: &Cloud, t: &Isometry3<f64>) -> Cloud {
    let mut c = cloud.clone();
    c.transform(t);
    c
}
