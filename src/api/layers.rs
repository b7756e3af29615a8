//! The tower and tower-http layers around the routes, configured for this service; the router
//! ([`super::router`]) decides which group of routes gets which.
//!
//! - Request id: `x-request-id` (RFC 9562 UUID v7 unless the client sent a short, plain one),
//!   set on the request, echoed on the response, in the request's log span and in every
//!   problem+json (`request_id`).
//! - Request log: tower-http's `TraceLayer`, one span per request (id, method, path) and one
//!   line per response (status, latency).
//! - Compression: gzip (tower-http over a pure-Rust deflate) of JSON responses (the API's
//!   bodies, its problems and the OpenAPI document) of at least [`COMPRESS_MIN_BYTES`], when
//!   the client accepts it. Sample downloads and the dashboard's files are sent as they are.
//! - Load shedding: a global concurrency limit whose excess is refused at once with a 503
//!   problem (tower's `GlobalConcurrencyLimitLayer` under `LoadShedLayer`), never queued.
//!
//! Costs: the request id is a UUID per request; compression is proportional to the body.

use std::sync::Arc;

use axum::body::Body;
use axum::error_handling::HandleErrorLayer;
use axum::extract::Request;
use axum::http::{HeaderValue, header};
use axum::{BoxError, Router};
use tokio::sync::Semaphore;
use tower::ServiceBuilder;
use tower::limit::GlobalConcurrencyLimitLayer;
use tower::load_shed::LoadShedLayer;
use tower_http::compression::predicate::{Predicate, SizeAbove};
use tower_http::request_id::{MakeRequestId, RequestId};
use tracing::Span;

use super::error::ApiError;

/// The request id header.
pub const REQUEST_ID: &str = "x-request-id";

/// Longest client-sent request id kept; a longer or unusual one is replaced.
const MAX_CLIENT_ID: usize = 64;

/// Smallest response body compressed.
pub const COMPRESS_MIN_BYTES: u16 = 256;

/// Makes UUID v7 request ids.
#[derive(Debug, Clone, Copy, Default)]
pub struct MakeUuidV7;

impl MakeRequestId for MakeUuidV7 {
    fn make_request_id<B>(&mut self, _: &axum::http::Request<B>) -> Option<RequestId> {
        let id = uuid::Uuid::now_v7().to_string();
        HeaderValue::from_str(&id).ok().map(RequestId::new)
    }
}

/// Drops a client's `x-request-id` unless it is short and plain (letters, digits, `-`, `_`,
/// `.`), so that what the log and the problems quote stays bounded and printable.
pub fn sanitise_request_id(mut req: Request) -> Request {
    let plain = req.headers().get(REQUEST_ID).is_none_or(|v| {
        let b = v.as_bytes();
        !b.is_empty()
            && b.len() <= MAX_CLIENT_ID
            && b.iter()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, b'-' | b'_' | b'.'))
    });
    if !plain {
        req.headers_mut().remove(REQUEST_ID);
    }
    req
}

/// The log span of a request.
pub fn request_span(req: &axum::http::Request<Body>) -> Span {
    let id = req
        .headers()
        .get(REQUEST_ID)
        .and_then(|v| v.to_str().ok())
        .unwrap_or("-");
    tracing::info_span!(
        "request",
        id = %id,
        method = %req.method(),
        path = %req.uri().path(),
    )
}

/// Compress JSON bodies (problems included) above the size threshold.
#[derive(Debug, Clone, Copy)]
pub struct JsonBodies;

impl Predicate for JsonBodies {
    fn should_compress<B>(&self, response: &axum::http::Response<B>) -> bool
    where
        B: axum::body::HttpBody,
    {
        let json = response
            .headers()
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(is_json);
        json && SizeAbove::new(COMPRESS_MIN_BYTES).should_compress(response)
    }
}

/// `application/json`, `application/problem+json` and other `+json` types.
fn is_json(content_type: &str) -> bool {
    let essence = content_type
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"))
}

/// `router` with load shedding: at most `permits` requests in flight across all the routes
/// given the same permits, the excess answered 503 `too-many-requests` with `Retry-After: 1`
/// (`max` is the number of permits, for the message).
pub fn shed_load<S: Clone + Send + Sync + 'static>(
    router: Router<S>,
    permits: &Arc<Semaphore>,
    max: usize,
) -> Router<S> {
    let refuse = move |_: BoxError| async move {
        ApiError::unavailable(
            "too-many-requests",
            format!(
                "the server is handling its limit of {max} concurrent requests \
                 (--max-concurrent-requests); retry shortly"
            ),
            1,
        )
    };
    router.layer(
        ServiceBuilder::new()
            .layer(HandleErrorLayer::new(refuse))
            .layer(LoadShedLayer::new())
            .layer(GlobalConcurrencyLimitLayer::with_semaphore(permits.clone())),
    )
}
