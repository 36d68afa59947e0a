//! `wmwatch dataset import-rosbag` (being written).

/// `wmwatch dataset import-rosbag`.
#[derive(Debug, clap::Args)]
pub struct ImportRosbagArgs {
    /// Input.
    pub input: std::path::PathBuf,
}

/// Runs the import.
pub fn run(args: ImportRosbagArgs) -> anyhow::Result<()> {
    anyhow::bail!("{}: import-rosbag is not built yet", args.input.display())
}
