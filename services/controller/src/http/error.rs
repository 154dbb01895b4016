//! The API's one error shape: `{"error": "<code>", "detail": "<sentence>"}`, plus the
//! offending `field` for validation errors and the `current_etag` for a stale `If-Match`.
//!
//! Every failure the API can produce, axum's own rejections included, goes through
//! [`ApiError`], so a client never has to parse plain text.

use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use serde::Serialize;
use utoipa::ToSchema;

use crate::store::StoreError;
use crosswalk_law::rule_table::StateCode;

/// The body of every error response.
#[derive(Debug, Clone, PartialEq, Serialize, ToSchema)]
pub struct ErrorBody {
    /// Short machine-readable code: `malformed_json`, `bad_request`, `bad_if_match`,
    /// `unauthorized`, `forbidden`, `insufficient_scope`, `no_tokens_configured`,
    /// `unknown_state`, `no_override`,
    /// `unknown_vehicle`, `not_found`, `method_not_allowed`, `precondition_failed`,
    /// `request_timeout`, `payload_too_large`, `unsupported_media_type`, `invalid`,
    /// `not_ready`, `too_many_streams`, `internal`.
    pub error: String,
    /// What went wrong, as a sentence for a person.
    pub detail: String,
    /// For `invalid`: the JSON path of the offending field (e.g. `comfort_accel_mps2`,
    /// `zone.extra_margin_m`), when it is known.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// For `precondition_failed`: the resource's current ETag (quoted, as in the `ETag`
    /// header); GET the resource again, or retry with this ETag in `If-Match`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub current_etag: Option<String>,
    /// For `insufficient_scope`: the scope the request needed (`read`, `rules.write`,
    /// `params.write`, `audit.read`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub scope: Option<String>,
}

/// An error response: a status and an [`ErrorBody`].
#[derive(Debug, Clone, PartialEq)]
pub struct ApiError {
    status: StatusCode,
    // Boxed: handlers return `Result<_, ApiError>` on every path, and the body's strings
    // would make each of those results several cache lines wide.
    body: Box<ErrorBody>,
    /// The `WWW-Authenticate` challenge of a 401.
    challenge: Option<&'static str>,
}

/// The challenge of a request without credentials (RFC 6750 section 3).
pub(crate) const BEARER_CHALLENGE: &str = "Bearer realm=\"crosswalk\"";
/// The challenge of a request whose `Authorization` header is not a bearer token.
pub(crate) const BEARER_INVALID_REQUEST: &str =
    "Bearer realm=\"crosswalk\", error=\"invalid_request\"";

impl ApiError {
    pub fn new(status: StatusCode, code: &str, detail: impl Into<String>) -> ApiError {
        ApiError {
            status,
            body: Box::new(ErrorBody {
                error: code.to_owned(),
                detail: detail.into(),
                field: None,
                current_etag: None,
                scope: None,
            }),
            challenge: None,
        }
    }

    pub fn status(&self) -> StatusCode {
        self.status
    }

    pub fn body(&self) -> &ErrorBody {
        &self.body
    }

    pub(crate) fn with_field(mut self, field: impl Into<String>) -> ApiError {
        self.body.field = Some(field.into());
        self
    }

    pub(crate) fn with_scope(mut self, scope: &str) -> ApiError {
        self.body.scope = Some(scope.to_owned());
        self
    }

    pub(crate) fn with_challenge(mut self, challenge: &'static str) -> ApiError {
        self.challenge = Some(challenge);
        self
    }

    pub(crate) fn bad_request(code: &str, detail: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::BAD_REQUEST, code, detail)
    }

    pub(crate) fn not_found(code: &str, detail: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::NOT_FOUND, code, detail)
    }

    /// 422: the body parsed but a value is refused; `field` names it when known.
    pub(crate) fn invalid(detail: impl Into<String>, field: Option<&str>) -> ApiError {
        let error = ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, "invalid", detail);
        match field {
            Some(field) if !field.is_empty() => error.with_field(field),
            _ => error,
        }
    }

    /// 412: the client's `If-Match` does not name the current revision.
    pub(crate) fn precondition_failed(current: u64) -> ApiError {
        let mut error = ApiError::new(
            StatusCode::PRECONDITION_FAILED,
            "precondition_failed",
            format!(
                "If-Match does not match the current revision \"{current}\": someone changed \
                 the resource since you read it; GET it again and retry"
            ),
        );
        error.body.current_etag = Some(etag(current));
        error
    }

    pub(crate) fn internal(detail: impl Into<String>) -> ApiError {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, "internal", detail)
    }
}

/// A revision as an ETag: the decimal number in double quotes (a strong validator).
pub fn etag(revision: u64) -> String {
    format!("\"{revision}\"")
}

/// The `ETag` header value of a revision.
pub(crate) fn etag_value(revision: u64) -> HeaderValue {
    match HeaderValue::from_str(&etag(revision)) {
        Ok(value) => value,
        // Unreachable: digits between quotes are always a valid header value.
        Err(_) => HeaderValue::from_static("\"0\""),
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let etag = self
            .body
            .current_etag
            .as_deref()
            .and_then(|tag| HeaderValue::from_str(tag).ok());
        let mut response = (self.status, Json(*self.body)).into_response();
        if let Some(challenge) = self.challenge {
            response.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                HeaderValue::from_static(challenge),
            );
        }
        if let Some(etag) = etag {
            response.headers_mut().insert(header::ETAG, etag);
        }
        response
    }
}

impl From<StoreError> for ApiError {
    fn from(err: StoreError) -> ApiError {
        match err {
            StoreError::Conflict { current } => ApiError::precondition_failed(current),
            StoreError::UnknownState(code) => unknown_state(code.as_str()),
            StoreError::Invalid(message) => ApiError::invalid(message, None),
            other => {
                // The store failed (disk, lock, corruption): the operator needs the
                // message, and the log keeps it with the time.
                tracing::error!(error = %other, "configuration store failed");
                ApiError::internal(format!(
                    "the configuration store failed, nothing was changed: {other}"
                ))
            }
        }
    }
}

/// 404 for a state code the rule table does not have.
pub(crate) fn unknown_state(text: &str) -> ApiError {
    // Echo at most a few characters: the path is the client's, and may be long.
    let shown: String = text.chars().take(16).collect();
    ApiError::not_found(
        "unknown_state",
        format!(
            "{shown:?} is not a state of the rule table (two-letter USPS codes of the 50 \
             states and DC)"
        ),
    )
}

/// A state code the table has, written in another case than its own.
pub(crate) fn not_upper_case(text: &str, code: StateCode) -> ApiError {
    ApiError::not_found(
        "unknown_state",
        format!("{text:?} is not a state code: codes are upper case, as in {code}"),
    )
}
