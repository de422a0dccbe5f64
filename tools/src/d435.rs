//! `phenotool d435 snap`: camera bring-up on the robot. Opens the D435 exactly as `phenobot`
//! does with `hal = "real"` (`rt::real_rig::open_d435`: the `[camera]` / `[camera.d435]` nodes,
//! formats and intrinsics), captures `--frames` frames (the first ones of a fresh stream are
//! often dark while auto-exposure settles) and writes the last one: `colour.pgm` (the luma the
//! ArUco thread sees; `phenotool aruco` reads it) and `cloud.ply` (the coloured cloud in the
//! colour optical frame). Prints one JSON line with the counts and the camera counters.

use anyhow::Context;
use hal::aruco::{ColorSource, GrayImage};
use hal::{DepthCamera, RealClock};
use planner::io::ply::{write_ply, PlyFormat};
use planner::Cloud;
use serde_json::json;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

#[derive(clap::Subcommand)]
pub enum D435Cmd {
    /// Capture frames with the controller's camera path and save the last one.
    Snap {
        /// rt config with `[camera]` and `[camera.d435]`.
        #[arg(long, default_value = "/etc/phenobot/phenobot.toml")]
        config: PathBuf,
        /// Frames to capture (the last is saved).
        #[arg(long, default_value_t = 30)]
        frames: u32,
        /// Output folder.
        #[arg(long, default_value = "d435-snap")]
        out: PathBuf,
    },
}

pub fn run(c: D435Cmd) -> anyhow::Result<()> {
    let D435Cmd::Snap {
        config,
        frames,
        out,
    } = c;
    let cfg = rt::config::load(&config).with_context(|| format!("{}", config.display()))?;
    let clock = Arc::new(RealClock::new());
    let mut d = rt::real_rig::open_d435(&cfg, clock.clone())?;
    let depth = cfg.camera.d435.depth_intrinsics;
    let cap = (depth.width * depth.height) as usize;
    let mut cloud = Cloud::bounded(cap, planner::Channels::XYZ_RGB);
    let (mut ok, mut failed) = (0u32, Vec::new());
    for _ in 0..frames.max(1) {
        cloud.clear();
        let mut res = Ok(hal::FrameMeta {
            stamp: Duration::ZERO,
            n_points: 0,
            seq: 0,
        });
        cloud.fill_with(cap, |pts, cols| {
            res = d.camera.capture(Duration::ZERO, pts, cols);
            res.as_ref().map_or(0, |m| m.n_points)
        });
        match res {
            Ok(_) => ok += 1,
            Err(e) => failed.push(e.to_string()),
        }
    }
    std::fs::create_dir_all(&out).with_context(|| format!("{}", out.display()))?;
    let mut grey = GrayImage::new(0, 0, 0);
    let mut src = d.hub.source(Duration::from_secs(2));
    let colour = src
        .next_frame(&mut grey)
        .map(|_| ())
        .map_err(|e| e.to_string());
    if colour.is_ok() {
        std::fs::write(out.join("colour.pgm"), grey.to_pgm())?;
    }
    let ply = out.join("cloud.ply");
    write_ply(
        std::io::BufWriter::new(std::fs::File::create(&ply)?),
        &cloud,
        PlyFormat::BinaryLittleEndian,
        &[],
    )?;
    println!(
        "{}",
        json!({
            "op": "d435-snap",
            "frames_ok": ok,
            "frames_failed": failed.len(),
            "first_failures": failed.iter().take(5).collect::<Vec<_>>(),
            "last_cloud_points": cloud.len(),
            "colour": colour.map(|_| out.join("colour.pgm").display().to_string()),
            "cloud": ply.display().to_string(),
            "counters": d.counters.snapshot(),
        })
    );
    Ok(())
}
