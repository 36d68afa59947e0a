//! Prometheus metrics: a registry shared between the components that register into it and
//! the HTTP endpoint that serves it.

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use anyhow::Context;
use axum::http::header::CONTENT_TYPE;
use axum::response::IntoResponse;
use prometheus_client::registry::Registry;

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

/// Value of one sample in a text exposition, e.g. `sample(&text, "x_total{robot=\"a\"}")`.
/// For tests and command-line summaries.
pub fn sample(text: &str, series: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(series).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
}

/// Estimates quantile `q` of a histogram in a text exposition, as Prometheus'
/// `histogram_quantile` does (linear within the bucket). `series` is the metric name without
/// `_bucket`, `labels` the other labels in exposition order (e.g. `stage="encode"`), or "".
/// Returns None if the histogram is absent or empty.
pub fn histogram_quantile(text: &str, series: &str, labels: &str, q: f64) -> Option<f64> {
    let prefix = format!("{series}_bucket{{");
    let mut wanted: Vec<&str> = labels.split(',').filter(|l| !l.is_empty()).collect();
    wanted.sort_unstable();
    let mut buckets: Vec<(f64, f64)> = text
        .lines()
        .filter_map(|l| l.strip_prefix(&prefix))
        .filter_map(|rest| {
            let (labels_part, value) = rest.split_once("} ")?;
            // Labels in any order (the encoder puts `le` first): compare the others as sets.
            let mut le = None;
            let mut others: Vec<&str> = vec![];
            for l in labels_part.split(',') {
                match l.strip_prefix("le=") {
                    Some(v) => le = Some(v.trim_matches('"')),
                    None => others.push(l),
                }
            }
            others.sort_unstable();
            if others != wanted {
                return None;
            }
            let le = le?;
            let le = if le == "+Inf" { f64::INFINITY } else { le.parse().ok()? };
            Some((le, value.split_whitespace().next()?.parse().ok()?))
        })
        .collect();
    buckets.sort_by(|a, b| a.0.total_cmp(&b.0));
    let total = buckets.last()?.1;
    if total <= 0.0 {
        return None;
    }
    let rank = q * total;
    let (mut lo, mut below) = (0.0, 0.0);
    for (le, count) in buckets {
        if count >= rank {
            if le.is_infinite() {
                return Some(lo);
            }
            let inside = (count - below).max(1e-12);
            return Some(lo + (le - lo) * ((rank - below) / inside).clamp(0.0, 1.0));
        }
        (lo, below) = (le, count);
    }
    None
}

#[cfg(test)]
mod tests {
    use prometheus_client::metrics::counter::Counter;

    use super::*;

    #[test]
    fn histogram_quantile_by_hand() {
        let text = "x_bucket{le=\"1.0\",stage=\"a\"} 2\nx_bucket{stage=\"a\",le=\"2.0\"} 6\nx_bucket{le=\"+Inf\",stage=\"a\"} 8\nx_bucket{le=\"1.0\",stage=\"b\"} 5\n";
        // 8 observations; the median (rank 4) lies in (1, 2], 2 below and 4 inside: 1 + 0.5.
        assert_eq!(histogram_quantile(text, "x", "stage=\"a\"", 0.5), Some(1.5));
        // Rank 1 of 8 is inside the first bucket (0, 1], 2 in it: 0.5.
        assert_eq!(histogram_quantile(text, "x", "stage=\"a\"", 0.125), Some(0.5));
        assert_eq!(histogram_quantile(text, "x", "stage=\"c\"", 0.5), None);
    }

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
