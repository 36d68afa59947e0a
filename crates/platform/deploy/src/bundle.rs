//! Every file of a deployment, in memory: the CA, the routers' and the clients' certificates,
//! keys and Zenoh files, in one folder per machine, so that each machine gets only what it runs:
//!
//! ```text
//! ca/                  ca.pem, ca-key.pem: the CA, to keep off every host (it issues more)
//! router/              ca.pem, router.pem, router-key.pem, router.json5: the central router
//! site-router-<site>/  ca.pem, site-router-<site>{.pem,-key.pem,.json5}: a site router
//! hosts/<name>/        ca.pem, <role>-<name>{.pem,-key.pem,.json5} of each role <name> runs
//! ```
//!
//! A host named in several roles (`--scorer-host hq --alerter-host hq`) gets the files of each
//! in its one folder, and no other host's; the CA's key is in no folder but `ca/`. `hosts/` holds
//! host folders only, so no host name can land a host's files beside the CA's or a router's.

use std::path::{Path, PathBuf};

use rcgen::ExtendedKeyUsagePurpose::{ClientAuth, ServerAuth};

use crate::acl::CENTRAL_ROUTER_CN;
use crate::pki::{Ca, Issued, PkiError};
use crate::plan::{Client, Name, Plan};
use crate::zenoh_files::{self, CertFiles};

/// The CA's folder: its key stays off every host.
pub const CA_FOLDER: &str = "ca";

/// The central router's folder.
pub const ROUTER_FOLDER: &str = "router";

/// The folder of the host (or person) `name`: `hosts/<name>`.
pub fn host_folder(name: &Name) -> PathBuf {
    Path::new("hosts").join(name.as_str())
}

/// One file to write: its path under the output folder, its text, and whether only its owner
/// may read it (a private key).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct OutputFile {
    /// Where it goes, relative to the output folder: `<folder>/<file>`.
    pub path: PathBuf,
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

/// The files of one machine's folder; its Zenoh files name the certificates by their paths in
/// it.
struct Folder {
    /// Under the output folder.
    rel: PathBuf,
    /// Where it lies (the output folder's path, checked UTF-8, joined with names of `a-z0-9-`).
    abs: PathBuf,
    files: Vec<OutputFile>,
}

impl Folder {
    fn new(root: &Path, rel: impl Into<PathBuf>) -> Folder {
        let rel = rel.into();
        Folder { abs: root.join(&rel), rel, files: Vec::new() }
    }

    fn path(&self, name: &str) -> String {
        self.abs.join(name).to_str().expect("a UTF-8 folder and name").to_string()
    }

    fn push(&mut self, name: &str, text: String, private: bool) {
        self.files.push(OutputFile { path: self.rel.join(name), text, private });
    }

    /// The CA's certificate, which every machine needs to check its peers; its path.
    fn push_ca(&mut self, ca_pem: &str) -> String {
        self.push("ca.pem", ca_pem.to_string(), false);
        self.path("ca.pem")
    }

    /// `<stem>.pem` and `<stem>-key.pem`; their paths.
    fn push_issued(&mut self, stem: &str, issued: Issued) -> (String, String) {
        let (cert, key) = (format!("{stem}.pem"), format!("{stem}-key.pem"));
        let paths = (self.path(&cert), self.path(&key));
        self.push(&cert, issued.cert_pem, false);
        self.push(&key, issued.key_pem, true);
        paths
    }
}

/// Every file of `plan` to lie under the folder `dir` (give it absolute: the Zenoh files name
/// their certificates by it), with certificates valid for `days`, in the order to write them:
/// `ca/`, `router/`, each `site-router-<name>/`, then each `hosts/<name>/` in the order the
/// plan first names the host (the module's table says what each holds).
pub fn bundle(plan: &Plan, dir: &Path, days: u32) -> Result<Vec<OutputFile>, BundleError> {
    let root = Path::new(dir.to_str().ok_or_else(|| BundleError::NotUtf8 { dir: dir.to_path_buf() })?);
    let fleet = plan.fleet();

    let ca = Ca::generate(fleet, days)?;
    let own = ca.issued();
    let mut ca_folder = Folder::new(root, CA_FOLDER);
    ca_folder.push("ca.pem", own.cert_pem.clone(), false);
    ca_folder.push("ca-key.pem", own.key_pem, true);
    let mut folders = vec![ca_folder];

    // The central router.
    let mut out = Folder::new(root, ROUTER_FOLDER);
    let ca_pem = out.push_ca(&own.cert_pem);
    let sans = plan.router_addresses().iter().map(|a| a.to_string()).collect();
    let (cert, key) = out.push_issued("router", ca.issue(CENTRAL_ROUTER_CN, sans, &[ServerAuth])?);
    let config = zenoh_files::central_router(plan, &ca_pem, CertFiles { cert: &cert, key: &key });
    let header = format!(
        "// The router of fleet {fleet} (wmwatch certs): mutual TLS only, access control by certificate.\n// Run: wmwatch router --config {}\n",
        out.path("router.json5")
    );
    out.push("router.json5", zenoh_files::json5(&header, &config), false);
    folders.push(out);

    // Each site router: one certificate to serve its hosts and to connect up to the central one.
    for site in plan.sites() {
        let stem = site.stem();
        let mut out = Folder::new(root, &stem);
        let ca_pem = out.push_ca(&own.cert_pem);
        let sans = site.addresses.iter().map(|a| a.to_string()).collect();
        let (cert, key) = out.push_issued(&stem, ca.issue(&site.common_name(), sans, &[ServerAuth, ClientAuth])?);
        let config = zenoh_files::site_router(plan, site, &ca_pem, CertFiles { cert: &cert, key: &key });
        let name = format!("{stem}.json5");
        let header = format!(
            "// Site router {} of fleet {fleet} (wmwatch certs): its hosts' rights, linked up to the central router over mutual TLS.\n// Run: wmwatch router --config {}\n",
            site.name,
            out.path(&name)
        );
        out.push(&name, zenoh_files::json5(&header, &config), false);
        folders.push(out);
    }

    // Every host, with the client of each role it runs.
    for host in plan.hosts() {
        let mut out = Folder::new(root, host_folder(host));
        let ca_pem = out.push_ca(&own.cert_pem);
        for c in plan.clients_on(host) {
            push_client(&mut out, plan, &ca, &ca_pem, c)?;
        }
        folders.push(out);
    }
    Ok(folders.into_iter().flat_map(|f| f.files).collect())
}

/// A client's certificate, key and Zenoh file, into its host's folder.
fn push_client(out: &mut Folder, plan: &Plan, ca: &Ca, ca_pem: &str, c: &Client) -> Result<(), BundleError> {
    let stem = c.stem();
    let (cert, key) = out.push_issued(&stem, ca.issue(&c.common_name(), Vec::new(), &[ClientAuth])?);
    let config = zenoh_files::client(plan, c, ca_pem, CertFiles { cert: &cert, key: &key });
    let name = format!("{stem}.json5");
    let header = format!(
        "// {} of fleet {} (wmwatch certs): a Zenoh client of the router over mutual TLS.\n// Use: --zenoh-config {}\n",
        c.common_name(),
        plan.fleet(),
        out.path(&name)
    );
    out.push(&name, zenoh_files::json5(&header, &config), false);
    Ok(())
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

    /// A file's path under the output folder, as text.
    fn path_of(f: &OutputFile) -> &str {
        f.path.to_str().unwrap()
    }

    /// The folder a file lies in, under the output folder.
    fn folder_of(f: &OutputFile) -> String {
        f.path.parent().unwrap().to_str().unwrap().to_string()
    }

    #[test]
    fn the_bundle_holds_every_file_with_only_keys_private() {
        let files = bundle(&plan(), Path::new("/etc/wmwatch/tls"), 30).unwrap();
        let paths: Vec<&str> = files.iter().map(path_of).collect();
        assert_eq!(
            paths,
            [
                "ca/ca.pem",
                "ca/ca-key.pem",
                "router/ca.pem",
                "router/router.pem",
                "router/router-key.pem",
                "router/router.json5",
                "site-router-b/ca.pem",
                "site-router-b/site-router-b.pem",
                "site-router-b/site-router-b-key.pem",
                "site-router-b/site-router-b.json5",
                "hosts/host-a/ca.pem",
                "hosts/host-a/robots-host-a.pem",
                "hosts/host-a/robots-host-a-key.pem",
                "hosts/host-a/robots-host-a.json5",
                "hosts/hq/ca.pem",
                "hosts/hq/alerter-hq.pem",
                "hosts/hq/alerter-hq-key.pem",
                "hosts/hq/alerter-hq.json5",
                "hosts/eve/ca.pem",
                "hosts/eve/guest-eve.pem",
                "hosts/eve/guest-eve-key.pem",
                "hosts/eve/guest-eve.json5",
            ]
        );
        for f in &files {
            let path = path_of(f);
            assert_eq!(f.private, path.ends_with("-key.pem"), "{path}");
            if path.ends_with("-key.pem") {
                assert!(f.text.starts_with("-----BEGIN PRIVATE KEY-----"), "{path}");
            } else if path.ends_with(".pem") {
                assert!(f.text.starts_with("-----BEGIN CERTIFICATE-----"), "{path}");
            }
        }
        // One CA: every folder's ca.pem is the same certificate.
        let cas: Vec<&str> = files.iter().filter(|f| f.path.ends_with("ca.pem")).map(|f| f.text.as_str()).collect();
        assert!(cas.len() == 6 && cas.iter().all(|c| *c == cas[0]), "{cas:?}");
    }

    #[test]
    fn the_zenoh_files_name_the_certificates_in_their_folder() {
        let files = bundle(&plan(), Path::new("/etc/wmwatch/tls"), 30).unwrap();
        let text = |path: &str| files.iter().find(|f| path_of(f) == path).unwrap().text.as_str();
        let router = text("router/router.json5");
        assert!(router.contains("// Run: wmwatch router --config /etc/wmwatch/tls/router/router.json5\n"), "{router}");
        let router = config(router);
        let tls = &router["transport"]["link"]["tls"];
        assert_eq!(tls["root_ca_certificate"], "/etc/wmwatch/tls/router/ca.pem");
        assert_eq!(tls["listen_certificate"], "/etc/wmwatch/tls/router/router.pem");
        assert_eq!(tls["listen_private_key"], "/etc/wmwatch/tls/router/router-key.pem");
        let host = text("hosts/host-a/robots-host-a.json5");
        assert!(host.starts_with("// robots.host-a of fleet site-a (wmwatch certs)"), "{host}");
        assert!(host.contains("// Use: --zenoh-config /etc/wmwatch/tls/hosts/host-a/robots-host-a.json5\n"), "{host}");
        let host = config(host);
        assert_eq!(host["connect"]["endpoints"][0], "tls/10.0.0.2:7448");
        let tls = &host["transport"]["link"]["tls"];
        assert_eq!(tls["connect_certificate"], "/etc/wmwatch/tls/hosts/host-a/robots-host-a.pem");
        assert_eq!(tls["root_ca_certificate"], "/etc/wmwatch/tls/hosts/host-a/ca.pem");
        let site = config(text("site-router-b/site-router-b.json5"));
        assert_eq!(site["connect"]["endpoints"][0], "tls/10.0.0.1:7448");
    }

    #[test]
    fn each_host_folder_holds_only_what_that_host_runs_and_the_ca_key_lies_apart() {
        // host-a runs robots (via site b); hq runs the scorer and the alerter; host-b only robots.
        let plan = Plan::new(
            "site-a".parse().unwrap(),
            vec!["10.0.0.1".parse().unwrap()],
            7448,
            vec!["b=10.0.0.2".parse().unwrap()],
            vec![
                Client::parse_robot_host("host-a=wr1-01@b").unwrap(),
                Client::parse_robot_host("host-b=wr1-02").unwrap(),
                Client::parse_named(Role::Scorer, "hq").unwrap(),
                Client::parse_named(Role::Alerter, "hq").unwrap(),
                Client::parse_named(Role::Technician, "alice").unwrap(),
            ],
        )
        .unwrap();
        let files = bundle(&plan, Path::new("/etc/wmwatch/tls"), 30).unwrap();
        let mut folders = std::collections::BTreeMap::<String, Vec<String>>::new();
        for f in &files {
            let name = f.path.file_name().unwrap().to_str().unwrap().to_string();
            folders.entry(folder_of(f)).or_default().push(name);
        }
        let names = |list: &[&str]| list.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        let host = |stems: &[&str]| {
            let mut v = vec!["ca.pem".to_string()];
            for s in stems {
                v.extend([format!("{s}.pem"), format!("{s}-key.pem"), format!("{s}.json5")]);
            }
            v
        };
        let expected = std::collections::BTreeMap::from([
            ("ca".to_string(), names(&["ca.pem", "ca-key.pem"])),
            ("router".to_string(), names(&["ca.pem", "router.pem", "router-key.pem", "router.json5"])),
            ("site-router-b".to_string(), host(&["site-router-b"])),
            ("hosts/host-a".to_string(), host(&["robots-host-a"])),
            ("hosts/host-b".to_string(), host(&["robots-host-b"])),
            ("hosts/hq".to_string(), host(&["scorer-hq", "alerter-hq"])),
            ("hosts/alice".to_string(), host(&["technician-alice"])),
        ]);
        assert_eq!(folders, expected);
        // No private key is in two folders (the names above could lie; the keys cannot).
        for key in files.iter().filter(|f| f.private) {
            let holders: Vec<String> = files.iter().filter(|f| f.text == key.text).map(folder_of).collect();
            assert_eq!(holders, [folder_of(key)], "{}", path_of(key));
        }
        // Each Zenoh file names only files of its own folder, so the folder can be copied alone.
        for f in files.iter().filter(|f| path_of(f).ends_with(".json5")) {
            let dir = format!("/etc/wmwatch/tls/{}/", folder_of(f));
            let tls = &config(&f.text)["transport"]["link"]["tls"];
            for (_, path) in tls.as_object().unwrap().iter().filter(|(_, v)| v.is_string()) {
                let path = path.as_str().unwrap();
                assert!(path.starts_with(&dir) && !path[dir.len()..].contains('/'), "{}: {path}", path_of(f));
            }
        }
    }

    #[test]
    fn a_folder_that_is_not_utf8_is_an_error() {
        use std::os::unix::ffi::OsStrExt;
        let dir = Path::new(std::ffi::OsStr::from_bytes(b"/tmp/\xff"));
        assert!(matches!(bundle(&plan(), dir, 30), Err(BundleError::NotUtf8 { .. })));
    }
}
