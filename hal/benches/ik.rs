//! IK solve-time benchmark (issue 4: p99 target < 200 us). Criterion measures the mean per
//! solve; the custom loops also record every single solve and print p50 / p99 / max.
//!
//! Cases: targets = FK of uniformly random joints within the limits; current joints either
//! near the generating joints (+-0.2 rad) or independent random joints. Solvers: `solve`
//! (closed form, nominal table and a DeltaDH model with alpha/beta corrections that needs LM
//! refinement) and, for comparison, the purely numerical `solve_numeric` (the previous solver).
//!
//! `cargo bench -p hal --bench ik`

use criterion::{criterion_group, criterion_main, Criterion};
use hal::kinematics::{DeltaDh, IkConfig, IkSolver, Tm5Kinematics};
use hal::Joints;
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use std::hint::black_box;
use std::time::{Duration, Instant};

type Case = (Isometry3<f64>, Joints);

fn cases(solver: &IkSolver, n: usize, near: bool) -> Vec<Case> {
    let lim = solver.limits_rad();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    (0..n)
        .map(|_| {
            let q: Joints = core::array::from_fn(|j| rng.gen_range(lim[j].0..lim[j].1));
            let cur: Joints = if near {
                core::array::from_fn(|j| {
                    (q[j] + rng.gen_range(-0.2..0.2)).clamp(lim[j].0, lim[j].1)
                })
            } else {
                core::array::from_fn(|j| rng.gen_range(lim[j].0..lim[j].1))
            };
            (solver.kin.fk(&q), cur)
        })
        .collect()
}

/// A calibrated model whose alpha / beta corrections break the closed-form structure.
fn delta_dh() -> Tm5Kinematics {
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
    Tm5Kinematics::with_delta(d)
}

fn percentiles(name: &str, cases: &[Case], solve: impl Fn(&Isometry3<f64>, &Joints) -> bool) {
    let mut t: Vec<Duration> = Vec::with_capacity(cases.len());
    let mut failed = 0;
    for (target, cur) in cases {
        let t0 = Instant::now();
        let ok = black_box(solve(black_box(target), black_box(cur)));
        t.push(t0.elapsed());
        failed += usize::from(!ok);
    }
    t.sort();
    let p = |f: f64| t[((t.len() - 1) as f64 * f) as usize];
    println!(
        "{name}: n={} failed={failed} p50={:?} p99={:?} max={:?}",
        t.len(),
        p(0.5),
        p(0.99),
        t[t.len() - 1]
    );
}

fn bench_ik(c: &mut Criterion) {
    let nominal = IkSolver::new(Tm5Kinematics::default(), IkConfig::default());
    let delta = IkSolver::new(delta_dh(), IkConfig::default());
    for (name, solver, near) in [
        ("ik_solve_near_current", &nominal, true),
        ("ik_solve_random_current", &nominal, false),
        ("ik_solve_random_current_delta_dh", &delta, false),
    ] {
        let cs = cases(solver, 5000, near);
        percentiles(name, &cs, |t, q| solver.solve(t, q).is_ok());
        let mut i = 0;
        c.bench_function(name, |b| {
            b.iter(|| {
                let (t, q) = &cs[i % cs.len()];
                i += 1;
                black_box(solver.solve(black_box(t), black_box(q)))
            })
        });
    }
    // The previous, purely numerical solver (percentiles only: it is slow).
    let cs = cases(&nominal, 1000, false);
    percentiles("ik_solve_numeric_random_current", &cs, |t, q| {
        nominal.solve_numeric(t, q).is_ok()
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = bench_ik
}
criterion_main!(benches);
