//! Placeholder: `phenotool dump` lands with its issue.
#[derive(clap::Args)]
pub struct Args {}
pub fn run(_: Args) -> anyhow::Result<()> {
    anyhow::bail!("dump: not implemented yet")
}
