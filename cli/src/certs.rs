//! `wmwatch certs`: the fleet's private CA, one certificate per host and role, the router's
//! Zenoh file with mutual TLS and access control, and each host's Zenoh file for its role.
//! What is made and why (roles, rights, site routers, one folder per machine) is
//! `wmwatch_deploy`'s; this parses the flags, writes the files (keys readable by their owner
//! only, the CA's folder too) and prints what goes where.

use std::os::unix::fs::{DirBuilderExt, OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use anyhow::Context;
use wmwatch_deploy::{Address, CA_FOLDER, Client, Plan, ROUTER_FOLDER, Role, Site, host_folder};
use wmwatch_proto::{FleetId, RobotId};

/// Flags of `wmwatch certs`.
#[derive(Debug, Clone, clap::Args)]
pub struct CertsArgs {
    /// Folder to write into: `ca/`, `router/`, `site-router-<name>/` and `hosts/<name>/`
    /// (created; existing files of the same names are replaced).
    #[arg(long)]
    pub out: PathBuf,
    /// The fleet the access control is for (the `<fleet>` of every key).
    #[arg(long)]
    pub fleet: FleetId,
    /// The router's addresses, DNS names or IPs, as clients connect to it (the first goes into
    /// the hosts' Zenoh files; all are in its certificate). The router listens on those that
    /// are IPs, or, given names only, on the first. Repeatable.
    #[arg(long = "router-address", required = true, value_name = "NAME_OR_IP")]
    pub router_addresses: Vec<String>,
    /// The router's TLS port.
    #[arg(long, default_value_t = 7448)]
    pub router_port: u16,
    /// Every router (central and site) listens on every IPv4 interface (`0.0.0.0`) instead of
    /// on its own addresses: for a router its clients reach at an address its host does not
    /// have (behind NAT).
    #[arg(long)]
    pub listen_all_interfaces: bool,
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
    Ok(Plan::new(args.fleet.clone(), addresses, args.router_port, sites, clients)?
        .with_listen_all(args.listen_all_interfaces))
}

/// Writes everything; prints what goes where.
pub fn run(args: CertsArgs) -> anyhow::Result<()> {
    let plan = plan(&args)?;
    fs_err::create_dir_all(&args.out)?;
    let out = fs_err::canonicalize(&args.out)?;
    let files = wmwatch_deploy::bundle(&plan, &out, args.days)?;
    // Before one folder per machine, everything lay side by side, the CA's key among it.
    if out.join("ca-key.pem").exists() {
        eprintln!(
            "warning: {} is a CA key beside the folders (an older `wmwatch certs`): move it off, with the files beside it",
            out.join("ca-key.pem").display()
        );
    }
    // The CA's key issues certificates for any role: its folder is its owner's alone, from
    // before the key is in it; keys are created 0600, never readable by others in between.
    std::fs::DirBuilder::new().mode(0o700).recursive(true).create(out.join(CA_FOLDER))?;
    fs_err::set_permissions(out.join(CA_FOLDER), std::fs::Permissions::from_mode(0o700))?;
    for file in &files {
        let path = out.join(&file.path);
        fs_err::create_dir_all(path.parent().unwrap_or(&out))?;
        let mode = if file.private { 0o600 } else { 0o644 };
        let open = std::fs::OpenOptions::new().write(true).create(true).truncate(true).mode(mode).open(&path);
        let mut f = open.with_context(|| path.display().to_string())?;
        fs_err::set_permissions(&path, std::fs::Permissions::from_mode(mode))?;
        std::io::Write::write_all(&mut f, file.text.as_ref()).with_context(|| path.display().to_string())?;
    }

    println!("wmwatch certs: fleet {}, one folder per machine in {}", plan.fleet(), out.display());
    // `<folder>/: <its files>`.
    let folder = |dir: &Path| {
        let names: Vec<&str> = files
            .iter()
            .filter(|f| f.path.parent() == Some(dir))
            .filter_map(|f| f.path.file_name().and_then(|n| n.to_str()))
            .collect();
        format!("{}/: {}", dir.display(), names.join(" "))
    };
    println!("  {} (the CA: keep it off every host)", folder(Path::new(CA_FOLDER)));
    let listen = plan.listen_endpoints(None).join(", ");
    println!("  {} (the router host; listening on {listen})", folder(Path::new(ROUTER_FOLDER)));
    for site in plan.sites() {
        let (listen, up) = (plan.listen_endpoints(Some(site)).join(", "), plan.central_endpoint());
        println!(
            "  {} (site router {}; listening on {listen}, up to {up})",
            folder(Path::new(&site.stem())),
            site.name
        );
    }
    for host in plan.hosts() {
        let roles: Vec<String> = plan
            .clients_on(host)
            .map(|c| {
                let robots: Vec<&str> = c.robots.iter().map(RobotId::as_str).collect();
                format!(
                    "{}{}{}",
                    c.common_name(),
                    if robots.is_empty() { String::new() } else { format!(" of robots {}", robots.join(", ")) },
                    c.site.as_ref().map_or(String::new(), |s| format!(" via site router {s}"))
                )
            })
            .collect();
        println!("  {} ({})", folder(&host_folder(host)), roles.join("; "));
    }
    println!(
        "Copy each folder but {CA_FOLDER}/ to its machine, at the same path ({}/<folder>): the Zenoh files name their certificates by it.",
        out.display()
    );
    Ok(())
}
