//! `wmwatch certs`: the fleet's private CA, one certificate per host and role, the router's
//! Zenoh file with mutual TLS and access control, and each host's Zenoh file for its role.
//! What is made and why (roles, rights, site routers) is `wmwatch_deploy`'s; this parses the
//! flags, writes the files (keys readable by their owner only) and prints what goes where.

use std::path::PathBuf;

use anyhow::Context;
use wmwatch_deploy::{Address, Client, Plan, Role, Site};
use wmwatch_proto::{FleetId, RobotId};

/// Flags of `wmwatch certs`.
#[derive(Debug, Clone, clap::Args)]
pub struct CertsArgs {
    /// Folder to write into (created; existing files of the same names are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// The fleet the access control is for (the `<fleet>` of every key).
    #[arg(long)]
    pub fleet: FleetId,
    /// The router's addresses, DNS names or IPs, as clients connect to it (the first goes into
    /// the hosts' Zenoh files; all are in its certificate). Repeatable.
    #[arg(long = "router-address", required = true, value_name = "NAME_OR_IP")]
    pub router_addresses: Vec<String>,
    /// The router's TLS port.
    #[arg(long, default_value_t = 7448)]
    pub router_port: u16,
    /// A robot host and its robots, `HOST=ROBOT[,ROBOT...]` (repeatable): role `robots`.
    #[arg(long = "robot-host", value_name = "HOST=ROBOTS")]
    pub robot_hosts: Vec<String>,
    /// A host that runs a scorer for the whole fleet (repeatable).
    #[arg(long = "scorer-host", value_name = "HOST")]
    pub scorer_hosts: Vec<String>,
    /// A host that runs the alerter (repeatable).
    #[arg(long = "alerter-host", value_name = "HOST")]
    pub alerter_hosts: Vec<String>,
    /// A technician (repeatable).
    #[arg(long = "technician", value_name = "NAME")]
    pub technicians: Vec<String>,
    /// A certificate with no right at all (repeatable).
    #[arg(long = "guest", value_name = "NAME")]
    pub guests: Vec<String>,
    /// A site router between some hosts and the (central) router, `NAME=ADDR[,ADDR...]`
    /// (repeatable): it enforces its hosts' rights, and the central router trusts it for the
    /// fleet's keys. A host goes through it when its flag says `@NAME` (e.g. `--robot-host
    /// host-a=wr1-01@site-a`); every other host and the technicians connect to the central one.
    #[arg(long = "site-router", value_name = "NAME=ADDRS")]
    pub site_routers: Vec<String>,
    /// Days the certificates are valid.
    #[arg(long, default_value_t = 825)]
    pub days: u32,
}

/// The flags as a checked plan; each error names its flag.
fn plan(args: &CertsArgs) -> anyhow::Result<Plan> {
    let mut clients = Vec::new();
    for spec in &args.robot_hosts {
        clients.push(Client::parse_robot_host(spec).with_context(|| format!("--robot-host {spec:?}"))?);
    }
    for (role, flag, specs) in [
        (Role::Scorer, "--scorer-host", &args.scorer_hosts),
        (Role::Alerter, "--alerter-host", &args.alerter_hosts),
        (Role::Technician, "--technician", &args.technicians),
        (Role::Guest, "--guest", &args.guests),
    ] {
        for spec in specs {
            clients.push(Client::parse_named(role, spec).with_context(|| format!("{flag} {spec:?}"))?);
        }
    }
    anyhow::ensure!(
        !clients.is_empty(),
        "no host or technician given (--robot-host, --alerter-host, --technician, ...)"
    );
    let addresses = args
        .router_addresses
        .iter()
        .map(|a| a.parse::<Address>().context("--router-address"))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let sites = args
        .site_routers
        .iter()
        .map(|spec| spec.parse::<Site>().with_context(|| format!("--site-router {spec:?}")))
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Plan::new(args.fleet.clone(), addresses, args.router_port, sites, clients)?)
}

/// Writes everything; prints what goes where.
pub fn run(args: CertsArgs) -> anyhow::Result<()> {
    let plan = plan(&args)?;
    fs_err::create_dir_all(&args.out)?;
    let out = fs_err::canonicalize(&args.out)?;
    for file in wmwatch_deploy::bundle(&plan, &out, args.days)? {
        let path = out.join(&file.name);
        fs_err::write(&path, &file.text)?;
        if file.private {
            use std::os::unix::fs::PermissionsExt;
            fs_err::set_permissions(&path, std::fs::Permissions::from_mode(0o600))?;
        }
    }

    println!("wmwatch certs: CA, router certificate and router.json5 in {}", out.display());
    for site in plan.sites() {
        let stem = site.stem();
        println!("  {stem}: {stem}.pem, {stem}-key.pem, {stem}.json5 (up to {})", plan.central_endpoint());
    }
    for c in plan.clients() {
        let robots: Vec<&str> = c.robots.iter().map(RobotId::as_str).collect();
        println!(
            "  {}: {0}.pem, {0}-key.pem, {0}.json5{}{}",
            c.stem(),
            if robots.is_empty() { String::new() } else { format!(" (robots {})", robots.join(", ")) },
            c.site.as_ref().map_or(String::new(), |s| format!(" via site router {s}"))
        );
    }
    println!("Keep ca-key.pem off the hosts; give each host only its own files and ca.pem.");
    Ok(())
}
