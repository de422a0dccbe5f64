//! Placeholder: `phenotool sim-frame` lands with its issue.
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_: Args) -> anyhow::Result<()> {
    anyhow::bail!("sim-frame: not implemented yet")
}
