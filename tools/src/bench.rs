//! `phenotool bench ...`: dispatch to the core (geometry) and plant benchmarks.

use clap::Subcommand;

#[derive(Subcommand)]
pub enum BenchCmd {
    /// Point-to-point ICP of --source onto --target.
    Icp(crate::bench_core::IcpArgs),
    /// Voxel-grid downsampling.
    Voxel(crate::bench_core::VoxelArgs),
    /// Euclidean cluster extraction.
    Ece(crate::bench_core::EceArgs),
    /// k-NN queries.
    Knn(crate::bench_core::KnnArgs),
    /// Stem extraction + occlusion check.
    Sea(crate::bench_plant::SeaArgs),
    /// Organ segmentation (includes SEA).
    Segment(crate::bench_plant::SegmentArgs),
    /// Write the synthetic benchmark clouds as PLY files, so peer libraries can be timed on
    /// exactly the same points (`tools/peers/`).
    Export(crate::bench_core::ExportArgs),
}

pub fn run(cmd: BenchCmd) -> anyhow::Result<()> {
    match cmd {
        BenchCmd::Icp(a) => crate::bench_core::icp(a),
        BenchCmd::Voxel(a) => crate::bench_core::voxel(a),
        BenchCmd::Ece(a) => crate::bench_core::ece(a),
        BenchCmd::Knn(a) => crate::bench_core::knn(a),
        BenchCmd::Sea(a) => crate::bench_plant::sea(a),
        BenchCmd::Segment(a) => crate::bench_plant::segment(a),
        BenchCmd::Export(a) => crate::bench_core::export(a),
    }
}
