//! Run outputs (issue 6 "Flight log and outputs"; ALGORITHMS.md §3.16): `report.json`, a
//! readable `report.md` and PNG figures (stem z-histogram before/after Stage 2, height per
//! head-on viewpoint, tick lateness histogram).

mod types;

pub use types::*;
