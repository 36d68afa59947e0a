//! Who is in a deployment: the central router's addresses, the site routers, and each client's
//! role, name and robots, checked as a whole before anything is made.

use std::fmt;
use std::net::{IpAddr, Ipv6Addr};
use std::str::FromStr;

use wmwatch_proto::{FleetId, IdError, RobotId};

/// What a client is: the first part of its certificate's common name, and its rights.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum Role {
    /// A robot host: ingest, tokenizer and maybe a scorer for its own robots.
    Robots,
    /// A scorer for the whole fleet.
    Scorer,
    /// The alerter.
    Alerter,
    /// A person who follows the alarms.
    Technician,
    /// A certificate with no right at all (to check that access control is on).
    Guest,
}

impl Role {
    /// The segment of the common name and of the file names.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Robots => "robots",
            Role::Scorer => "scorer",
            Role::Alerter => "alerter",
            Role::Technician => "technician",
            Role::Guest => "guest",
        }
    }
}

/// A host, person or site-router name: 1 to 63 of `a-z 0-9 -` (a segment of a common name and
/// of a file name).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Name(String);

/// A [`Name`] that is not 1 to 63 of `a-z 0-9 -`.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{name:?}: 1 to 63 of a-z 0-9 -")]
pub struct NameError {
    /// The name given.
    pub name: String,
}

impl FromStr for Name {
    type Err = NameError;

    fn from_str(s: &str) -> Result<Self, NameError> {
        let ok = !s.is_empty()
            && s.len() <= 63
            && s.bytes().all(|b| b.is_ascii_lowercase() || b.is_ascii_digit() || b == b'-');
        if ok { Ok(Name(s.to_string())) } else { Err(NameError { name: s.to_string() }) }
    }
}

impl Name {
    /// The name.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A router's address as clients connect to it: an IP address or a DNS name.
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct Address(String);

/// An [`Address`] that is neither an IP address nor a DNS name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{address:?}: not an IP address or DNS name")]
pub struct AddressError {
    /// The address given.
    pub address: String,
}

impl FromStr for Address {
    type Err = AddressError;

    fn from_str(s: &str) -> Result<Self, AddressError> {
        let ok = s.parse::<IpAddr>().is_ok()
            || (!s.is_empty() && s.bytes().all(|b| b.is_ascii_alphanumeric() || b"-.".contains(&b)));
        if ok { Ok(Address(s.to_string())) } else { Err(AddressError { address: s.to_string() }) }
    }
}

impl Address {
    /// The address.
    pub fn as_str(&self) -> &str {
        &self.0
    }
}

impl fmt::Display for Address {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// A spec of a host or site router that does not parse.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum SpecError {
    /// Not of the shape `expected` (no `=`).
    #[error("expected {expected}")]
    Shape {
        /// The shape of a spec, e.g. `HOST=ROBOT[,ROBOT...]`.
        expected: &'static str,
    },
    /// A host or site name that is not a [`Name`].
    #[error(transparent)]
    Name(#[from] NameError),
    /// A robot id that is not a [`RobotId`].
    #[error("robot {robot:?}")]
    Robot {
        /// The robot id given.
        robot: String,
        /// Why it is not an id.
        #[source]
        source: IdError,
    },
    /// An address that is not an [`Address`].
    #[error(transparent)]
    Address(#[from] AddressError),
}

/// One client certificate to make: its role, name and (for a robot host) robots.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Client {
    /// What it may do.
    pub role: Role,
    /// Its host's or person's name.
    pub name: Name,
    /// A robot host's robots (empty for every other role).
    pub robots: Vec<RobotId>,
    /// The site router it connects to, if not the central router.
    pub site: Option<Name>,
}

/// `VALUE[@SITE]`.
fn split_site(spec: &str) -> Result<(&str, Option<Name>), NameError> {
    match spec.rsplit_once('@') {
        Some((v, site)) => Ok((v, Some(site.parse()?))),
        None => Ok((spec, None)),
    }
}

impl Client {
    /// `HOST=ROBOT[,ROBOT...][@SITE]`: a robot host and its robots.
    pub fn parse_robot_host(spec: &str) -> Result<Client, SpecError> {
        let (spec, site) = split_site(spec)?;
        let (host, robots) = spec.split_once('=').ok_or(SpecError::Shape { expected: "HOST=ROBOT[,ROBOT...]" })?;
        let robots = robots
            .split(',')
            .map(|r| r.parse::<RobotId>().map_err(|source| SpecError::Robot { robot: r.to_string(), source }))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Client { role: Role::Robots, name: host.parse()?, robots, site })
    }

    /// `NAME[@SITE]`: a client of a role without robots.
    pub fn parse_named(role: Role, spec: &str) -> Result<Client, SpecError> {
        let (name, site) = split_site(spec)?;
        Ok(Client { role, name: name.parse()?, robots: Vec::new(), site })
    }

    /// `<role>.<name>`: its certificate's common name, which access control matches on.
    pub fn common_name(&self) -> String {
        format!("{}.{}", self.role.as_str(), self.name)
    }

    /// `<role>-<name>`: the stem of its files.
    pub fn stem(&self) -> String {
        format!("{}-{}", self.role.as_str(), self.name)
    }
}

/// A site router: its name and the addresses its hosts reach it at (all in its certificate,
/// the first in its hosts' Zenoh files).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Site {
    /// The `NAME` of `@NAME`.
    pub name: Name,
    /// Never empty.
    pub addresses: Vec<Address>,
}

impl FromStr for Site {
    type Err = SpecError;

    /// `NAME=ADDR[,ADDR...]`.
    fn from_str(spec: &str) -> Result<Site, SpecError> {
        let (name, addrs) = spec.split_once('=').ok_or(SpecError::Shape { expected: "NAME=ADDR[,ADDR...]" })?;
        let addresses = addrs.split(',').map(str::parse).collect::<Result<Vec<Address>, _>>()?;
        Ok(Site { name: name.parse()?, addresses })
    }
}

impl Site {
    /// `router.<name>`: its certificate's common name.
    pub fn common_name(&self) -> String {
        format!("router.{}", self.name)
    }

    /// `site-router-<name>`: the stem of its files.
    pub fn stem(&self) -> String {
        format!("site-router-{}", self.name)
    }
}

/// A [`Plan`] that does not hold together.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum PlanError {
    /// No client at all.
    #[error("no host or technician given")]
    NoClients,
    /// No address of the central router.
    #[error("no router address given")]
    NoRouterAddress,
    /// Two clients of one common name (their files would overwrite each other).
    #[error("{common_name} is named twice")]
    ClientTwice {
        /// The common name.
        common_name: String,
    },
    /// Two site routers of one name.
    #[error("site router {name} is named twice")]
    SiteTwice {
        /// The site's name.
        name: Name,
    },
    /// A client's `@SITE` that names no site router.
    #[error("{common_name}: no site router named {site:?}")]
    UnknownSite {
        /// The client's common name.
        common_name: String,
        /// The site it names.
        site: String,
    },
}

/// A fleet's deployment across hosts: everything the certificates and Zenoh files are made
/// from. Built by [`Plan::new`], which checks it.
#[derive(Debug, Clone)]
pub struct Plan {
    fleet: FleetId,
    router_addresses: Vec<Address>,
    router_port: u16,
    sites: Vec<Site>,
    clients: Vec<Client>,
    listen_all: bool,
}

/// `tls/<address>:<port>`, an IPv6 address in brackets.
fn tls_endpoint(address: &Address, port: u16) -> String {
    if address.as_str().parse::<Ipv6Addr>().is_ok() {
        format!("tls/[{address}]:{port}")
    } else {
        format!("tls/{address}:{port}")
    }
}

impl Plan {
    /// The plan of `fleet`: the central router at `router_addresses` (the first goes into the
    /// Zenoh files, all into its certificate) on TLS port `router_port`, its site routers and
    /// clients. Every client has a unique common name and names an existing site, if any.
    pub fn new(
        fleet: FleetId,
        router_addresses: Vec<Address>,
        router_port: u16,
        sites: Vec<Site>,
        clients: Vec<Client>,
    ) -> Result<Plan, PlanError> {
        if router_addresses.is_empty() {
            return Err(PlanError::NoRouterAddress);
        }
        if clients.is_empty() {
            return Err(PlanError::NoClients);
        }
        let mut seen = std::collections::HashSet::new();
        for s in &sites {
            if !seen.insert(s.name.as_str()) {
                return Err(PlanError::SiteTwice { name: s.name.clone() });
            }
        }
        let mut names = std::collections::HashSet::new();
        for c in &clients {
            if !names.insert(c.common_name()) {
                return Err(PlanError::ClientTwice { common_name: c.common_name() });
            }
            if let Some(site) = &c.site
                && !seen.contains(site.as_str())
            {
                return Err(PlanError::UnknownSite { common_name: c.common_name(), site: site.to_string() });
            }
        }
        Ok(Plan { fleet, router_addresses, router_port, sites, clients, listen_all: false })
    }

    /// The fleet every key is under.
    pub fn fleet(&self) -> &FleetId {
        &self.fleet
    }

    /// The central router's addresses (never empty).
    pub fn router_addresses(&self) -> &[Address] {
        &self.router_addresses
    }

    /// The site routers.
    pub fn sites(&self) -> &[Site] {
        &self.sites
    }

    /// Every client.
    pub fn clients(&self) -> &[Client] {
        &self.clients
    }

    /// Every host (or person) a client is named after, once each, in the order first named:
    /// the machines that get a folder of their own.
    pub fn hosts(&self) -> Vec<&Name> {
        let mut hosts: Vec<&Name> = Vec::new();
        for c in &self.clients {
            if !hosts.contains(&&c.name) {
                hosts.push(&c.name);
            }
        }
        hosts
    }

    /// The clients that run on `host`, one per role.
    pub fn clients_on<'a>(&'a self, host: &'a Name) -> impl Iterator<Item = &'a Client> + 'a {
        self.clients.iter().filter(move |c| &c.name == host)
    }

    /// The clients of one router: the central one (`None`) or a site router.
    pub fn clients_of<'a>(&'a self, site: Option<&'a Name>) -> impl Iterator<Item = &'a Client> + 'a {
        self.clients.iter().filter(move |c| c.site.as_ref() == site)
    }

    /// The plan with every router listening on every IPv4 interface (`tls/0.0.0.0:<port>`)
    /// instead of on its own addresses: for a router reached through an address its host does
    /// not have (behind NAT, say).
    pub fn with_listen_all(self, listen_all: bool) -> Plan {
        Plan { listen_all, ..self }
    }

    /// Where the central router (`None`) or a site router listens: each of its addresses that
    /// is an IP, or, given names only, the first name (where its clients connect; Zenoh binds
    /// the address the name resolves to on the router's host). Not every name: two names of one
    /// host, or a name and its IP, are one address, and the second listener on it would fail
    /// to bind. Every interface with [`Plan::with_listen_all`].
    pub fn listen_endpoints(&self, site: Option<&Site>) -> Vec<String> {
        if self.listen_all {
            return vec![format!("tls/0.0.0.0:{}", self.router_port)];
        }
        let addresses = site.map_or(self.router_addresses.as_slice(), |s| s.addresses.as_slice());
        let mut ips: Vec<&Address> = Vec::new();
        for a in addresses.iter().filter(|a| a.as_str().parse::<IpAddr>().is_ok()) {
            if !ips.contains(&a) {
                ips.push(a);
            }
        }
        if ips.is_empty() {
            ips.push(&addresses[0]);
        }
        ips.into_iter().map(|a| tls_endpoint(a, self.router_port)).collect()
    }

    /// `tls/<first address>:<port>`: where the central router's clients and site routers connect.
    pub fn central_endpoint(&self) -> String {
        tls_endpoint(&self.router_addresses[0], self.router_port)
    }

    /// Where `client` connects: its site router's first address, or the central router.
    pub fn endpoint_of(&self, client: &Client) -> String {
        let site = client.site.as_ref().and_then(|s| self.sites.iter().find(|site| &site.name == s));
        match site {
            Some(site) => tls_endpoint(&site.addresses[0], self.router_port),
            None => self.central_endpoint(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fleet() -> FleetId {
        "site-a".parse().unwrap()
    }

    fn addr(a: &str) -> Vec<Address> {
        vec![a.parse().unwrap()]
    }

    #[test]
    fn a_robot_host_spec_gives_its_robots_and_site() {
        let c = Client::parse_robot_host("host-a=wr1-01,wr1-02@site-b").unwrap();
        assert_eq!(c.role, Role::Robots);
        assert_eq!(c.name.as_str(), "host-a");
        assert_eq!(c.robots.iter().map(RobotId::as_str).collect::<Vec<_>>(), ["wr1-01", "wr1-02"]);
        assert_eq!(c.site.as_ref().map(Name::as_str), Some("site-b"));
        assert_eq!(c.common_name(), "robots.host-a");
        assert_eq!(c.stem(), "robots-host-a");
    }

    #[test]
    fn bad_specs_say_what_is_wrong() {
        assert_eq!(Client::parse_robot_host("host-a"), Err(SpecError::Shape { expected: "HOST=ROBOT[,ROBOT...]" }));
        assert!(
            matches!(Client::parse_robot_host("host-a=wr1/01"), Err(SpecError::Robot { robot, .. }) if robot == "wr1/01")
        );
        assert!(matches!(Client::parse_robot_host("host-a="), Err(SpecError::Robot { .. })));
        assert_eq!(
            Client::parse_named(Role::Technician, "Alice"),
            Err(SpecError::Name(NameError { name: "Alice".into() }))
        );
        assert!(Client::parse_named(Role::Guest, &"a".repeat(64)).is_err());
        assert!(Client::parse_named(Role::Guest, &"a".repeat(63)).is_ok());
        assert_eq!("s=".parse::<Site>(), Err(SpecError::Address(AddressError { address: String::new() })));
        assert_eq!("s".parse::<Site>(), Err(SpecError::Shape { expected: "NAME=ADDR[,ADDR...]" }));
    }

    #[test]
    fn addresses_are_ips_or_dns_names() {
        for ok in ["10.0.0.1", "::1", "router.site-a.example"] {
            assert!(ok.parse::<Address>().is_ok(), "{ok}");
        }
        for bad in ["", "a b", "tls/10.0.0.1", "router:7448"] {
            assert!(bad.parse::<Address>().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn a_plan_rejects_twins_and_unknown_sites() {
        let tech = |s: &str| Client::parse_named(Role::Technician, s).unwrap();
        assert_eq!(
            Plan::new(fleet(), addr("r"), 7448, vec![], vec![tech("alice"), tech("alice")]).unwrap_err(),
            PlanError::ClientTwice { common_name: "technician.alice".into() }
        );
        // One name in two roles is two certificates.
        let scorer = Client::parse_named(Role::Scorer, "alice").unwrap();
        assert!(Plan::new(fleet(), addr("r"), 7448, vec![], vec![tech("alice"), scorer]).is_ok());
        assert_eq!(
            Plan::new(fleet(), addr("r"), 7448, vec![], vec![tech("alice@b")]).unwrap_err(),
            PlanError::UnknownSite { common_name: "technician.alice".into(), site: "b".into() }
        );
        let site: Site = "b=10.0.0.2".parse().unwrap();
        assert_eq!(
            Plan::new(fleet(), addr("r"), 7448, vec![site.clone(), site], vec![tech("alice")]).unwrap_err(),
            PlanError::SiteTwice { name: "b".parse().unwrap() }
        );
        assert_eq!(Plan::new(fleet(), addr("r"), 7448, vec![], vec![]).unwrap_err(), PlanError::NoClients);
        assert_eq!(Plan::new(fleet(), vec![], 7448, vec![], vec![tech("a")]).unwrap_err(), PlanError::NoRouterAddress);
    }

    #[test]
    fn a_router_listens_on_its_ips_else_its_first_name_or_on_every_interface_when_asked() {
        let tech = Client::parse_named(Role::Technician, "alice").unwrap();
        let plan = |addresses: &[&str], sites: &[&str]| {
            let addresses = addresses.iter().map(|a| a.parse().unwrap()).collect();
            let sites = sites.iter().map(|s| s.parse().unwrap()).collect();
            Plan::new(fleet(), addresses, 7448, sites, vec![tech.clone()]).unwrap()
        };
        let p = plan(&["127.0.0.1"], &[]);
        assert_eq!(p.listen_endpoints(None), ["tls/127.0.0.1:7448"]);
        assert_eq!(p.clone().with_listen_all(true).listen_endpoints(None), ["tls/0.0.0.0:7448"]);
        // A name and IPs: the IPs (once each; IPv6 in brackets), not the name.
        let p = plan(&["router.example", "10.0.0.1", "::1", "10.0.0.1"], &["b=b.example,site-b.example"]);
        assert_eq!(p.listen_endpoints(None), ["tls/10.0.0.1:7448", "tls/[::1]:7448"]);
        assert_eq!(p.central_endpoint(), "tls/router.example:7448");
        // Names only: the first, where clients connect.
        assert_eq!(p.listen_endpoints(Some(&p.sites()[0])), ["tls/b.example:7448"]);
        assert_eq!(plan(&["::1"], &[]).central_endpoint(), "tls/[::1]:7448");
        let all = p.with_listen_all(true);
        assert_eq!(all.listen_endpoints(Some(&all.sites()[0])), ["tls/0.0.0.0:7448"]);
    }

    #[test]
    fn a_client_connects_to_its_site_router_or_the_central_one() {
        let sites = vec!["b=10.0.0.2,site-b.example".parse().unwrap()];
        let at_b = Client::parse_robot_host("h=wr1-01@b").unwrap();
        let central = Client::parse_named(Role::Alerter, "hq").unwrap();
        let plan = Plan::new(
            fleet(),
            vec!["10.0.0.1".parse().unwrap(), "hq.example".parse().unwrap()],
            7000,
            sites,
            vec![at_b.clone(), central.clone()],
        )
        .unwrap();
        assert_eq!(plan.endpoint_of(&at_b), "tls/10.0.0.2:7000");
        assert_eq!(plan.endpoint_of(&central), "tls/10.0.0.1:7000");
        assert_eq!(plan.listen_endpoints(None), ["tls/10.0.0.1:7000"]);
        assert_eq!(plan.clients_of(None).collect::<Vec<_>>(), [&central]);
        let b: Name = "b".parse().unwrap();
        assert_eq!(plan.clients_of(Some(&b)).collect::<Vec<_>>(), [&at_b]);
    }
}
