//! Bearer authentication (RFC 6750) of the protected routes, as a tower-http
//! `ValidateRequestHeaderLayer` with a constant-time check.
//!
//! Which routes are protected is decided by the router's structure (see [`super::router`]):
//! the protected routers carry this layer as a route layer, the probes, the docs and the
//! dashboard's static files do not. The configured token is kept as its SHA-256; a presented
//! token is hashed the same way and the digests are compared with `subtle`'s constant-time
//! equality, so neither the content nor the length of the token leaks through timing.
//!
//! Costs: one SHA-256 of the presented header per protected request.

use std::sync::Arc;

use axum::body::Body;
use axum::http::{HeaderValue, Request, Response, StatusCode, header};
use axum::response::IntoResponse;
use sha2::{Digest, Sha256};
use subtle::ConstantTimeEq;
use tower_http::validate_request::{ValidateRequest, ValidateRequestHeaderLayer};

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
                expected.ct_eq(&got).into()
            }
        }
    }

    /// The route layer that guards the protected routes with this token.
    pub fn layer(self: &Arc<Self>) -> ValidateRequestHeaderLayer<Bearer> {
        ValidateRequestHeaderLayer::custom(Bearer(self.clone()))
    }
}

/// The request check of [`Auth::layer`].
#[derive(Debug, Clone)]
pub struct Bearer(Arc<Auth>);

impl<B> ValidateRequest<B> for Bearer {
    type ResponseBody = Body;

    fn validate(&mut self, req: &mut Request<B>) -> Result<(), Response<Body>> {
        if !self.0.enabled() {
            return Ok(());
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
            Some(token) if self.0.accepts(token) => Ok(()),
            Some(_) => Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "invalid-token",
                "the bearer token is not valid for this server",
            )
            .header(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"driftlab\", error=\"invalid_token\""),
            )
            .into_response()),
            None => Err(ApiError::new(
                StatusCode::UNAUTHORIZED,
                "missing-token",
                "this server requires authentication: send 'Authorization: Bearer <token>' \
                 (the token the server was started with, --api-token / DRIFTLAB_API_TOKEN)",
            )
            .header(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static("Bearer realm=\"driftlab\""),
            )
            .into_response()),
        }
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
