//! PNG figures (plotters, bitmap backend; issue 6 "Flight log and outputs"):
//! stem z-histogram before/after Stage 2 (§3.9 / §3.15, thesis Fig. 7.41-style overlay),
//! plant height per head-on viewpoint (§3.14), tick lateness histogram.
//!
//! Text needs a system font (plotters `ttf`). When text rendering fails (no fonts on the
//! machine) each figure is drawn again without any text: the bars/lines are still there and
//! the caller learns it from [`Figure::text`].

use super::types::{PlantReport, ZHistogram};
use crate::flightlog::HistogramRecord;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

const SIZE: (u32, u32) = (800, 500);

/// One written figure.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Figure {
    pub path: PathBuf,
    /// Drawn with captions and axis labels (`false`: fonts were unavailable).
    pub text: bool,
}

/// Figure errors (file creation / encoding; missing fonts are handled by the fallback).
#[derive(Debug, thiserror::Error)]
#[error("figure {path}: {message}")]
pub struct FigureError {
    pub path: PathBuf,
    pub message: String,
}

pub(crate) fn draw_with_fallback(
    path: &Path,
    f: impl Fn(&Path, bool) -> Result<(), String>,
) -> Result<Figure, FigureError> {
    match f(path, true) {
        Ok(()) => Ok(Figure {
            path: path.to_path_buf(),
            text: true,
        }),
        Err(first) => f(path, false)
            .map(|()| Figure {
                path: path.to_path_buf(),
                text: false,
            })
            .map_err(|e| FigureError {
                path: path.to_path_buf(),
                message: format!("{e} (with text: {first})"),
            }),
    }
}

fn e2s<E: std::fmt::Debug>(e: E) -> String {
    format!("{e:?}")
}

/// Stem z-histogram before (blue) and after (red) Stage 2, bins in `{P_i}` z.
pub fn stem_histogram(
    path: &Path,
    plant: &str,
    before: Option<&ZHistogram>,
    after: Option<&ZHistogram>,
) -> Result<Figure, FigureError> {
    draw_with_fallback(path, |p, text| {
        let root = BitMapBackend::new(p, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(e2s)?;
        let hs: Vec<&ZHistogram> = [before, after].into_iter().flatten().collect();
        let z_lo = hs.iter().map(|h| h.z0_m).fold(f64::INFINITY, f64::min);
        let z_hi = hs
            .iter()
            .map(|h| h.z0_m + h.bin_m * h.counts.len() as f64)
            .fold(f64::NEG_INFINITY, f64::max);
        let (z_lo, z_hi) = if z_lo.is_finite() && z_hi > z_lo {
            (z_lo, z_hi)
        } else {
            (0.0, 1.0)
        };
        let y_hi = hs
            .iter()
            .flat_map(|h| h.counts.iter())
            .copied()
            .max()
            .unwrap_or(1)
            .max(1) as f64
            * 1.1;
        let mut b = ChartBuilder::on(&root);
        b.margin(15);
        if text {
            b.caption(format!("{plant}: stem z-histogram"), ("sans-serif", 22))
                .x_label_area_size(40)
                .y_label_area_size(50);
        }
        let mut chart = b.build_cartesian_2d(z_lo..z_hi, 0.0..y_hi).map_err(e2s)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("z in {P} (m)")
                .y_desc("stem points per bin")
                .draw()
                .map_err(e2s)?;
        }
        // before: filled blue bars; after: red bar outlines on top (the filled-in gaps show)
        let styles = [
            (before, BLUE.mix(0.45).filled(), "after Stage 1"),
            (after, RED.stroke_width(2), "after Stage 2"),
        ];
        for (h, style, label) in styles {
            let Some(h) = h else { continue };
            let s = chart
                .draw_series(h.counts.iter().enumerate().map(|(i, c)| {
                    let x0 = h.z0_m + i as f64 * h.bin_m;
                    Rectangle::new([(x0, 0.0), (x0 + h.bin_m, f64::from(*c))], style)
                }))
                .map_err(e2s)?;
            if text {
                s.label(label)
                    .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 12, y + 5)], style));
            }
        }
        if text {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(e2s)?;
        }
        root.present().map_err(e2s)
    })
}

/// Plant height after each head-on viewpoint (Stage 1), one line per plant.
pub fn stage1_heights(path: &Path, plants: &[PlantReport]) -> Result<Figure, FigureError> {
    draw_with_fallback(path, |p, text| {
        let root = BitMapBackend::new(p, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(e2s)?;
        let n_max = plants
            .iter()
            .map(|p| p.stage1.len())
            .max()
            .unwrap_or(0)
            .max(2);
        let h_max = plants
            .iter()
            .flat_map(|p| p.stage1.iter().map(|s| s.height_m))
            .filter(|h| h.is_finite())
            .fold(0.1f64, f64::max)
            * 1.15;
        let mut b = ChartBuilder::on(&root);
        b.margin(15);
        if text {
            b.caption("plant height per head-on viewpoint", ("sans-serif", 22))
                .x_label_area_size(40)
                .y_label_area_size(50);
        }
        let mut chart = b
            .build_cartesian_2d(1f64..n_max as f64, 0f64..h_max)
            .map_err(e2s)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("head-on viewpoint")
                .y_desc("height of P_global (m)")
                .draw()
                .map_err(e2s)?;
        }
        for (i, pl) in plants.iter().enumerate() {
            let color = Palette99::pick(i).to_rgba();
            let pts: Vec<(f64, f64)> = pl
                .stage1
                .iter()
                .enumerate()
                .filter(|(_, s)| s.height_m.is_finite())
                .map(|(k, s)| (k as f64 + 1.0, s.height_m))
                .collect();
            if pts.is_empty() {
                continue;
            }
            let s = chart
                .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
                .map_err(e2s)?;
            if text {
                s.label(pl.id.clone()).legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 15, y)], color.stroke_width(2))
                });
            }
            chart
                .draw_series(pts.iter().map(|pt| Circle::new(*pt, 3, color.filled())))
                .map_err(e2s)?;
            if let Some(t) = &pl.truth {
                chart
                    .draw_series(LineSeries::new(
                        vec![(1.0, t.height_m), (n_max as f64, t.height_m)],
                        color.mix(0.4).stroke_width(1),
                    ))
                    .map_err(e2s)?;
            }
        }
        if text && !plants.is_empty() {
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(e2s)?;
        }
        root.present().map_err(e2s)
    })
}

/// Tick lateness histogram (log count axis) up to a little beyond the maximum.
pub fn tick_histogram(
    path: &Path,
    title: &str,
    h: &HistogramRecord,
) -> Result<Figure, FigureError> {
    draw_with_fallback(path, |p, text| {
        let root = BitMapBackend::new(p, SIZE).into_drawing_area();
        root.fill(&WHITE).map_err(e2s)?;
        let x_max_us = (h
            .upper_ns
            .iter()
            .copied()
            .filter(|u| *u != u64::MAX)
            .max()
            .unwrap_or(1_000)
            .max(h.max_ns.min(u64::MAX / 2)) as f64
            / 1e3)
            .max(1.0)
            * 1.05;
        let c_max = h.counts.iter().copied().max().unwrap_or(1).max(1) as f64 * 2.0;
        let mut b = ChartBuilder::on(&root);
        b.margin(15);
        if text {
            b.caption(title, ("sans-serif", 22))
                .x_label_area_size(40)
                .y_label_area_size(60);
        }
        let mut chart = b
            .build_cartesian_2d(0f64..x_max_us, (0.5f64..c_max).log_scale())
            .map_err(e2s)?;
        if text {
            chart
                .configure_mesh()
                .x_desc("microseconds")
                .y_desc("ticks")
                .draw()
                .map_err(e2s)?;
        }
        chart
            .draw_series(
                h.lower_ns
                    .iter()
                    .zip(&h.upper_ns)
                    .zip(&h.counts)
                    .map(|((lo, up), c)| {
                        let x0 = *lo as f64 / 1e3;
                        let x1 = if *up == u64::MAX {
                            x_max_us
                        } else {
                            *up as f64 / 1e3
                        };
                        Rectangle::new([(x0, 0.5), (x1, *c as f64)], BLUE.mix(0.7).filled())
                    }),
            )
            .map_err(e2s)?;
        root.present().map_err(e2s)
    })
}
