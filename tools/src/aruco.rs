//! `phenotool aruco`: ArUco detection and board pose on a camera image (PNG or PGM), with the
//! detector the real-hardware path uses (`hal::aruco`, parameters from the config's
//! `[camera.aruco]`); prints one JSON line. With `--board` that board's pose is estimated,
//! otherwise every registered board's (`[[markers]] board`) that is in view. For bench checks
//! of printed boards with the robot's camera before a row, and as the detector's timing
//! benchmark (`--repeat`: median and max over repeated detections of the same image with the buffers
//! kept, as the ArUco thread runs it, beside the median with fresh buffers per call).

use anyhow::Context;
use hal::aruco::{estimate_board_pose, BoardLayout, DetectorScratch, GrayImage};
use hal::types::Intrinsics;
use serde_json::json;
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug, Clone)]
pub struct Args {
    /// Camera image (8-bit PNG or binary PGM).
    pub image: PathBuf,
    /// OpenCV dictionary name (default: the config's `[camera.aruco] dictionary`).
    #[arg(long)]
    pub dictionary: Option<String>,
    /// Board layout `MARKERS_X,MARKERS_Y,MARKER_LENGTH_M,SEPARATION_M,FIRST_ID`; with it the
    /// board pose `T_C_M` is estimated.
    #[arg(long)]
    pub board: Option<String>,
    /// rt config: `[camera] intrinsics` for the pose (scaled to the image size when it
    /// differs), `[camera.aruco]` for the detector, `[[markers]]` for the registered boards.
    #[arg(long, default_value = "config/default.toml")]
    pub config: PathBuf,
    /// Detections to time.
    #[arg(long, default_value_t = 1)]
    pub repeat: usize,
}

pub(crate) fn parse_board(s: &str) -> anyhow::Result<BoardLayout> {
    let v: Vec<&str> = s.split(',').collect();
    anyhow::ensure!(
        v.len() == 5,
        "--board wants MARKERS_X,MARKERS_Y,MARKER_LENGTH_M,SEPARATION_M,FIRST_ID, got {s:?}"
    );
    let layout = BoardLayout {
        markers_x: v[0].trim().parse().context("MARKERS_X")?,
        markers_y: v[1].trim().parse().context("MARKERS_Y")?,
        marker_length_m: v[2].trim().parse().context("MARKER_LENGTH_M")?,
        separation_m: v[3].trim().parse().context("SEPARATION_M")?,
        first_id: v[4].trim().parse().context("FIRST_ID")?,
    };
    anyhow::ensure!(
        layout.markers_x > 0
            && layout.markers_y > 0
            && layout.marker_length_m > 0.0
            && layout.separation_m >= 0.0,
        "--board: counts must be > 0, marker length > 0 and separation >= 0"
    );
    Ok(layout)
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let img = GrayImage::read(&a.image).with_context(|| format!("{}", a.image.display()))?;
    let cfg = rt::config::load(&a.config).with_context(|| format!("{}", a.config.display()))?;
    let mut aruco = cfg.camera.aruco.clone();
    if let Some(d) = &a.dictionary {
        aruco.dictionary = d.clone();
    }
    let det = aruco.detector()?;
    let boards: Vec<(String, BoardLayout)> = match a.board.as_deref() {
        Some(b) => vec![("--board".into(), parse_board(b)?)],
        None => cfg
            .markers
            .iter()
            .filter_map(|m| {
                m.board
                    .map(|b| (format!("marker {} ({})", m.id, m.plant), b))
            })
            .collect(),
    };
    // The ArUco thread's way (one scratch kept across frames) against the baseline of fresh
    // buffers per call, interleaved so both see the same machine load.
    let mut times_us = Vec::with_capacity(a.repeat.max(1));
    let mut fresh_us = Vec::with_capacity(a.repeat.max(1));
    let mut scratch = DetectorScratch::default();
    let mut found = Vec::new();
    for _ in 0..a.repeat.max(1) {
        let t0 = Instant::now();
        found = det.detect_with(&img, &mut scratch);
        times_us.push(t0.elapsed().as_secs_f64() * 1e6);
        let t0 = Instant::now();
        let again = det.detect(&img);
        fresh_us.push(t0.elapsed().as_secs_f64() * 1e6);
        anyhow::ensure!(
            again.len() == found.len(),
            "fresh and reused buffers disagree"
        );
    }
    times_us.sort_by(|x, y| x.total_cmp(y));
    fresh_us.sort_by(|x, y| x.total_cmp(y));
    let c = &cfg.camera.intrinsics;
    let (sx, sy) = (
        img.width as f64 / c.width as f64,
        img.height as f64 / c.height as f64,
    );
    let intr = Intrinsics {
        width: img.width as u32,
        height: img.height as u32,
        fx: c.fx * sx,
        fy: c.fy * sy,
        cx: c.cx * sx,
        cy: c.cy * sy,
        distortion: c.distortion,
    };
    let poses: Vec<_> = boards
        .iter()
        .filter(|(_, l)| found.iter().any(|m| l.contains(m.id)))
        .map(|(name, l)| match estimate_board_pose(l, &found, &intr) {
            Ok(p) => {
                let t = p.t_c_m.translation.vector;
                let (r, pi, y) = p.t_c_m.rotation.euler_angles();
                json!({"board": name, "markers": p.markers, "of": l.count(), "rms_px": p.rms_px,
                       "accepted": p.rms_px <= aruco.max_rms_px,
                       "xyz_m": [t.x, t.y, t.z],
                       "rpy_deg": [r.to_degrees(), pi.to_degrees(), y.to_degrees()]})
            }
            Err(e) => json!({"board": name, "error": e.to_string()}),
        })
        .collect();
    let markers: Vec<_> = found
        .iter()
        .map(|m| {
            json!({"id": m.id, "bit_errors": m.bit_errors,
                   "corners_px": m.corners_px.iter().map(|c| [c.x, c.y]).collect::<Vec<_>>()})
        })
        .collect();
    println!(
        "{}",
        json!({
            "op": "aruco",
            "image": a.image.display().to_string(),
            "width": img.width, "height": img.height,
            "dictionary": aruco.dictionary,
            "markers": markers,
            "board_poses": poses,
            "repeat": times_us.len(),
            "detect_median_us": times_us[times_us.len() / 2],
            "detect_max_us": times_us[times_us.len() - 1],
            "detect_fresh_buffers_median_us": fresh_us[fresh_us.len() / 2],
        })
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::parse_board;

    #[test]
    fn board_layouts_parse_and_malformed_ones_say_why() {
        let b = parse_board("3, 2, 0.03, 0.008, 6").unwrap();
        assert_eq!((b.markers_x, b.markers_y, b.first_id), (3, 2, 6));
        assert!(b.contains(11) && !b.contains(12));
        for bad in [
            "3,2,0.03,0.008",
            "3,2,x,0.008,0",
            "0,2,0.03,0.008,0",
            "3,2,0.03,-1,0",
        ] {
            assert!(parse_board(bad).is_err(), "{bad}");
        }
    }
}
