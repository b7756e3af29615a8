//! The HTTP API: one module per resource, one error type, one shared state.
//!
//! - [`traces`]: `/v1/traces` upload (every format the trace reader takes, and multipart),
//!   metadata, sample download, delete, list;
//! - [`jobs`]: `/v1/jobs` create, status with stage and fraction, report, compensated trace,
//!   cancel, list;
//! - [`analyze`]: `/v1/analyze`, upload + analyse + wait in one call;
//! - [`health`]: `/healthz`, `/readyz`, `/metrics`;
//! - [`docs`]: `/openapi.json` and the Swagger UI at `/docs`, served from the binary;
//! - [`error`]: RFC 9457 problem+json for every error, each with the request's id;
//!   [`auth`]: the bearer-token layer of the protected routes; [`layers`]: request ids, the
//!   request log, compression, load shedding; [`metrics`]: the Prometheus registry (HTTP,
//!   uploads, jobs, streams);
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
//!
//! [`router`] assembles the routes in groups, and the groups decide the guards (no path
//! lists): the probes are public and outside the concurrency limit; the docs and the dashboard
//! are public; the API is protected (the bearer layer as a route layer); `/metrics` is
//! protected and outside the concurrency limit; the uploads, `/v1/analyze` and the WebSocket
//! are protected and outside the request timeout (an upload's body reads have an idle
//! timeout instead). Around all of them: the request id, the request log, compression, the
//! problem finisher, the request metrics, the panic guard, the `Host`/`Origin` checks of a
//! token-less server ([`origin`]), CORS and the body limit.

pub mod analyze;
pub mod auth;
pub mod docs;
pub mod error;
pub mod health;
pub mod jobs;
pub mod layers;
pub mod metrics;
pub mod origin;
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
use axum::http::{HeaderName, HeaderValue, Method, StatusCode, header};
use axum::middleware::from_fn_with_state;
use axum::response::IntoResponse;
use tower::ServiceBuilder;
use tower_http::LatencyUnit;
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::compression::CompressionLayer;
use tower_http::cors::{AllowOrigin, CorsLayer};
use tower_http::limit::RequestBodyLimitLayer;
use tower_http::request_id::{PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::timeout::TimeoutLayer;
use tower_http::trace::{DefaultOnFailure, DefaultOnResponse, TraceLayer};
use tracing::Level;
use utoipa::OpenApi;
use utoipa_axum::router::OpenApiRouter;

use crate::jobs::JobManager;
use crate::store::Store;
use crate::store::files::SampleFiles;

pub use auth::Auth;
pub use error::{ApiError, Problem};
pub use origin::Access;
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
    /// The metrics registry behind `/metrics`.
    pub metrics: Arc<metrics::Metrics>,
    pub limits: Arc<Limits>,
    /// The bearer token, if one is required.
    pub auth: Arc<Auth>,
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

impl AppState {
    /// The state of a server: `metrics` is built over the job system and the streams.
    pub fn new(
        store: Arc<dyn Store>,
        files: Arc<SampleFiles>,
        jobs: Arc<JobManager>,
        limits: Limits,
        auth: Auth,
        shutdown: Shutdown,
        streams: Arc<stream::StreamHub>,
    ) -> AppState {
        AppState {
            metrics: Arc::new(metrics::Metrics::new(jobs.clone(), &streams)),
            store,
            files,
            jobs,
            limits: Arc::new(limits),
            auth: Arc::new(auth),
            shutdown,
            streams,
        }
    }
}

/// The protected API routes that answer within the request timeout.
fn api_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .merge(traces::router())
        .merge(jobs::router())
        .merge(preview::router())
        .merge(simulate::router())
}

/// The protected routes whose requests may take long: uploads, upload-and-wait.
fn long_routes() -> OpenApiRouter<AppState> {
    OpenApiRouter::new()
        .merge(traces::upload_router())
        .merge(analyze::router())
}

fn documented() -> OpenApiRouter<AppState> {
    OpenApiRouter::with_openapi(ApiDoc::openapi())
        .merge(health::probes())
        .merge(health::metrics_router())
        .merge(api_routes())
        .merge(long_routes())
}

/// The OpenAPI document of the API as the code defines it.
pub fn openapi() -> utoipa::openapi::OpenApi {
    let (_, api) = documented().split_for_parts();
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
pub fn router(state: AppState, access: &Access) -> Router {
    let limits = state.limits.clone();
    let auth = state.auth.layer();
    let max = limits.max_concurrent_requests;
    // One pool of permits for every limited group.
    let permits = Arc::new(tokio::sync::Semaphore::new(max));
    let (probes, _) = health::probes().split_for_parts();
    let (metrics_route, _) = health::metrics_router().split_for_parts();
    let (api, _) = api_routes().split_for_parts();
    let (long, _) = long_routes().split_for_parts();

    let public = Router::new()
        .merge(docs::router(openapi()))
        .merge(web::router());
    let limited = layers::shed_load(public.merge(api.route_layer(auth.clone())), &permits, max);
    let timed = limited
        .merge(probes)
        .merge(metrics_route.route_layer(auth.clone()))
        .layer(TimeoutLayer::with_status_code(
            StatusCode::REQUEST_TIMEOUT,
            limits.request_timeout,
        ));
    let long = long
        .merge(stream::router(state.streams.clone()))
        .route_layer(auth);
    let mut app = timed
        .merge(layers::shed_load(long, &permits, max))
        .fallback(error::not_found);
    if let Some(cors) = cors_layer(&access.cors_origins) {
        app = app.layer(cors);
    }
    let body_limit = usize::try_from(limits.max_body_bytes).unwrap_or(usize::MAX);
    app.layer(RequestBodyLimitLayer::new(body_limit))
        .layer(DefaultBodyLimit::disable())
        .layer(
            ServiceBuilder::new()
                .map_request(layers::sanitise_request_id)
                .layer(SetRequestIdLayer::x_request_id(layers::MakeUuidV7))
                .layer(
                    TraceLayer::new_for_http()
                        .make_span_with(layers::request_span)
                        .on_response(
                            DefaultOnResponse::new()
                                .level(Level::INFO)
                                .latency_unit(LatencyUnit::Millis),
                        )
                        .on_failure(DefaultOnFailure::new().level(Level::WARN)),
                )
                .layer(PropagateRequestIdLayer::x_request_id())
                .layer(CompressionLayer::new().compress_when(layers::JsonBodies))
                .layer(from_fn_with_state(limits, error::problems))
                .layer(from_fn_with_state(state.metrics.clone(), metrics::track))
                .layer(CatchPanicLayer::custom(|_| {
                    ApiError::internal("handling the request", "a handler panicked").into_response()
                }))
                .layer(from_fn_with_state(Arc::new(access.clone()), origin::guard)),
        )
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
