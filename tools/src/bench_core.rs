//! Placeholder: the geometric-core benchmarks land with the planner-core issue.
#[derive(clap::Args)]
pub struct IcpArgs {}
#[derive(clap::Args)]
pub struct VoxelArgs {}
#[derive(clap::Args)]
pub struct EceArgs {}
#[derive(clap::Args)]
pub struct KnnArgs {}
pub fn icp(_: IcpArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench icp: not implemented yet")
}
pub fn voxel(_: VoxelArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench voxel: not implemented yet")
}
pub fn ece(_: EceArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench ece: not implemented yet")
}
pub fn knn(_: KnnArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench knn: not implemented yet")
}
