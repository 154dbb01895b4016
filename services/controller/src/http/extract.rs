//! Request extractors whose failures are [`ApiError`]s: the JSON body, `If-Match`, and
//! the mapping of axum's own path and query rejections.

use std::time::Duration;

use axum::body::Bytes;
use axum::extract::rejection::{PathRejection, QueryRejection};
use axum::extract::{FromRequest, FromRequestParts, Request};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use serde::de::DeserializeOwned;

use super::error::ApiError;

/// How long a client may take to send a JSON request body, counted from when the
/// handler starts reading it; then the request is refused with 408 and the connection
/// closed. The header read timeout does not cover the body: without this, a client that
/// declares a body and sends it a byte at a time (or never) holds a connection slot for
/// as long as it likes. A body is at most [`MAX_BODY_BYTES`]: 10 s is generous.
pub const BODY_READ_TIMEOUT: Duration = Duration::from_secs(10);

/// The body read timeout of the requests it is attached to (as a request extension);
/// without it [`BODY_READ_TIMEOUT`] applies. `serve_with` attaches its limit's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BodyReadTimeout(pub Duration);

/// Largest request body accepted, bytes. A whole parameter set is under 1 KiB; the
/// limit only keeps one request from holding much memory.
pub const MAX_BODY_BYTES: usize = 64 * 1024;

/// A JSON request body. Unlike `axum::Json`, every failure is an [`ApiError`]:
/// 415 without a JSON content type, 413 over [`MAX_BODY_BYTES`], 400 for text that is
/// not JSON, 422 naming the field for JSON of the wrong shape.
#[derive(Debug)]
pub struct JsonBody<T>(pub T);

impl<T, S> FromRequest<S> for JsonBody<T>
where
    T: DeserializeOwned,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request(req: Request, state: &S) -> Result<Self, ApiError> {
        if !is_json(req.headers()) {
            return Err(ApiError::new(
                StatusCode::UNSUPPORTED_MEDIA_TYPE,
                "unsupported_media_type",
                "the body must be JSON: send it with Content-Type: application/json",
            ));
        }
        // A body declared larger than the limit is refused from its header: `Bytes`
        // counts the bytes as they come, so it would wait for a body that may never be
        // sent (or for the limit's worth of it) before refusing.
        if declared_length(req.headers()).is_some_and(|length| length > MAX_BODY_BYTES as u64) {
            return Err(payload_too_large());
        }
        let timeout = req
            .extensions()
            .get::<BodyReadTimeout>()
            .map_or(BODY_READ_TIMEOUT, |limit| limit.0);
        // `Bytes` honours the router's `DefaultBodyLimit`.
        let read = tokio::time::timeout(timeout, Bytes::from_request(req, state)).await;
        let bytes = read
            .map_err(|_elapsed| {
                ApiError::new(
                    StatusCode::REQUEST_TIMEOUT,
                    "request_timeout",
                    format!("the body did not arrive within {} ms", timeout.as_millis()),
                )
            })?
            .map_err(|rejection| {
                if rejection.status() == StatusCode::PAYLOAD_TOO_LARGE {
                    payload_too_large()
                } else {
                    ApiError::bad_request(
                        "bad_request",
                        format!("the body could not be read: {rejection}"),
                    )
                }
            })?;
        parse_json(&bytes).map(JsonBody)
    }
}

fn payload_too_large() -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        "payload_too_large",
        format!("the body is larger than {MAX_BODY_BYTES} bytes"),
    )
}

/// The request's `Content-Length`, if it has one that parses (hyper has already refused
/// a malformed one).
fn declared_length(headers: &HeaderMap) -> Option<u64> {
    headers
        .get(header::CONTENT_LENGTH)?
        .to_str()
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// `application/json` or any `application/*+json`, parameters (charset) allowed.
fn is_json(headers: &HeaderMap) -> bool {
    let Some(value) = headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
    else {
        return false;
    };
    let essence = value
        .split(';')
        .next()
        .unwrap_or("")
        .trim()
        .to_ascii_lowercase();
    essence == "application/json"
        || (essence.starts_with("application/") && essence.ends_with("+json"))
}

/// Parses a whole JSON document into `T`, classifying the failure: text that is not
/// JSON is 400 `malformed_json`; JSON of the wrong shape (a wrong type, an unknown or
/// missing field, an unknown variant, a number too large for an f64) is 422 `invalid`
/// with the field's JSON path.
///
/// Two stages, because serde_json reports some shape errors (a number where an enum's
/// name belongs) as syntax errors when it parses straight into `T`: first the text into
/// a JSON value (only real syntax errors fail here), then the value into `T`.
pub fn parse_json<T: DeserializeOwned>(bytes: &[u8]) -> Result<T, ApiError> {
    let value: serde_json::Value = match serde_json::from_slice(bytes) {
        Ok(value) => value,
        // 1e999 is well-formed JSON with a value out of range, which serde_json reports
        // as a syntax error: a validation error of its field, which parsing the text
        // straight into `T` locates.
        Err(err) if err.to_string().starts_with("number out of range") => {
            let mut de = serde_json::Deserializer::from_slice(bytes);
            let path = match serde_path_to_error::deserialize::<_, T>(&mut de) {
                Err(located) => located.path().to_string(),
                Ok(_) => String::new(),
            };
            return Err(ApiError::invalid(
                err.to_string(),
                field_of(&path, "").as_deref(),
            ));
        }
        Err(err) => {
            return Err(ApiError::bad_request(
                "malformed_json",
                format!("the body is not valid JSON: {err}"),
            ))
        }
    };
    serde_path_to_error::deserialize::<_, T>(value).map_err(|err| {
        let path = err.path().to_string();
        let message = err.into_inner().to_string();
        let field = field_of(&path, &message);
        ApiError::invalid(message, field.as_deref())
    })
}

/// The field a data error is about: the path where it happened, plus the name serde
/// quotes for a missing field (reported at the enclosing object) or an unknown one.
fn field_of(path: &str, message: &str) -> Option<String> {
    let base = if path == "." { "" } else { path };
    let named = ["unknown field `", "missing field `"]
        .iter()
        .find_map(|prefix| message.strip_prefix(prefix))
        .and_then(|rest| rest.split('`').next());
    match (base, named) {
        ("", None) => None,
        ("", Some(name)) => Some(name.to_owned()),
        (base, None) => Some(base.to_owned()),
        // Some deserializers already put the unknown key on the path.
        (base, Some(name)) if base == name || base.ends_with(&format!(".{name}")) => {
            Some(base.to_owned())
        }
        (base, Some(name)) => Some(format!("{base}.{name}")),
    }
}

/// A request's `If-Match` precondition (RFC 9110 section 13.1.1).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IfMatch {
    /// No header: the write is unconditional.
    Absent,
    /// `*`: every rule and the params always have a current representation (the shipped
    /// row, the defaults), so this never fails.
    Any,
    /// The revisions named by strong ETags. Weak and non-numeric ETags can never match
    /// (If-Match uses strong comparison, and ours are numbers), so they are left out; a
    /// list left empty therefore always fails.
    Revisions(Vec<u64>),
}

/// The `If-Match` grammar the API accepts, as the OpenAPI document states it: `*` alone,
/// or a list of entity tags, strong (`"3"`) or weak (`W/"3"`), separated by commas and
/// optional spaces or tabs, with empty list elements ignored (RFC 9110 sections 5.6.1,
/// 8.8.3 and 13.1.1). An empty list is a precondition nothing matches.
/// [`IfMatch::from_headers`] accepts exactly the values this matches.
pub const IF_MATCH_PATTERN: &str =
    r#"^[ \t]*(\*|[ \t,]*((W/)?"[!#-~]*"([ \t]*,[ \t,]*(W/)?"[!#-~]*")*)?[ \t,]*)[ \t]*$"#;

impl IfMatch {
    pub fn from_headers(headers: &HeaderMap) -> Result<IfMatch, ApiError> {
        // Several `If-Match` lines are one list (RFC 9110 section 5.3).
        let mut lines = Vec::new();
        for value in headers.get_all(header::IF_MATCH) {
            lines.push(value.to_str().map_err(|_| bad_if_match())?);
        }
        if lines.is_empty() {
            return Ok(IfMatch::Absent);
        }
        let text = lines.join(",");
        let ows: &[char] = &[' ', '\t'];
        if text.trim_matches(ows) == "*" {
            return Ok(IfMatch::Any);
        }
        let mut revisions = Vec::new();
        for item in text.split(',').map(|item| item.trim_matches(ows)) {
            if item.is_empty() {
                continue;
            }
            let (weak, tag) = match item.strip_prefix("W/") {
                Some(tag) => (true, tag),
                None => (false, item),
            };
            let opaque = opaque_tag(tag).ok_or_else(bad_if_match)?;
            // Weak tags never match strongly, and ours are numbers: either kind of
            // mismatch leaves the list without that revision.
            if !weak {
                if let Ok(revision) = opaque.parse::<u64>() {
                    revisions.push(revision);
                }
            }
        }
        Ok(IfMatch::Revisions(revisions))
    }

    /// The revision to hand the store as its expected revision. `current` reads the
    /// resource's current revision; it is called only for a list of several ETags,
    /// where the store's single expected revision has to be the one that matches (the
    /// store still checks it atomically with the write).
    pub fn expected(
        &self,
        current: impl FnOnce() -> Result<u64, ApiError>,
    ) -> Result<Option<u64>, ApiError> {
        match self {
            IfMatch::Absent | IfMatch::Any => Ok(None),
            IfMatch::Revisions(revisions) => match revisions.as_slice() {
                [only] => Ok(Some(*only)),
                many => {
                    let current = current()?;
                    if many.contains(&current) {
                        Ok(Some(current))
                    } else {
                        Err(ApiError::precondition_failed(current))
                    }
                }
            },
        }
    }
}

impl<S: Send + Sync> FromRequestParts<S> for IfMatch {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, _state: &S) -> Result<Self, ApiError> {
        IfMatch::from_headers(&parts.headers)
    }
}

/// The text between the double quotes of an entity tag, if it is one: `etagc` is `!`
/// or `#` to `~` (obs-text never gets here: such a header value is not text).
fn opaque_tag(tag: &str) -> Option<&str> {
    let inner = tag.strip_prefix('"')?.strip_suffix('"')?;
    inner
        .bytes()
        .all(|b| b == b'!' || (b'#'..=b'~').contains(&b))
        .then_some(inner)
}

fn bad_if_match() -> ApiError {
    ApiError::bad_request(
        "bad_if_match",
        "If-Match must be * alone or a list of quoted ETags, e.g. If-Match: \"3\"",
    )
}

impl From<PathRejection> for ApiError {
    fn from(rejection: PathRejection) -> ApiError {
        ApiError::bad_request(
            "bad_request",
            format!("bad path parameter: {}", rejection.body_text()),
        )
    }
}

impl From<QueryRejection> for ApiError {
    fn from(rejection: QueryRejection) -> ApiError {
        ApiError::bad_request(
            "bad_request",
            format!("bad query string: {}", rejection.body_text()),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use axum::http::HeaderValue;

    fn if_match(values: &[&str]) -> Result<IfMatch, ApiError> {
        let mut headers = HeaderMap::new();
        for value in values {
            headers.append(header::IF_MATCH, HeaderValue::from_str(value).unwrap());
        }
        IfMatch::from_headers(&headers)
    }

    #[test]
    fn if_match_forms() {
        assert_eq!(if_match(&[]).unwrap(), IfMatch::Absent);
        assert_eq!(if_match(&["*"]).unwrap(), IfMatch::Any);
        assert_eq!(if_match(&["\"3\""]).unwrap(), IfMatch::Revisions(vec![3]));
        assert_eq!(
            if_match(&["\"3\", W/\"4\"", "\"x\", \"5\""]).unwrap(),
            IfMatch::Revisions(vec![3, 5])
        );
        assert_eq!(if_match(&["W/\"3\""]).unwrap(), IfMatch::Revisions(vec![]));
        assert!(if_match(&["3"]).is_err());
        assert!(if_match(&["*, \"3\""]).is_err());
        assert!(if_match(&["*, *"]).is_err());
        assert_eq!(if_match(&[", ,"]).unwrap(), IfMatch::Revisions(vec![]));
        assert_eq!(if_match(&[""]).unwrap(), IfMatch::Revisions(vec![]));
        assert!(if_match(&["\"a b\""]).is_err());
        assert_eq!(
            if_match(&[" , \"3\" ,,\t"]).unwrap(),
            IfMatch::Revisions(vec![3])
        );
    }

    proptest::proptest! {
        /// The document's pattern and the parser agree on every value: a client that
        /// sends what the pattern allows never gets `bad_if_match`, and one that sends
        /// anything else always does.
        #[test]
        fn the_documented_pattern_is_what_the_parser_accepts(
            text in r#"[ \t,*W/"!#a0~-]{0,12}"#
        ) {
            let pattern = regex::Regex::new(IF_MATCH_PATTERN).unwrap();
            proptest::prop_assert_eq!(
                pattern.is_match(&text),
                if_match(&[&text]).is_ok(),
                "{:?}", text
            );
        }
    }

    #[test]
    fn expected_revision_of_a_list_is_the_matching_one() {
        let list = IfMatch::Revisions(vec![2, 7]);
        assert_eq!(list.expected(|| Ok(7)).unwrap(), Some(7));
        let stale = list.expected(|| Ok(9)).unwrap_err();
        assert_eq!(stale.status(), StatusCode::PRECONDITION_FAILED);
        let none = IfMatch::Revisions(vec![]);
        assert!(none.expected(|| Ok(0)).is_err());
    }

    #[test]
    fn data_errors_name_the_field() {
        #[derive(Debug, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Inner {
            b: u8,
        }
        #[derive(Debug, serde::Deserialize)]
        #[serde(deny_unknown_fields)]
        #[allow(dead_code)]
        struct Outer {
            a: f64,
            inner: Inner,
        }
        let field = |text: &str| parse_json::<Outer>(text.as_bytes()).unwrap_err();
        assert_eq!(
            field(r#"{"a":"x","inner":{"b":1}}"#)
                .body()
                .field
                .as_deref(),
            Some("a")
        );
        assert_eq!(
            field(r#"{"a":1,"inner":{"b":1,"c":2}}"#)
                .body()
                .field
                .as_deref(),
            Some("inner.c")
        );
        assert_eq!(field(r#"{"a":1}"#).body().field.as_deref(), Some("inner"));
        assert_eq!(
            field(r#"{"a":1e999,"inner":{"b":1}}"#).status(),
            StatusCode::UNPROCESSABLE_ENTITY
        );
        assert_eq!(field(r#"{"a":1,"#).status(), StatusCode::BAD_REQUEST);
        assert_eq!(
            field(r#"{"a":1,"inner":{"b":1}} x"#).status(),
            StatusCode::BAD_REQUEST
        );
    }
}
