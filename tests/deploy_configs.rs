//! Every file in deploy/ parses as what it claims to be.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::path::Path;

fn deploy() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy"))
}

#[test]
fn service_configs_parse_and_validate() {
    let cfg: wmwatch_ingest::IngestConfig =
        wmwatch_runtime::config::load_toml(&deploy().join("config/ingest.toml")).unwrap();
    cfg.validate().unwrap();
    assert_eq!(cfg.streams.len(), 2);
    assert_eq!((cfg.streams[0].phase, cfg.streams[1].phase), (0.0, 0.5));
    assert_eq!(cfg.service.fleet.as_str(), "site-a");
}

#[test]
fn every_stage_has_a_config_that_parses() {
    let dir = deploy().join("config");
    let t: wmwatch_tokenizer::TokenizerConfig =
        wmwatch_runtime::config::load_toml(&dir.join("tokenizer.toml")).unwrap();
    t.validate().unwrap();
    assert_eq!(t.encoder.model, "mobilenet");
    let s: wmwatch_scorer::ScorerConfig = wmwatch_runtime::config::load_toml(&dir.join("scorer.toml")).unwrap();
    assert_eq!(s.model, Path::new("/etc/wmwatch/model"));
    let a: wmwatch_alerter::AlerterConfig = wmwatch_runtime::config::load_toml(&dir.join("alerter.toml")).unwrap();
    assert!(a.journal.starts_with("/var/lib/wmwatch"), "the journal is in the alerter unit's StateDirectory");
    assert_eq!(a.stale_after_s, Some(10.0));
    // The rest of it validates too (the journal's bounds among it), with a thresholds file here.
    let scratch = tempfile::Builder::new().prefix("wmwatch-deploy-").tempdir().unwrap();
    let thresholds = scratch.path().join("thresholds.json");
    std::fs::write(
        &thresholds,
        r#"{"format_version":1,"dataset":"d","model":"m","model_hash":"00000000000000aa","thresholds":[{"score":"wm_uncertainty","alpha":0.15,"threshold":0.5,"n":7,"window":1}]}"#,
    )
    .unwrap();
    wmwatch_alerter::AlerterConfig { thresholds: thresholds.clone(), ..a.clone() }.validate().unwrap();
    let r: wmwatch_recorder::RecorderConfig = wmwatch_runtime::config::load_toml(&dir.join("recorder.toml")).unwrap();
    assert!(r.clips.starts_with("/var/lib/wmwatch"), "the clips are in the recorder unit's StateDirectory");
    assert_eq!((r.pre_s, r.post_s, r.memory_bytes, r.disk_bytes), (10.0, 5.0, 512 << 20, 2 << 30));
    wmwatch_recorder::RecorderConfig { thresholds: Some(thresholds), ..r.clone() }.validate().unwrap();
    assert_ne!(r.service.metrics_listen, a.service.metrics_listen, "one metrics port per stage");
    assert_eq!((a.journal_segment_bytes, a.journal_max_bytes), (8 << 20, 64 << 20));
    // One fleet, and one iceoryx2 limit set on the host.
    let ingest: wmwatch_ingest::IngestConfig = wmwatch_runtime::config::load_toml(&dir.join("ingest.toml")).unwrap();
    for (name, fleet) in [
        ("tokenizer", &t.service.fleet),
        ("scorer", &s.service.fleet),
        ("alerter", &a.service.fleet),
        ("recorder", &r.service.fleet),
    ] {
        assert_eq!(fleet, &ingest.service.fleet, "{name}");
    }
    assert_eq!(t.shm, ingest.shm);
    assert_eq!(s.shm, ingest.shm);
    assert_eq!(r.shm, ingest.shm);
}

/// `Key=value` lines of a unit's `[Service]` section.
fn service_section(text: &str) -> Vec<(String, String)> {
    let start = text.find("[Service]").unwrap();
    let end = text[start..].find("[Install]").map_or(text.len(), |e| start + e);
    text[start..end]
        .lines()
        .filter(|l| !l.starts_with('#') && l.contains('='))
        .filter_map(|l| l.split_once('=').map(|(k, v)| (k.trim().to_string(), v.trim().to_string())))
        .collect()
}

#[test]
fn every_stage_has_a_systemd_unit_that_restarts_but_not_on_a_bad_config() {
    for stage in ["ingest", "tokenizer", "scorer", "alerter", "recorder"] {
        let path = deploy().join(format!("systemd/wmwatch-{stage}.service"));
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let kv = service_section(&text);
        let get = |k: &str| kv.iter().find(|(key, _)| key == k).map(|(_, v)| v.as_str());
        assert_eq!(
            get("ExecStart"),
            Some(format!("/usr/local/bin/wmwatch-{stage} --config /etc/wmwatch/{stage}.toml").as_str()),
            "{stage}"
        );
        assert!(deploy().join(format!("config/{stage}.toml")).is_file(), "{stage}: no example config");
        assert_eq!(get("Restart"), Some("on-failure"), "{stage}");
        // The README's exit code for a bad config or command line.
        assert_eq!(
            get("RestartPreventExitStatus"),
            Some(wmwatch_runtime::service::Exit::Usage.code().to_string().as_str()),
            "{stage}"
        );
        assert_eq!(get("NoNewPrivileges"), Some("yes"), "{stage}");
        assert_eq!(get("ProtectSystem"), Some("strict"), "{stage}");
        // iceoryx2's files stay shared and writable.
        assert!(get("PrivateTmp").is_none() && get("PrivateDevices").is_none(), "{stage}");
        assert_eq!(get("ReadWritePaths"), Some("/dev/shm /tmp"), "{stage}");
    }
    let alerter = std::fs::read_to_string(deploy().join("systemd/wmwatch-alerter.service")).unwrap();
    assert!(service_section(&alerter).contains(&("StateDirectory".into(), "wmwatch".into())));
}

#[test]
fn zenoh_configs_parse() {
    for f in ["router.json5", "router-tls-acl.json5", "service-tls.json5"] {
        let path = deploy().join("zenoh").join(f);
        zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    }
    // A service config can name the TLS file; wmwatch's own settings go on top.
    let z = wmwatch_runtime::zenoh_session::ZenohConfig {
        config_file: Some(deploy().join("zenoh/service-tls.json5")),
        connect: Some(vec!["tls/router.site-a.example:7448".into()]),
        listen: Some(vec![]),
        mode: Some(wmwatch_runtime::zenoh_session::ZenohMode::Client),
        ..Default::default()
    };
    z.validate().unwrap();
    z.to_zenoh().unwrap();
}

// deploy/prometheus and deploy/grafana are checked against the running services, with
// promtool: tests/ops_prometheus.rs.

/// The example TLS router is what `wmwatch certs` writes for the command its header gives:
/// the same access control, rule for rule, so the example cannot drift from the tool.
#[test]
fn the_example_tls_router_is_what_wmwatch_certs_writes() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(wmwatch_tests::bin("wmwatch"))
        .args(["certs", "--out"])
        .arg(dir.path())
        .args(["--fleet", "site-a", "--router-address", "router.site-a.example"])
        .args(["--robot-host", "host-a=wr1-01,wr1-02", "--scorer-host", "hq", "--alerter-host", "hq"])
        .args(["--technician", "alice"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let json = |path: &std::path::Path| -> serde_json::Value {
        let text = std::fs::read_to_string(path).unwrap();
        serde_json::from_str(&text[text.find('{').unwrap()..]).unwrap()
    };
    let example = json(&deploy().join("zenoh/router-tls-acl.json5"));
    let made = json(&dir.path().join("router/router.json5"));
    assert_eq!(example["access_control"], made["access_control"]);
    assert_eq!(example["transport"]["link"]["tls"]["enable_mtls"], true);
    assert_eq!(example["listen"], made["listen"]);
    // And each host's file is used as written: its mode and TLS endpoint survive.
    let z = wmwatch_runtime::zenoh_session::ZenohConfig {
        config_file: Some(deploy().join("zenoh/service-tls.json5")),
        ..Default::default()
    };
    let c = z.to_zenoh().unwrap();
    assert_eq!(c.get_json("mode").unwrap(), "\"client\"");
    assert_eq!(c.get_json("connect/endpoints").unwrap(), r#"["tls/router.site-a.example:7448"]"#);
    assert_eq!(c.get_json("transport/link/tls/enable_mtls").unwrap(), "true");
    // A flag still overrides the file's field.
    let z = wmwatch_runtime::zenoh_session::ZenohConfig { connect: Some(vec!["tls/10.0.0.1:7448".into()]), ..z };
    assert_eq!(z.to_zenoh().unwrap().get_json("connect/endpoints").unwrap(), r#"["tls/10.0.0.1:7448"]"#);
}

/// Every file under `dir`, recursively: its path relative to `dir`, and its mode.
fn files_under(dir: &Path) -> Vec<(std::path::PathBuf, u32)> {
    use std::os::unix::fs::PermissionsExt;
    let mut out = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let e = e.unwrap();
            let meta = e.metadata().unwrap();
            if meta.is_dir() {
                todo.push(e.path());
            } else {
                out.push((e.path().strip_prefix(dir).unwrap().to_path_buf(), meta.permissions().mode() & 0o777));
            }
        }
    }
    out.sort();
    out
}

/// `wmwatch certs` writes one folder per machine: the CA's key alone in `ca/` (the folder its
/// owner's only), and in each host's folder the private keys of the roles that host runs and
/// no other (found by content, not by name), each readable by its owner only.
#[test]
fn wmwatch_certs_gives_each_host_only_its_own_keys() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(wmwatch_tests::bin("wmwatch"))
        .args(["certs", "--out"])
        .arg(dir.path())
        .args(["--fleet", "site-a", "--router-address", "10.0.0.1", "--site-router", "s1=10.0.0.2"])
        .args(["--robot-host", "host-a=wr1-01,wr1-02@s1", "--robot-host", "host-b=wr1-03"])
        .args(["--scorer-host", "hq", "--alerter-host", "hq", "--technician", "alice", "--guest", "eve"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let files = files_under(dir.path());
    let keys: Vec<(String, &str)> = files
        .iter()
        .filter(|(p, _)| std::fs::read_to_string(dir.path().join(p)).unwrap().contains("PRIVATE KEY"))
        .map(|(p, _)| (p.parent().unwrap().display().to_string(), p.file_name().unwrap().to_str().unwrap()))
        .collect();
    let mut expected = vec![
        ("ca".to_string(), "ca-key.pem"),
        ("hosts/alice".into(), "technician-alice-key.pem"),
        ("hosts/eve".into(), "guest-eve-key.pem"),
        ("hosts/host-a".into(), "robots-host-a-key.pem"),
        ("hosts/host-b".into(), "robots-host-b-key.pem"),
        ("hosts/hq".into(), "alerter-hq-key.pem"),
        ("hosts/hq".into(), "scorer-hq-key.pem"),
        ("router".into(), "router-key.pem"),
        ("site-router-s1".into(), "site-router-s1-key.pem"),
    ];
    expected.sort();
    let mut found = keys;
    found.sort();
    assert_eq!(found, expected);
    for (p, mode) in &files {
        if p.to_str().unwrap().ends_with("-key.pem") {
            assert_eq!(*mode, 0o600, "{}", p.display());
        }
        assert!(p.parent().is_some_and(|d| !d.as_os_str().is_empty()), "{} beside the folders", p.display());
    }
    let ca_dir = std::fs::metadata(dir.path().join("ca")).unwrap().permissions().mode() & 0o777;
    assert_eq!(ca_dir, 0o700);
    // What a host needs is in its folder: hq's scorer and alerter files name their own certificates there.
    let hq = std::fs::read_to_string(dir.path().join("hosts/hq/alerter-hq.json5")).unwrap();
    let hq_dir = dir.path().canonicalize().unwrap().join("hosts/hq");
    assert!(hq.contains(&format!("\"{}/alerter-hq-key.pem\"", hq_dir.display())), "{hq}");
    assert!(hq.contains(&format!("\"{}/ca.pem\"", hq_dir.display())), "{hq}");
}

/// Each router listens where `wmwatch certs` was told it is (`--router-address`, a site
/// router's addresses), and on every interface only when asked.
#[test]
fn wmwatch_certs_routers_listen_on_their_addresses_unless_told_every_interface() {
    let listen = |extra: &[&str]| {
        let dir = tempfile::tempdir().unwrap();
        let out = std::process::Command::new(wmwatch_tests::bin("wmwatch"))
            .args(["certs", "--out"])
            .arg(dir.path())
            .args(["--fleet", "site-a", "--router-address", "127.0.0.1", "--site-router", "s1=10.0.0.2"])
            .args(["--technician", "alice"])
            .args(extra)
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        ["router/router.json5", "site-router-s1/site-router-s1.json5"].map(|f| {
            let text = std::fs::read_to_string(dir.path().join(f)).unwrap();
            let v: serde_json::Value = serde_json::from_str(&text[text.find('{').unwrap()..]).unwrap();
            v["listen"]["endpoints"].clone()
        })
    };
    assert_eq!(listen(&[]), [serde_json::json!(["tls/127.0.0.1:7448"]), serde_json::json!(["tls/10.0.0.2:7448"])]);
    let all = serde_json::json!(["tls/0.0.0.0:7448"]);
    assert_eq!(listen(&["--listen-all-interfaces"]), [all.clone(), all]);
}
