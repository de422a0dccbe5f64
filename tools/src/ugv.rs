//! Placeholder: `phenotool ugv` lands with the hal-drivers issue.
#[derive(clap::Subcommand)]
pub enum UgvCmd {
    /// Not implemented yet.
    Todo,
}
pub fn run(_: UgvCmd) -> anyhow::Result<()> {
    anyhow::bail!("ugv: not implemented yet")
}
