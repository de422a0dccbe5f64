//! Placeholder: `phenotool analyze` lands with its issue.
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_: Args) -> anyhow::Result<()> {
    anyhow::bail!("analyze: not implemented yet")
}
