//! A service's readiness, told the way the rest of the pipeline learns of it: a liveliness
//! token on [`keys::service_liveliness_key`], declared once the service's endpoints are open
//! (its subscriptions, publishers, queryables), so that whoever sees it may send to it and
//! query it. Tests wait for it (`wmwatch_test_support::ready_service`), not for a log line;
//! an operator sees it with `wmwatch probe liveliness 'wmwatch/<fleet>/*/alive/**'`.

use anyhow::Context;
use wmwatch_proto::FleetId;
use wmwatch_proto::keys::{self, ServiceKind};

/// Declares that `service` of `fleet` is ready; the token lasts as long as the value (and the
/// session).
pub async fn declare(
    session: &zenoh::Session,
    fleet: &FleetId,
    service: ServiceKind,
) -> anyhow::Result<zenoh::liveliness::LivelinessToken> {
    let key = keys::service_liveliness_key(fleet, service);
    let token = session
        .liveliness()
        .declare_token(key.clone())
        .await
        .map_err(anyhow::Error::from_boxed)
        .with_context(|| format!("readiness token {key}"))?;
    tracing::info!(key, "{} ready", service.as_str());
    Ok(token)
}
