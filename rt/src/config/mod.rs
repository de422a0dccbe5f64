//! (owned by helper rtio; filled in parallel)
