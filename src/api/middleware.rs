//! Cross-cutting request guards: bearer authentication, the concurrency limit, the request
//! timeout.
//!
//! - Authentication: when a token is configured, every route except the probes and the docs
//!   needs `Authorization: Bearer <token>`. The comparison hashes both sides with SHA-256 and
//!   compares the digests with a constant-time fold, so neither the content nor the length of
//!   the token leaks through timing.
//! - Concurrency: a semaphore bounds requests in flight; past it, 503 at once (no queueing in
//!   front of the server). The probes are exempt so that health checks keep working.
//! - Timeout: bounds the handling time of ordinary requests. Uploads are exempt here (a large
//!   upload on a slow link must not be cut); their body reads have an idle timeout instead.

use axum::extract::{Request, State};
use axum::http::{HeaderValue, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use sha2::{Digest, Sha256};

use super::AppState;
use super::error::ApiError;

/// The configured API token, kept as its SHA-256.
#[derive(Debug, Clone)]
pub struct Auth {
    digest: Option<[u8; 32]>,
}

impl Auth {
    /// No authentication.
    pub fn none() -> Auth {
        Auth { digest: None }
    }

    /// Requires this bearer token.
    pub fn token(token: &str) -> Auth {
        Auth {
            digest: Some(Sha256::digest(token.as_bytes()).into()),
        }
    }

    /// Whether a token is required.
    pub fn enabled(&self) -> bool {
        self.digest.is_some()
    }

    /// Checks a presented token in constant time.
    pub fn accepts(&self, presented: &str) -> bool {
        match &self.digest {
            None => true,
            Some(expected) => {
                let got: [u8; 32] = Sha256::digest(presented.as_bytes()).into();
                expected
                    .iter()
                    .zip(got.iter())
                    .fold(0u8, |acc, (a, b)| acc | (a ^ b))
                    == 0
            }
        }
    }
}

/// Routes that answer without a token: liveness/readiness probes, the API docs and the
/// dashboard's page and assets (static; the page asks for the token itself).
fn is_public(path: &str) -> bool {
    matches!(
        path,
        "/healthz" | "/readyz" | "/openapi.json" | "/" | "/index.html" | "/favicon.ico"
    ) || path.starts_with("/docs")
        || path.starts_with("/assets/")
}

/// Routes exempt from the concurrency limit (probes and metrics must answer under load).
fn is_probe(path: &str) -> bool {
    matches!(path, "/healthz" | "/readyz" | "/metrics")
}

/// Routes exempt from the handling timeout: uploads (their body has an idle timeout) and
/// long-lived connections.
fn is_long(method: &Method, path: &str) -> bool {
    (method == Method::POST && matches!(path, "/v1/traces" | "/v1/analyze")) || path == "/v1/stream"
}

/// Middleware: bearer authentication.
pub async fn authenticate(State(state): State<AppState>, req: Request, next: Next) -> Response {
    if !state.auth.enabled() || req.method() == Method::OPTIONS || is_public(req.uri().path()) {
        return next.run(req).await;
    }
    let presented = req
        .headers()
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| {
            let (scheme, token) = v.split_once(' ')?;
            scheme.eq_ignore_ascii_case("bearer").then(|| token.trim())
        });
    match presented {
        Some(token) if state.auth.accepts(token) => next.run(req).await,
        Some(_) => ApiError::new(
            StatusCode::UNAUTHORIZED,
            "invalid-token",
            "the bearer token is not valid for this server",
        )
        .header(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Bearer realm=\"driftlab\", error=\"invalid_token\""),
        )
        .into_response(),
        None => ApiError::new(
            StatusCode::UNAUTHORIZED,
            "missing-token",
            "this server requires authentication: send 'Authorization: Bearer <token>' \
             (the token the server was started with, --api-token / DRIFTLAB_API_TOKEN)",
        )
        .header(
            header::WWW_AUTHENTICATE,
            HeaderValue::from_static("Bearer realm=\"driftlab\""),
        )
        .into_response(),
    }
}

/// Middleware: bounds requests in flight.
pub async fn limit_concurrency(
    State(state): State<AppState>,
    req: Request,
    next: Next,
) -> Response {
    if is_probe(req.uri().path()) {
        return next.run(req).await;
    }
    match state.permits.clone().try_acquire_owned() {
        Ok(_permit) => next.run(req).await,
        Err(_) => ApiError::unavailable(
            "too-many-requests",
            format!(
                "the server is handling its limit of {} concurrent requests \
                 (--max-concurrent-requests); retry shortly",
                state.limits.max_concurrent_requests
            ),
            1,
        )
        .into_response(),
    }
}

/// Middleware: bounds the handling time of ordinary requests.
pub async fn timeout(State(state): State<AppState>, req: Request, next: Next) -> Response {
    if is_long(req.method(), req.uri().path()) {
        return next.run(req).await;
    }
    let limit = state.limits.request_timeout;
    match tokio::time::timeout(limit, next.run(req)).await {
        Ok(response) => response,
        Err(_) => ApiError::unavailable(
            "request-timeout",
            format!(
                "the request took longer than the limit of {} s (--request-timeout-s)",
                limit.as_secs_f64()
            ),
            1,
        )
        .into_response(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_check_accepts_only_the_token() {
        let auth = Auth::token("s3cret-token");
        assert!(auth.accepts("s3cret-token"));
        assert!(!auth.accepts("s3cret-tokeN"));
        assert!(!auth.accepts("s3cret"));
        assert!(!auth.accepts(""));
        assert!(Auth::none().accepts("anything"));
    }
}
