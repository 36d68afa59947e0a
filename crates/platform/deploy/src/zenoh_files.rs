//! The Zenoh files of a deployment: the central router's, each site router's (both with mutual
//! TLS and access control) and each client's. JSON, which Zenoh's JSON5 reader reads, under a
//! comment header.

use serde_json::{Value, json};

use crate::acl;
use crate::plan::{Client, Plan, Site};

/// Where a node's certificate and private key lie on its host.
#[derive(Debug, Clone, Copy)]
pub struct CertFiles<'a> {
    /// The certificate (PEM).
    pub cert: &'a str,
    /// Its private key (PEM).
    pub key: &'a str,
}

/// The TLS section: the CA, mutual TLS, and the certificate a router serves with and/or the one
/// a node connects with.
fn tls(ca: &str, listen: Option<CertFiles<'_>>, connect: Option<CertFiles<'_>>) -> Value {
    let mut t = json!({ "root_ca_certificate": ca, "enable_mtls": true, "verify_name_on_connect": true });
    if let Some(f) = listen {
        t["listen_certificate"] = json!(f.cert);
        t["listen_private_key"] = json!(f.key);
    }
    if let Some(f) = connect {
        t["connect_certificate"] = json!(f.cert);
        t["connect_private_key"] = json!(f.key);
    }
    t
}

/// The central router's access control: its own clients' rights, and every site router trusted.
pub fn central_acl(plan: &Plan) -> Value {
    let mut subjects: Vec<_> = plan.clients_of(None).map(|c| (c.common_name(), acl::rights(plan.fleet(), c))).collect();
    subjects.extend(plan.sites().iter().map(|s| (s.common_name(), acl::trusted_router(plan.fleet()))));
    acl::access_control(&subjects)
}

/// A site router's access control: its clients' rights, and the central router trusted.
pub fn site_acl(plan: &Plan, site: &Site) -> Value {
    let mut subjects: Vec<_> =
        plan.clients_of(Some(&site.name)).map(|c| (c.common_name(), acl::rights(plan.fleet(), c))).collect();
    subjects.push((acl::CENTRAL_ROUTER_CN.to_string(), acl::trusted_router(plan.fleet())));
    acl::access_control(&subjects)
}

/// The central router: TLS listeners only (on its addresses, [`Plan::listen_endpoints`]),
/// gossip on, access control.
pub fn central_router(plan: &Plan, ca: &str, own: CertFiles<'_>) -> Value {
    json!({
        "mode": "router",
        "listen": { "endpoints": plan.listen_endpoints(None) },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": true } },
        "transport": { "link": { "tls": tls(ca, Some(own), None) } },
        "access_control": central_acl(plan),
    })
}

/// A site router: it serves its hosts and connects up to the central router with one
/// certificate.
pub fn site_router(plan: &Plan, site: &Site, ca: &str, own: CertFiles<'_>) -> Value {
    json!({
        "mode": "router",
        "listen": { "endpoints": plan.listen_endpoints(Some(site)) },
        "connect": { "endpoints": [plan.central_endpoint()] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": true } },
        "transport": { "link": { "tls": tls(ca, Some(own), Some(own)) } },
        "access_control": site_acl(plan, site),
    })
}

/// A client of its router (central or site) over mutual TLS.
pub fn client(plan: &Plan, client: &Client, ca: &str, own: CertFiles<'_>) -> Value {
    json!({
        "mode": "client",
        "connect": { "endpoints": [plan.endpoint_of(client)] },
        "scouting": { "multicast": { "enabled": false } },
        "transport": { "link": { "tls": tls(ca, None, Some(own)) } },
    })
}

/// A Zenoh file's text: its comment header, then the config as pretty JSON and a newline.
pub fn json5(header: &str, config: &Value) -> String {
    format!("{header}{config:#}\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Role;

    fn plan() -> Plan {
        Plan::new(
            "site-a".parse().unwrap(),
            vec!["router.example".parse().unwrap()],
            7448,
            vec!["b=10.0.0.2".parse().unwrap()],
            vec![
                Client::parse_robot_host("host-a=wr1-01").unwrap(),
                Client::parse_robot_host("host-b=wr1-02@b").unwrap(),
                Client::parse_named(Role::Technician, "alice").unwrap(),
            ],
        )
        .unwrap()
    }

    const OWN: CertFiles<'static> = CertFiles { cert: "/t/own.pem", key: "/t/own-key.pem" };

    fn subjects(acl: &Value) -> Vec<&str> {
        acl["subjects"].as_array().unwrap().iter().map(|s| s["cert_common_names"][0].as_str().unwrap()).collect()
    }

    #[test]
    fn each_router_holds_the_rights_of_its_own_clients_and_trusts_the_other_router() {
        let plan = plan();
        assert_eq!(subjects(&central_acl(&plan)), ["robots.host-a", "technician.alice", "router.b"]);
        assert_eq!(subjects(&site_acl(&plan, &plan.sites()[0])), ["robots.host-b", "wmwatch-router"]);
    }

    #[test]
    fn a_site_router_serves_and_connects_up_with_its_one_certificate() {
        let plan = plan();
        let site = site_router(&plan, &plan.sites()[0], "/t/ca.pem", OWN);
        assert_eq!(site["connect"]["endpoints"], json!(["tls/router.example:7448"]));
        assert_eq!(site["listen"]["endpoints"], json!(["tls/10.0.0.2:7448"]));
        let tls = &site["transport"]["link"]["tls"];
        assert_eq!(tls["listen_certificate"], "/t/own.pem");
        assert_eq!(tls["connect_certificate"], "/t/own.pem");
        assert_eq!(tls["connect_private_key"], "/t/own-key.pem");
        assert_eq!(tls["enable_mtls"], true);
        let central = central_router(&plan, "/t/ca.pem", OWN);
        assert!(central.get("connect").is_none());
        assert!(central["transport"]["link"]["tls"].get("connect_certificate").is_none());
        assert_eq!(central["access_control"]["default_permission"], "deny");
    }

    #[test]
    fn each_router_listens_on_the_addresses_it_was_given() {
        let plan = Plan::new(
            "site-a".parse().unwrap(),
            vec!["127.0.0.1".parse().unwrap()],
            7448,
            vec!["b=10.0.0.2,site-b.example".parse().unwrap()],
            vec![Client::parse_named(Role::Technician, "alice@b").unwrap()],
        )
        .unwrap();
        let central = central_router(&plan, "/t/ca.pem", OWN);
        assert_eq!(central["listen"]["endpoints"], json!(["tls/127.0.0.1:7448"]));
        let site = site_router(&plan, &plan.sites()[0], "/t/ca.pem", OWN);
        assert_eq!(site["listen"]["endpoints"], json!(["tls/10.0.0.2:7448"]));
    }

    #[test]
    fn a_client_file_connects_where_its_router_is_and_presents_its_certificate() {
        let plan = plan();
        let at_b = &plan.clients()[1];
        let c = client(&plan, at_b, "/t/ca.pem", OWN);
        assert_eq!(c["mode"], "client");
        assert_eq!(c["connect"]["endpoints"], json!(["tls/10.0.0.2:7448"]));
        assert_eq!(c["transport"]["link"]["tls"]["root_ca_certificate"], "/t/ca.pem");
        assert_eq!(c["transport"]["link"]["tls"]["connect_certificate"], "/t/own.pem");
        assert!(c["transport"]["link"]["tls"].get("listen_certificate").is_none());
        assert!(c.get("access_control").is_none());
    }

    #[test]
    fn a_file_is_its_header_then_pretty_json() {
        let text = json5("// hi\n", &json!({ "a": [true] }));
        assert_eq!(text, "// hi\n{\n  \"a\": [\n    true\n  ]\n}\n");
    }
}
