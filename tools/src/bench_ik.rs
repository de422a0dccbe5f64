//! `phenotool bench-ik`: IK property run + solve-time percentiles (issue 4: >= 99.5 % solved,
//! position error < 0.1 mm, orientation < 0.01 deg, p99 solve time < 200 us). Prints one JSON
//! line.
//!
//! Targets are the FK of uniformly random joints within the limits (so every one is reachable);
//! the current joints are independent random joints (`--current random`, the hard case) or the
//! generating joints +-0.2 rad (`--current near`). Every solve is timed on its own (single
//! thread, no warm-up beyond `--warmup` solves); errors are re-checked with FK, never taken from
//! the solver. Because a loaded machine preempts single solves, the slowest 1 % are solved again
//! (best of 5) and reported as `slow_retimed_max_us`: when that is far below `max_us`, the
//! outliers were scheduling, not the solver.

use hal::kinematics::{DeltaDh, IkConfig, IkSolver, Tm5Kinematics};
use hal::Joints;
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use serde_json::json;
use std::hint::black_box;
use std::time::Instant;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum CurrentArg {
    /// Independent random current joints.
    Random,
    /// Generating joints +-0.2 rad.
    Near,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum SolverArg {
    /// `IkSolver::solve` (closed form + refinement + numerical fallback).
    Solve,
    /// `IkSolver::solve_numeric` (the purely numerical multi-seed solver).
    Numeric,
}

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Number of random target poses.
    #[arg(long, default_value_t = 10_000)]
    pub n: usize,
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    #[arg(long, value_enum, default_value_t = CurrentArg::Random)]
    pub current: CurrentArg,
    #[arg(long, value_enum, default_value_t = SolverArg::Solve)]
    pub solver: SolverArg,
    /// Use a DeltaDH-calibrated model (alpha/beta corrections: closed form + LM refinement).
    #[arg(long)]
    pub delta_dh: bool,
    /// Untimed solves before the measurement.
    #[arg(long, default_value_t = 200)]
    pub warmup: usize,
}

/// The DeltaDH model of the hal IK tests and bench.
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

fn pct<T: Copy>(sorted: &[T], f: f64) -> Option<T> {
    (!sorted.is_empty()).then(|| sorted[((sorted.len() - 1) as f64 * f).round() as usize])
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_default()
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let kin = if a.delta_dh {
        delta_dh()
    } else {
        Tm5Kinematics::default()
    };
    let solver = IkSolver::new(kin.clone(), IkConfig::default());
    let lim = solver.limits_rad();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let cases: Vec<(Isometry3<f64>, Joints)> = (0..a.n)
        .map(|_| {
            let q: Joints = core::array::from_fn(|j| rng.gen_range(lim[j].0..lim[j].1));
            let cur: Joints = match a.current {
                CurrentArg::Near => core::array::from_fn(|j| {
                    (q[j] + rng.gen_range(-0.2..0.2)).clamp(lim[j].0, lim[j].1)
                }),
                CurrentArg::Random => core::array::from_fn(|j| rng.gen_range(lim[j].0..lim[j].1)),
            };
            (kin.fk(&q), cur)
        })
        .collect();
    let solve = |t: &Isometry3<f64>, c: &Joints| match a.solver {
        SolverArg::Solve => solver.solve(t, c),
        SolverArg::Numeric => solver.solve_numeric(t, c),
    };
    for (t, c) in cases.iter().cycle().take(a.warmup.min(10 * a.n)) {
        black_box(solve(t, c)).ok();
    }
    let load_before = loadavg();
    let mut times_us = Vec::with_capacity(a.n);
    let mut results = Vec::with_capacity(a.n);
    let wall = Instant::now();
    for (t, c) in &cases {
        let t0 = Instant::now();
        let r = black_box(solve(black_box(t), black_box(c)));
        times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        results.push(r);
    }
    let wall_s = wall.elapsed().as_secs_f64();
    let (mut solved, mut bad) = (0usize, 0usize);
    let (mut pos_max, mut rot_max) = (0.0f64, 0.0f64);
    let mut iters = Vec::new();
    let mut numeric_seed = 0usize;
    for ((target, _), r) in cases.iter().zip(&results) {
        let Ok(s) = r else { continue };
        let f = kin.fk(&s.q_rad);
        let pos = (f.translation.vector - target.translation.vector).norm();
        let rot = f.rotation.angle_to(&target.rotation);
        let in_limits = s
            .q_rad
            .iter()
            .zip(&lim)
            .all(|(v, (lo, hi))| *v >= *lo && *v <= *hi);
        if !in_limits || pos >= 1e-4 || rot.to_degrees() >= 0.01 {
            bad += 1;
            continue;
        }
        solved += 1;
        pos_max = pos_max.max(pos);
        rot_max = rot_max.max(rot);
        iters.push(s.iterations);
        numeric_seed += usize::from(s.seed > 0);
    }
    // re-time the slowest 1 % (best of 5) to separate preemption from solver cost
    let mut order: Vec<usize> = (0..a.n).collect();
    order.sort_by(|x, y| times_us[*y].total_cmp(&times_us[*x]));
    let slow = &order[..(a.n / 100).max(1).min(a.n)];
    let mut retimed_max = 0.0f64;
    for &i in slow {
        let (t, c) = &cases[i];
        let best = (0..5)
            .map(|_| {
                let t0 = Instant::now();
                black_box(solve(black_box(t), black_box(c))).ok();
                t0.elapsed().as_secs_f64() * 1e6
            })
            .fold(f64::INFINITY, f64::min);
        retimed_max = retimed_max.max(best);
    }
    let mean = times_us.iter().sum::<f64>() / a.n.max(1) as f64;
    times_us.sort_by(f64::total_cmp);
    iters.sort_unstable();
    let r3 = |v: Option<f64>| v.map(|x| (x * 1e3).round() / 1e3);
    println!(
        "{}",
        json!({
            "bench": "ik",
            "solver": format!("{:?}", a.solver).to_lowercase(),
            "model": if a.delta_dh { "delta_dh" } else { "nominal" },
            "current": format!("{:?}", a.current).to_lowercase(),
            "n": a.n,
            "seed": a.seed,
            "solved": solved,
            "failed": a.n - solved - bad,
            "wrong": bad,
            "success_pct": 100.0 * solved as f64 / a.n.max(1) as f64,
            "pos_err_max_mm": pos_max * 1e3,
            "rot_err_max_deg": rot_max.to_degrees(),
            "p50_us": r3(pct(&times_us, 0.5)),
            "p90_us": r3(pct(&times_us, 0.9)),
            "p99_us": r3(pct(&times_us, 0.99)),
            "p999_us": r3(pct(&times_us, 0.999)),
            "max_us": r3(pct(&times_us, 1.0)),
            "mean_us": r3(Some(mean)),
            "slow_retimed_max_us": r3(Some(retimed_max)),
            "lm_iterations_p50": pct(&iters, 0.5),
            "lm_iterations_p99": pct(&iters, 0.99),
            "lm_iterations_max": pct(&iters, 1.0),
            "from_numeric_seed": numeric_seed,
            "wall_s": wall_s,
            "threads": 1,
            "loadavg_before": load_before,
            "loadavg_after": loadavg(),
        })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_run_prints() {
        run(Args {
            n: 50,
            seed: 1,
            current: CurrentArg::Random,
            solver: SolverArg::Solve,
            delta_dh: false,
            warmup: 5,
        })
        .unwrap();
    }
}
