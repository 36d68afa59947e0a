//! `wmwatch router`: a Zenoh router from a Zenoh config file (`wmwatch certs` writes one with
//! mutual TLS and access control; `deploy/zenoh/` has the plain site router). It is the router
//! of the zenoh crate the services link, at the same version, so the project builds it: no
//! `zenohd` needs to be found on the machine. The file is used as written; it must say
//! `mode: "router"`.

use std::path::PathBuf;

use anyhow::Context;
use wmwatch_runtime::Shutdown;

/// Flags of `wmwatch router`.
#[derive(Debug, Clone, clap::Args)]
pub struct RouterArgs {
    /// The router's Zenoh config file (JSON5).
    #[arg(long)]
    pub config: PathBuf,
}

/// Runs the router until SIGINT/SIGTERM.
pub async fn run(args: RouterArgs) -> anyhow::Result<()> {
    let path = &args.config;
    let cfg = zenoh::Config::from_file(path)
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| path.display().to_string())?;
    let mode = cfg.get_json("mode").unwrap_or_default();
    anyhow::ensure!(mode == "\"router\"", "{}: mode is {mode}, a router needs mode: \"router\"", path.display());
    let listen = cfg.get_json("listen/endpoints").unwrap_or_default();
    let acl = cfg.get_json("access_control/enabled").unwrap_or_default() == "true";
    let session = zenoh::open(cfg)
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("cannot start the router ({})", path.display()))?;
    println!(
        "wmwatch router: {} listening on {listen}, access control {}",
        session.zid(),
        if acl { "on" } else { "off" }
    );
    let shutdown = Shutdown::new();
    shutdown.trigger_on_signals();
    shutdown.wait().await;
    session.close().await.map_err(anyhow::Error::from_boxed).context("closing the router's session")?;
    Ok(())
}
