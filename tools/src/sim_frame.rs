//! `phenotool sim-frame`: renders one simulated D435 frame of a plant to PLY with
//! `x y z red green blue label instance` (label 0 other, 1 stem, 2 petiole, 3 leaf, 4 fruit;
//! instance 0 for non-organs, else `(plant + 1) * 1000 + organ`). Same arguments, same bytes.
//! `--png` also writes the frame as a colour image (the camera's view: each returned point's
//! colour at its pixel, black where there is no return), `--depth-png` the noise-free depth
//! (near = bright, no return = black).

use anyhow::Context;
use hal::sim::ply::write_ply;
use hal::sim::{view_pose, CameraMount, SimConfig, SimDepthCamera, SimShared, SimWorld, View};
use nalgebra::Point3;
use std::path::PathBuf;
use std::sync::Arc;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ViewArg {
    HeadOn,
    Top,
    Side,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum FrameArg {
    /// Camera optical frame {C} (what the camera publishes).
    Camera,
    /// Plant frame {P} of the rendered plant.
    Plant,
}

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// World seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Plant index (side * slots_per_side + slot; 0..7 face the aisle).
    #[arg(long, default_value_t = 3)]
    pub plant: usize,
    #[arg(long, value_enum, default_value_t = ViewArg::HeadOn)]
    pub view: ViewArg,
    #[arg(long, default_value_t = 848)]
    pub width: u32,
    #[arg(long, default_value_t = 480)]
    pub height: u32,
    /// Coordinate frame of the written points.
    #[arg(long, value_enum, default_value_t = FrameArg::Camera)]
    pub frame: FrameArg,
    /// Write ascii PLY instead of binary little endian.
    #[arg(long)]
    pub ascii: bool,
    /// Optional sim config (JSON, `hal::sim::SimConfig` schema, missing keys default).
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long)]
    pub out: PathBuf,
    /// Also write the colour image of the frame (PNG).
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Also write the noise-free depth image of the frame (PNG, near = bright).
    #[arg(long)]
    pub depth_png: Option<PathBuf>,
}

/// Writes an RGB image (row-major, `w * h` pixels) as PNG.
fn write_png(path: &std::path::Path, w: u32, h: u32, rgb: &[[u8; 3]]) -> anyhow::Result<()> {
    use plotters::prelude::*;
    let mut root = BitMapBackend::new(path, (w, h));
    for (i, c) in rgb.iter().enumerate() {
        let (x, y) = ((i as u32 % w) as i32, (i as u32 / w) as i32);
        root.draw_pixel((x, y), RGBColor(c[0], c[1], c[2]).to_backend_color())
            .map_err(|e| anyhow::anyhow!("drawing {}: {e:?}", path.display()))?;
    }
    root.present()
        .map_err(|e| anyhow::anyhow!("writing {}: {e:?}", path.display()))?;
    Ok(())
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut cfg = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str::<SimConfig>(&text)
                .with_context(|| format!("parsing {}", p.display()))?
        }
        None => SimConfig::default(),
    };
    cfg.camera.width = a.width;
    cfg.camera.height = a.height;
    let world = Arc::new(SimWorld::new(&cfg.world, &cfg.plant, a.seed));
    let n_plants = world.plants().len();
    let view = match a.view {
        ViewArg::HeadOn => View::HeadOn,
        ViewArg::Top => View::Top,
        ViewArg::Side => View::Side,
    };
    let pose = view_pose(&world, a.plant, view)
        .with_context(|| format!("no plant {} (the row has {n_plants})", a.plant))?;
    let shared = Arc::new(SimShared::new(cfg.arm.q_start_rad, cfg.ugv.start_xy_yaw));
    let mut cam = SimDepthCamera::new(
        world.clone(),
        shared,
        CameraMount::from_config(&cfg),
        &cfg.camera,
        a.seed,
    );
    let n = cam.max_points();
    let mut pts = vec![Point3::origin(); n];
    let mut cols = vec![[0u8; 3]; n];
    let k = cam
        .render_from(&pose, &mut pts, &mut cols)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    pts.truncate(k);
    cols.truncate(k);
    if a.frame == FrameArg::Plant {
        let t_p_c = (world.plants()[a.plant].t_g_p.inverse() * pose).cast::<f32>();
        for p in pts.iter_mut() {
            *p = t_p_c * *p;
        }
    }
    let (w, h) = (a.width, a.height);
    if let Some(png) = &a.png {
        let mut img = vec![[0u8; 3]; (w * h) as usize];
        for (t, c) in cam.last_truth().iter().zip(&cols) {
            img[t.pixel as usize] = *c;
        }
        write_png(png, w, h, &img)?;
        println!("colour image -> {}", png.display());
    }
    if let Some(png) = &a.depth_png {
        let depth = cam.last_depth();
        let (zmin, zmax) = (cfg.camera.min_range_m as f32, cfg.camera.max_range_m as f32);
        let img: Vec<[u8; 3]> = depth
            .iter()
            .map(|&z| {
                if z <= 0.0 {
                    [0, 0, 0]
                } else {
                    let g = (255.0 * (1.0 - (z - zmin) / (zmax - zmin))).clamp(16.0, 255.0) as u8;
                    [g, g, g]
                }
            })
            .collect();
        write_png(png, w, h, &img)?;
        println!("depth image -> {}", png.display());
    }
    let labels: Vec<u8> = cam.last_truth().iter().map(|t| t.class as u8).collect();
    let inst: Vec<u32> = cam.last_truth().iter().map(|t| t.instance_id()).collect();
    let mut buf = Vec::with_capacity(64 + k * 20);
    write_ply(&mut buf, &pts, &cols, Some((&labels, &inst)), !a.ascii)?;
    std::fs::write(&a.out, &buf).with_context(|| format!("writing {}", a.out.display()))?;
    let t = &world.plants()[a.plant].truth;
    println!(
        "{} points -> {} (plant {}: height {:.3} m, {} nodes, {} leaves, fruit {})",
        k,
        a.out.display(),
        a.plant,
        t.height_m,
        t.node_count,
        t.leaf_count,
        t.fruit.is_some()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(seed: u64, out: PathBuf) -> Args {
        Args {
            seed,
            plant: 2,
            view: ViewArg::Side,
            width: 160,
            height: 90,
            frame: FrameArg::Camera,
            ascii: false,
            config: None,
            out,
            png: None,
            depth_png: None,
        }
    }

    #[test]
    fn same_arguments_give_the_same_bytes() {
        let d = std::env::temp_dir();
        let pid = std::process::id();
        let (a, b, c) = (
            d.join(format!("simframe_a_{pid}.ply")),
            d.join(format!("simframe_b_{pid}.ply")),
            d.join(format!("simframe_c_{pid}.ply")),
        );
        run(args(4, a.clone())).unwrap();
        run(args(4, b.clone())).unwrap();
        run(args(5, c.clone())).unwrap();
        let (ba, bb, bc) = (
            std::fs::read(&a).unwrap(),
            std::fs::read(&b).unwrap(),
            std::fs::read(&c).unwrap(),
        );
        assert!(ba.len() > 1000);
        assert_eq!(ba, bb);
        assert_ne!(ba, bc);
        let cloud = hal::sim::ply::read_ply(&ba).unwrap();
        assert!(!cloud.points.is_empty() && cloud.colors.len() == cloud.points.len());
        for p in [&a, &b, &c] {
            std::fs::remove_file(p).ok();
        }
        let png = d.join(format!("simframe_{pid}.png"));
        let dpng = d.join(format!("simframe_depth_{pid}.png"));
        run(Args {
            png: Some(png.clone()),
            depth_png: Some(dpng.clone()),
            ..args(4, a.clone())
        })
        .unwrap();
        for p in [&png, &dpng] {
            let bytes = std::fs::read(p).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{}", p.display());
            std::fs::remove_file(p).ok();
        }
        std::fs::remove_file(&a).ok();
        assert!(run(Args {
            plant: 999,
            ..args(4, d.join("never.ply"))
        })
        .is_err());
    }
}
