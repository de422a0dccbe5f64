//! Placeholder: plant benchmarks land with the plant-algorithms issue.
#[derive(clap::Args)]
pub struct SeaArgs {}
#[derive(clap::Args)]
pub struct SegmentArgs {}
pub fn sea(_: SeaArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench sea: not implemented yet")
}
pub fn segment(_: SegmentArgs) -> anyhow::Result<()> {
    anyhow::bail!("bench segment: not implemented yet")
}
