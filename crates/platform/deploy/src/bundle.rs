//! Every file of a deployment, in memory: the CA, the routers' and the clients' certificates,
//! keys and Zenoh files, named as they are to lie in one folder.

use std::path::{Path, PathBuf};

use rcgen::ExtendedKeyUsagePurpose::{ClientAuth, ServerAuth};

use crate::acl::CENTRAL_ROUTER_CN;
use crate::pki::{Ca, Issued, PkiError};
use crate::plan::Plan;
use crate::zenoh_files::{self, CertFiles};

/// One file to write: its name in the output folder, its text, and whether only its owner may
/// read it (a private key).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputFile {
    /// The file's name (no folder).
    pub name: String,
    /// What it holds.
    pub text: String,
    /// A private key: readable by its owner only.
    pub private: bool,
}

/// Why [`bundle`] made nothing.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BundleError {
    /// The folder's path is not UTF-8, so the Zenoh files cannot name the certificates in it.
    #[error("{}: not a UTF-8 path", dir.display())]
    NotUtf8 {
        /// The folder.
        dir: PathBuf,
    },
    /// A certificate could not be made.
    #[error(transparent)]
    Pki(#[from] PkiError),
}

/// The files of one folder; the Zenoh files name the certificates by their paths in it.
struct Folder<'a> {
    dir: &'a str,
    files: Vec<OutputFile>,
}

impl Folder<'_> {
    fn path(&self, name: &str) -> String {
        Path::new(self.dir).join(name).to_str().expect("a UTF-8 folder and name").to_string()
    }

    fn push(&mut self, name: String, text: String, private: bool) {
        self.files.push(OutputFile { name, text, private });
    }

    /// `<stem>.pem` and `<stem>-key.pem`; their paths.
    fn push_issued(&mut self, stem: &str, issued: Issued) -> (String, String) {
        let (cert, key) = (format!("{stem}.pem"), format!("{stem}-key.pem"));
        let paths = (self.path(&cert), self.path(&key));
        self.push(cert, issued.cert_pem, false);
        self.push(key, issued.key_pem, true);
        paths
    }
}

/// Every file of `plan` to lie in the folder `dir` (give it absolute: the Zenoh files name
/// their certificates by it), with certificates valid for `days`, in the order to write them:
/// `ca.pem`, `ca-key.pem`; `router.pem`, `router-key.pem`, `router.json5`; per site router
/// `site-router-<name>{.pem,-key.pem,.json5}`; per client `<role>-<name>{.pem,-key.pem,.json5}`.
pub fn bundle(plan: &Plan, dir: &Path, days: u32) -> Result<Vec<OutputFile>, BundleError> {
    let dir_str = dir.to_str().ok_or_else(|| BundleError::NotUtf8 { dir: dir.to_path_buf() })?;
    let mut out = Folder { dir: dir_str, files: Vec::new() };
    let fleet = plan.fleet();

    let ca = Ca::generate(fleet, days)?;
    let own = ca.issued();
    let ca_pem = out.path("ca.pem");
    out.push("ca.pem".into(), own.cert_pem, false);
    out.push("ca-key.pem".into(), own.key_pem, true);

    // The central router.
    let sans = plan.router_addresses().iter().map(|a| a.to_string()).collect();
    let (cert, key) = out.push_issued("router", ca.issue(CENTRAL_ROUTER_CN, sans, &[ServerAuth])?);
    let config = zenoh_files::central_router(plan, &ca_pem, CertFiles { cert: &cert, key: &key });
    let header = format!(
        "// The router of fleet {fleet} (wmwatch certs): mutual TLS only, access control by certificate.\n// Run: wmwatch router --config {}\n",
        out.path("router.json5")
    );
    out.push("router.json5".into(), zenoh_files::json5(&header, &config), false);

    // Each site router: one certificate to serve its hosts and to connect up to the central one.
    for site in plan.sites() {
        let sans = site.addresses.iter().map(|a| a.to_string()).collect();
        let stem = site.stem();
        let (cert, key) = out.push_issued(&stem, ca.issue(&site.common_name(), sans, &[ServerAuth, ClientAuth])?);
        let config = zenoh_files::site_router(plan, site, &ca_pem, CertFiles { cert: &cert, key: &key });
        let name = format!("{stem}.json5");
        let header = format!(
            "// Site router {} of fleet {fleet} (wmwatch certs): its hosts' rights, linked up to the central router over mutual TLS.\n// Run: wmwatch router --config {}\n",
            site.name,
            out.path(&name)
        );
        out.push(name, zenoh_files::json5(&header, &config), false);
    }

    // Every client.
    for c in plan.clients() {
        let stem = c.stem();
        let (cert, key) = out.push_issued(&stem, ca.issue(&c.common_name(), Vec::new(), &[ClientAuth])?);
        let config = zenoh_files::client(plan, c, &ca_pem, CertFiles { cert: &cert, key: &key });
        let name = format!("{stem}.json5");
        let header = format!(
            "// {} of fleet {fleet} (wmwatch certs): a Zenoh client of the router over mutual TLS.\n// Use: --zenoh-config {}\n",
            c.common_name(),
            out.path(&name)
        );
        out.push(name, zenoh_files::json5(&header, &config), false);
    }
    Ok(out.files)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::{Client, Role};

    fn plan() -> Plan {
        Plan::new(
            "site-a".parse().unwrap(),
            vec!["10.0.0.1".parse().unwrap()],
            7448,
            vec!["b=10.0.0.2".parse().unwrap()],
            vec![
                Client::parse_robot_host("host-a=wr1-01@b").unwrap(),
                Client::parse_named(Role::Alerter, "hq").unwrap(),
                Client::parse_named(Role::Guest, "eve").unwrap(),
            ],
        )
        .unwrap()
    }

    fn config(text: &str) -> serde_json::Value {
        assert!(text.starts_with("// "), "{text}");
        serde_json::from_str(&text[text.find('{').unwrap()..]).unwrap()
    }

    #[test]
    fn the_bundle_holds_every_file_with_only_keys_private() {
        let files = bundle(&plan(), Path::new("/etc/wmwatch/tls"), 30).unwrap();
        let names: Vec<&str> = files.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "ca.pem",
                "ca-key.pem",
                "router.pem",
                "router-key.pem",
                "router.json5",
                "site-router-b.pem",
                "site-router-b-key.pem",
                "site-router-b.json5",
                "robots-host-a.pem",
                "robots-host-a-key.pem",
                "robots-host-a.json5",
                "alerter-hq.pem",
                "alerter-hq-key.pem",
                "alerter-hq.json5",
                "guest-eve.pem",
                "guest-eve-key.pem",
                "guest-eve.json5",
            ]
        );
        for f in &files {
            assert_eq!(f.private, f.name.ends_with("-key.pem"), "{}", f.name);
            if f.name.ends_with("-key.pem") {
                assert!(f.text.starts_with("-----BEGIN PRIVATE KEY-----"), "{}", f.name);
            } else if f.name.ends_with(".pem") {
                assert!(f.text.starts_with("-----BEGIN CERTIFICATE-----"), "{}", f.name);
            }
        }
    }

    #[test]
    fn the_zenoh_files_name_the_certificates_in_the_folder() {
        let files = bundle(&plan(), Path::new("/etc/wmwatch/tls"), 30).unwrap();
        let text = |name: &str| files.iter().find(|f| f.name == name).unwrap().text.as_str();
        let router = text("router.json5");
        assert!(router.contains("// Run: wmwatch router --config /etc/wmwatch/tls/router.json5\n"), "{router}");
        let router = config(router);
        let tls = &router["transport"]["link"]["tls"];
        assert_eq!(tls["root_ca_certificate"], "/etc/wmwatch/tls/ca.pem");
        assert_eq!(tls["listen_certificate"], "/etc/wmwatch/tls/router.pem");
        assert_eq!(tls["listen_private_key"], "/etc/wmwatch/tls/router-key.pem");
        let host = text("robots-host-a.json5");
        assert!(host.starts_with("// robots.host-a of fleet site-a (wmwatch certs)"), "{host}");
        let host = config(host);
        assert_eq!(host["connect"]["endpoints"][0], "tls/10.0.0.2:7448");
        assert_eq!(host["transport"]["link"]["tls"]["connect_certificate"], "/etc/wmwatch/tls/robots-host-a.pem");
        let site = config(text("site-router-b.json5"));
        assert_eq!(site["connect"]["endpoints"][0], "tls/10.0.0.1:7448");
    }

    #[test]
    fn a_folder_that_is_not_utf8_is_an_error() {
        use std::os::unix::ffi::OsStrExt;
        let dir = Path::new(std::ffi::OsStr::from_bytes(b"/tmp/\xff"));
        assert!(matches!(bundle(&plan(), dir, 30), Err(BundleError::NotUtf8 { .. })));
    }
}
