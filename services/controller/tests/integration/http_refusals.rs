//! What the operator API's document promises that schemathesis does not provoke: the
//! refusals that take a change of the service's environment, or bytes and timings a
//! fuzzer does not send. For every operation that documents one of them:
//!
//! - 400 for a path or query value that does not decode to UTF-8 text, or a body
//!   that is not JSON;
//! - 401 without a token and 403 with a wrong one, with the documented error body and
//!   a `Bearer` challenge; with `--api-reads-need-token`, on the reads that may need one
//!   too;
//! - 408 for a body that stops arriving, 413 for one over the limit;
//! - 412 for an `If-Match` that names no current revision;
//! - 503 while the service is not ready;
//!
//! and none of those refusals changes what the reads return.
//!
//! schemathesis (`tests/tests/suite/api_conformance.rs`) runs everything else against a
//! real controller: every operation with good and broken requests, the documented
//! statuses, bodies, headers and methods, the links, and, in its checks in
//! `tests/python/schemathesis_hooks.py`, that only acknowledged writes change the reads,
//! each in the audit log, and that every other documented status is answered.

use std::collections::BTreeSet;
use std::convert::Infallible;
use std::sync::atomic::Ordering;
use std::time::Duration;

use axum::body::{Body, Bytes};
use axum::http::{header, Method, Request};
use axum::Router;
use http_body_util::BodyExt;
use serde_json::Value;
use tower::ServiceExt;

use crate::support::{Fixture, TOKEN, WRONG_TOKEN};
use crosswalk_controller::http::{openapi, router, BodyReadTimeout, MAX_BODY_BYTES};

/// The statuses this file provokes. schemathesis's check of documented statuses
/// exempts exactly these (`ENVIRONMENT_STATUSES` in `tests/python/schemathesis_hooks.py`).
const ENVIRONMENT_STATUSES: [u16; 7] = [400, 401, 403, 408, 412, 413, 503];

/// How long the router waits for a body here: short, since the slow body never comes.
const BODY_READ_TIMEOUT: Duration = Duration::from_millis(100);

/// A value of each path parameter that names something that exists.
fn path_value(name: &str) -> &'static str {
    match name {
        "state" => "CA",
        "id" => "car-1",
        other => panic!("no value for the path parameter {{{other}}}: add one here"),
    }
}

/// A body each write takes, for the refusals that come after the body is validated.
fn valid_body(template: &str) -> Body {
    let body = match template {
        "/v1/params" => serde_json::to_string(&crosswalk_law::ControllerParams::SIMULATION),
        "/v1/rules/{state}" => Ok(r#"{"obligation":"stop","zone":{"kind":"full_roadway"}}"#.into()),
        other => panic!("no valid body for {other}: add one here"),
    };
    Body::from(body.expect("a body"))
}

/// The reads whose answers are the service's state (what a write may change).
const STATE_READS: [&str; 3] = ["/v1/rules", "/v1/params", "/v1/audit?limit=5"];

struct Operation {
    method: Method,
    /// The path template, as the document names it.
    template: String,
    statuses: BTreeSet<u16>,
    /// Needs a token whatever the service's configuration.
    secured: bool,
    /// Needs one behind `--api-reads-need-token`.
    token_optional: bool,
    takes_body: bool,
    takes_if_match: bool,
    query: Vec<String>,
}

impl Operation {
    fn name(&self) -> String {
        format!("{} {}", self.method, self.template)
    }

    /// The path with every parameter a valid value, or `bad` in place of the first.
    fn uri(&self, bad: Option<&str>) -> String {
        let mut bad = bad;
        self.template
            .split('/')
            .map(
                |part| match part.strip_prefix('{').and_then(|p| p.strip_suffix('}')) {
                    Some(name) => bad.take().unwrap_or(path_value(name)).to_owned(),
                    None => part.to_owned(),
                },
            )
            .collect::<Vec<_>>()
            .join("/")
    }
}

/// Every operation in the document.
fn operations(doc: &Value) -> Vec<Operation> {
    let mut ops = Vec::new();
    for (path, item) in doc["paths"].as_object().expect("the document has paths") {
        for (method, op) in item.as_object().expect("a path item is an object") {
            let security = op["security"].as_array().cloned().unwrap_or_default();
            let named = |r: &Value| r.as_object().is_some_and(|o| !o.is_empty());
            let secured = !security.is_empty() && security.iter().all(named);
            let params = op["parameters"].as_array().cloned().unwrap_or_default();
            let names_in = |location: &str| -> Vec<String> {
                params
                    .iter()
                    .filter(|p| p["in"] == location)
                    .filter_map(|p| p["name"].as_str().map(str::to_owned))
                    .collect()
            };
            ops.push(Operation {
                method: Method::from_bytes(method.to_ascii_uppercase().as_bytes())
                    .unwrap_or_else(|_| panic!("{method} {path}: not a method")),
                template: path.clone(),
                statuses: op["responses"]
                    .as_object()
                    .expect("responses")
                    .keys()
                    .map(|s| s.parse().unwrap_or_else(|_| panic!("{path}: status {s}")))
                    .collect(),
                secured,
                token_optional: !secured && security.iter().any(named),
                takes_body: op.get("requestBody").is_some(),
                takes_if_match: names_in("header")
                    .iter()
                    .any(|n| n.eq_ignore_ascii_case("if-match")),
                query: names_in("query"),
            });
        }
    }
    ops
}

struct Reply {
    status: u16,
    www_authenticate: Option<String>,
    content_type: Option<String>,
    body: Value,
}

/// A body that sends its first bytes and then nothing more.
fn stalled_body() -> Body {
    let first = futures_util::stream::once(async { Ok::<_, Infallible>(Bytes::from_static(b"{")) });
    Body::from_stream(futures_util::StreamExt::chain(
        first,
        futures_util::stream::pending(),
    ))
}

async fn send(app: &Router, request: Request<Body>) -> Reply {
    let response = app
        .clone()
        .layer(axum::Extension(BodyReadTimeout(BODY_READ_TIMEOUT)))
        .oneshot(request)
        .await
        .expect("the router answers");
    let status = response.status().as_u16();
    let text = |name| {
        response
            .headers()
            .get(name)
            .and_then(|v| v.to_str().ok())
            .map(str::to_owned)
    };
    let www_authenticate = text(header::WWW_AUTHENTICATE);
    let content_type = text(header::CONTENT_TYPE);
    let bytes = response
        .into_body()
        .collect()
        .await
        .expect("a body")
        .to_bytes();
    Reply {
        status,
        www_authenticate,
        content_type,
        body: serde_json::from_slice(&bytes).unwrap_or(Value::Null),
    }
}

/// `op`'s request with a valid path, the given token and body.
fn request(op: &Operation, uri: &str, token: Option<&str>, body: Option<Body>) -> Request<Body> {
    let mut request = Request::builder().method(op.method.clone()).uri(uri);
    if let Some(token) = token {
        request = request.header(header::AUTHORIZATION, format!("Bearer {token}"));
    }
    let body = match body {
        Some(body) => {
            request = request.header(header::CONTENT_TYPE, "application/json");
            body
        }
        // The refusals here come before a body is read; `{}` stands for any.
        None if op.takes_body => {
            request = request.header(header::CONTENT_TYPE, "application/json");
            Body::from("{}")
        }
        None => Body::empty(),
    };
    request.body(body).expect("a request")
}

/// The request that provokes `status` from `op`, where this file knows one.
fn provoking(op: &Operation, status: u16) -> Option<Request<Body>> {
    let token = Some(TOKEN);
    match status {
        400 if op.template.contains('{') => Some(request(op, &op.uri(Some("%FF%FE")), token, None)),
        400 if !op.query.is_empty() => {
            let uri = format!("{}?{}=%FF%FE", op.uri(None), op.query[0]);
            Some(request(op, &uri, token, None))
        }
        400 if op.takes_body => Some(request(op, &op.uri(None), token, Some(Body::from("{")))),
        401 => Some(request(op, &op.uri(None), None, None)),
        403 => Some(request(op, &op.uri(None), Some(WRONG_TOKEN), None)),
        408 if op.takes_body => Some(request(op, &op.uri(None), token, Some(stalled_body()))),
        412 if op.takes_if_match => {
            let body = op.takes_body.then(|| valid_body(&op.template));
            let mut request = request(op, &op.uri(None), token, body);
            request.headers_mut().insert(
                header::IF_MATCH,
                header::HeaderValue::from_static("\"no-such-revision\""),
            );
            Some(request)
        }
        413 if op.takes_body => {
            let body = format!("{{}}{}", " ".repeat(MAX_BODY_BYTES));
            Some(request(op, &op.uri(None), token, Some(Body::from(body))))
        }
        503 => Some(request(op, &op.uri(None), token, None)),
        _ => None,
    }
}

async fn state_of(app: &Router) -> Vec<Value> {
    let mut views = Vec::new();
    for uri in STATE_READS {
        let request = Request::get(uri)
            .header(header::AUTHORIZATION, format!("Bearer {TOKEN}"))
            .body(Body::empty())
            .expect("a request");
        views.push(send(app, request).await.body);
    }
    views
}

fn fixture() -> (Fixture, Vec<Operation>) {
    let fixture = Fixture::new("http-refusals");
    fixture.add_vehicle(path_value("id"));
    (fixture, operations(&openapi()))
}

/// The refusal `reply` is the documented `status` with an error body.
fn check_refusal(
    failures: &mut Vec<String>,
    what: &str,
    op: &Operation,
    reply: &Reply,
    status: u16,
) {
    if reply.status != status {
        let mut body = reply.body.to_string();
        body.truncate(300);
        failures.push(format!(
            "{what}: answered {}, not {status}: {body}",
            reply.status
        ));
        return;
    }
    if !op.statuses.contains(&status) {
        failures.push(format!(
            "{what}: answered {status}, which the document does not list"
        ));
    }
    if reply.content_type.as_deref() != Some("application/json") {
        failures.push(format!("{what}: content type {:?}", reply.content_type));
    }
    if !reply.body["error"].is_string() || !reply.body["detail"].is_string() {
        failures.push(format!("{what}: the body {} is not an error", reply.body));
    }
}

#[tokio::test]
async fn every_status_a_fuzzer_does_not_provoke_is_answered_where_documented() {
    let (fixture, ops) = fixture();
    let app = router(fixture.state.clone());
    let before = state_of(&app).await;
    let mut failures = Vec::new();
    let mut provoked = 0;
    for op in &ops {
        // 401 and 403 depend on the configuration: the next test.
        let statuses = op
            .statuses
            .iter()
            .filter(|s| ENVIRONMENT_STATUSES.contains(s) && !matches!(s, 401 | 403));
        for &status in statuses {
            let what = format!("{} ({status})", op.name());
            let Some(request) = provoking(op, status) else {
                failures.push(format!(
                    "{what}: documented, and this file knows no request that provokes it"
                ));
                continue;
            };
            fixture.state.ready.store(status != 503, Ordering::Release);
            let reply = send(&app, request).await;
            fixture.state.ready.store(true, Ordering::Release);
            check_refusal(&mut failures, &what, op, &reply, status);
            provoked += 1;
        }
    }
    // 15 as the document stands: fewer means statuses left the document or this file.
    assert!(provoked >= 15, "only {provoked} refusals provoked");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    assert_eq!(
        state_of(&app).await,
        before,
        "a refusal changed what the reads return"
    );
}

#[tokio::test]
async fn the_token_is_enforced_on_every_operation_that_needs_one() {
    let (mut fixture, ops) = fixture();
    let mut failures = Vec::new();
    let mut checked = 0;
    for reads_need_token in [false, true] {
        fixture.state.reads_need_token = reads_need_token;
        let app = router(fixture.state.clone());
        let before = state_of(&app).await;
        for op in &ops {
            if !(op.secured || (reads_need_token && op.token_optional)) {
                continue;
            }
            checked += 1;
            let without = send(&app, provoking(op, 401).expect("a 401 request")).await;
            check_refusal(
                &mut failures,
                &format!("{} without a token", op.name()),
                op,
                &without,
                401,
            );
            if without.body["error"] != "unauthorized"
                || without
                    .www_authenticate
                    .as_deref()
                    .is_none_or(|v| !v.starts_with("Bearer"))
            {
                failures.push(format!(
                    "{}: 401 without `unauthorized` and a Bearer challenge",
                    op.name()
                ));
            }
            let wrong = send(&app, provoking(op, 403).expect("a 403 request")).await;
            check_refusal(
                &mut failures,
                &format!("{} with a wrong token", op.name()),
                op,
                &wrong,
                403,
            );
            if wrong.body["error"] != "forbidden" {
                failures.push(format!(
                    "{}: 403 for a wrong token is {}",
                    op.name(),
                    wrong.body
                ));
            }
        }
        if state_of(&app).await != before {
            failures.push("a request without a valid token changed what the reads return".into());
        }
    }
    assert!(checked >= 8, "only {checked} operations need a token");
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

#[test]
fn the_statuses_left_to_this_file_are_the_ones_schemathesis_is_told_of() {
    let hooks = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../tests/python/schemathesis_hooks.py"),
    )
    .expect("the schemathesis hooks");
    let line = hooks
        .lines()
        .find(|l| l.starts_with("ENVIRONMENT_STATUSES"))
        .expect("ENVIRONMENT_STATUSES in the hooks");
    let listed: BTreeSet<u16> = line
        .split(|c: char| !c.is_ascii_digit())
        .filter_map(|n| n.parse().ok())
        .collect();
    assert_eq!(listed, BTreeSet::from(ENVIRONMENT_STATUSES), "{line}");
}
