//! The HTTP API: one module per resource, one error type, one shared state.
//!
//! - [`traces`]: `/v1/traces` upload (every format the trace reader takes, and multipart),
//!   metadata, sample download, delete, list;
//! - [`jobs`]: `/v1/jobs` create, status with stage and fraction, report, compensated trace,
//!   cancel, list;
//! - [`analyze`]: `/v1/analyze`, upload + analyse + wait in one call;
//! - [`health`]: `/healthz`, `/readyz`, `/metrics`;
//! - [`docs`]: `/openapi.json` and the Swagger UI at `/docs`, served from the binary;
//! - [`error`]: RFC 9457 problem+json for every error; [`middleware`]: authentication, the
//!   concurrency limit, the request timeout; [`metrics`]: request metrics and the request log;
//! - [`upload`]: streaming an upload to disk and storing it;
//! - [`stream`]: `/v1/stream`, live compensation over a WebSocket (its own limits, metrics
//!   and shutdown, in [`stream::StreamHub`]);
//! - [`web`]: the browser dashboard at `/`, served from the binary; [`preview`]: min/max-
//!   decimated traces for its plots; [`simulate`]: `/v1/simulate`, a server-side synthetic
//!   trace for its demo and live view; `whole_numbers`: integer fields take `2056.0`, as
//!   JSON Schema's `integer` does.
//!
//! Every route carries a utoipa annotation; [`openapi`] is the spec the code implies and
//! `openapi/openapi.json` its committed copy (a test fails when they differ).

pub mod analyze;
pub mod docs;
pub mod error;
pub mod health;
pub mod jobs;
pub mod metrics;
pub mod middleware;
pub mod preview;
pub mod shutdown;
pub mod simulate;
pub mod stream;
pub mod trace_io;
pub mod traces;
pub mod upload;
pub mod web;
mod whole_numbers;

use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::{HeaderName, HeaderValue, Method, header};
use axum::middleware::{from_fn, from_fn_with_state};
use axum::response::IntoResponse;
use tokio::sync::Semaphore;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;

use crate::jobs::JobManager;
use crate::store::Store;
use crate::store::files::SampleFiles;

pub use error::{ApiError, Problem};
pub use middleware::Auth;
pub use shutdown::Shutdown;

/// Request limits.
#[derive(Debug, Clone)]
pub struct Limits {
    /// Largest accepted request body (uploads included).
    pub max_body_bytes: u64,
    /// Largest accepted trace, in samples.
    pub max_samples: u64,
    /// Handling time of ordinary requests; for uploads, the longest pause between body
    /// chunks.
    pub request_timeout: Duration,
    /// Requests in flight at most (probes excluded).
    pub max_concurrent_requests: usize,
}

/// What every handler can reach. Cheap to clone (all shared).
#[derive(Clone)]
pub struct AppState {
    /// Trace and job metadata.
    pub store: Arc<dyn Store>,
    /// The sample files beside the store.
    pub files: Arc<SampleFiles>,
    /// The queue and the workers.
    pub jobs: Arc<JobManager>,
    /// Request counters for `/metrics`.
    pub metrics: Arc<metrics::Metrics>,
    pub limits: Arc<Limits>,
    /// The bearer token, if one is required.
    pub auth: Arc<Auth>,
    /// Permits for the concurrency limit.
    pub permits: Arc<Semaphore>,
    /// Fired when the server stops; long requests and WebSockets watch it.
    pub shutdown: Shutdown,
    /// The live streams: limits, metrics, their shutdown.
    pub streams: Arc<stream::StreamHub>,
}

#[derive(OpenApi)]
#[openapi(
    info(
        title = "driftlab",
        description = "Drift modelling and Kalman compensation for optical-tweezer traces: \
                       upload traces, run the analysis of Wang et al. (2014) as jobs, fetch \
                       reports and compensated traces. Errors are RFC 9457 \
                       application/problem+json. When the server was started with an API \
                       token, every route except /healthz and /readyz needs \
                       `Authorization: Bearer <token>`.",
        license(name = "MIT OR Apache-2.0")
    ),
    tags(
        (name = "traces", description = "Uploaded traces and their samples"),
        (name = "jobs", description = "Analysis jobs"),
        (name = "analyze", description = "Upload and analyse in one call"),
        (name = "health", description = "Probes and metrics"),
    ),
    components(schemas(Problem))
)]
struct ApiDoc;

fn api_router() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(traces::router())
        .merge(jobs::router())
        .merge(analyze::router())
        .merge(health::router())
        .merge(preview::router())
        .merge(simulate::router())
}

/// The OpenAPI document of the API as the code defines it.
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (_, api) = api_router().split_for_parts();
    docs::finish(api)
}

/// The OpenAPI document as pretty JSON with a final newline (what `openapi/openapi.json`
/// holds).
pub fn openapi_json() -> String {
    let mut s = serde_json::to_string_pretty(&openapi()).unwrap_or_else(|_| "{}".to_string());
    s.push('\n');
    s
}

/// The whole HTTP application: routes, docs, and the guards around them.
pub fn router(state: AppState, cors_origins: &[String]) -> Router {
    let (routes, api) = api_router().split_for_parts();
    let api = docs::finish(api);
    let mut router = routes
        .merge(stream::router(state.streams.clone()))
        .merge(docs::router(api))
        .merge(web::router())
        .fallback(error::not_found)
        .layer(from_fn_with_state(state.clone(), middleware::timeout))
        .layer(from_fn_with_state(
            state.clone(),
            middleware::limit_concurrency,
        ))
        .layer(from_fn_with_state(state.clone(), middleware::authenticate));
    if let Some(cors) = cors_layer(cors_origins) {
        router = router.layer(cors);
    }
    let body_limit = usize::try_from(state.limits.max_body_bytes).unwrap_or(usize::MAX);
    router
        .layer(from_fn_with_state(state.clone(), metrics::track))
        .layer(from_fn(error::problemize))
        .layer(CatchPanicLayer::custom(|_| {
            ApiError::internal("handling the request", "a handler panicked").into_response()
        }))
        .layer(DefaultBodyLimit::max(body_limit))
        .with_state(state)
}

/// CORS for the configured origins (`*` for any); `None` when none is configured.
fn cors_layer(origins: &[String]) -> Option<CorsLayer> {
    if origins.is_empty() {
        return None;
    }
    let allow = if origins.iter().any(|o| o == "*") {
        AllowOrigin::any()
    } else {
        AllowOrigin::list(
            origins
                .iter()
                .filter_map(|o| HeaderValue::from_str(o.trim()).ok()),
        )
    };
    Some(
        CorsLayer::new()
            .allow_origin(allow)
            .allow_methods([Method::GET, Method::POST, Method::DELETE])
            .allow_headers([header::AUTHORIZATION, header::CONTENT_TYPE])
            .expose_headers([
                header::LOCATION,
                header::RETRY_AFTER,
                HeaderName::from_static("x-driftlab-job-id"),
                HeaderName::from_static("x-driftlab-trace-id"),
            ])
            .max_age(Duration::from_secs(600)),
    )
}
