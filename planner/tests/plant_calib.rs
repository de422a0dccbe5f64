//! Hand-eye calibration and marker averaging with ground truth (ALGORITHMS.md §3.2, §3.13).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use planner::calib::{
    average_poses, hand_eye_park_martin, markley_average, sign_aligned_average, HandEyeConfig,
    HandEyeError, HandEyeSample, RotationAverage,
};
use planner::synth::SplitMix64;

fn rand_vec(rng: &mut SplitMix64, s: f64) -> Vector3<f64> {
    Vector3::new(rng.gauss(), rng.gauss(), rng.gauss()) * s
}

fn samples(
    n: usize,
    rot_noise_rad: f64,
    trans_noise_m: f64,
    seed: u64,
) -> (Isometry3<f64>, Vec<HandEyeSample>) {
    let mut rng = SplitMix64::new(seed);
    let x = Isometry3::from_parts(
        Translation3::new(0.032, -0.041, 0.058),
        UnitQuaternion::from_euler_angles(0.05, -0.12, 1.55),
    );
    let t_b_t = Isometry3::from_parts(
        Translation3::new(0.6, 0.1, 0.05),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.3),
    );
    let s = (0..n)
        .map(|k| {
            // Diverse flange poses looking at the board (rotations about different axes).
            let rot = UnitQuaternion::from_scaled_axis(rand_vec(&mut rng, 0.35))
                * UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, k as f64 * 0.4);
            let t_b_f = Isometry3::from_parts(
                Translation3::new(
                    0.5 + 0.1 * rng.gauss(),
                    0.1 * rng.gauss(),
                    0.45 + 0.05 * rng.gauss(),
                ),
                rot,
            );
            // C = inv(F X) * T_B_T, plus detection noise.
            let c = (t_b_f * x).inverse() * t_b_t;
            let noise = Isometry3::from_parts(
                Translation3::from(rand_vec(&mut rng, trans_noise_m)),
                UnitQuaternion::from_scaled_axis(rand_vec(&mut rng, rot_noise_rad)),
            );
            HandEyeSample {
                t_b_f,
                t_c_t: c * noise,
            }
        })
        .collect();
    (x, s)
}

#[test]
fn hand_eye_recovers_x_within_0_1_deg_and_1_mm_from_15_noisy_samples() {
    for seed in [1, 2, 3, 4] {
        // ~0.05 deg and 0.3 mm per-axis detection noise.
        let (x, s) = samples(15, 0.05f64.to_radians(), 0.0003, seed);
        let r = hand_eye_park_martin(&s, &HandEyeConfig::default()).unwrap();
        let d_rot = r.t_f_c.rotation.angle_to(&x.rotation).to_degrees();
        let d_t = (r.t_f_c.translation.vector - x.translation.vector).norm();
        println!(
            "seed {seed}: {d_rot:.4} deg, {:.3} mm, pairs {}, rms {:.4} deg / {:.3} mm",
            d_t * 1e3,
            r.pairs_used,
            r.rms_rotation_rad.to_degrees(),
            r.rms_translation_m * 1e3
        );
        assert!(d_rot < 0.1, "rotation error {d_rot} deg");
        assert!(d_t < 0.001, "translation error {d_t} m");
        assert_eq!(r.residuals.len(), r.pairs_used);
        assert!(r.rms_translation_m < 0.005);
    }
}

#[test]
fn hand_eye_is_exact_without_noise_and_rejects_bad_input() {
    let (x, s) = samples(15, 0.0, 0.0, 9);
    let r = hand_eye_park_martin(&s, &HandEyeConfig::default()).unwrap();
    assert!(r.t_f_c.rotation.angle_to(&x.rotation) < 1e-9);
    assert!((r.t_f_c.translation.vector - x.translation.vector).norm() < 1e-9);
    assert!(r
        .residuals
        .iter()
        .all(|p| p.rotation_rad < 1e-9 && p.translation_m < 1e-9));
    assert!(matches!(
        hand_eye_park_martin(&s[..5], &HandEyeConfig::default()),
        Err(HandEyeError::TooFewSamples { .. })
    ));
    // All flange poses with the same rotation: no usable pair.
    let same: Vec<HandEyeSample> = (0..15)
        .map(|k| HandEyeSample {
            t_b_f: Isometry3::translation(k as f64 * 0.01, 0.0, 0.0),
            t_c_t: Isometry3::identity(),
        })
        .collect();
    assert!(matches!(
        hand_eye_park_martin(&same, &HandEyeConfig::default()),
        Err(HandEyeError::TooFewPairs(0))
    ));
}

#[test]
fn averaging_handles_q_minus_q() {
    let mut rng = SplitMix64::new(3);
    let truth = UnitQuaternion::from_euler_angles(0.3, -0.4, 2.0);
    let mut poses = Vec::new();
    for k in 0..10 {
        let q = truth * UnitQuaternion::from_scaled_axis(rand_vec(&mut rng, 0.002));
        // Flip every other detection to -q (same rotation, opposite sign).
        let raw = if k % 2 == 0 {
            *q.as_ref()
        } else {
            -*q.as_ref()
        };
        let q = UnitQuaternion::new_unchecked(raw);
        let t =
            Translation3::new(1.079, 0.164, 0.031) * Translation3::from(rand_vec(&mut rng, 0.0004));
        poses.push(Isometry3::from_parts(t, q));
    }
    // The naive component mean of flipped quaternions is ~0: it must not be what we compute.
    let naive: nalgebra::Vector4<f64> = poses
        .iter()
        .map(|p| p.rotation.as_ref().coords)
        .sum::<nalgebra::Vector4<f64>>()
        / 10.0;
    assert!(naive.norm() < 0.2);
    for m in [RotationAverage::Markley, RotationAverage::SignAligned] {
        let a = average_poses(&poses, m).unwrap();
        let err = a.pose.rotation.angle_to(&truth).to_degrees();
        assert!(err < 0.2, "{m:?}: {err} deg");
        assert!((a.pose.translation.vector - Vector3::new(1.079, 0.164, 0.031)).norm() < 0.001);
        assert!(
            a.position_std_m.iter().all(|&s| s > 0.0001 && s < 0.001),
            "{:?}",
            a.position_std_m
        );
        assert!(a.acceptable(&Default::default()));
    }
    let qs: Vec<_> = poses.iter().map(|p| p.rotation).collect();
    let m = markley_average(&qs).unwrap();
    let s = sign_aligned_average(&qs).unwrap();
    assert!(m.angle_to(&s) < 1e-4);
    assert!(average_poses(&[], RotationAverage::Markley).is_none());
}
