//! IK solve-time benchmark (issue 4: p99 target < 200 us). Criterion measures the mean per
//! solve; the custom loops also record every single solve and print p50 / p99 / max.
//!
//! `cargo bench -p hal --bench ik`

use criterion::{criterion_group, criterion_main, Criterion};
use hal::kinematics::{IkConfig, IkSolver, Tm5Kinematics};
use hal::Joints;
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use std::hint::black_box;
use std::time::{Duration, Instant};

fn cases(n: usize, near: bool) -> Vec<(Isometry3<f64>, Joints)> {
    let solver = IkSolver::new(Tm5Kinematics::default(), IkConfig::default());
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

fn percentiles(name: &str, solver: &IkSolver, cases: &[(Isometry3<f64>, Joints)]) {
    let mut t: Vec<Duration> = Vec::with_capacity(cases.len());
    let mut failed = 0;
    for (target, cur) in cases {
        let t0 = Instant::now();
        let r = black_box(solver.solve(black_box(target), black_box(cur)));
        t.push(t0.elapsed());
        failed += usize::from(r.is_err());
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
    let solver = IkSolver::new(Tm5Kinematics::default(), IkConfig::default());
    for (name, near) in [
        ("ik_solve_near_current", true),
        ("ik_solve_random_current", false),
    ] {
        let cs = cases(2000, near);
        percentiles(name, &solver, &cs);
        let mut i = 0;
        c.bench_function(name, |b| {
            b.iter(|| {
                let (t, q) = &cs[i % cs.len()];
                i += 1;
                black_box(solver.solve(black_box(t), black_box(q)))
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = bench_ik
}
criterion_main!(benches);
