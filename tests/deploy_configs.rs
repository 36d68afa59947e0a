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
    assert_eq!(cfg.service.fleet.as_str(), "site-a");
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
        connect: vec!["tls/router.site-a.example:7448".into()],
        listen: vec![],
        mode: wmwatch_runtime::zenoh_session::ZenohMode::Client,
        ..Default::default()
    };
    z.validate().unwrap();
    z.to_zenoh().unwrap();
}

#[test]
fn grafana_dashboard_is_json_and_names_real_metrics() {
    let text = std::fs::read_to_string(deploy().join("grafana/wmwatch.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let exprs: Vec<String> =
        v["panels"].as_array().unwrap().iter().map(|p| p["targets"][0]["expr"].as_str().unwrap().to_string()).collect();
    // Every metric the dashboard uses is one the ingest service registers.
    let registry = wmwatch_runtime::metrics::new_registry();
    let m = wmwatch_ingest::metrics::IngestMetrics::register(&mut registry.lock().unwrap());
    // A family with no series is not exposed at all: give each one series.
    let robot = wmwatch_runtime::metrics::RobotLabels { robot: "x".into() };
    m.frames_published.get_or_create(&robot).inc();
    m.published_bytes.get_or_create(&robot).inc();
    m.source_lag_seconds.get_or_create(&robot).set(0.0);
    m.fill_seconds.get_or_create(&robot).observe(0.0);
    m.drop("x", "test", 1);
    let exposed = wmwatch_runtime::metrics::render(&registry);
    for e in exprs {
        let name =
            e.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_')).find(|w| w.starts_with("wmwatch_")).unwrap();
        let family = name.trim_end_matches("_total").trim_end_matches("_bucket");
        assert!(exposed.contains(&format!("# TYPE {family} ")), "{name} (in {e}) is not a registered metric");
    }
}
