//! Protection of a token-less server from foreign web pages: a `Host` allow-list against DNS
//! rebinding, and an `Origin` check on requests that change state and on WebSocket upgrades
//! against cross-site requests (the Fetch standard's `Origin` header, RFC 6454; RFC 9110
//! sec. 15.5.20 for 421 Misdirected Request).
//!
//! Contract, when no API token is configured:
//! - on a loopback bind, a request whose `Host` is not a loopback name (`localhost`,
//!   `127.0.0.0/8`, `::1`) or the configured host gets 421 `misdirected-request`;
//! - a request with a method other than GET, HEAD and OPTIONS, or a WebSocket upgrade, that
//!   carries an `Origin` other than the request's own (`Host`) or a configured CORS origin gets
//!   403 `forbidden-origin`. Requests without `Origin` (command-line clients, scripts) pass.
//!
//! With a token, neither check runs: a foreign page cannot present the token.
//!
//! Costs: a few header comparisons per request.

use std::net::IpAddr;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};

use super::error::{ApiError, clip};

/// What the server accepts in `Host` and `Origin`, and which origins CORS allows.
#[derive(Debug, Clone, Default)]
pub struct Access {
    /// Accepted host names besides the loopback ones (lowercase, no port); `None`: any host.
    hosts: Option<Vec<String>>,
    /// Whether the `Origin` check runs.
    check_origin: bool,
    /// Origins allowed by CORS (`*` for any); also accepted by the `Origin` check.
    pub cors_origins: Vec<String>,
}

impl Access {
    /// The checks of a server bound to `host`, with or without an API token.
    pub fn new(host: &str, token: bool, loopback: bool, cors_origins: &[String]) -> Access {
        let host = host.trim().trim_start_matches('[').trim_end_matches(']');
        Access {
            hosts: (!token && loopback).then(|| vec![host.to_ascii_lowercase()]),
            check_origin: !token,
            cors_origins: cors_origins.to_vec(),
        }
    }

    /// No checks (a server behind its own front, or tests of other parts).
    pub fn open(cors_origins: &[String]) -> Access {
        Access {
            hosts: None,
            check_origin: false,
            cors_origins: cors_origins.to_vec(),
        }
    }

    fn host_allowed(&self, host: &str) -> bool {
        let Some(hosts) = &self.hosts else {
            return true;
        };
        let name = host_name(host);
        name == "localhost"
            || name.ends_with(".localhost")
            || name.parse::<IpAddr>().is_ok_and(|ip| ip.is_loopback())
            || hosts.contains(&name)
    }

    fn origin_allowed(&self, origin: &str, host: Option<&str>) -> bool {
        let origin = origin.trim();
        let same = host.is_some_and(|h| {
            origin
                .split_once("://")
                .is_some_and(|(_, authority)| authority.eq_ignore_ascii_case(h.trim()))
        });
        same || self
            .cors_origins
            .iter()
            .any(|o| o == "*" || o.trim().eq_ignore_ascii_case(origin))
    }
}

/// The host name of a `Host` value, lowercase, without port or IPv6 brackets.
fn host_name(host: &str) -> String {
    let host = host.trim();
    let name = if let Some(rest) = host.strip_prefix('[') {
        rest.split(']').next().unwrap_or("")
    } else {
        host.rsplit_once(':').map_or(host, |(name, _)| name)
    };
    name.to_ascii_lowercase()
}

fn is_upgrade(headers: &HeaderMap) -> bool {
    headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
}

/// Layer: the `Host` and `Origin` checks.
pub async fn guard(State(access): State<Arc<Access>>, req: Request, next: Next) -> Response {
    let headers = req.headers();
    let host = headers
        .get(header::HOST)
        .and_then(|v| v.to_str().ok())
        .map(str::to_string)
        .or_else(|| req.uri().authority().map(|a| a.as_str().to_string()));
    if let Some(host) = &host
        && !access.host_allowed(host)
    {
        return ApiError::new(
            StatusCode::MISDIRECTED_REQUEST,
            "misdirected-request",
            format!(
                "this server does not answer for host '{}'; use http://localhost or the \
                 address it was started on",
                clip(&host_name(host), 64)
            ),
        )
        .into_response();
    }
    let changes_state = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if access.check_origin
        && (changes_state || is_upgrade(headers))
        && let Some(origin) = headers.get(header::ORIGIN)
    {
        let origin = origin.to_str().unwrap_or("");
        if !access.origin_allowed(origin, host.as_deref()) {
            return ApiError::new(
                StatusCode::FORBIDDEN,
                "forbidden-origin",
                format!(
                    "requests from the web page at '{}' are not accepted; allow its origin \
                     with --cors-origin",
                    clip(origin, 100)
                ),
            )
            .into_response();
        }
    }
    next.run(req).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn host_names_and_origins() {
        let a = Access::new("127.0.0.1", false, true, &["http://lab:3000".to_string()]);
        assert!(a.host_allowed("127.0.0.1:8080"));
        assert!(a.host_allowed("LOCALHOST:8080"));
        assert!(a.host_allowed("[::1]:8080"));
        assert!(!a.host_allowed("attacker.example"));
        assert!(!a.host_allowed("attacker.example:8080"));
        assert!(a.origin_allowed("http://127.0.0.1:8080", Some("127.0.0.1:8080")));
        assert!(a.origin_allowed("http://lab:3000", Some("127.0.0.1:8080")));
        assert!(!a.origin_allowed("http://evil.example", Some("127.0.0.1:8080")));
        assert!(!a.origin_allowed("null", Some("127.0.0.1:8080")));
        let token = Access::new("127.0.0.1", true, true, &[]);
        assert!(token.host_allowed("attacker.example"));
        assert_eq!(host_name("[::1]:80"), "::1");
        assert_eq!(host_name("Example.org"), "example.org");
    }
}
