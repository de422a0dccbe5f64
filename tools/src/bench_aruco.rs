//! `phenotool bench-aruco`: accuracy and time of the real-hardware ArUco path against distance,
//! on rendered camera images (`hal::aruco::render`: the config's colour intrinsics and
//! distortion, grey-level noise, random board attitudes within `--tilt-deg`). Per distance it
//! prints the detection rate, the position / rotation error of `T_C_M` (median, p95, max) and
//! the detection time (median, max), as one JSON line. The simulator's marker noise model
//! (thesis Table 7.7: 2 mm at 1.1 m, 0.41 mm at 0.5 m, per axis) can be read beside it.

use anyhow::Context;
use hal::aruco::render::{render_board, Scene};
use hal::aruco::{estimate_board_pose, BoardLayout};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// rt config: `[camera] intrinsics` and `[camera.aruco]`.
    #[arg(long, default_value = "config/default.toml")]
    pub config: PathBuf,
    /// Board: MARKERS_X,MARKERS_Y,MARKER_LENGTH_M,SEPARATION_M,FIRST_ID.
    #[arg(long, default_value = "3,2,0.03,0.008,0")]
    pub board: String,
    /// Camera-to-board distances, m.
    #[arg(long, value_delimiter = ',', default_value = "0.3,0.5,0.8,1.1")]
    pub distances_m: Vec<f64>,
    /// Views per distance.
    #[arg(long, default_value_t = 20)]
    pub views: u32,
    /// Largest board tilt away from face-on, deg.
    #[arg(long, default_value_t = 30.0)]
    pub tilt_deg: f64,
    /// Grey-level noise std of the rendered images.
    #[arg(long, default_value_t = 2.0)]
    pub noise: f64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn pct(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let cfg = rt::config::load(&a.config).with_context(|| format!("{}", a.config.display()))?;
    let intr = cfg.camera.intrinsics.to_hal();
    let det = cfg.camera.aruco.detector()?;
    let layout: BoardLayout = crate::aruco::parse_board(&a.board)?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(a.seed);
    let tilt = a.tilt_deg.to_radians();
    let mut rows = Vec::new();
    for &d in &a.distances_m {
        let (mut pos_mm, mut rot_deg, mut t_ms) = (Vec::new(), Vec::new(), Vec::new());
        let mut found = 0;
        for k in 0..a.views {
            let face = UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0);
            let att = UnitQuaternion::from_euler_angles(
                rng.gen_range(-tilt..=tilt),
                rng.gen_range(-tilt..=tilt),
                rng.gen_range(-std::f64::consts::PI..std::f64::consts::PI),
            );
            let t = Isometry3::from_parts(
                Translation3::new(
                    rng.gen_range(-0.05..0.05) * d,
                    rng.gen_range(-0.05..0.05) * d,
                    d,
                ),
                att * face,
            );
            let scene = Scene {
                noise_std: a.noise,
                seed: a.seed * 1000 + k as u64,
                ..Scene::default()
            };
            let img = render_board(&det.dictionary, &layout, &intr, &t, &scene);
            let t0 = Instant::now();
            let m = det.detect(&img);
            t_ms.push(t0.elapsed().as_secs_f64() * 1e3);
            if let Ok(p) = estimate_board_pose(&layout, &m, &intr) {
                found += 1;
                pos_mm.push((p.t_c_m.translation.vector - t.translation.vector).norm() * 1e3);
                rot_deg.push(p.t_c_m.rotation.angle_to(&t.rotation).to_degrees());
            }
        }
        rows.push(json!({
            "distance_m": d,
            "detected": found, "views": a.views,
            "position_error_mm": {"median": pct(&mut pos_mm, 0.5), "p95": pct(&mut pos_mm, 0.95), "max": pct(&mut pos_mm, 1.0)},
            "rotation_error_deg": {"median": pct(&mut rot_deg, 0.5), "p95": pct(&mut rot_deg, 0.95), "max": pct(&mut rot_deg, 1.0)},
            "detect_ms": {"median": pct(&mut t_ms, 0.5), "max": pct(&mut t_ms, 1.0)},
        }));
    }
    println!(
        "{}",
        json!({
            "op": "bench-aruco",
            "image": [intr.width, intr.height],
            "board": a.board, "dictionary": det.dictionary.name,
            "tilt_deg": a.tilt_deg, "noise": a.noise,
            "rows": rows,
        })
    );
    Ok(())
}
