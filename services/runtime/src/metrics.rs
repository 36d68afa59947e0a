//! Prometheus metrics: a registry shared between the components that register into it and
//! the HTTP endpoint that serves it.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use axum::http::header::CONTENT_TYPE;
use axum::response::IntoResponse;
use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::registry::Registry;

use wmwatch_proto::RobotKey;

use crate::Shutdown;

/// A registry that components register into at build time and the endpoint encodes on scrape.
pub type SharedRegistry = Arc<Mutex<Registry>>;

/// A fresh shared registry.
pub fn new_registry() -> SharedRegistry {
    Arc::new(Mutex::new(Registry::default()))
}

/// The registry in Prometheus text format.
pub fn render(registry: &SharedRegistry) -> String {
    let mut out = String::new();
    let reg = registry.lock().unwrap_or_else(|p| p.into_inner());
    prometheus_client::encoding::text::encode(&mut out, &reg).expect("writing to a String cannot fail");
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
        axum::routing::get(move || {
            let registry = registry.clone();
            async move {
                ([(CONTENT_TYPE, "application/openmetrics-text; version=1.0.0; charset=utf-8")], render(&registry))
                    .into_response()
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

/// Labels of per-robot metrics with a reason.
#[derive(Debug, Clone, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RobotReasonLabels {
    /// Robot (or `unknown` when the header's id is invalid).
    pub robot: String,
    /// Why.
    pub reason: String,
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
        let body = tokio::time::timeout(std::time::Duration::from_secs(10), async {
            let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").await.unwrap();
            let mut out = String::new();
            s.read_to_string(&mut out).await.unwrap();
            out
        })
        .await
        .unwrap();
        assert!(body.starts_with("HTTP/1.1 200"), "{body}");
        assert_eq!(sample(&body, "wmwatch_test_things_total"), Some(3.0), "{body}");
        shutdown.trigger();
    }
}
