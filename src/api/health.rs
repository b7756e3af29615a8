//! `/healthz` (the process serves), `/readyz` (it can take work), `/metrics` (Prometheus).

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::AppState;
use super::error::ApiError;

/// The probes: public, and outside the concurrency limit so they answer under load.
pub fn probes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(readyz))
}

/// `/metrics`: protected, and outside the concurrency limit.
pub fn metrics_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new().routes(routes!(metrics))
}

/// A probe's answer.
#[derive(Debug, Serialize, ToSchema)]
pub struct Health {
    /// `ok` (alive) or `ready` (accepting work).
    #[schema(example = "ok")]
    pub status: String,
    /// The software version.
    pub version: String,
}

/// Liveness: the process is up and serving HTTP.
#[utoipa::path(
    get,
    path = "/healthz",
    tag = "health",
    security(()),
    responses((status = 200, description = "Alive", body = Health))
)]
pub async fn healthz() -> axum::Json<Health> {
    axum::Json(Health {
        status: "ok".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    })
}

/// Readiness: the store answers, the workers take jobs, the server is not stopping.
#[utoipa::path(
    get,
    path = "/readyz",
    tag = "health",
    security(()),
    responses((status = 200, description = "Ready", body = Health))
)]
pub async fn readyz(State(state): State<AppState>) -> Result<axum::Json<Health>, ApiError> {
    if state.shutdown.is_triggered() || !state.jobs.is_accepting() {
        return Err(ApiError::unavailable(
            "shutting-down",
            "the server is shutting down",
            5,
        ));
    }
    if let Err(e) = state.store.ping().await {
        return Err(ApiError::unavailable(
            "store-unavailable",
            format!("the store does not answer: {e}"),
            5,
        ));
    }
    Ok(axum::Json(Health {
        status: "ready".into(),
        version: env!("CARGO_PKG_VERSION").into(),
    }))
}

/// Metrics in the Prometheus text format: requests, latencies, jobs by state, queue depth,
/// samples processed.
#[utoipa::path(
    get,
    path = "/metrics",
    tag = "health",
    responses((status = 200, description = "Prometheus text format 0.0.4",
               content_type = "text/plain", body = String))
)]
pub async fn metrics(State(state): State<AppState>) -> Result<Response, ApiError> {
    let counts = state.store.job_counts().await?;
    let text = state
        .metrics
        .render(&counts)
        .map_err(|e| ApiError::internal("rendering the metrics", e))?;
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static(super::metrics::CONTENT_TYPE),
        )],
        text,
    )
        .into_response())
}
