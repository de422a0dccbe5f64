//! What turns a planner-thread [`PlantRecord`] into a [`PlantReport`]: the plant names of the
//! marker registry (or simulated slots) and, in simulation, the ground truth by marker id.

use super::types::{PlantReport, Truth};
use crate::planner_thread::record::PlantRecord;

/// Names and ground truth of a run's plants.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReportContext {
    /// Plant names, indexed by `PlantRecord::plant_name_index`.
    pub names: Vec<String>,
    /// `(marker id, truth)` of every simulated plant.
    pub truth: Vec<(u32, Truth)>,
}

impl ReportContext {
    /// The report of one plant (its id falls back to `marker_<id>` when unnamed).
    pub fn plant_report(&self, rec: &PlantRecord) -> PlantReport {
        let id = self
            .names
            .get(usize::from(rec.plant_name_index))
            .cloned()
            .unwrap_or_else(|| format!("marker_{}", rec.marker_id));
        let truth = self
            .truth
            .iter()
            .find(|(m, _)| *m == rec.marker_id)
            .map(|(_, t)| t.clone());
        PlantReport::from_record(rec, &id, truth)
    }
}
