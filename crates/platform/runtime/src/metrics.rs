//! Prometheus metrics: a registry shared between the components that register into it and
//! the HTTP endpoint that serves it.
//!
//! The endpoint speaks both text formats: OpenMetrics to a scraper that asks for it (Prometheus
//! does, in its `Accept` header), the Prometheus text format 0.0.4 to any other client (curl,
//! `promtool check metrics`, which parses only that one: to it, an OpenMetrics page's counters
//! are `_total` series without help text).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use axum::http::HeaderMap;
use axum::http::header::{ACCEPT, CONTENT_TYPE};
use axum::response::IntoResponse;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::registry::Registry;

use wmwatch_proto::RobotKey;

use crate::Shutdown;

/// A registry that components register into at build time and the endpoint encodes on scrape.
pub type SharedRegistry = Arc<Mutex<Registry>>;

/// A fresh shared registry.
pub fn new_registry() -> SharedRegistry {
    Arc::new(Mutex::new(Registry::default()))
}

/// A text format of the metrics endpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TextFormat {
    /// OpenMetrics 1.0 (counter families named without `_total`, a closing `# EOF`).
    OpenMetrics,
    /// The Prometheus text format 0.0.4 (counter families named with `_total`).
    Prometheus,
}

impl TextFormat {
    /// The format a request's `Accept` header asks for: OpenMetrics where it lists
    /// `application/openmetrics-text` (with a non-zero quality), else the Prometheus text format.
    pub fn negotiate(accept: Option<&str>) -> Self {
        let wants_openmetrics = accept.unwrap_or("").split(',').any(|range| {
            let mut parts = range.split(';').map(str::trim);
            parts.next().is_some_and(|media| media.eq_ignore_ascii_case("application/openmetrics-text"))
                && !parts.any(|p| p.strip_prefix("q=").and_then(|q| q.parse::<f64>().ok()).is_some_and(|q| q <= 0.0))
        });
        if wants_openmetrics { Self::OpenMetrics } else { Self::Prometheus }
    }

    /// Its `Content-Type`.
    pub fn content_type(self) -> &'static str {
        match self {
            Self::OpenMetrics => "application/openmetrics-text; version=1.0.0; charset=utf-8",
            Self::Prometheus => prometheus_client::encoding::prometheus_text::CONTENT_TYPE,
        }
    }
}

/// The registry in OpenMetrics text format.
pub fn render(registry: &SharedRegistry) -> String {
    render_as(registry, TextFormat::OpenMetrics)
}

/// The registry in `format`.
pub fn render_as(registry: &SharedRegistry, format: TextFormat) -> String {
    let mut out = String::new();
    let reg = registry.lock().unwrap_or_else(|p| p.into_inner());
    match format {
        TextFormat::OpenMetrics => prometheus_client::encoding::text::encode(&mut out, &reg),
        TextFormat::Prometheus => prometheus_client::encoding::prometheus_text::encode(&mut out, &reg),
    }
    .expect("writing to a String cannot fail");
    out
}

/// Serves `GET /metrics` on `listen` until `shutdown`; returns the bound address (port 0 picks one).
pub async fn serve(listen: SocketAddr, registry: SharedRegistry, shutdown: Shutdown) -> anyhow::Result<SocketAddr> {
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .with_context(|| format!("cannot bind the metrics endpoint on {listen}"))?;
    let bound = listener.local_addr()?;
    let app = axum::Router::new().route(
        "/metrics",
        axum::routing::get(move |headers: HeaderMap| {
            let registry = registry.clone();
            async move {
                let format = TextFormat::negotiate(headers.get(ACCEPT).and_then(|v| v.to_str().ok()));
                ([(CONTENT_TYPE, format.content_type())], render_as(&registry, format)).into_response()
            }
        }),
    );
    tokio::spawn(async move {
        let result = axum::serve(listener, app).with_graceful_shutdown(async move { shutdown.wait().await }).await;
        if let Err(e) = result {
            tracing::warn!(error = %e, "metrics endpoint stopped");
        }
    });
    tracing::info!(%bound, "metrics on http://{bound}/metrics");
    Ok(bound)
}

/// Labels of a metric with a reason and no robot.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReasonLabels {
    /// Why.
    pub reason: String,
}

impl ReasonLabels {
    /// The label set of `reason`.
    pub fn of(reason: &str) -> Self {
        Self { reason: reason.to_string() }
    }
}

/// Labels of per-robot metrics with a reason.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RobotReasonLabels {
    /// Robot (or `unknown` when the header's id is invalid).
    pub robot: String,
    /// Why.
    pub reason: String,
}

/// The robot label of what a service counts without giving it a robot of its own: robots past
/// its `max_robots`, a sample under another robot's key. Not a valid robot id, so never a
/// robot's.
pub const OVERFLOW_ROBOT: &str = "_overflow";

impl RobotReasonLabels {
    /// The [`OVERFLOW_ROBOT`] series of `reason`.
    pub fn overflow(reason: &str) -> Self {
        Self { robot: OVERFLOW_ROBOT.into(), reason: reason.into() }
    }
}

/// Labels with only a robot.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RobotLabels {
    /// Robot.
    pub robot: String,
}

/// A robot's metric label sets, built once when the robot is first seen (not per sample):
/// for the per-robot state of every stage (keyed by [`RobotKey`]).
#[derive(Debug, Clone)]
pub struct RobotMetricLabels {
    robot: RobotLabels,
    /// One per reason seen.
    reasons: Vec<RobotReasonLabels>,
}

impl RobotMetricLabels {
    /// The labels of `robot` (allocates: once per robot).
    pub fn new(robot: RobotKey) -> Self {
        Self { robot: RobotLabels { robot: robot.to_string() }, reasons: Vec::new() }
    }

    /// The robot id, as the labels carry it.
    pub fn name(&self) -> &str {
        &self.robot.robot
    }

    /// The per-robot label set.
    pub fn robot(&self) -> &RobotLabels {
        &self.robot
    }

    /// The per-robot, per-reason label set (built the first time `reason` is asked for).
    pub fn reason(&mut self, reason: &str) -> &RobotReasonLabels {
        let i = match self.reasons.iter().position(|l| l.reason == reason) {
            Some(i) => i,
            None => {
                self.reasons.push(RobotReasonLabels { robot: self.robot.robot.clone(), reason: reason.into() });
                self.reasons.len() - 1
            }
        };
        &self.reasons[i]
    }

    /// Creates this robot's series of `family` for each of `reasons`, at zero. A drop counter
    /// that exists before its first drop lets `rate()` see that drop (a series that appears at
    /// 1 has no earlier sample to rate it against) and lets a dashboard or a rule name it.
    pub fn zero_reasons(&mut self, family: &Family<RobotReasonLabels, Counter>, reasons: &[&str]) {
        for reason in reasons {
            drop(family.get_or_create(self.reason(reason)));
        }
    }
}

/// Value of one sample in a text exposition, e.g. `sample(&text, "x_total{robot=\"a\"}")`:
/// what `wmwatch run`'s summaries and the tests read of what a service exposes.
pub fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(series).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

#[cfg(test)]
mod tests {
    use prometheus_client::metrics::counter::Counter;

    use super::*;

    #[tokio::test]
    async fn serves_registered_metrics_over_http() {
        let registry = new_registry();
        let c: Counter = Counter::default();
        registry.lock().unwrap().register("wmwatch_test_things", "Things seen", c.clone());
        c.inc_by(3);
        let shutdown = Shutdown::new();
        let addr = serve("127.0.0.1:0".parse().unwrap(), registry, shutdown.clone()).await.unwrap();
        let get = |accept: &'static str| {
            tokio::time::timeout(std::time::Duration::from_secs(10), async move {
                let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
                use tokio::io::{AsyncReadExt, AsyncWriteExt};
                let request = format!("GET /metrics HTTP/1.1\r\nHost: x\r\n{accept}Connection: close\r\n\r\n");
                s.write_all(request.as_bytes()).await.unwrap();
                let mut out = String::new();
                s.read_to_string(&mut out).await.unwrap();
                out
            })
        };
        // No Accept header (curl, promtool's input): the Prometheus text format.
        let body = get("").await.unwrap();
        assert!(body.starts_with("HTTP/1.1 200"), "{body}");
        assert!(body.contains("text/plain; version=0.0.4"), "{body}");
        assert!(body.contains("# TYPE wmwatch_test_things_total counter\n"), "{body}");
        assert!(!body.contains("# EOF"), "{body}");
        assert_eq!(sample(&body, "wmwatch_test_things_total"), Some(3.0), "{body}");
        // What Prometheus 2.42 sends: OpenMetrics.
        let body = get(
            "Accept: application/openmetrics-text;version=1.0.0,application/openmetrics-text;version=0.0.1;q=0.75,\
             text/plain;version=0.0.4;q=0.5,*/*;q=0.1\r\n",
        )
        .await
        .unwrap();
        assert!(body.contains("application/openmetrics-text; version=1.0.0"), "{body}");
        assert!(body.contains("# TYPE wmwatch_test_things counter\n"), "{body}");
        assert!(body.ends_with("# EOF\n"), "{body}");
        assert_eq!(sample(&body, "wmwatch_test_things_total"), Some(3.0), "{body}");
        shutdown.trigger();
    }

    #[test]
    fn negotiates_the_text_format_from_accept() {
        assert_eq!(TextFormat::negotiate(None), TextFormat::Prometheus);
        assert_eq!(TextFormat::negotiate(Some("*/*")), TextFormat::Prometheus);
        assert_eq!(TextFormat::negotiate(Some("text/plain;version=0.0.4")), TextFormat::Prometheus);
        assert_eq!(
            TextFormat::negotiate(Some("application/openmetrics-text; version=1.0.0; q=0.9, */*;q=0.1")),
            TextFormat::OpenMetrics
        );
        assert_eq!(TextFormat::negotiate(Some("application/openmetrics-text;q=0, */*")), TextFormat::Prometheus);
    }

    #[test]
    fn zeroed_reasons_are_exposed_before_the_first_drop() {
        let registry = new_registry();
        let dropped: Family<RobotReasonLabels, Counter> = Family::default();
        registry.lock().unwrap().register("wmwatch_test_dropped", "Things dropped", dropped.clone());
        let mut labels = RobotMetricLabels::new(RobotKey::new(&"r1".parse().unwrap()));
        labels.zero_reasons(&dropped, &["late", "full"]);
        dropped.get_or_create(labels.reason("late")).inc();
        let text = render_as(&registry, TextFormat::Prometheus);
        assert_eq!(sample(&text, r#"wmwatch_test_dropped_total{robot="r1",reason="late"}"#), Some(1.0), "{text}");
        assert_eq!(sample(&text, r#"wmwatch_test_dropped_total{robot="r1",reason="full"}"#), Some(0.0), "{text}");
    }
}
