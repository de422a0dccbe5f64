//! Plant-specific algorithms of ALGORITHMS.md §3.6 and §3.8–§3.14: plant filter, height and the
//! Stage-1 termination rule, head-on viewpoints, stem extraction (SEA), occlusion check, cylinder
//! viewpoints, the occlusion-free optimizer, organ segmentation, and the offline pipeline.
//!
//! All inputs are in the plant frame `{P_i}` (root near the origin, z up) unless stated otherwise.
//! Every algorithm has a typed config struct whose `Default` holds the thesis/spec values of §4.

mod blocking;
pub mod cluster;
pub mod filter;
pub mod fruit;
pub mod headon;
pub mod height;
pub mod occlusion;
pub mod optimizer;
pub mod overhead;
pub mod ownership;
pub mod pipeline;
pub mod scale;
pub mod sea;
pub mod segment;
pub mod shape;
pub mod viewpoints;

/// Per-point organ labels (`phenotool analyze --labels`, issue 3): 0 other.
pub const LABEL_OTHER: u8 = 0;
/// Main stem.
pub const LABEL_STEM: u8 = 1;
/// Petiole.
pub const LABEL_PETIOLE: u8 = 2;
/// Leaf blade.
pub const LABEL_LEAF: u8 = 3;

pub use filter::{
    plant_filter, plant_filter_into, rgb_to_hsv, BoxRoi, FilterStats, HsvWindow, PlantFilterConfig,
};
pub use headon::{head_on_viewpoints, tilt_deg, HeadOnConfig, HeadOnViewpoint};
pub use height::{
    plant_height_above_root_m, plant_height_m, HeightTracker, Stage1Config, Stage1Decision,
};
pub use occlusion::{
    occlusion_check, relevant_regions, OcclusionConfig, OcclusionReport, RelevanceConfig,
    StemHistogram,
};
pub use optimizer::{rank_viewpoints, OptimizerConfig, RankedViewpoint};
pub use overhead::{overhead_viewpoints, OverheadView};
pub use pipeline::{analyze, analyze_rescaling, AnalyzeConfig, AnalyzeReport};
pub use sea::{SeaConfig, SeaIndex, StemCandidate, StemExtractor, StemResult};
pub use segment::{segment_organs, NodeRule, OrganCluster, SegmentConfig, Segmentation};
pub use viewpoints::{cylinder_viewpoints, CylinderConfig, CylinderViewpoint};
