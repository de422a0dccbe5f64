//! IK property test over random reachable poses (issue 4): >= 99.5 % solved, position error
//! < 0.1 mm, orientation error < 0.01 deg, joints within limits; DeltaDH models too.

use hal::kinematics::{DeltaDh, IkConfig, IkSolver, Tm5Kinematics};
use hal::Joints;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_q(rng: &mut ChaCha8Rng, lim: &[(f64, f64); 6]) -> Joints {
    core::array::from_fn(|j| rng.gen_range(lim[j].0..lim[j].1))
}

/// Returns (solved, n).
fn run(kin: Tm5Kinematics, n: usize, seed: u64, current_near: bool) -> (usize, usize) {
    let solver = IkSolver::new(kin.clone(), IkConfig::default());
    let lim = solver.limits_rad();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut solved = 0;
    let mut worst_pos = 0.0f64;
    let mut worst_rot = 0.0f64;
    let mut iters: Vec<u32> = Vec::with_capacity(n);
    for _ in 0..n {
        let q = random_q(&mut rng, &lim);
        let target = kin.fk(&q);
        let current: Joints = if current_near {
            core::array::from_fn(|j| (q[j] + rng.gen_range(-0.2..0.2)).clamp(lim[j].0, lim[j].1))
        } else {
            random_q(&mut rng, &lim)
        };
        let sol = match solver.solve(&target, &current) {
            Ok(s) => s,
            Err(e) => {
                println!("IK failed: q={q:?} current={current:?}: {e}");
                continue;
            }
        };
        // Re-check independently with FK: never trust the solver's own residual.
        let t = kin.fk(&sol.q_rad);
        let pos = (t.translation.vector - target.translation.vector).norm();
        let rot = t.rotation.angle_to(&target.rotation);
        let in_limits = sol
            .q_rad
            .iter()
            .zip(&lim)
            .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi);
        assert!(in_limits, "solution outside limits: {sol:?}");
        assert!(pos < 1e-4, "position error {pos} m for {q:?}");
        assert!(
            rot.to_degrees() < 0.01,
            "orientation error {rot} rad for {q:?}"
        );
        worst_pos = worst_pos.max(pos);
        worst_rot = worst_rot.max(rot);
        iters.push(sol.iterations);
        solved += 1;
    }
    iters.sort_unstable();
    let pct = |f: f64| {
        iters
            .get(((iters.len().max(1) - 1) as f64 * f) as usize)
            .copied()
            .unwrap_or(0)
    };
    println!(
        "IK: solved {solved}/{n} (current_near={current_near}), worst {:.3e} mm, {:.3e} deg, LM iterations p50 {} p99 {} max {}",
        worst_pos * 1e3,
        worst_rot.to_degrees(),
        pct(0.5),
        pct(0.99),
        pct(1.0)
    );
    (solved, n)
}

fn assert_rate((solved, n): (usize, usize)) {
    assert!(
        solved as f64 >= 0.995 * n as f64,
        "solved only {solved}/{n}"
    );
}

#[test]
fn ik_random_reachable_poses_from_random_current() {
    assert_rate(run(Tm5Kinematics::default(), 500, 1, false));
}

#[test]
fn ik_random_reachable_poses_from_nearby_current() {
    assert_rate(run(Tm5Kinematics::default(), 300, 2, true));
}

#[test]
fn ik_with_delta_dh() {
    let mut d = [DeltaDh::default(); 6];
    d[1] = DeltaDh {
        theta_deg: 0.05,
        alpha_deg: -0.02,
        a_mm: 0.3,
        d_mm: 0.0,
        beta_deg: 0.01,
    };
    d[2].a_mm = -0.2;
    d[4].theta_deg = 0.1;
    let kin = Tm5Kinematics::with_delta(d);
    // The DeltaDH model really differs from the nominal one.
    let q = [0.3, -0.5, 1.2, 0.2, 1.1, 0.4];
    let diff =
        (kin.fk(&q).translation.vector - Tm5Kinematics::default().fk(&q).translation.vector).norm();
    assert!(diff > 1e-4, "delta had no effect: {diff}");
    assert_rate(run(kin, 200, 3, false));
}

/// Larger sample for the report (release): `cargo test -p hal --release --test drivers_ik -- --ignored --nocapture`.
#[test]
#[ignore]
fn ik_large_sample_report() {
    let (s, n) = run(Tm5Kinematics::default(), 10_000, 42, false);
    println!(
        "IK large sample: {s}/{n} = {:.3} %",
        100.0 * s as f64 / n as f64
    );
    assert_rate((s, n));
}

fn dist(a: &Joints, b: &Joints) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

/// Shifts each joint by multiples of 2π (within limits) to be nearest `current`.
fn nearest_equivalent(q: &Joints, current: &Joints, lim: &[(f64, f64); 6]) -> Joints {
    core::array::from_fn(|j| {
        let mut best = q[j];
        for k in -2..=2 {
            let c = q[j] + k as f64 * std::f64::consts::TAU;
            if c >= lim[j].0 && c <= lim[j].1 && (c - current[j]).abs() < (best - current[j]).abs()
            {
                best = c;
            }
        }
        best
    })
}

/// The returned solution is the nearest to the current joints: no solution found by an
/// independent numerical search (LM from 30 random starts) is closer.
#[test]
fn ik_returns_the_solution_closest_to_current() {
    let kin = Tm5Kinematics::default();
    let solver = IkSolver::new(kin.clone(), IkConfig::default());
    let lim = solver.limits_rad();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for _ in 0..60 {
        let q = random_q(&mut rng, &lim);
        let target = kin.fk(&q);
        let current = random_q(&mut rng, &lim);
        let sol = solver.solve(&target, &current).expect("reachable");
        let d_sol = dist(&sol.q_rad, &current);
        assert!(
            d_sol <= dist(&q, &current) + 1e-9,
            "farther than the generator"
        );
        for _ in 0..30 {
            let start = random_q(&mut rng, &lim);
            if let Ok(other) = solver.solve_numeric(&target, &start) {
                let o = nearest_equivalent(&other.q_rad, &current, &lim);
                assert!(
                    d_sol <= dist(&o, &current) + 1e-4,
                    "numerical search found a closer solution: {o:?} ({}) vs {:?} ({d_sol})",
                    dist(&o, &current),
                    sol.q_rad
                );
            }
        }
    }
}

/// From joints near the generating ones the solver never jumps to another branch.
#[test]
fn ik_near_current_stays_on_the_branch() {
    let kin = Tm5Kinematics::default();
    let solver = IkSolver::new(kin.clone(), IkConfig::default());
    let lim = solver.limits_rad();
    let mut rng = ChaCha8Rng::seed_from_u64(22);
    let mut same = 0;
    for _ in 0..2000 {
        let q = random_q(&mut rng, &lim);
        let current: Joints =
            core::array::from_fn(|j| (q[j] + rng.gen_range(-0.05..0.05)).clamp(lim[j].0, lim[j].1));
        let sol = solver.solve(&kin.fk(&q), &current).expect("reachable");
        assert!(dist(&sol.q_rad, &current) <= dist(&q, &current) + 1e-9);
        same += usize::from(dist(&sol.q_rad, &q) < 1e-6);
    }
    // only configurations right at a branch boundary (elbow stretched, wrist flipped) may
    // have another branch closer than the generating joints
    assert!(same >= 1990, "{same}/2000 on the generating branch");
}

/// Singular configurations: wrist (q5 = 0, pi), elbow stretched / folded (q3 = 0), wrist centre
/// on the shoulder cylinder: solved exactly, within limits.
#[test]
fn ik_at_singularities() {
    let kin = Tm5Kinematics::default();
    let solver = IkSolver::new(kin.clone(), IkConfig::default());
    let lim = solver.limits_rad();
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    for case in 0..400 {
        let mut q = random_q(&mut rng, &lim);
        match case % 4 {
            0 => q[4] = 0.0,
            1 => q[4] = std::f64::consts::PI,
            2 => q[2] = 0.0,
            _ => {
                q[4] = 0.0;
                q[2] = 0.0;
            }
        }
        let target = kin.fk(&q);
        for current in [q, random_q(&mut rng, &lim)] {
            let sol = solver
                .solve(&target, &current)
                .unwrap_or_else(|e| panic!("{q:?} from {current:?}: {e}"));
            let t = kin.fk(&sol.q_rad);
            assert!((t.translation.vector - target.translation.vector).norm() < 1e-6);
            assert!(t.rotation.angle_to(&target.rotation) < 1e-6);
            assert!(sol
                .q_rad
                .iter()
                .zip(&lim)
                .all(|(v, (lo, hi))| v >= lo && v <= hi));
        }
    }
}

/// Narrowed limits (as `rt` builds its solver: envelope minus a margin) are respected.
#[test]
fn ik_respects_narrowed_limits() {
    let mut kin = Tm5Kinematics::default();
    for j in kin.dh.iter_mut() {
        j.lower_deg += 20.0;
        j.upper_deg -= 20.0;
    }
    let solver = IkSolver::new(kin.clone(), IkConfig::default());
    let lim = solver.limits_rad();
    let mut rng = ChaCha8Rng::seed_from_u64(24);
    for _ in 0..500 {
        let q = random_q(&mut rng, &lim);
        let current = random_q(&mut rng, &lim);
        let sol = solver.solve(&kin.fk(&q), &current).expect("reachable");
        assert!(sol
            .q_rad
            .iter()
            .zip(&lim)
            .all(|(v, (lo, hi))| v >= lo && v <= hi));
    }
}
