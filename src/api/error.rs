//! The one error type of the HTTP API, rendered as RFC 9457 `application/problem+json`.
//!
//! Every 4xx and 5xx the service sends is a problem document: `type` (a stable URI,
//! `urn:driftlab:problem:<slug>`), `title` (the status phrase), `status`, `detail` (what went
//! wrong and, where it helps, what to do), plus extension members such as `limit_bytes`.
//! axum's own rejections (bad JSON, missing field, wrong content type, body too large, bad
//! query) are mapped here by the extractor wrappers [`ApiJson`] and [`ApiQuery`]. The layer
//! [`problems`] finishes every error response: a problem gets the request's id (`request_id`,
//! the `x-request-id` header), and any other error response (the router's 405, the 408 of the
//! request timeout, the 413 of the body limit) is rewritten into a problem. Internal errors are
//! logged with a reference; the client sees the reference, never the internals.
//!
//! Costs: an error body is serialised twice (once by [`ApiError`], once with the id).

use axum::Json;
use axum::body::Body;
use axum::extract::{FromRequest, FromRequestParts, Request, State};
use axum::http::header::{CONTENT_TYPE, HeaderName, HeaderValue};
use axum::http::{StatusCode, request::Parts};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use serde::de::DeserializeOwned;
use serde_json::{Map, Value};
use tower_http::request_id::RequestId;
use utoipa::ToSchema;

use super::{AppState, Limits};

/// The media type of every error body.
pub const PROBLEM_JSON: &str = "application/problem+json";

/// An RFC 9457 problem document (the schema of every error response).
#[derive(Debug, Clone, Serialize, ToSchema)]
pub struct Problem {
    /// A URI naming the problem class; stable, e.g. `urn:driftlab:problem:not-found`.
    #[serde(rename = "type")]
    pub type_: String,
    /// The HTTP status phrase.
    pub title: String,
    /// The HTTP status code.
    pub status: u16,
    /// What went wrong with this request, in words.
    pub detail: String,
    /// The request's id, as in its `x-request-id` response header and the server's log.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub request_id: Option<String>,
    /// Extension members (e.g. `limit_bytes`, `retry_after_s`, `job_id`).
    #[serde(flatten)]
    #[schema(value_type = Object)]
    pub extensions: Map<String, Value>,
}

/// An error on its way to becoming a problem response.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    /// The slug at the end of the `type` URI.
    pub kind: &'static str,
    pub detail: String,
    extensions: Map<String, Value>,
    headers: Vec<(HeaderName, HeaderValue)>,
}

impl ApiError {
    /// An error with a status, a stable slug and a detail.
    pub fn new(status: StatusCode, kind: &'static str, detail: impl Into<String>) -> ApiError {
        ApiError {
            status,
            kind,
            detail: detail.into(),
            extensions: Map::new(),
            headers: Vec::new(),
        }
    }

    /// 400 with a slug.
    pub fn bad_request(kind: &'static str, detail: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, kind, detail)
    }

    /// 422: the request is well-formed but its content cannot be used.
    pub fn unprocessable(kind: &'static str, detail: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, kind, detail)
    }

    /// 404 for an unknown id.
    pub fn not_found(what: &str, id: &str) -> ApiError {
        ApiError::new(
            StatusCode::NOT_FOUND,
            "not-found",
            format!("no {what} with id '{}'", clip(id, QUOTED_ID_CHARS)),
        )
    }

    /// 409 with a slug.
    pub fn conflict(kind: &'static str, detail: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::CONFLICT, kind, detail)
    }

    /// 413 naming the body limit.
    pub fn body_too_large(limit_bytes: u64) -> ApiError {
        ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            "body-too-large",
            format!(
                "the request body exceeds the limit of {limit_bytes} bytes ({}); the server's \
                 operator can raise it with --max-body-bytes (DRIFTLAB_MAX_BODY_BYTES)",
                human_bytes(limit_bytes)
            ),
        )
        .with("limit_bytes", limit_bytes)
    }

    /// 503 with a Retry-After.
    pub fn unavailable(
        kind: &'static str,
        detail: impl Into<String>,
        retry_after_s: u64,
    ) -> ApiError {
        ApiError::new(StatusCode::SERVICE_UNAVAILABLE, kind, detail)
            .with("retry_after_s", retry_after_s)
            .header(
                axum::http::header::RETRY_AFTER,
                HeaderValue::from(retry_after_s),
            )
    }

    /// 500: logs the cause with a reference and shows only the reference.
    pub fn internal(context: &str, cause: impl std::fmt::Display) -> ApiError {
        let reference = uuid::Uuid::now_v7();
        tracing::error!(%reference, context, error = %cause, "internal error");
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "internal",
            format!("{context} failed on the server; the log has the cause under {reference}"),
        )
        .with("reference", reference.to_string())
    }

    /// Adds an extension member (the RFC 9457 members' names are reserved and ignored).
    pub fn with(mut self, key: &str, value: impl Into<Value>) -> ApiError {
        const RESERVED: [&str; 6] = [
            "type",
            "title",
            "status",
            "detail",
            "instance",
            "request_id",
        ];
        debug_assert!(!RESERVED.contains(&key), "reserved problem member {key}");
        if !RESERVED.contains(&key) {
            self.extensions.insert(key.to_string(), value.into());
        }
        self
    }

    /// Adds a response header.
    pub fn header(mut self, name: HeaderName, value: HeaderValue) -> ApiError {
        self.headers.push((name, value));
        self
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}: {}", self.status.as_u16(), self.kind, self.detail)
    }
}

impl From<crate::store::StoreError> for ApiError {
    fn from(e: crate::store::StoreError) -> Self {
        ApiError::internal("the store", e)
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let problem = Problem {
            type_: format!("urn:driftlab:problem:{}", self.kind),
            title: self
                .status
                .canonical_reason()
                .unwrap_or("Error")
                .to_string(),
            status: self.status.as_u16(),
            detail: self.detail,
            request_id: None,
            extensions: self.extensions,
        };
        let mut response = render(self.status, &problem);
        response.extensions_mut().insert(problem);
        let headers = response.headers_mut();
        for (name, value) in self.headers {
            headers.insert(name, value);
        }
        response
    }
}

/// A problem document as a response (status, problem+json body).
fn render(status: StatusCode, problem: &Problem) -> Response {
    let mut response = (status, Json(problem)).into_response();
    response
        .headers_mut()
        .insert(CONTENT_TYPE, HeaderValue::from_static(PROBLEM_JSON));
    response
}

/// `1073741824` -> `1 GiB`, for messages.
pub fn human_bytes(n: u64) -> String {
    const UNITS: [&str; 5] = ["bytes", "KiB", "MiB", "GiB", "TiB"];
    let mut value = n as f64;
    let mut unit = 0;
    while value >= 1024.0 && unit < UNITS.len() - 1 {
        value /= 1024.0;
        unit += 1;
    }
    if unit == 0 {
        format!("{n} bytes")
    } else if value.fract() == 0.0 {
        format!("{value} {}", UNITS[unit])
    } else {
        format!("{value:.1} {}", UNITS[unit])
    }
}

/// Maps one of axum's rejections (status + text) to a problem, keeping axum's detail, which
/// names the field and position (`missing field `trace_id` at line 1 column 2`).
pub(crate) fn rejection(
    status: StatusCode,
    text: String,
    limit_bytes: u64,
    what: &str,
) -> ApiError {
    match status {
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::body_too_large(limit_bytes),
        StatusCode::UNSUPPORTED_MEDIA_TYPE => {
            ApiError::new(status, "unsupported-media-type", text.to_string())
        }
        StatusCode::UNPROCESSABLE_ENTITY => {
            ApiError::unprocessable("invalid-body", format!("{what}: {text}"))
        }
        s if s.is_client_error() => ApiError::new(s, "bad-request", format!("{what}: {text}")),
        _ => ApiError::internal(what, text),
    }
}

/// `axum::Json` whose rejections are problems.
pub struct ApiJson<T>(pub T);

impl<T: DeserializeOwned> FromRequest<AppState> for ApiJson<T> {
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &AppState) -> Result<Self, Self::Rejection> {
        match Json::<T>::from_request(req, state).await {
            Ok(Json(v)) => Ok(ApiJson(v)),
            Err(e) => Err(rejection(
                e.status(),
                e.body_text(),
                state.limits.max_body_bytes,
                "JSON body",
            )),
        }
    }
}

/// `axum::extract::Query` whose rejections are problems.
pub struct ApiQuery<T>(pub T);

impl<T: DeserializeOwned> FromRequestParts<AppState> for ApiQuery<T> {
    type Rejection = ApiError;

    async fn from_request_parts(
        parts: &mut Parts,
        state: &AppState,
    ) -> Result<Self, Self::Rejection> {
        match axum::extract::Query::<T>::from_request_parts(parts, state).await {
            Ok(axum::extract::Query(v)) => Ok(ApiQuery(v)),
            Err(e) => Err(ApiError::bad_request(
                "invalid-query",
                e.body_text()
                    .replace("Failed to deserialize query string", "query string"),
            )),
        }
    }
}

/// Longest id a 404 quotes (a UUID is 36).
const QUOTED_ID_CHARS: usize = 64;

/// Longest request path a problem quotes; longer ones are cut (the log has them whole).
const QUOTED_PATH_CHARS: usize = 200;

/// `text` cut to `max` characters, marked with an ellipsis when cut.
pub fn clip(text: &str, max: usize) -> String {
    match text.char_indices().nth(max) {
        Some((end, _)) => format!("{}...", &text[..end]),
        None => text.to_string(),
    }
}

/// Layer: finishes every error response. A problem (it carries its [`Problem`] as a response
/// extension) is rendered again with the request's id; any other error response is rewritten
/// into a problem, keeping its status and headers.
pub async fn problems(
    State(limits): State<std::sync::Arc<Limits>>,
    req: Request,
    next: Next,
) -> Response {
    let request_id = req
        .extensions()
        .get::<RequestId>()
        .and_then(|id| id.header_value().to_str().ok())
        .map(str::to_string);
    let method = req.method().clone();
    let path = clip(req.uri().path(), QUOTED_PATH_CHARS);
    let mut response = next.run(req).await;
    let status = response.status();
    if !(status.is_client_error() || status.is_server_error()) {
        return response;
    }
    if let Some(problem) = response.extensions_mut().remove::<Problem>() {
        return stamped(response, problem, request_id);
    }
    let (parts, body) = response.into_parts();
    let text = match axum::body::to_bytes(body, 4096).await {
        Ok(b) => String::from_utf8_lossy(&b).trim().to_string(),
        Err(_) => String::new(),
    };
    let error = match status {
        StatusCode::NOT_FOUND => {
            ApiError::new(status, "not-found", format!("no route for {method} {path}"))
        }
        StatusCode::METHOD_NOT_ALLOWED => {
            let allow = parts
                .headers
                .get(axum::http::header::ALLOW)
                .and_then(|v| v.to_str().ok())
                .map(str::trim)
                .filter(|a| !a.is_empty());
            let detail = match allow {
                Some(allow) => format!("{method} is not allowed on {path}; allowed: {allow}"),
                None => format!("{method} is not allowed on {path}"),
            };
            ApiError::new(status, "method-not-allowed", detail)
        }
        StatusCode::REQUEST_TIMEOUT => ApiError::new(
            status,
            "request-timeout",
            format!(
                "the request was not complete within the limit of {} s (--request-timeout-s)",
                limits.request_timeout.as_secs_f64()
            ),
        ),
        StatusCode::PAYLOAD_TOO_LARGE => ApiError::body_too_large(limits.max_body_bytes),
        _ if !text.is_empty() => ApiError::new(status, "error", text),
        s => ApiError::new(s, "error", s.canonical_reason().unwrap_or("error")),
    };
    let mut fresh = error.into_response();
    for (name, value) in parts.headers.iter() {
        if name != CONTENT_TYPE && name != axum::http::header::CONTENT_LENGTH {
            fresh.headers_mut().insert(name.clone(), value.clone());
        }
    }
    match fresh.extensions_mut().remove::<Problem>() {
        Some(problem) => stamped(fresh, problem, request_id),
        None => fresh,
    }
}

/// `response` with its body replaced by `problem` carrying the request id.
fn stamped(response: Response, mut problem: Problem, request_id: Option<String>) -> Response {
    problem.request_id = request_id;
    let (mut parts, _) = response.into_parts();
    let (fresh, body) = render(parts.status, &problem).into_parts();
    parts.headers.remove(axum::http::header::CONTENT_LENGTH);
    parts.headers.extend(fresh.headers);
    Response::from_parts(parts, body)
}

/// The router's fallback: an unknown path is a 404 problem.
pub async fn not_found(req: Request<Body>) -> ApiError {
    ApiError::new(
        StatusCode::NOT_FOUND,
        "not-found",
        format!(
            "no route for {} {}",
            req.method(),
            clip(req.uri().path(), QUOTED_PATH_CHARS)
        ),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn human_bytes_reads_well() {
        assert_eq!(human_bytes(1 << 30), "1 GiB");
        assert_eq!(human_bytes(1536), "1.5 KiB");
        assert_eq!(human_bytes(100), "100 bytes");
    }

    #[test]
    fn clip_cuts_on_characters() {
        assert_eq!(clip("abc", 3), "abc");
        assert_eq!(clip("abcd", 3), "abc...");
        assert_eq!(clip("\u{e9}\u{e9}\u{e9}\u{e9}", 2), "\u{e9}\u{e9}...");
    }
}
