//! `/healthz` (the process serves), `/readyz` (it can take work), `/metrics` (Prometheus).

use std::fmt::Write as _;
use std::sync::atomic::Ordering;

use axum::extract::State;
use axum::http::{HeaderValue, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use utoipa::ToSchema;
use utoipa_axum::router::OpenApiRouter;
use utoipa_axum::routes;

use super::AppState;
use super::error::ApiError;

/// The routes of this module.
pub fn router() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .routes(routes!(healthz))
        .routes(routes!(readyz))
        .routes(routes!(metrics))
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
    let mut out = String::with_capacity(8192);
    state.metrics.render(&mut out);
    state.streams.render_metrics(&mut out);
    out.push_str("# HELP driftlab_jobs Jobs in the store by state.\n# TYPE driftlab_jobs gauge\n");
    for (status, n) in counts {
        let _ = writeln!(out, "driftlab_jobs{{state=\"{}\"}} {n}", status.as_str());
    }
    let jobs = &state.jobs;
    let stats = &jobs.stats;
    let _ = writeln!(
        out,
        "# HELP driftlab_queue_depth Jobs waiting for a worker.\n\
         # TYPE driftlab_queue_depth gauge\n\
         driftlab_queue_depth {}\n\
         # HELP driftlab_queue_capacity Jobs that may wait at most.\n\
         # TYPE driftlab_queue_capacity gauge\n\
         driftlab_queue_capacity {}\n\
         # HELP driftlab_jobs_running Jobs running now.\n\
         # TYPE driftlab_jobs_running gauge\n\
         driftlab_jobs_running {}\n\
         # HELP driftlab_workers Worker slots.\n\
         # TYPE driftlab_workers gauge\n\
         driftlab_workers {}\n\
         # HELP driftlab_jobs_finished_total Jobs finished since start, by outcome.\n\
         # TYPE driftlab_jobs_finished_total counter\n\
         driftlab_jobs_finished_total{{outcome=\"done\"}} {}\n\
         driftlab_jobs_finished_total{{outcome=\"failed\"}} {}\n\
         driftlab_jobs_finished_total{{outcome=\"cancelled\"}} {}\n\
         # HELP driftlab_samples_processed_total Samples analysed by jobs that finished done.\n\
         # TYPE driftlab_samples_processed_total counter\n\
         driftlab_samples_processed_total {}",
        jobs.queue_depth(),
        jobs.config().queue_capacity,
        jobs.running(),
        jobs.config().workers,
        stats.finished_done.load(Ordering::Relaxed),
        stats.finished_failed.load(Ordering::Relaxed),
        stats.finished_cancelled.load(Ordering::Relaxed),
        stats.samples_processed.load(Ordering::Relaxed),
    );
    Ok((
        [(
            header::CONTENT_TYPE,
            HeaderValue::from_static("text/plain; version=0.0.4; charset=utf-8"),
        )],
        out,
    )
        .into_response())
}
