//! The browser dashboard: `/` and its assets, compiled into the binary.
//!
//! Lab PCs are often offline, so everything the page loads comes from here: `web/index.html`,
//! the page's ES modules (`web/app.js`, the entry point, and the modules it imports, among them
//! `web/plot.js`, our own SVG plotting), `web/style.css` and a favicon, embedded with
//! `include_str!` (the page) and `include_bytes!` (the assets). Nothing is fetched from
//! anywhere else, and the page's Content-Security-Policy (`default-src 'self'`) makes the
//! browser refuse it if a change ever tried. The page names every module in a `modulepreload` link, so the browser fetches them
//! in parallel instead of discovering them import by import.
//!
//! Caching (RFC 9111 / RFC 9110 sec. 8.8.3): the assets live under `/assets/<version>/`, where
//! `<version>` is the first 16 hex digits of the SHA-256 of all of them, so a new build gets
//! new URLs and the assets can be cached for a year (`immutable`). `/` itself is
//! `no-cache`: the browser revalidates it with its strong `ETag` (the SHA-256 of the page) and
//! gets `304 Not Modified` when nothing changed. An asset asked for under another version
//! (an old page) is still served, but `no-cache`, so it is never pinned.
//!
//! The page is public (it holds no data); when the server has an API token the page asks for
//! it and sends it on every API call (the page's routes are in the public group of
//! [`super::router`]).
//!
//! Costs: the pages are hashed once, at first use (a few hundred KB); each request is a
//! header comparison and a copy of a static slice.

use std::sync::LazyLock;

use axum::Router;
use axum::extract::Path;
use axum::http::{HeaderMap, HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use sha2::{Digest, Sha256};

use super::AppState;
use super::error::ApiError;
use crate::store::files::hex;

/// One embedded file.
struct Asset {
    name: &'static str,
    content_type: &'static str,
    body: &'static [u8],
}

/// The page's assets, served under `/assets/<version>/<name>`; the favicon is the last.
const ASSETS: [Asset; 15] = [
    js("app.js", include_bytes!("../../web/app.js")),
    js("api.js", include_bytes!("../../web/api.js")),
    js("format.js", include_bytes!("../../web/format.js")),
    js("dom.js", include_bytes!("../../web/dom.js")),
    js("cards.js", include_bytes!("../../web/cards.js")),
    js("figures.js", include_bytes!("../../web/figures.js")),
    js("report.js", include_bytes!("../../web/report.js")),
    js("upload.js", include_bytes!("../../web/upload.js")),
    js("results.js", include_bytes!("../../web/results.js")),
    js("calibration.js", include_bytes!("../../web/calibration.js")),
    js("jobs.js", include_bytes!("../../web/jobs.js")),
    js("live.js", include_bytes!("../../web/live.js")),
    js("plot.js", include_bytes!("../../web/plot.js")),
    Asset {
        name: "style.css",
        content_type: "text/css; charset=utf-8",
        body: include_bytes!("../../web/style.css"),
    },
    Asset {
        name: "favicon.svg",
        content_type: "image/svg+xml",
        body: include_bytes!("../../web/favicon.svg"),
    },
];

/// A JavaScript module of the page.
const fn js(name: &'static str, body: &'static [u8]) -> Asset {
    Asset {
        name,
        content_type: "text/javascript; charset=utf-8",
        body,
    }
}

/// The page template; `{{ASSETS}}` becomes `/assets/<version>`.
const INDEX_TEMPLATE: &str = include_str!("../../web/index.html");

/// What the page may load: only this origin (the WebSocket of `/v1/stream` included), plus
/// `data:`/`blob:` images for the PNG export.
const CSP: &str = "default-src 'self'; script-src 'self'; style-src 'self'; \
                   img-src 'self' data: blob:; connect-src 'self'; object-src 'none'; \
                   base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

/// The version, the rendered page and the ETags, computed once.
struct Built {
    version: String,
    index: String,
    index_etag: String,
    asset_etags: Vec<String>,
}

static BUILT: LazyLock<Built> = LazyLock::new(|| {
    let mut all = Sha256::new();
    let mut asset_etags = Vec::with_capacity(ASSETS.len());
    for a in &ASSETS {
        all.update(a.name.as_bytes());
        all.update(a.body);
        asset_etags.push(etag(a.body));
    }
    let version = hex(&all.finalize())[..16].to_string();
    let index = INDEX_TEMPLATE.replace("{{ASSETS}}", &format!("/assets/{version}"));
    let index_etag = etag(index.as_bytes());
    Built {
        version,
        index,
        index_etag,
        asset_etags,
    }
});

/// A strong ETag: the quoted SHA-256 (first 32 hex digits) of the body.
fn etag(body: &[u8]) -> String {
    format!("\"{}\"", &hex(&Sha256::digest(body))[..32])
}

/// The dashboard's routes (not part of the OpenAPI document: they are not API).
pub fn router() -> Router<AppState> {
    Router::new()
        .route("/", get(index))
        .route("/index.html", get(index))
        .route("/favicon.ico", get(favicon))
        .route("/assets/{version}/{name}", get(asset))
}

/// The version segment of the current asset URLs.
pub fn asset_version() -> &'static str {
    &BUILT.version
}

/// Whether `If-None-Match` names `etag` (or `*`), RFC 9110 sec. 13.1.2 (weak comparison).
fn not_modified(headers: &HeaderMap, etag: &str) -> bool {
    let Some(inm) = headers
        .get(header::IF_NONE_MATCH)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    inm.split(',')
        .map(str::trim)
        .any(|tag| tag == "*" || tag.strip_prefix("W/").unwrap_or(tag) == etag)
}

/// A 200 (or 304) with the body, its type, cache policy and ETag.
fn respond(
    headers: &HeaderMap,
    body: &'static [u8],
    content_type: &'static str,
    cache: &'static str,
    etag: &str,
) -> Response {
    let mut out = HeaderMap::new();
    out.insert(header::CACHE_CONTROL, HeaderValue::from_static(cache));
    if let Ok(v) = HeaderValue::from_str(etag) {
        out.insert(header::ETAG, v);
    }
    out.insert(
        header::X_CONTENT_TYPE_OPTIONS,
        HeaderValue::from_static("nosniff"),
    );
    if not_modified(headers, etag) {
        return (StatusCode::NOT_MODIFIED, out).into_response();
    }
    out.insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    (out, body).into_response()
}

/// `GET /`: the dashboard page.
async fn index(headers: HeaderMap) -> Response {
    let built: &'static Built = &BUILT;
    let mut response = respond(
        &headers,
        built.index.as_bytes(),
        "text/html; charset=utf-8",
        "no-cache",
        &built.index_etag,
    );
    let h = response.headers_mut();
    h.insert(
        header::CONTENT_SECURITY_POLICY,
        HeaderValue::from_static(CSP),
    );
    h.insert(
        header::REFERRER_POLICY,
        HeaderValue::from_static("no-referrer"),
    );
    response
}

/// `GET /assets/{version}/{name}`.
async fn asset(
    Path((version, name)): Path<(String, String)>,
    headers: HeaderMap,
) -> Result<Response, ApiError> {
    let built: &'static Built = &BUILT;
    let Some(i) = ASSETS.iter().position(|a| a.name == name) else {
        return Err(ApiError::new(
            StatusCode::NOT_FOUND,
            "not-found",
            format!("no dashboard asset named '{name}'"),
        ));
    };
    let cache = if version == built.version {
        "public, max-age=31536000, immutable"
    } else {
        "no-cache"
    };
    let a = &ASSETS[i];
    Ok(respond(
        &headers,
        a.body,
        a.content_type,
        cache,
        &built.asset_etags[i],
    ))
}

/// `GET /favicon.ico`: browsers ask for it on their own; answer with the SVG icon.
async fn favicon(headers: HeaderMap) -> Response {
    let built: &'static Built = &BUILT;
    let i = ASSETS.len() - 1;
    respond(
        &headers,
        ASSETS[i].body,
        ASSETS[i].content_type,
        "public, max-age=86400",
        &built.asset_etags[i],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn if_none_match_follows_rfc_9110() {
        let mut h = HeaderMap::new();
        assert!(!not_modified(&h, "\"abc\""));
        h.insert(
            header::IF_NONE_MATCH,
            HeaderValue::from_static("\"x\", W/\"abc\""),
        );
        assert!(not_modified(&h, "\"abc\""));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("\"abcd\""));
        assert!(!not_modified(&h, "\"abc\""));
        h.insert(header::IF_NONE_MATCH, HeaderValue::from_static("*"));
        assert!(not_modified(&h, "\"abc\""));
    }

    #[test]
    fn the_page_points_at_the_versioned_assets_only() {
        let page = &BUILT.index;
        assert!(!page.contains("{{ASSETS}}"));
        let base = format!("/assets/{}/", BUILT.version);
        for a in &ASSETS {
            assert!(
                page.contains(&format!("{base}{}", a.name)),
                "{} not linked",
                a.name
            );
        }
        // Every module a module imports is one of the assets.
        for a in ASSETS.iter().filter(|a| a.name.ends_with(".js")) {
            let text = String::from_utf8_lossy(a.body);
            for (i, _) in text.match_indices(" from './") {
                let rest = &text[i + " from './".len()..];
                let name = &rest[..rest.find('\'').expect("closing quote")];
                assert!(
                    ASSETS.iter().any(|b| b.name == name),
                    "{} imports {name}, which is not embedded",
                    a.name
                );
            }
        }
        // No absolute URL to anywhere else in any file the page loads.
        for text in ASSETS
            .iter()
            .map(|a| String::from_utf8_lossy(a.body).into_owned())
            .chain(std::iter::once(page.clone()))
        {
            for scheme in ["http://", "https://", "//cdn", "ws://", "wss://"] {
                let hits: Vec<_> = text
                    .match_indices(scheme)
                    .map(|(i, _)| &text[i..(i + 40).min(text.len())])
                    .filter(|s| !s.starts_with("http://www.w3.org/"))
                    .collect();
                assert!(hits.is_empty(), "external reference {hits:?}");
            }
        }
    }
}
