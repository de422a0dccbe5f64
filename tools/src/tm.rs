//! Placeholder: `phenotool tm` lands with the hal-drivers issue.
#[derive(clap::Subcommand)]
pub enum TmCmd {
    /// Not implemented yet.
    Todo,
}
pub fn run(_: TmCmd) -> anyhow::Result<()> {
    anyhow::bail!("tm: not implemented yet")
}
