//! (filled by the simulation issue)
