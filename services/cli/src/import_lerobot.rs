//! `wmwatch dataset import-lerobot` (being written).

/// `wmwatch dataset import-lerobot`.
#[derive(Debug, clap::Args)]
pub struct ImportLerobotArgs {
    /// Input.
    pub input: std::path::PathBuf,
}

/// Runs the import.
pub fn run(args: ImportLerobotArgs) -> anyhow::Result<()> {
    anyhow::bail!("{}: import-lerobot is not built yet", args.input.display())
}
