//! Run outputs (issue 6 "Flight log and outputs"; ALGORITHMS.md §3.16): `report.json`, a
//! readable `report.md` and PNG figures (stem z-histogram before/after Stage 2, height per
//! head-on viewpoint, tick lateness histogram).
//!
//! Build a [`RunReport`] (plants via [`PlantReport::from_record`], accuracy via
//! [`AccuracySummary::compute`], timing via [`TimingReport::from_histograms`]) and call
//! [`write_report`].

mod context;
mod convert;
pub mod figures;
mod markdown;
mod types;

pub use context::ReportContext;
pub use figures::{Figure, FigureError};
pub use markdown::render as render_markdown;
pub use types::*;

use crate::flightlog::TickHistograms;
use std::path::{Path, PathBuf};

/// Report writing errors (figure problems are collected in [`ReportFiles`] instead).
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("report.json: {0}")]
    Json(String),
}

/// What [`write_report`] produced.
#[derive(Debug, Default)]
pub struct ReportFiles {
    pub json: PathBuf,
    pub markdown: PathBuf,
    pub figures: Vec<Figure>,
    /// Figures that could not be written (the report itself is still complete).
    pub figure_errors: Vec<String>,
}

/// File-name-safe version of a plant id.
pub fn safe_name(id: &str) -> String {
    id.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' || c == '_' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// Writes `report.json`, `report.md` and (with `figures`) the PNGs into `dir`:
/// `stem_hist_<plant>.png` for every plant with a stem histogram, `stage1_heights.png`,
/// `tick_lateness.png` and `tick_work.png` (when `ticks` is given).
pub fn write_report(
    dir: &Path,
    run: &RunReport,
    ticks: Option<&TickHistograms>,
    figures: bool,
) -> Result<ReportFiles, ReportError> {
    std::fs::create_dir_all(dir).map_err(|source| ReportError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out = ReportFiles {
        json: dir.join("report.json"),
        markdown: dir.join("report.md"),
        ..Default::default()
    };
    if figures {
        let mut push = |r: Result<Figure, FigureError>| match r {
            Ok(f) => out.figures.push(f),
            Err(e) => out.figure_errors.push(e.to_string()),
        };
        for p in &run.plants {
            if p.stem_hist_before.is_some() || p.stem_hist_after.is_some() {
                push(figures::stem_histogram(
                    &dir.join(format!("stem_hist_{}.png", safe_name(&p.id))),
                    &p.id,
                    p.stem_hist_before.as_ref(),
                    p.stem_hist_after.as_ref(),
                ));
            }
        }
        if run.plants.iter().any(|p| !p.stage1.is_empty()) {
            push(figures::stage1_heights(
                &dir.join("stage1_heights.png"),
                &run.plants,
            ));
        }
        if let Some(t) = ticks {
            push(figures::tick_histogram(
                &dir.join("tick_lateness.png"),
                "tick lateness",
                &t.lateness,
            ));
            push(figures::tick_histogram(
                &dir.join("tick_work.png"),
                "tick work time",
                &t.work,
            ));
        }
    }
    let json = serde_json::to_string_pretty(run).map_err(|e| ReportError::Json(e.to_string()))?;
    std::fs::write(&out.json, json).map_err(|source| ReportError::Io {
        path: out.json.clone(),
        source,
    })?;
    let names: Vec<String> = out
        .figures
        .iter()
        .filter_map(|f| f.path.file_name().map(|n| n.to_string_lossy().into_owned()))
        .collect();
    std::fs::write(&out.markdown, markdown::render(run, &names)).map_err(|source| {
        ReportError::Io {
            path: out.markdown.clone(),
            source,
        }
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests;
