//! The mission's fruit fits (`[planner.segmentation.fruit]` of `Config::default()`) against the
//! planner's single-scan defaults, on the cloud shapes the segmentation meets in `P_d1` (5 mm
//! voxel centroids) of a merged cloud: a fruit seen by several views is a *thick* shell (the
//! views' residual misregistration and depth noise: 2-5 mm measured on the simulated rows),
//! and a cupped leaf blade is a thin, gently curved sheet.

use nalgebra::Point3;
use planner::plant::fruit::{detect_fruits, FruitConfig};
use planner::spatial::KdIndex;
use planner::synth::SplitMix64;

/// The visible part of a sphere (centre `c`, radius `r_m`; directions with `y <= 0.3`, the
/// aisle side and the top, as from the head-on and overhead views) on a ~5 mm lattice, each
/// point moved radially by a uniform draw in `±thick_m / 2`.
fn fruit_shell(c: [f64; 3], r_m: f64, thick_m: f64, rng: &mut SplitMix64) -> Vec<Point3<f32>> {
    let area = 4.0 * std::f64::consts::PI * r_m * r_m;
    let n = (area / (0.005 * 0.005)) as usize;
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .filter_map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let rho = (1.0 - z * z).sqrt();
            let (x, y) = (
                rho * (golden * i as f64).cos(),
                rho * (golden * i as f64).sin(),
            );
            (y <= 0.3).then(|| {
                let r = r_m + thick_m * (rng.uniform() - 0.5);
                Point3::new(
                    (c[0] + r * x) as f32,
                    (c[1] + r * y) as f32,
                    (c[2] + r * z) as f32,
                )
            })
        })
        .collect()
}

/// A cupped blade (the simulator's: `w = -kappa r^2`, here `kappa = 3`, the cup's steep end)
/// 16 cm across on a 5 mm grid with 1 mm of noise, centred at `c`.
fn cupped_blade(c: [f64; 3], rng: &mut SplitMix64) -> Vec<Point3<f32>> {
    let mut out = Vec::new();
    for i in -16..=16 {
        for j in -16..=16 {
            let (x, y) = (i as f64 * 0.005, j as f64 * 0.005);
            if x * x + y * y > 0.08 * 0.08 {
                continue;
            }
            let w = -3.0 * (x * x + y * y) + 0.001 * rng.gauss();
            out.push(Point3::new(
                (c[0] + x) as f32,
                (c[1] + y) as f32,
                (c[2] + w) as f32,
            ));
        }
    }
    out
}

fn fruits(points: &[Point3<f32>], cfg: &FruitConfig) -> Vec<planner::plant::fruit::Fruit> {
    let kd = KdIndex::build(points);
    let all: Vec<usize> = (0..points.len()).collect();
    detect_fruits(points, &kd, &all, cfg)
        .into_iter()
        .map(|(f, _)| f)
        .collect()
}

#[test]
fn a_thick_fruit_shell_is_found_with_the_merged_view_fits_and_a_blade_is_not() {
    let mission = rt::config::Config::default().planner.segmentation.fruit;
    let single_scan = FruitConfig::default();
    let mut rng = SplitMix64::new(20);
    let centre = [0.05, 0.1, 0.45];
    let fruit = fruit_shell(centre, 0.05, 0.004, &mut rng);
    let blade = cupped_blade([-0.1, 0.0, 0.3], &mut rng);

    let found = fruits(&fruit, &mission);
    assert_eq!(found.len(), 1, "one fruit: {found:?}");
    let f = found[0];
    let off = ((f.center_m[0] - centre[0]).powi(2)
        + (f.center_m[1] - centre[1]).powi(2)
        + (f.center_m[2] - centre[2]).powi(2))
    .sqrt();
    assert!(off < 0.01, "centre {:?} is {off:.4} m off", f.center_m);
    assert!((f.radius_m - 0.05).abs() < 0.01, "radius {}", f.radius_m);
    // Why the mission does not use the planner default: a 2.5 cm neighbourhood of a 4 mm thick
    // shell fits no sphere within 0.8 mm, so no point votes.
    assert!(
        fruits(&fruit, &single_scan).is_empty(),
        "single-scan fits on a thick shell"
    );
    // Nor the mission's fits before stop 20 (2.5 cm, 1 mm): they found shells up to ~3 mm thick.
    let narrow = FruitConfig {
        max_residual_m: 0.001,
        ..single_scan
    };
    assert!(fruits(&fruit, &narrow).is_empty(), "2.5 cm / 1 mm fits");

    // The blade alone, and beside the fruit: never a fruit of its own.
    assert!(fruits(&blade, &mission).is_empty(), "a blade is no fruit");
    let mut both = fruit.clone();
    both.extend_from_slice(&blade);
    assert_eq!(fruits(&both, &mission).len(), 1, "the blade adds no fruit");
}
