//! The operator's console: one page (`/console`) and its files (`/console/{file}`), all
//! inside the binary, that shows and edits what the API does: the rules on a map of the
//! states, the parameters, the live fleet (from [`super::vehicles::events`]) and the
//! audit log.
//!
//! The page holds no secret and no state of its own: it reads the API without a token
//! (or with the one the operator types, when reads need one), and asks for a token
//! only to write or read the audit log, keeping it in the tab's session storage, which
//! ends with the tab. Every URL in it is relative, so it works behind a proxy that
//! serves the API under a path prefix. The content security policy lets it load only
//! its own files and talk only to this server.

use axum::extract::Path;
use axum::http::{header, HeaderName, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};

use super::error::ApiError;

const INDEX_HTML: &str = include_str!("../../console/index.html");

/// The page's files: name, content type, bytes.
const FILES: [(&str, &str, &str); 3] = [
    (
        "console.js",
        "text/javascript; charset=utf-8",
        include_str!("../../console/console.js"),
    ),
    (
        "console.css",
        "text/css; charset=utf-8",
        include_str!("../../console/console.css"),
    ),
    (
        "us-states.svg",
        "image/svg+xml",
        include_str!("../../console/us-states.svg"),
    ),
];

/// Only this server: the page's own files, and the API for `fetch`. Inline style
/// attributes are allowed for the bars and swatches the script sizes and colours.
const CONTENT_SECURITY_POLICY: &str = "default-src 'none'; script-src 'self'; \
     style-src 'self' 'unsafe-inline'; img-src 'self' data:; connect-src 'self'; \
     base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

fn headers(content_type: &'static str) -> [(HeaderName, HeaderValue); 4] {
    [
        (header::CONTENT_TYPE, HeaderValue::from_static(content_type)),
        // The files change with the binary; a cached copy must be checked first.
        (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
        (
            header::CONTENT_SECURITY_POLICY,
            HeaderValue::from_static(CONTENT_SECURITY_POLICY),
        ),
        (
            header::X_CONTENT_TYPE_OPTIONS,
            HeaderValue::from_static("nosniff"),
        ),
    ]
}

/// The operator's console: rules on a map, parameters, the live fleet, the audit log.
#[utoipa::path(
    get,
    path = "/console",
    operation_id = "console",
    tag = "operations",
    responses((status = 200, description = "HTML", content_type = "text/html", body = String))
)]
pub async fn page() -> Response {
    (headers("text/html; charset=utf-8"), INDEX_HTML).into_response()
}

/// `/console/`: the page's relative URLs would resolve one level too deep here, so send
/// the browser to the page itself, relatively, which keeps any proxy's prefix.
pub async fn page_with_slash() -> Response {
    (
        StatusCode::PERMANENT_REDIRECT,
        [(header::LOCATION, HeaderValue::from_static("../console"))],
    )
        .into_response()
}

/// One of the page's files. Not an operation of the API, so not in its document.
pub async fn file(Path(name): Path<String>) -> Response {
    match FILES.iter().find(|(file, _, _)| *file == name) {
        Some(&(_, content_type, body)) => (headers(content_type), body).into_response(),
        None => ApiError::not_found("not_found", "no such file of the console").into_response(),
    }
}
