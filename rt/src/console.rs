//! What `phenobot run` prints: one line per mission phase group (and every failure note), taken
//! from the telemetry stream on the logger thread, and the end-of-run summary line.

use crate::mission::phase::{Phase, PhaseGroup};
use crate::report::{PlantOutcome, RunReport};
use crate::telemetry::{Note, Telemetry};

/// A console line for a telemetry record, if it deserves one (a new phase group, the end of a
/// plant, a safe stop, or any phase change with a note).
pub fn console_line(t: &Telemetry, last_group: &mut Option<PhaseGroup>) -> Option<String> {
    let Telemetry::Phase {
        t,
        plant,
        marker_id,
        phase,
        note,
    } = t
    else {
        return None;
    };
    let g = phase.group();
    let who = match (plant, marker_id) {
        (Some(p), Some(m)) => format!("plant {p} (marker {m})"),
        _ => "row".to_string(),
    };
    let noteworthy = !matches!(note, Note::None);
    let new_group = *last_group != Some(g) || matches!(phase, Phase::Done | Phase::SafeStop);
    if !new_group && !noteworthy {
        return None;
    }
    *last_group = Some(g);
    let mut s = format!("[{:8.2} s] {who}: {}", t.as_secs_f64(), phase.name());
    if noteworthy {
        s.push_str(&format!("  ({note:?})"));
    }
    Some(s)
}

fn opt(x: Option<f64>, f: impl Fn(f64) -> String) -> String {
    x.map_or_else(|| "-".to_string(), f)
}

/// The one-line summary printed at the end of a run.
pub fn summary_line(run: &RunReport, report_path: &std::path::Path) -> String {
    let done = run
        .plants
        .iter()
        .filter(|p| p.status == PlantOutcome::Done)
        .count();
    let mut s = format!("done: {done}/{} plants ok", run.plants.len());
    if let Some(a) = &run.accuracy {
        s.push_str(&format!(
            " | median height error {} | nodes exact {} (mean |err| {}; every node in view on {}) | organ labels {} | eta_sp>=0.85 {}",
            opt(a.median_height_error_m, |v| format!("{:.1} mm", v * 1e3)),
            opt(a.nodes_exact_frac, |v| format!("{:.0}%", v * 100.0)),
            opt(a.nodes_abs_error_mean, |v| format!("{v:.2}")),
            opt(a.nodes_all_seen_frac, |v| format!("{:.0}%", v * 100.0)),
            opt(a.organ_accuracy_mean, |v| format!("{:.1}%", v * 100.0)),
            opt(a.eta_sp_ok_frac, |v| format!("{:.0}%", v * 100.0)),
        ));
    }
    if let Some(t) = &run.timing {
        s.push_str(&format!(" | tick work p99.9 {:.1} us", t.work_p999_us));
        if let Some(c) = t.work_cpu_p999_us {
            s.push_str(&format!(" (CPU {c:.1} us)"));
        }
    }
    s.push_str(&format!(" | report {}", report_path.display()));
    s
}
