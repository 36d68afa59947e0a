//! Operations: deploy/prometheus and deploy/grafana against the services as they run.
//! - `promtool` accepts the scrape config, the rules, and the rules' unit tests;
//! - every stage (ingest, tokenizer, scorer, alerter on the shipped model, one simulated robot)
//!   serves a /metrics page that `promtool check metrics` passes without a single remark;
//! - every metric the dashboard and the rules name is on some stage's page (a histogram's
//!   through its `_bucket`, `_sum` or `_count` series), every drop counter has a panel and an
//!   alert, and the dashboard shows every stage: per-robot scores against thresholds, alarms,
//!   latencies and drops.
//!
//! promtool is Debian's (`scripts/setup` installs it); without it these tests fail, never pass.

#![allow(clippy::unwrap_used)] // a test: a failed unwrap is a failed test

use std::collections::{BTreeMap, BTreeSet};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use wmwatch_proto::FleetId;
use wmwatch_proto::keys::ServiceKind;
use wmwatch_runtime::metrics::{RobotReasonLabels, TextFormat, render_as, sample};
use wmwatch_runtime::zenoh_session;
use wmwatch_tests::{ChildGuard, bin, free_port, unique_fleet, wait_for};

/// The stages, in the order their metric prefixes and jobs name them.
const STAGES: [&str; 4] = ["ingest", "tokenizer", "scorer", "alerter"];

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf()
}

/// promtool on PATH; a missing one fails the test (in CI, scripts/setup was skipped).
fn promtool() -> PathBuf {
    let found = std::env::var_os("PATH")
        .and_then(|paths| std::env::split_paths(&paths).map(|d| d.join("promtool")).find(|p| p.is_file()));
    match found {
        Some(p) => p,
        None if std::env::var_os("CI").is_some() => {
            panic!("promtool is not installed on this CI machine: the job must run scripts/setup before the tests")
        }
        None => panic!("promtool is not on PATH: run scripts/setup (it installs Debian's prometheus package)"),
    }
}

/// Runs promtool with `args` (and `stdin`), in the repository root; its status and output.
fn run_promtool(args: &[&str], stdin: Option<&str>) -> (std::process::ExitStatus, String) {
    let mut child = Command::new(promtool())
        .args(args)
        .current_dir(root())
        .stdin(if stdin.is_some() { Stdio::piped() } else { Stdio::null() })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    if let Some(text) = stdin {
        child.stdin.take().unwrap().write_all(text.as_bytes()).unwrap();
    }
    let out = child.wait_with_output().unwrap();
    (out.status, format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr)))
}

#[test]
fn promtool_accepts_the_scrape_config_the_rules_and_their_unit_tests() {
    for args in [
        ["check", "config", "deploy/prometheus/prometheus.yml"],
        ["check", "rules", "deploy/prometheus/rules.yml"],
        ["test", "rules", "deploy/prometheus/rules.test.yml"],
    ] {
        let (status, out) = run_promtool(&args, None);
        assert!(status.success(), "promtool {}: {status}\n{out}", args.join(" "));
        assert!(out.contains("SUCCESS"), "promtool {}:\n{out}", args.join(" "));
    }
}

/// A stage's process (`stage` its subcommand) on `session`'s Zenoh, ready once its readiness
/// token is up.
async fn start_stage(session: &zenoh::Session, fleet: &FleetId, stage: ServiceKind, args: &[String]) -> ChildGuard {
    let mut cmd = Command::new(bin("wmwatch"));
    // The shipped model's encoder runtime is found from here (.local/onnxruntime).
    cmd.arg(stage.as_str()).args(args).current_dir(root()).stdout(Stdio::null());
    // Generous: the scorer loads five world models, and the machine may be busy building.
    wmwatch_tests::ready_service(cmd, session, fleet, stage, Duration::from_secs(180)).await
}

/// The body of `GET /metrics` as a client without OpenMetrics gets it (promtool's input).
fn metrics_page(port: u16) -> Option<String> {
    let response = wmwatch_tests::scrape(port)?;
    let (head, body) = response.split_once("\r\n\r\n")?;
    assert!(head.to_ascii_lowercase().contains("content-type: text/plain; version=0.0.4"), "{head}");
    Some(body.to_string())
}

/// What a page declares: each family's type (`# TYPE`), and the name of every sample.
#[derive(Debug, Default)]
struct Exposed {
    types: BTreeMap<String, String>,
    series: BTreeSet<String>,
}

impl Exposed {
    fn add(&mut self, page: &str) {
        for line in page.lines() {
            if let Some(rest) = line.strip_prefix("# TYPE ") {
                let (name, kind) = rest.split_once(' ').unwrap();
                self.types.insert(name.into(), kind.into());
            } else if !line.starts_with('#') && !line.is_empty() {
                self.series.insert(line.split(['{', ' ']).next().unwrap().into());
            }
        }
    }

    /// Why `name`, as a query names it, is not a series of the pages (None: it is). A
    /// histogram's series are its `_bucket`, `_sum` and `_count`, never its family name.
    fn problem(&self, name: &str) -> Option<String> {
        if let Some(kind) = self.types.get(name) {
            return (kind == "histogram").then(|| format!("{name} is a histogram: query its _bucket, _sum or _count"));
        }
        let histogram = ["_bucket", "_sum", "_count"]
            .iter()
            .filter_map(|s| name.strip_suffix(s))
            .any(|family| self.types.get(family).is_some_and(|k| k == "histogram"));
        (!(histogram && self.series.contains(name))).then(|| format!("{name} is not exported by any stage"))
    }
}

/// The metric names (`wmwatch_...`) and recording-rule names (`level:metric:ops`) in a PromQL
/// expression, roughly: its identifiers.
fn names_in(expr: &str) -> impl Iterator<Item = &str> {
    expr.split(|c: char| !(c.is_ascii_alphanumeric() || c == '_' || c == ':'))
        .filter(|w| w.starts_with("wmwatch_") || (w.contains(':') && w.contains("wmwatch_")))
}

/// Each panel of the dashboard (rows' nested panels too): its title and its queries.
fn dashboard_panels() -> Vec<(String, Vec<String>)> {
    fn walk(panels: &serde_json::Value, out: &mut Vec<(String, Vec<String>)>) {
        for p in panels.as_array().into_iter().flatten() {
            let exprs: Vec<String> = p["targets"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|t| t["expr"].as_str().unwrap_or_else(|| panic!("a target without expr: {t}")).to_string())
                .collect();
            if !exprs.is_empty() {
                out.push((p["title"].as_str().unwrap().to_string(), exprs));
            }
            walk(&p["panels"], out);
        }
    }
    let text = std::fs::read_to_string(root().join("deploy/grafana/wmwatch.json")).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut out = Vec::new();
    walk(&v["panels"], &mut out);
    // The template variables' queries are queries too.
    for t in v["templating"]["list"].as_array().unwrap() {
        if t["type"] == "query" {
            out.push((format!("variable {}", t["name"]), vec![t["query"].as_str().unwrap().to_string()]));
        }
    }
    out
}

/// A rule of rules.yml: its name, whether it is an alert (or a recording rule), its expression.
#[derive(Debug, Default)]
struct Rule {
    name: String,
    alert: bool,
    expr: String,
}

/// rules.yml's rules, read as lines (`- alert:` or `- record:` starts one; `expr:` is one line
/// or a block scalar).
fn rules() -> Vec<Rule> {
    let text = std::fs::read_to_string(root().join("deploy/prometheus/rules.yml")).unwrap();
    let mut rules: Vec<Rule> = Vec::new();
    let mut lines = text.lines().peekable();
    while let Some(line) = lines.next() {
        let trimmed = line.trim_start();
        if let Some(name) = trimmed.strip_prefix("- alert:") {
            rules.push(Rule { name: name.trim().into(), alert: true, ..Rule::default() });
        } else if let Some(name) = trimmed.strip_prefix("- record:") {
            rules.push(Rule { name: name.trim().into(), alert: false, ..Rule::default() });
        } else if let Some(expr) = trimmed.strip_prefix("expr:") {
            let rule = rules.last_mut().unwrap_or_else(|| panic!("an expr before any rule: {line}"));
            rule.expr = expr.trim().to_string();
            if rule.expr == "|" || rule.expr == ">" {
                let indent = line.len() - trimmed.len();
                rule.expr.clear();
                while let Some(next) = lines.next_if(|l| l.len() - l.trim_start().len() > indent) {
                    rule.expr.push_str(next.trim());
                    rule.expr.push('\n');
                }
            }
        }
    }
    assert!(rules.iter().all(|r| !r.expr.is_empty()), "a rule without expr: {rules:?}");
    rules
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_stage_passes_promtool_and_the_dashboard_and_rules_name_only_its_metrics() {
    // A missing promtool fails the test now, not after minutes of start-up.
    promtool();
    let scratch = tempfile::Builder::new().prefix("wmwatch-ops-").tempdir().unwrap();
    let model = root().join("models/pusht-wm");
    let fleet = unique_fleet("ops");
    // The test's Zenoh session is the stages' rendezvous (the scorer's scores reach the
    // alerter through it).
    let zenoh_port = free_port();
    let rendezvous = zenoh_session::loopback(Some(zenoh_port), &[]).open().await.unwrap();
    let ports: BTreeMap<&str, u16> = STAGES.iter().map(|s| (*s, free_port())).collect();
    let common = |stage: &str, extra: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = vec![
            "--fleet".into(),
            fleet.to_string(),
            "--zenoh-connect".into(),
            format!("tcp/127.0.0.1:{zenoh_port}"),
            "--zenoh-listen".into(),
            "tcp/127.0.0.1:0".into(),
            "--metrics-listen".into(),
            format!("127.0.0.1:{}", ports[stage]),
        ];
        v.extend(extra.iter().map(|s| s.to_string()));
        v
    };
    let model_arg = model.display().to_string();
    let thresholds = model.join("thresholds.json").display().to_string();
    let journal = scratch.path().join("alarms.journal").display().to_string();
    // As `wmwatch run` starts them: the consumers first, so that they see the first frames.
    let encoder = ["--encoder", "mobilenet", "--input-size", "128"];
    let (z, f) = (&rendezvous, &fleet);
    let tokenizer_args = common("tokenizer", &[&encoder[..], &["--threads", "1"]].concat());
    let tokenizer = start_stage(z, f, ServiceKind::Tokenizer, &tokenizer_args).await;
    let scorer_args = common("scorer", &[&["--model", &model_arg][..], &encoder].concat());
    let scorer = start_stage(z, f, ServiceKind::Scorer, &scorer_args).await;
    let alerter_args = common("alerter", &["--thresholds", &thresholds, "--journal", &journal]);
    let alerter = start_stage(z, f, ServiceKind::Alerter, &alerter_args).await;
    let ingest_args = common("ingest", &["--source", "sim", "--robots", "1", "--image-size", "128"]);
    let ingest = start_stage(z, f, ServiceKind::Ingest, &ingest_args).await;

    // Each stage's main series, for the simulated robot: the page is complete once they are on it.
    let main = [
        ("ingest", r#"wmwatch_ingest_frames_published_total{robot="pusht-0"}"#),
        ("tokenizer", r#"wmwatch_tokenizer_frames_encoded_total{robot="pusht-0"}"#),
        ("scorer", r#"wmwatch_scorer_scores_published_total{robot="pusht-0"}"#),
        // The shipped thresholds hold the deployment detector: its statistic per robot.
        ("alerter", r#"wmwatch_alerter_filtered_score{robot="pusht-0",score="wm_event"}"#),
    ];
    let mut pages = BTreeMap::new();
    for (stage, series) in main {
        let page = wait_for(&format!("{series} on the {stage}'s page"), Duration::from_secs(180), || {
            metrics_page(ports[stage]).filter(|p| sample(p, series).is_some())
        });
        pages.insert(stage, page);
    }
    drop((ingest, alerter, scorer, tokenizer));

    // promtool check metrics: not one remark, for any stage.
    for (stage, page) in &pages {
        let (status, out) = run_promtool(&["check", "metrics"], Some(page));
        assert!(status.success() && out.trim().is_empty(), "the {stage}'s metrics: promtool says\n{out}\n{page}");
    }

    let mut exposed = Exposed::default();
    for page in pages.values() {
        exposed.add(page);
    }
    // The one family with series only where the scorer runs a baseline method (which this
    // test leaves out): from the scorer's own registration, given one series.
    let registry = wmwatch_runtime::metrics::new_registry();
    let m = wmwatch_scorer::ScorerMetrics::register(&mut registry.lock().unwrap());
    m.baseline_errors.get_or_create(&RobotReasonLabels { robot: "r".into(), reason: "method".into() }).inc();
    let mut baselines = Exposed::default();
    baselines.add(&render_as(&registry, TextFormat::Prometheus));
    let only_with_baselines =
        |name: &str| name == "wmwatch_scorer_baseline_errors_total" && baselines.problem(name).is_none();

    // The dashboard names only exported series.
    let panels = dashboard_panels();
    let rules = rules();
    let records: BTreeSet<&str> = rules.iter().filter(|r| !r.alert).map(|r| r.name.as_str()).collect();
    let mut problems = Vec::new();
    for (title, exprs) in &panels {
        for e in exprs {
            for name in names_in(e) {
                let p = if name.contains(':') {
                    (!records.contains(name)).then(|| format!("{name} is not a recording rule of rules.yml"))
                } else {
                    exposed.problem(name)
                };
                if let Some(p) = p {
                    problems.push(format!("panel {title:?}: {p} (in {e})"));
                }
            }
        }
    }
    // So do the rules.
    for r in &rules {
        for name in names_in(&r.expr).filter(|n| !n.contains(':')) {
            if let Some(p) = exposed.problem(name).filter(|_| !only_with_baselines(name)) {
                problems.push(format!("rules.yml, {}: {p} (in {})", r.name, r.expr));
            }
        }
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));

    // The dashboard shows every stage, and what a technician watches.
    // Some panel has a query naming a metric `n` for which `f(n, query)` holds.
    let panel_with = |what: &str, f: &dyn Fn(&str, &str) -> bool| {
        let found = panels.iter().any(|(_, exprs)| exprs.iter().any(|e| names_in(e).any(|n| f(n, e))));
        assert!(found, "no dashboard panel shows {what}");
    };
    for stage in STAGES {
        let prefix = format!("wmwatch_{stage}_");
        panel_with(&format!("the {stage}"), &|n, _| n.starts_with(&prefix));
        panel_with(&format!("the {stage}'s latency"), &|n, e| {
            n.starts_with(&prefix) && n.ends_with("_seconds_bucket") && e.contains("histogram_quantile")
        });
    }
    assert!(
        panels.iter().any(|(_, e)| {
            let names: BTreeSet<&str> = e.iter().flat_map(|e| names_in(e)).collect();
            names.contains("wmwatch_alerter_filtered_score") && names.contains("wmwatch_alerter_threshold")
        }),
        "no panel shows the per-robot scores against their thresholds"
    );
    panel_with("the active alarms", &|n, _| n == "wmwatch_alerter_alarm_active");
    // Every drop and error counter a stage exports: on the dashboard, and alerted on.
    let drops: Vec<&String> =
        exposed.series.iter().filter(|s| s.ends_with("_dropped_total") || s.ends_with("_errors_total")).collect();
    for stage in STAGES {
        assert!(
            drops.iter().any(|d| d.starts_with(&format!("wmwatch_{stage}_"))),
            "the {stage} exports no drop counter"
        );
    }
    for d in drops {
        panel_with(d, &|n, _| n == d);
        assert!(
            rules.iter().any(|r| r.alert && names_in(&r.expr).any(|n| n == d)),
            "no alert of rules.yml watches {d}"
        );
    }
}

/// The words of `text` in backticks: "`a` or `b`" gives {a, b}.
fn backticked(text: &str) -> BTreeSet<&str> {
    text.split('`').skip(1).step_by(2).collect()
}

/// The alerter's drop counter means what the operator reads: the dashboard's panel of it and
/// the rules' alert on it name, in backticks, exactly the reasons the alerter counts under
/// (its help text is built from the same list).
#[test]
fn the_score_drop_panel_and_alert_name_exactly_the_reasons_the_alerter_counts() {
    const METRIC: &str = "wmwatch_alerter_scores_dropped_total";
    let reasons: BTreeSet<&str> = wmwatch_alerter::AlerterMetrics::SCORE_DROP_REASONS.into_iter().collect();
    // The panels of that counter alone (the drops overview shows every stage's together).
    fn walk(panels: &serde_json::Value, out: &mut Vec<serde_json::Value>) {
        for p in panels.as_array().into_iter().flatten() {
            let exprs: Vec<&str> =
                p["targets"].as_array().into_iter().flatten().filter_map(|t| t["expr"].as_str()).collect();
            if !exprs.is_empty() && exprs.iter().all(|e| e.contains(METRIC)) {
                out.push(p.clone());
            }
            walk(&p["panels"], out);
        }
    }
    let text = std::fs::read_to_string(root().join("deploy/grafana/wmwatch.json")).unwrap();
    let mut panels = Vec::new();
    walk(&serde_json::from_str::<serde_json::Value>(&text).unwrap()["panels"], &mut panels);
    assert!(!panels.is_empty(), "no panel of {METRIC}");
    for p in &panels {
        let description =
            p["description"].as_str().unwrap_or_else(|| panic!("panel {} has no description", p["title"]));
        assert_eq!(backticked(description), reasons, "panel {}: {description}", p["title"]);
    }
    // rules.yml: the alert whose expr names the counter, its description annotation.
    let rules = std::fs::read_to_string(root().join("deploy/prometheus/rules.yml")).unwrap();
    let alert = rules
        .split("- alert:")
        .find(|a| a.lines().any(|l| l.trim_start().starts_with("expr:") && l.contains(METRIC)))
        .unwrap_or_else(|| panic!("no alert on {METRIC}"));
    let description = alert.lines().find_map(|l| l.trim_start().strip_prefix("description:")).unwrap();
    assert_eq!(backticked(description), reasons, "rules.yml: {description}");
}
