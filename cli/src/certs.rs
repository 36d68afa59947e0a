//! `wmwatch certs`: the fleet's private CA, one certificate per host and role, the router's
//! Zenoh file with mutual TLS and access control, and each host's Zenoh file for its role.
//!
//! Certificates are X.509 v3 (ECDSA P-256, rcgen on ring): the CA with `basicConstraints CA`,
//! the router with `serverAuth` and its addresses as subject alternative names, every client
//! with `clientAuth`. A client's common name is `<role>.<name>`, and that is what the router's
//! access control matches on:
//!
//! | role | may |
//! |---|---|
//! | `robots.<host>` | publish frames, status, latents and scores, and declare liveliness, of its own robots only |
//! | `scorer.<host>` | take every robot's latents, publish every robot's scores |
//! | `alerter.<host>` | take scores, publish alarms, serve the alarm history, declare its liveliness |
//! | `technician.<name>` | subscribe to alarms, query the history, see liveliness |
//! | `guest.<name>` | nothing (a valid certificate with no right: to check that access control is on) |
//!
//! With `--site-router NAME=ADDRS`, hosts marked `@NAME` connect to that site router instead:
//! it holds their rights and links up to the central router (the first `--router-address`)
//! over mutual TLS, with one certificate (`router.<NAME>`, server and client use). The central
//! router trusts a site router for everything under the fleet, both ways, and the site router
//! the central one (`wmwatch-router`) the same: access control happens at the edge.
//!
//! Everything else is denied, to every subject, in both directions. Zenoh checks egress
//! messages against the receiving subject, so each right that delivers something to a role is
//! an egress rule of that role: the samples it subscribes to, the replies to its queries, and,
//! for a role that publishes, the subscriber declarations of its keys (without them a client's
//! publisher learns of no subscriber and sends nothing after its first sample).

use std::net::IpAddr;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};
use serde_json::{Value, json};
use wmwatch_proto::keys::ROOT;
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

/// One client certificate to make: its role, name and (for robot hosts) robots.
#[derive(Debug, Clone)]
struct Client {
    role: &'static str,
    name: String,
    robots: Vec<RobotId>,
    /// The site router it connects to (`@NAME`), if not the central router.
    site: Option<String>,
}

/// `VALUE[@SITE]`.
fn split_site(spec: &str) -> (&str, Option<String>) {
    match spec.rsplit_once('@') {
        Some((v, site)) => (v, Some(site.to_string())),
        None => (spec, None),
    }
}

impl Client {
    fn common_name(&self) -> String {
        format!("{}.{}", self.role, self.name)
    }

    /// `<role>-<name>`: the stem of its files.
    fn stem(&self) -> String {
        format!("{}-{}", self.role, self.name)
    }
}

fn check_name(what: &str, name: &str) -> anyhow::Result<()> {
    anyhow::ensure!(
        !name.is_empty()
            && name.len() <= 63
            && name.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-'),
        "{what} {name:?}: 1 to 63 of a-z 0-9 -"
    );
    Ok(())
}

fn clients(args: &CertsArgs) -> anyhow::Result<Vec<Client>> {
    let mut out = Vec::new();
    for full in &args.robot_hosts {
        let (spec, site) = split_site(full);
        let (host, robots) =
            spec.split_once('=').with_context(|| format!("--robot-host {spec:?}: expected HOST=ROBOT[,ROBOT...]"))?;
        check_name("--robot-host", host)?;
        let robots = robots
            .split(',')
            .map(|r| r.parse::<RobotId>().map_err(|e| anyhow::anyhow!("--robot-host {spec:?}: robot {r:?}: {e}")))
            .collect::<anyhow::Result<Vec<_>>>()?;
        out.push(Client { role: "robots", name: host.into(), robots, site });
    }
    let plain = |role: &'static str, flag: &str, names: &[String], out: &mut Vec<Client>| -> anyhow::Result<()> {
        for full in names {
            let (n, site) = split_site(full);
            check_name(flag, n)?;
            out.push(Client { role, name: n.to_string(), robots: Vec::new(), site });
        }
        Ok(())
    };
    plain("scorer", "--scorer-host", &args.scorer_hosts, &mut out)?;
    plain("alerter", "--alerter-host", &args.alerter_hosts, &mut out)?;
    plain("technician", "--technician", &args.technicians, &mut out)?;
    plain("guest", "--guest", &args.guests, &mut out)?;
    let mut seen = std::collections::HashSet::new();
    for c in &out {
        anyhow::ensure!(seen.insert(c.common_name()), "{} is named twice", c.common_name());
    }
    Ok(out)
}

/// One allowing access-control rule: message kinds, flow, key expressions.
type Right = (&'static [&'static str], &'static str, Vec<String>);

/// The access-control rules of one client.
fn rights(fleet: &FleetId, c: &Client) -> Vec<Right> {
    let f = format!("{ROOT}/{fleet}");
    let history = wmwatch_proto::keys::alarm_history_key(fleet);
    match c.role {
        "robots" => {
            let data: Vec<String> = c
                .robots
                .iter()
                .flat_map(|r| ["frames", "status", "latents", "score"].map(|leaf| format!("{f}/{r}/{leaf}")))
                .collect();
            let alive: Vec<String> = c.robots.iter().map(|r| format!("{f}/{r}/alive/*")).collect();
            // Subscribers declare the fleet's pattern (`<fleet>/*/score`): the declaration must
            // be allowed to reach the robot as that pattern, not only its own keys.
            let patterns: Vec<String> = ["frames", "status", "latents", "score"].map(|l| format!("{f}/*/{l}")).to_vec();
            vec![
                (&["put"], "ingress", data),
                (&["declare_subscriber"], "egress", patterns),
                (&["liveliness_token"], "ingress", alive),
            ]
        }
        "scorer" => vec![
            (&["declare_subscriber"], "ingress", vec![format!("{f}/*/latents")]),
            (&["put"], "egress", vec![format!("{f}/*/latents")]),
            (&["put"], "ingress", vec![format!("{f}/*/score")]),
            (&["declare_subscriber"], "egress", vec![format!("{f}/*/score")]),
            (&["liveliness_token"], "ingress", vec![format!("{f}/*/alive/scorer")]),
        ],
        "alerter" => vec![
            (&["declare_subscriber"], "ingress", vec![format!("{f}/*/score")]),
            (&["put"], "egress", vec![format!("{f}/*/score")]),
            (&["put"], "ingress", vec![format!("{f}/*/alarm")]),
            (&["declare_subscriber"], "egress", vec![format!("{f}/*/alarm")]),
            (&["declare_queryable", "reply"], "ingress", vec![history.clone()]),
            (&["query"], "egress", vec![history]),
            (&["liveliness_token"], "ingress", vec![format!("{f}/alerter/alive/alerter")]),
            // Its stale alarms: a robot whose scorer's token goes.
            (&["declare_liveliness_subscriber"], "ingress", vec![format!("{f}/*/alive/scorer")]),
            (&["liveliness_token"], "egress", vec![format!("{f}/*/alive/scorer")]),
        ],
        "technician" => vec![
            (&["declare_subscriber"], "ingress", vec![format!("{f}/*/alarm")]),
            (&["put"], "egress", vec![format!("{f}/*/alarm")]),
            (&["query"], "ingress", vec![history.clone()]),
            (&["reply", "declare_queryable"], "egress", vec![history]),
            (&["declare_liveliness_subscriber", "liveliness_query"], "ingress", vec![format!("{f}/*/alive/**")]),
            (&["liveliness_token"], "egress", vec![format!("{f}/*/alive/**")]),
        ],
        _ => Vec::new(),
    }
}

/// The router's `access_control` section: deny by default, each client's rights by its
/// certificate's common name.
pub fn access_control(clients: &[(String, Vec<Right>)]) -> Value {
    let (mut rules, mut subjects, mut policies) = (Vec::new(), Vec::new(), Vec::new());
    for (cn, rights) in clients {
        if rights.is_empty() {
            continue;
        }
        let subject = format!("subject-{cn}");
        subjects.push(json!({ "id": subject, "cert_common_names": [cn], "link_protocols": ["tls"] }));
        let mut ids = Vec::new();
        for (i, (messages, flow, keys)) in rights.iter().enumerate() {
            let id = format!("{cn}-{i}");
            rules.push(json!({
                "id": id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": keys,
            }));
            ids.push(id);
        }
        policies.push(json!({ "id": format!("policy-{cn}"), "rules": ids, "subjects": [subject] }));
    }
    json!({ "enabled": true, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies })
}

/// Today's date (UTC) plus `days`, as (year, month, day).
fn ymd_in(days: i64) -> (i32, u8, u8) {
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs() as i64);
    let day = now / 86_400 + days;
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = day + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let y = (yoe + era * 400 + i64::from(m <= 2)) as i32;
    (y, m, d)
}

/// Midnight UTC of today plus `days`, as a certificate time.
macro_rules! date_in {
    ($days:expr) => {{
        let (y, m, d) = ymd_in($days);
        rcgen::date_time_ymd(y, m, d)
    }};
}

/// The central router's certificate common name (a site router's ACL names it).
const CENTRAL_CN: &str = "wmwatch-router";

/// Every message kind of Zenoh's access control.
const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
];

fn check_address(flag: &str, a: &str) -> anyhow::Result<()> {
    anyhow::ensure!(
        a.parse::<IpAddr>().is_ok()
            || (!a.is_empty() && a.bytes().all(|b| b.is_ascii_alphanumeric() || b"-.".contains(&b))),
        "{flag} {a:?}: not an IP address or DNS name"
    );
    Ok(())
}

/// An rcgen error, with what was being made.
fn e(what: &str) -> impl Fn(rcgen::Error) -> anyhow::Error + '_ {
    move |err| anyhow::anyhow!("{what}: {err}")
}

fn write(dir: &Path, name: &str, text: &str, private: bool) -> anyhow::Result<PathBuf> {
    let path = dir.join(name);
    fs_err::write(&path, text)?;
    if private {
        use std::os::unix::fs::PermissionsExt;
        fs_err::set_permissions(&path, std::fs::Permissions::from_mode(0o600))?;
    }
    Ok(path)
}

/// A Zenoh file: its comment header, then the config (JSON, which JSON5 reads).
fn write_json5(dir: &Path, name: &str, header: String, config: &Value) -> anyhow::Result<PathBuf> {
    write(dir, name, &(header + &serde_json::to_string_pretty(config)? + "\n"), false)
}

/// Writes everything; prints what goes where.
pub fn run(args: CertsArgs) -> anyhow::Result<()> {
    let clients = clients(&args)?;
    anyhow::ensure!(
        !clients.is_empty(),
        "no host or technician given (--robot-host, --alerter-host, --technician, ...)"
    );
    for a in &args.router_addresses {
        anyhow::ensure!(
            a.parse::<IpAddr>().is_ok()
                || (!a.is_empty() && a.bytes().all(|b| b.is_ascii_alphanumeric() || b"-.".contains(&b))),
            "--router-address {a:?}: not an IP address or DNS name"
        );
    }
    fs_err::create_dir_all(&args.out)?;
    let out = fs_err::canonicalize(&args.out)?;
    let days = i64::from(args.days);

    // The CA.
    let ca_key = KeyPair::generate().map_err(e("CA key"))?;
    let mut ca = CertificateParams::default();
    ca.distinguished_name = DistinguishedName::new();
    ca.distinguished_name.push(DnType::CommonName, format!("wmwatch {} CA", args.fleet));
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    (ca.not_before, ca.not_after) = (date_in!(-1), date_in!(days + 365));
    let ca_cert = ca.self_signed(&ca_key).map_err(e("CA certificate"))?;
    let ca_pem = write(&out, "ca.pem", &ca_cert.pem(), false)?;
    write(&out, "ca-key.pem", &ca_key.serialize_pem(), true)?;

    let leaf =
        |cn: &str, sans: Vec<String>, purposes: &[ExtendedKeyUsagePurpose]| -> anyhow::Result<(String, String)> {
            let key = KeyPair::generate().map_err(e("key"))?;
            let mut p = CertificateParams::new(sans).map_err(e("subject alternative names"))?;
            p.distinguished_name = DistinguishedName::new();
            p.distinguished_name.push(DnType::CommonName, cn);
            p.key_usages = vec![KeyUsagePurpose::DigitalSignature, KeyUsagePurpose::KeyEncipherment];
            p.extended_key_usages = purposes.to_vec();
            (p.not_before, p.not_after) = (date_in!(-1), date_in!(days));
            let cert = p.signed_by(&key, &ca_cert, &ca_key).map_err(e(cn))?;
            Ok((cert.pem(), key.serialize_pem()))
        };

    // The site routers: name, addresses, and the rights of the central router through them.
    let mut sites: Vec<(String, Vec<String>)> = Vec::new();
    for spec in &args.site_routers {
        let (name, addrs) =
            spec.split_once('=').with_context(|| format!("--site-router {spec:?}: expected NAME=ADDR[,ADDR...]"))?;
        check_name("--site-router", name)?;
        let addrs: Vec<String> = addrs.split(',').map(String::from).collect();
        for a in &addrs {
            check_address("--site-router", a)?;
        }
        sites.push((name.to_string(), addrs));
    }
    for c in &clients {
        if let Some(site) = &c.site {
            anyhow::ensure!(
                sites.iter().any(|(n, _)| n == site),
                "{}: no --site-router named {site:?}",
                c.common_name()
            );
        }
    }
    // A router trusted with everything of the fleet, both ways (the other end of a router link).
    let trusted = |cn: String| -> (String, Vec<Right>) {
        (
            cn,
            vec![
                (&ALL_MESSAGES, "ingress", vec![format!("{ROOT}/{}/**", args.fleet)]),
                (&ALL_MESSAGES, "egress", vec![format!("{ROOT}/{}/**", args.fleet)]),
            ],
        )
    };
    // The TLS section of a Zenoh file: the CA, mutual TLS, and the certificate a router serves
    // with and/or the one a node connects with.
    let tls = |listen: Option<(&Path, &Path)>, connect: Option<(&Path, &Path)>| {
        let mut t = json!({ "root_ca_certificate": ca_pem, "enable_mtls": true, "verify_name_on_connect": true });
        if let Some((cert, key)) = listen {
            t["listen_certificate"] = json!(cert);
            t["listen_private_key"] = json!(key);
        }
        if let Some((cert, key)) = connect {
            t["connect_certificate"] = json!(cert);
            t["connect_private_key"] = json!(key);
        }
        t
    };
    let port = args.router_port;
    let central_connect = format!("tls/{}:{port}", args.router_addresses[0]);

    // The central router.
    let (pem, key) = leaf(CENTRAL_CN, args.router_addresses.clone(), &[ExtendedKeyUsagePurpose::ServerAuth])?;
    let router_pem = write(&out, "router.pem", &pem, false)?;
    let router_key = write(&out, "router-key.pem", &key, true)?;
    let mut acl: Vec<_> =
        clients.iter().filter(|c| c.site.is_none()).map(|c| (c.common_name(), rights(&args.fleet, c))).collect();
    acl.extend(sites.iter().map(|(n, _)| trusted(format!("router.{n}"))));
    let router = json!({
        "mode": "router",
        "listen": { "endpoints": [format!("tls/0.0.0.0:{port}")] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": true } },
        "transport": { "link": { "tls": tls(Some((&router_pem, &router_key)), None) } },
        "access_control": access_control(&acl),
    });
    let header = format!(
        "// The router of fleet {} (wmwatch certs): mutual TLS only, access control by certificate.\n// Run: wmwatch router --config {}\n",
        args.fleet,
        out.join("router.json5").display()
    );
    write_json5(&out, "router.json5", header, &router)?;
    println!("wmwatch certs: CA, router certificate and router.json5 in {}", out.display());

    // Each site router: one certificate to serve its hosts and to connect up to the central one.
    for (name, addrs) in &sites {
        let cn = format!("router.{name}");
        let (pem, key) =
            leaf(&cn, addrs.clone(), &[ExtendedKeyUsagePurpose::ServerAuth, ExtendedKeyUsagePurpose::ClientAuth])?;
        let stem = format!("site-router-{name}");
        let cert = write(&out, &format!("{stem}.pem"), &pem, false)?;
        let key = write(&out, &format!("{stem}-key.pem"), &key, true)?;
        let mut acl: Vec<_> = clients
            .iter()
            .filter(|c| c.site.as_deref() == Some(name.as_str()))
            .map(|c| (c.common_name(), rights(&args.fleet, c)))
            .collect();
        acl.push(trusted(CENTRAL_CN.to_string()));
        let site = json!({
            "mode": "router",
            "listen": { "endpoints": [format!("tls/0.0.0.0:{port}")] },
            "connect": { "endpoints": [central_connect] },
            "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": true } },
            "transport": { "link": { "tls": tls(Some((&cert, &key)), Some((&cert, &key))) } },
            "access_control": access_control(&acl),
        });
        let header = format!(
            "// Site router {name} of fleet {} (wmwatch certs): its hosts' rights, linked up to the central router over mutual TLS.\n// Run: wmwatch router --config {}\n",
            args.fleet,
            out.join(format!("{stem}.json5")).display()
        );
        write_json5(&out, &format!("{stem}.json5"), header, &site)?;
        println!("  {stem}: {stem}.pem, {stem}-key.pem, {stem}.json5 (up to {central_connect})");
    }

    // Every client: certificate, key and its Zenoh file.
    for c in &clients {
        let connect = match &c.site {
            Some(site) => {
                let addr = &sites.iter().find(|(n, _)| n == site).expect("checked above").1[0];
                format!("tls/{addr}:{port}")
            }
            None => central_connect.clone(),
        };
        let (pem, key) = leaf(&c.common_name(), Vec::new(), &[ExtendedKeyUsagePurpose::ClientAuth])?;
        let cert = write(&out, &format!("{}.pem", c.stem()), &pem, false)?;
        let key = write(&out, &format!("{}-key.pem", c.stem()), &key, true)?;
        let zenoh = json!({
            "mode": "client",
            "connect": { "endpoints": [connect] },
            "scouting": { "multicast": { "enabled": false } },
            "transport": { "link": { "tls": tls(None, Some((&cert, &key))) } },
        });
        let header = format!(
            "// {} of fleet {} (wmwatch certs): a Zenoh client of the router over mutual TLS.\n// Use: --zenoh-config {}\n",
            c.common_name(),
            args.fleet,
            out.join(format!("{}.json5", c.stem())).display()
        );
        write_json5(&out, &format!("{}.json5", c.stem()), header, &zenoh)?;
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
