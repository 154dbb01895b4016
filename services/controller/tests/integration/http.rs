//! The operator HTTP API, in process (`tower::ServiceExt::oneshot` on the router) and
//! once over a real socket, each test on a fresh SQLite store in its own temp directory.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::body::Body;
use axum::http::{header, HeaderMap, Method, Request, StatusCode};
use axum::Router;
use http_body_util::BodyExt;
use serde_json::{json, Value};
use tower::ServiceExt;

use crosswalk_controller::fleet::{Fleet, FleetLimits, Now, PerceptionOutcome};
use crosswalk_controller::http::{
    router, serve, settings_from_store, ApiState, ConfigChange, TokenSource, Tokens, MAX_BODY_BYTES,
};
use crosswalk_controller::metrics::Metrics;
use crosswalk_controller::pomdp_tables::PomdpTables;
use crosswalk_controller::settings::LiveSettings;
use crosswalk_controller::store::Store;
use crosswalk_law::policy::pomdp::PedestrianRates;
use crosswalk_law::policy::PolicyKind;
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, Obligation, RightOfWayRule, Zone};
use crosswalk_proto::{self as wire, Message};

const TOKEN: &str = "alice-0123456789abcdef";
const OTHER_TOKEN: &str = "bob-fedcba9876543210";
const WALL_NS: u64 = 1_800_000_000_000_000_000;

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> TempDir {
        static COUNTER: AtomicU32 = AtomicU32::new(0);
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |elapsed| elapsed.as_nanos());
        TempDir(std::env::temp_dir().join(format!(
            "crosswalk-http-{name}-{}-{}-{nanos}",
            std::process::id(),
            COUNTER.fetch_add(1, Ordering::Relaxed)
        )))
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// An API on its own store, with the changes it published.
struct Api {
    state: ApiState,
    changes: Arc<Mutex<Vec<ConfigChange>>>,
    // Last, so the store closes before the directory goes. `None` when the test keeps
    // the directory itself (to reopen it).
    _dir: Option<TempDir>,
}

fn tokens() -> Tokens {
    Tokens::parse(&format!("# test operators\nalice:{TOKEN}\n{OTHER_TOKEN}\n")).unwrap()
}

/// An ApiState whose settings are loaded from the store in `dir`, as the service does.
fn state_in(dir: &Path, tokens: Tokens) -> (ApiState, Arc<Mutex<Vec<ConfigChange>>>) {
    let store = Store::open(dir).unwrap();
    let stored = store.load().unwrap();
    let settings = settings_from_store(
        Arc::new(RuleTable::shipped()),
        &stored,
        ControllerParams::SIMULATION,
    )
    .unwrap()
    .with_pomdp_tables(Arc::new(PomdpTables::new(
        Some(dir.join("pomdp")),
        PedestrianRates::shipped().unwrap(),
    )));
    let changes = Arc::new(Mutex::new(Vec::new()));
    let sink = Arc::clone(&changes);
    let state = ApiState {
        settings: Arc::new(LiveSettings::new(settings)),
        store: Arc::new(Mutex::new(store)),
        fleet: Arc::new(Fleet::new(FleetLimits::default())),
        metrics: Arc::new(Metrics::default()),
        tokens: Arc::new(TokenSource::new(tokens)),
        now: Arc::new(|| Now {
            mono_ns: 10_000_000_000,
            wall_ns: WALL_NS,
        }),
        on_change: Arc::new(move |change| sink.lock().unwrap().push(change)),
        ready: Arc::new(AtomicBool::new(true)),
        reads_need_token: false,
    };
    (state, changes)
}

impl Api {
    fn new(name: &str) -> Api {
        Api::with_tokens(name, tokens())
    }

    fn with_tokens(name: &str, tokens: Tokens) -> Api {
        let dir = TempDir::new(name);
        let (state, changes) = state_in(dir.path(), tokens);
        Api {
            state,
            changes,
            _dir: Some(dir),
        }
    }

    fn app(&self) -> Router {
        router(self.state.clone())
    }

    fn changes(&self) -> Vec<ConfigChange> {
        self.changes.lock().unwrap().clone()
    }

    async fn send(&self, request: Request<Body>) -> Reply {
        let response = self.app().oneshot(request).await.unwrap();
        let status = response.status();
        let headers = response.headers().clone();
        let body = response.into_body().collect().await.unwrap().to_bytes();
        Reply {
            status,
            headers,
            body: body.to_vec(),
        }
    }

    async fn get(&self, uri: &str) -> Reply {
        self.send(request(Method::GET, uri).body(Body::empty()).unwrap())
            .await
    }

    /// A GET with `token` as its bearer token.
    async fn get_with_token(&self, uri: &str, token: &str) -> Reply {
        self.send(
            request(Method::GET, uri)
                .header("authorization", bearer(token))
                .body(Body::empty())
                .unwrap(),
        )
        .await
    }

    /// A JSON write with the test token.
    async fn write(&self, method: Method, uri: &str, body: &Value) -> Reply {
        self.send(json_request(
            method,
            uri,
            body,
            &[("authorization", &bearer(TOKEN))],
        ))
        .await
    }
}

struct Reply {
    status: StatusCode,
    headers: HeaderMap,
    body: Vec<u8>,
}

impl Reply {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body).unwrap_or_else(|err| {
            panic!(
                "not JSON ({err}): {:?}",
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    fn header(&self, name: &str) -> Option<&str> {
        self.headers.get(name).and_then(|v| v.to_str().ok())
    }

    fn etag(&self) -> Option<&str> {
        self.header("etag")
    }

    /// Asserts an error response: its status, JSON shape and code.
    fn assert_error(&self, status: StatusCode, code: &str) -> Value {
        let body = self.json();
        assert_eq!(self.status, status, "{body}");
        assert_eq!(body["error"], code, "{body}");
        assert!(
            body["detail"].as_str().is_some_and(|d| !d.is_empty()),
            "{body}"
        );
        assert!(
            self.header("content-type")
                .is_some_and(|t| t.starts_with("application/json")),
            "{:?}",
            self.headers
        );
        body
    }
}

fn request(method: Method, uri: &str) -> axum::http::request::Builder {
    Request::builder().method(method).uri(uri)
}

fn bearer(token: &str) -> String {
    format!("Bearer {token}")
}

fn json_request(
    method: Method,
    uri: &str,
    body: &Value,
    headers: &[(&str, &str)],
) -> Request<Body> {
    raw_request(method, uri, "application/json", body.to_string(), headers)
}

fn raw_request(
    method: Method,
    uri: &str,
    content_type: &str,
    body: impl Into<Body>,
    headers: &[(&str, &str)],
) -> Request<Body> {
    let mut builder = request(method, uri);
    if !content_type.is_empty() {
        builder = builder.header(header::CONTENT_TYPE, content_type);
    }
    for (name, value) in headers {
        builder = builder.header(*name, *value);
    }
    builder.body(body.into()).unwrap()
}

fn code(text: &str) -> StateCode {
    StateCode::parse(text).unwrap()
}

fn stop_half_lane() -> (Value, RightOfWayRule) {
    (
        json!({"obligation": "stop", "zone": {"kind": "half_roadway", "extra_lane": true, "extra_margin_m": 0.0}}),
        RightOfWayRule {
            obligation: Obligation::Stop,
            zone: Zone::HalfRoadway {
                extra_lane: true,
                extra_margin_m: 0.0,
            },
        },
    )
}

fn params_json(params: &ControllerParams) -> Value {
    serde_json::to_value(params).unwrap()
}

#[tokio::test]
async fn rules_list_every_state_and_get_one_in_either_case() {
    let api = Api::new("rules-list");
    let reply = api.get("/v1/rules").await;
    assert_eq!(reply.status, StatusCode::OK);
    let rules = reply.json()["rules"].as_array().unwrap().clone();
    assert_eq!(rules.len(), 51);
    for rule in &rules {
        assert_eq!(rule["overridden"], false, "{rule}");
        assert_eq!(rule["revision"], 0, "{rule}");
        assert!(rule["verified"].is_boolean(), "{rule}");
        assert!(rule["rule"]["zone"]["kind"].is_string(), "{rule}");
    }
    let nd = rules.iter().find(|r| r["state_code"] == "ND").unwrap();
    assert_eq!(nd["verified"], false);

    let reply = api.get("/v1/rules/CA").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.etag(), Some("\"0\""));
    let body = reply.json();
    assert_eq!(body["state_code"], "CA");
    assert_eq!(body["state_name"], "California");
    assert_eq!(body["rule"]["obligation"], "yield");
    assert_eq!(body["rule"]["zone"]["kind"], "full_roadway");

    api.get("/v1/rules/ZZ")
        .await
        .assert_error(StatusCode::NOT_FOUND, "unknown_state");
    api.get("/v1/rules/CAL")
        .await
        .assert_error(StatusCode::NOT_FOUND, "unknown_state");
    // One URL a state: the document's enum is upper case, and the refusal says so.
    let lower = api.get("/v1/rules/ca").await;
    lower.assert_error(StatusCode::NOT_FOUND, "unknown_state");
    assert!(
        lower.json()["detail"]
            .as_str()
            .unwrap_or("")
            .contains("upper case, as in CA"),
        "{}",
        lower.json()
    );
}

#[tokio::test]
async fn put_rule_changes_the_settings_the_loop_reads_and_publishes_once() {
    let api = Api::new("put-rule");
    let (body, rule) = stop_half_lane();
    let reply = api.write(Method::PUT, "/v1/rules/CA", &body).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.json());
    assert_eq!(reply.etag(), Some("\"1\""));
    let effective = reply.json();
    assert_eq!(effective["state_code"], "CA");
    assert_eq!(effective["overridden"], true);
    assert_eq!(effective["verified"], true);
    assert_eq!(effective["revision"], 1);
    assert_eq!(effective["rule"], body);

    // What the control loop reads at its next tick.
    let snapshot = api.state.settings.snapshot();
    assert_eq!(snapshot.rule_only(code("CA")), Some(rule));
    assert_eq!(snapshot.rule(code("CA")).unwrap().revision, 1);
    assert_eq!(
        api.changes(),
        [ConfigChange::RuleSet {
            state_code: code("CA"),
            rule,
            revision: 1
        }]
    );

    let reply = api.get("/v1/rules/CA").await;
    assert_eq!(reply.etag(), Some("\"1\""));
    assert_eq!(reply.json(), effective);
    // The store has it too, with the token's name as the actor.
    let audit = api.state.store.lock().unwrap().audit(10, None).unwrap();
    assert_eq!(audit.len(), 1);
    assert_eq!(audit[0].actor, "alice");
    assert_eq!(audit[0].target, "rules/CA");
    assert_eq!(audit[0].at_ns, WALL_NS);
}

fn perception(sequence: u64) -> Vec<u8> {
    // A pedestrian in the far lane walking toward the ego's lane: under a yield rule its
    // time advantage (it reaches the ego lane about 10 s after the car, over
    // tau_max = 4 s) lets the car pass; under a stop rule the car must stop for it.
    wire::Perception {
        vehicle_id: "car-1".into(),
        sequence,
        stamp_ns: WALL_NS + sequence * 20_000_000,
        distance_to_stop_m: 25.0,
        speed_mps: 4.5,
        lane: 0,
        road: Some(wire::RoadGeometry {
            lanes: 4,
            lane_width_m: 3.5,
            crosswalk_width_m: 3.0,
        }),
        state_code: "CA".into(),
        pedestrians: vec![wire::PedestrianTrack {
            id: 9,
            lateral_position_m: 13.0,
            lateral_velocity_mps: -0.6,
        }],
    }
    .encode_to_vec()
}

fn mode_after_perception(api: &Api, sequence: u64) -> wire::Mode {
    let now = Now {
        mono_ns: sequence * 20_000_000,
        wall_ns: WALL_NS,
    };
    let settings = api.state.settings.snapshot();
    match api
        .state
        .fleet
        .on_perception("car-1", &perception(sequence), &settings, now)
    {
        PerceptionOutcome::Applied(decision) => decision.command.mode(),
        other => panic!("expected Applied, got {other:?}"),
    }
}

#[tokio::test]
async fn a_rule_change_changes_the_next_command() {
    let api = Api::new("next-command");
    assert_eq!(mode_after_perception(&api, 1), wire::Mode::Driving);
    let reply = api
        .write(
            Method::PUT,
            "/v1/rules/CA",
            &json!({"obligation": "stop", "zone": {"kind": "full_roadway"}}),
        )
        .await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(mode_after_perception(&api, 2), wire::Mode::Yielding);
}

#[tokio::test]
async fn deleting_the_override_restores_the_shipped_row() {
    let api = Api::new("delete");
    let shipped = api.get("/v1/rules/MD").await.json();
    api.get("/v1/rules/MD/override")
        .await
        .assert_error(StatusCode::NOT_FOUND, "no_override");
    let (body, _) = stop_half_lane();
    let body = json!({"obligation": "yield", "zone": body["zone"]});
    assert_eq!(
        api.write(Method::PUT, "/v1/rules/MD", &body).await.status,
        StatusCode::OK
    );
    let written = api.get("/v1/rules/MD/override").await;
    assert_eq!(written.status, StatusCode::OK);
    assert_eq!(written.etag(), Some("\"1\""));
    assert_eq!(written.json()["rule"], body);
    assert_eq!(written.json(), api.get("/v1/rules/MD").await.json());
    let reply = api
        .send(
            request(Method::DELETE, "/v1/rules/MD/override")
                .header("authorization", bearer(TOKEN))
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.json());
    assert_eq!(reply.etag(), Some("\"0\""));
    assert_eq!(reply.json(), shipped);
    assert_eq!(api.get("/v1/rules/MD").await.json(), shipped);
    api.get("/v1/rules/MD/override")
        .await
        .assert_error(StatusCode::NOT_FOUND, "no_override");
    let snapshot = api.state.settings.snapshot();
    let md = snapshot.rule(code("MD")).unwrap();
    assert!(!md.overridden);
    assert_eq!(
        Some(md.rule),
        RuleTable::shipped().get(code("MD")).map(|r| r.rule)
    );
    assert_eq!(
        api.changes().last(),
        Some(&ConfigChange::RuleDeleted {
            state_code: code("MD"),
            revision: 2
        })
    );

    // Deleting again changes nothing and publishes nothing.
    let reply = api
        .send(
            request(Method::DELETE, "/v1/rules/MD/override")
                .header("authorization", bearer(TOKEN))
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.json(), shipped);
    assert_eq!(api.changes().len(), 2);
}

#[tokio::test]
async fn params_are_read_and_replaced_as_a_whole() {
    let api = Api::new("params");
    let reply = api.get("/v1/params").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.etag(), Some("\"0\""));
    assert_eq!(reply.json(), params_json(&ControllerParams::SIMULATION));

    let new = ControllerParams {
        speed_limit_mps: 6.0,
        brake_delay_s: 0.25,
        ..ControllerParams::SIMULATION
    };
    let reply = api
        .write(Method::PUT, "/v1/params", &params_json(&new))
        .await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.json());
    assert_eq!(reply.etag(), Some("\"1\""));
    assert_eq!(reply.json(), params_json(&new));
    let snapshot = api.state.settings.snapshot();
    assert_eq!(*snapshot.params().get(), new);
    assert_eq!(snapshot.params_revision(), 1);
    assert_eq!(
        api.changes(),
        [ConfigChange::ParamsSet {
            params: new,
            revision: 1
        }]
    );
    let reply = api.get("/v1/params").await;
    assert_eq!(reply.etag(), Some("\"1\""));
    assert_eq!(reply.json(), params_json(&new));
}

#[tokio::test]
async fn the_policy_is_a_parameter_and_pomdp_round_trips() {
    let api = Api::new("policy");
    assert_eq!(api.get("/v1/params").await.json()["policy"], "hybrid");
    let pomdp = ControllerParams {
        policy: PolicyKind::Pomdp,
        ..ControllerParams::SIMULATION
    };
    let reply = api
        .write(Method::PUT, "/v1/params", &params_json(&pomdp))
        .await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.json());
    assert_eq!(reply.json()["policy"], "pomdp");
    let snapshot = api.state.settings.snapshot();
    assert_eq!(snapshot.policy().kind(), PolicyKind::Pomdp);
    let reply = api.get("/v1/params").await;
    assert_eq!(reply.json(), params_json(&pomdp));
    // The table was cached beside the store.
    let cache = api
        .state
        .settings
        .snapshot()
        .pomdp_tables()
        .unwrap()
        .cache_path(snapshot.params())
        .unwrap()
        .unwrap();
    assert!(cache.is_file(), "{}", cache.display());
    // The POMDP answers perceptions, with its own cause.
    assert_ne!(mode_after_perception(&api, 1), wire::Mode::FailSafe);
    let vehicle = api.get("/v1/vehicles/car-1").await.json();
    assert_eq!(
        vehicle["reason"]["cause"]["kind"], "qmdp_action",
        "{vehicle}"
    );

    // A document without `policy` means the hybrid.
    let mut old = params_json(&ControllerParams::SIMULATION);
    old.as_object_mut().unwrap().remove("policy");
    let reply = api.write(Method::PUT, "/v1/params", &old).await;
    assert_eq!(reply.status, StatusCode::OK, "{}", reply.json());
    assert_eq!(reply.json()["policy"], "hybrid");
    assert_eq!(
        api.state.settings.snapshot().policy().kind(),
        PolicyKind::Hybrid
    );

    // An unknown policy is refused, naming the field; nothing changes.
    let mut bad = params_json(&ControllerParams::SIMULATION);
    bad["policy"] = json!("qmdp");
    let reply = api.write(Method::PUT, "/v1/params", &bad).await;
    let body = reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "invalid");
    assert_eq!(body["field"], "policy", "{body}");
    assert_eq!(api.get("/v1/params").await.json()["policy"], "hybrid");
}

/// Every write, refused with `status` and `code`; nothing changes.
async fn assert_writes_refused(
    api: &Api,
    headers: &[(&str, &str)],
    status: StatusCode,
    code: &str,
) {
    let (rule, _) = stop_half_lane();
    let params = params_json(&ControllerParams::EXPERIMENTAL);
    for (method, uri, body) in [
        (Method::PUT, "/v1/rules/CA", rule.clone()),
        (Method::DELETE, "/v1/rules/CA/override", Value::Null),
        (Method::PUT, "/v1/params", params),
    ] {
        let reply = api
            .send(json_request(method.clone(), uri, &body, headers))
            .await;
        reply.assert_error(status, code);
        if status == StatusCode::UNAUTHORIZED {
            assert!(
                reply
                    .header("www-authenticate")
                    .is_some_and(|c| c.starts_with("Bearer")),
                "{method} {uri}: {:?}",
                reply.headers
            );
        }
    }
    assert!(api.changes().is_empty());
    let snapshot = api.state.settings.snapshot();
    assert!(!snapshot.rule(code_ca()).unwrap().overridden);
    assert_eq!(snapshot.params_revision(), 0);
    assert!(api
        .state
        .store
        .lock()
        .unwrap()
        .audit(10, None)
        .unwrap()
        .is_empty());
}

fn code_ca() -> StateCode {
    code("CA")
}

#[tokio::test]
async fn writes_without_a_token_are_401() {
    let api = Api::new("no-token");
    assert_writes_refused(&api, &[], StatusCode::UNAUTHORIZED, "unauthorized").await;
    assert_writes_refused(
        &api,
        &[("authorization", &format!("Basic {TOKEN}"))],
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    )
    .await;
    assert_writes_refused(
        &api,
        &[("authorization", "Bearer ")],
        StatusCode::UNAUTHORIZED,
        "unauthorized",
    )
    .await;
}

#[tokio::test]
async fn writes_with_a_wrong_token_are_403() {
    let api = Api::new("wrong-token");
    assert_writes_refused(
        &api,
        &[("authorization", "Bearer alice-0123456789abcdeX")],
        StatusCode::FORBIDDEN,
        "forbidden",
    )
    .await;
    // A prefix of a real token is no token.
    assert_writes_refused(
        &api,
        &[("authorization", "Bearer alice-0123456789")],
        StatusCode::FORBIDDEN,
        "forbidden",
    )
    .await;
}

#[tokio::test]
async fn a_token_does_only_what_its_scopes_grant() {
    let rules_only = "rules-0123456789abcdef";
    let auditor = "audit-0123456789abcdef";
    let tokens = Tokens::parse(&format!(
        "ops:rules.write:{rules_only}\nauditor:audit.read:{auditor}\n"
    ))
    .unwrap();
    let api = Api::with_tokens("scopes", tokens);
    let ops_header = bearer(rules_only);
    let as_ops = [("authorization", ops_header.as_str())];
    // Outside its scope: 403 naming the scope it needed, with RFC 6750's challenge.
    let reply = api
        .send(json_request(
            Method::PUT,
            "/v1/params",
            &params_json(&ControllerParams::EXPERIMENTAL),
            &as_ops,
        ))
        .await;
    let body = reply.assert_error(StatusCode::FORBIDDEN, "insufficient_scope");
    assert_eq!(body["scope"], "params.write", "{body}");
    assert!(
        body["detail"]
            .as_str()
            .unwrap()
            .contains("\"ops\" has rules.write"),
        "{body}"
    );
    assert_eq!(
        reply.header("www-authenticate"),
        Some("Bearer realm=\"crosswalk\", error=\"insufficient_scope\", scope=\"params.write\"")
    );
    assert_eq!(api.state.settings.snapshot().params_revision(), 0);
    let reply = api.get_with_token("/v1/audit", rules_only).await;
    assert_eq!(
        reply.assert_error(StatusCode::FORBIDDEN, "insufficient_scope")["scope"],
        "audit.read"
    );
    // Within it: the write is made, and the audit log names the token.
    let (rule, _) = stop_half_lane();
    let reply = api
        .send(json_request(Method::PUT, "/v1/rules/CA", &rule, &as_ops))
        .await;
    assert_eq!(reply.status, StatusCode::OK, "{:?}", reply.json());
    let auditor_header = bearer(auditor);
    let as_auditor = [("authorization", auditor_header.as_str())];
    let reply = api.get_with_token("/v1/audit", auditor).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.json()["entries"][0]["actor"], "ops");
    assert_eq!(reply.json()["entries"][0]["scope"], "rules.write");
    // The auditor may read the log and change nothing.
    let reply = api
        .send(json_request(
            Method::DELETE,
            "/v1/rules/CA/override",
            &Value::Null,
            &as_auditor,
        ))
        .await;
    assert_eq!(
        reply.assert_error(StatusCode::FORBIDDEN, "insufficient_scope")["scope"],
        "rules.write"
    );
    assert!(
        api.state
            .settings
            .snapshot()
            .rule(code_ca())
            .unwrap()
            .overridden
    );
}

#[tokio::test]
async fn behind_reads_need_token_only_a_read_token_reads_and_probes_stay_open() {
    let reader = "read-0123456789abcdef";
    let writer = "rules-0123456789abcdef";
    let tokens = Tokens::parse(&format!(
        "dashboard:read:{reader}\nops:rules.write:{writer}\n"
    ))
    .unwrap();
    let mut api = Api::with_tokens("reads-need-token", tokens);
    let reads = [
        "/v1/rules",
        "/v1/rules/CA",
        "/v1/params",
        "/v1/vehicles",
        "/v1/vehicles/car-1",
        "/metrics",
    ];
    // Open by default: no token, any token.
    for uri in reads {
        let reply = api.get(uri).await;
        assert_ne!(reply.status, StatusCode::UNAUTHORIZED, "{uri}");
        assert_ne!(reply.status, StatusCode::FORBIDDEN, "{uri}");
    }
    api.state.reads_need_token = true;
    let as_reader = bearer(reader);
    for uri in reads {
        let reply = api.get(uri).await;
        reply.assert_error(StatusCode::UNAUTHORIZED, "unauthorized");
        let reply = api.get_with_token(uri, writer).await;
        let body = reply.assert_error(StatusCode::FORBIDDEN, "insufficient_scope");
        assert_eq!(body["scope"], "read", "{uri}: {body}");
        let reply = api.get_with_token(uri, reader).await;
        // The read itself: the rule, the params, the lists; a vehicle this API has
        // never heard of is still 404.
        let expected = if uri == "/v1/vehicles/car-1" {
            StatusCode::NOT_FOUND
        } else {
            StatusCode::OK
        };
        assert_eq!(reply.status, expected, "{uri}");
    }
    // Probes and the document stay open, so an orchestrator needs no token.
    for uri in ["/healthz", "/readyz", "/openapi.json", "/docs"] {
        assert_eq!(api.get(uri).await.status, StatusCode::OK, "{uri}");
    }
    // The read scope writes nothing.
    let (rule, _) = stop_half_lane();
    let reply = api
        .send(json_request(
            Method::PUT,
            "/v1/rules/CA",
            &rule,
            &[("authorization", as_reader.as_str())],
        ))
        .await;
    assert_eq!(
        reply.assert_error(StatusCode::FORBIDDEN, "insufficient_scope")["scope"],
        "rules.write"
    );
}

#[tokio::test]
async fn with_no_token_configured_writes_are_403() {
    let api = Api::with_tokens("no-tokens", Tokens::none());
    let reply = api
        .write(
            Method::PUT,
            "/v1/params",
            &params_json(&ControllerParams::SIMULATION),
        )
        .await;
    let body = reply.assert_error(StatusCode::FORBIDDEN, "no_tokens_configured");
    assert!(body["detail"]
        .as_str()
        .unwrap()
        .contains("no API token is configured"));
    assert_writes_refused(&api, &[], StatusCode::FORBIDDEN, "no_tokens_configured").await;
    assert_writes_refused(
        &api,
        &[("authorization", &bearer(TOKEN))],
        StatusCode::FORBIDDEN,
        "no_tokens_configured",
    )
    .await;
    // Reads stay open.
    assert_eq!(api.get("/v1/rules/CA").await.status, StatusCode::OK);
}

#[tokio::test]
async fn tokens_from_a_file_name_the_audit_actor() {
    let dir = TempDir::new("token-file");
    std::fs::create_dir_all(dir.path()).unwrap();
    let file = dir.path().join("tokens");
    std::fs::write(
        &file,
        format!("# operators\n\nops-team:{TOKEN}\n  {OTHER_TOKEN}  \n"),
    )
    .unwrap();
    let tokens = Tokens::from_file(&file).unwrap();
    assert_eq!(tokens.names().collect::<Vec<_>>(), ["ops-team", "token-2"]);
    let api = Api::with_tokens("token-file-api", tokens);
    let (rule, _) = stop_half_lane();
    for token in [TOKEN, OTHER_TOKEN] {
        let reply = api
            .send(json_request(
                Method::PUT,
                "/v1/rules/WA",
                &rule,
                &[("authorization", &format!("bearer   {token}"))],
            ))
            .await;
        assert_eq!(reply.status, StatusCode::OK);
    }
    let actors: Vec<String> = api
        .state
        .store
        .lock()
        .unwrap()
        .audit(10, None)
        .unwrap()
        .into_iter()
        .map(|entry| entry.actor)
        .collect();
    assert_eq!(actors, ["token-2", "ops-team"]);

    let env = Tokens::from_env_value(&format!("{TOKEN}, ci:{OTHER_TOKEN}")).unwrap();
    assert_eq!(env.names().collect::<Vec<_>>(), ["token-1", "ci"]);
    assert!(Tokens::parse("tooshort").is_err());
    assert!(Tokens::from_file(&dir.path().join("missing")).is_err());
}

#[tokio::test]
async fn bad_bodies_are_json_errors_naming_the_field() {
    let api = Api::new("bad-bodies");
    let auth = [("authorization", bearer(TOKEN))];
    let auth: Vec<(&str, &str)> = auth.iter().map(|(n, v)| (*n, v.as_str())).collect();
    let put = |uri: &str, content_type: &str, body: &str| {
        raw_request(Method::PUT, uri, content_type, body.to_owned(), &auth)
    };

    // Not JSON at all.
    api.send(put("/v1/rules/CA", "application/json", "{\"obligation\": "))
        .await
        .assert_error(StatusCode::BAD_REQUEST, "malformed_json");
    api.send(put("/v1/params", "application/json", "NaN"))
        .await
        .assert_error(StatusCode::BAD_REQUEST, "malformed_json");
    // JSON of the wrong shape: 422 naming the field.
    let field = |reply: Reply| {
        let body = reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "invalid");
        body["field"].as_str().unwrap_or("").to_owned()
    };
    assert_eq!(
        field(
            api.send(put(
                "/v1/rules/CA",
                "application/json",
                r#"{"obligation": 5, "zone": {"kind": "full_roadway"}}"#
            ))
            .await
        ),
        "obligation"
    );
    let reply = api
        .send(put(
            "/v1/rules/CA",
            "application/json",
            r#"{"obligation": "stop", "zone": {"kind": "whole_town"}}"#,
        ))
        .await;
    assert!(reply.json()["detail"]
        .as_str()
        .unwrap()
        .contains("whole_town"));
    assert_eq!(field(reply), "zone.kind");
    assert_eq!(
        field(
            api.send(put(
                "/v1/rules/CA",
                "application/json",
                r#"{"obligation": "stop", "zone": {"kind": "half_roadway", "extra_margin_m": 99}}"#
            ))
            .await
        ),
        "zone.extra_margin_m"
    );
    assert_eq!(
        field(
            api.send(put(
                "/v1/rules/CA",
                "application/json",
                r#"{"obligation": "stop", "zone": {"kind": "lanes", "adjacent": 17}}"#
            ))
            .await
        ),
        "zone.adjacent"
    );
    assert_eq!(
        field(
            api.send(put(
                "/v1/rules/CA",
                "application/json",
                r#"{"obligation": "stop", "zone": {"kind": "full_roadway"}, "why": 1}"#
            ))
            .await
        ),
        "why"
    );

    let mut params = params_json(&ControllerParams::SIMULATION);
    params["comfort_accel_mps2"] = json!(50);
    let reply = api.write(Method::PUT, "/v1/params", &params).await;
    let body = reply.assert_error(StatusCode::UNPROCESSABLE_ENTITY, "invalid");
    assert_eq!(body["field"], "comfort_accel_mps2");
    assert!(body["detail"]
        .as_str()
        .unwrap()
        .starts_with("comfort_accel_mps2 = 50 is out of range"));
    params["comfort_accel_mps2"] = json!("NaN");
    assert_eq!(
        field(api.write(Method::PUT, "/v1/params", &params).await),
        "comfort_accel_mps2"
    );
    let text = params_json(&ControllerParams::SIMULATION)
        .to_string()
        .replace("\"speed_limit_mps\":4.5", "\"speed_limit_mps\":1e999");
    assert_eq!(
        field(api.send(put("/v1/params", "application/json", &text)).await),
        "speed_limit_mps"
    );
    let mut missing = params_json(&ControllerParams::SIMULATION);
    missing.as_object_mut().unwrap().remove("track_hold_s");
    assert_eq!(
        field(api.write(Method::PUT, "/v1/params", &missing).await),
        "track_hold_s"
    );
    let mut negative = params_json(&ControllerParams::SIMULATION);
    negative["brake_delay_s"] = json!(-0.5);
    assert_eq!(
        field(api.write(Method::PUT, "/v1/params", &negative).await),
        "brake_delay_s"
    );

    // Not JSON by content type.
    let (rule, _) = stop_half_lane();
    for content_type in ["", "text/plain", "application/x-www-form-urlencoded"] {
        api.send(put("/v1/rules/CA", content_type, &rule.to_string()))
            .await
            .assert_error(StatusCode::UNSUPPORTED_MEDIA_TYPE, "unsupported_media_type");
    }
    assert_eq!(
        api.send(put(
            "/v1/rules/CA",
            "application/merge-patch+json; charset=utf-8",
            &rule.to_string()
        ))
        .await
        .status,
        StatusCode::OK
    );
    // An unknown state is 404 whatever the body.
    api.send(put("/v1/rules/ZZ", "application/json", &rule.to_string()))
        .await
        .assert_error(StatusCode::NOT_FOUND, "unknown_state");
    api.send(put("/v1/rules/ZZ", "application/json", "{"))
        .await
        .assert_error(StatusCode::NOT_FOUND, "unknown_state");
    // Only the one good write went through.
    assert_eq!(api.changes().len(), 1);
    assert_eq!(api.state.settings.snapshot().params_revision(), 0);
}

#[tokio::test]
async fn a_body_over_64_kib_is_413() {
    let api = Api::new("too-large");
    let mut text = params_json(&ControllerParams::SIMULATION).to_string();
    text.push_str(&" ".repeat(MAX_BODY_BYTES));
    let reply = api
        .send(raw_request(
            Method::PUT,
            "/v1/params",
            "application/json",
            text,
            &[("authorization", &bearer(TOKEN))],
        ))
        .await;
    reply.assert_error(StatusCode::PAYLOAD_TOO_LARGE, "payload_too_large");
    assert!(api.changes().is_empty());
}

#[tokio::test]
async fn stale_if_match_is_412_and_the_current_one_writes() {
    let api = Api::new("if-match");
    let (rule, _) = stop_half_lane();
    let auth = bearer(TOKEN);
    let put = |if_match: &str| {
        let mut headers = vec![("authorization", auth.as_str())];
        if !if_match.is_empty() {
            headers.push(("if-match", if_match));
        }
        json_request(Method::PUT, "/v1/rules/CA", &rule, &headers)
    };
    let etag = api.get("/v1/rules/CA").await.etag().unwrap().to_owned();
    assert_eq!(etag, "\"0\"");
    let reply = api.send(put(&etag)).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.etag(), Some("\"1\""));

    // Someone still holding "0" is refused, and told the current ETag.
    let reply = api.send(put("\"0\"")).await;
    let body = reply.assert_error(StatusCode::PRECONDITION_FAILED, "precondition_failed");
    assert_eq!(body["current_etag"], "\"1\"");
    assert_eq!(reply.etag(), Some("\"1\""));
    api.send(put("W/\"1\""))
        .await
        .assert_error(StatusCode::PRECONDITION_FAILED, "precondition_failed");
    api.send(put("1"))
        .await
        .assert_error(StatusCode::BAD_REQUEST, "bad_if_match");

    // The current one, a list holding it, `*`, and no header all write.
    let reply = api.send(put("\"1\"")).await;
    assert_eq!(reply.etag(), Some("\"2\""));
    let reply = api.send(put("\"7\", \"2\"")).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.etag(), Some("\"3\""));
    assert_eq!(api.send(put("*")).await.etag(), Some("\"4\""));
    assert_eq!(api.send(put("")).await.etag(), Some("\"5\""));
    assert_eq!(api.changes().len(), 5);

    // DELETE is conditional the same way.
    let delete = |if_match: &str| {
        request(Method::DELETE, "/v1/rules/CA/override")
            .header("authorization", auth.as_str())
            .header("if-match", if_match)
            .body(Body::empty())
            .unwrap()
    };
    api.send(delete("\"4\""))
        .await
        .assert_error(StatusCode::PRECONDITION_FAILED, "precondition_failed");
    assert!(
        api.state
            .settings
            .snapshot()
            .rule(code_ca())
            .unwrap()
            .overridden
    );
    let reply = api.send(delete("\"5\"")).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.etag(), Some("\"0\""));

    // And the params.
    let params = params_json(&ControllerParams::EXPERIMENTAL);
    let put_params = |if_match: &str| {
        json_request(
            Method::PUT,
            "/v1/params",
            &params,
            &[("authorization", auth.as_str()), ("if-match", if_match)],
        )
    };
    let reply = api.send(put_params("\"3\"")).await;
    let body = reply.assert_error(StatusCode::PRECONDITION_FAILED, "precondition_failed");
    assert_eq!(body["current_etag"], "\"0\"");
    let reply = api.send(put_params("\"0\"")).await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.etag(), Some("\"7\""));
    assert_eq!(api.get("/v1/params").await.etag(), Some("\"7\""));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_writes_leave_the_settings_at_the_newest() {
    let api = Arc::new(Api::new("concurrent"));
    let mut tasks = Vec::new();
    for i in 0..16u8 {
        let api = Arc::clone(&api);
        tasks.push(tokio::spawn(async move {
            let body = json!({"obligation": "yield", "zone": {"kind": "lanes", "adjacent": i % 4}});
            let reply = api.write(Method::PUT, "/v1/rules/OR", &body).await;
            assert_eq!(reply.status, StatusCode::OK);
            reply.json()["revision"].as_u64().unwrap()
        }));
    }
    let mut revisions = Vec::new();
    for task in tasks {
        revisions.push(task.await.unwrap());
    }
    revisions.sort_unstable();
    assert_eq!(revisions, (1..=16).collect::<Vec<u64>>());
    let snapshot = api.state.settings.snapshot();
    let stored = api.state.store.lock().unwrap().load().unwrap();
    let or = snapshot.rule(code("OR")).unwrap();
    assert_eq!(or.revision, 16);
    assert_eq!(
        Some(or.rule),
        stored.rules.get(&code("OR")).map(|s| s.value)
    );
    // Published in the store's order.
    let published: Vec<u64> = api.changes().iter().map(ConfigChange::revision).collect();
    assert_eq!(published, (1..=16).collect::<Vec<u64>>());
}

#[tokio::test]
async fn vehicles_are_listed_and_found_by_id() {
    let api = Api::new("vehicles");
    assert_eq!(
        api.get("/v1/vehicles").await.json(),
        json!({"vehicles": []})
    );
    mode_after_perception(&api, 1);
    let reply = api.get("/v1/vehicles").await;
    assert_eq!(reply.status, StatusCode::OK);
    let vehicles = reply.json()["vehicles"].as_array().unwrap().clone();
    assert_eq!(vehicles.len(), 1);
    let car = &vehicles[0];
    assert_eq!(car["vehicle_id"], "car-1");
    assert_eq!(car["mode"], "driving");
    assert_eq!(car["state_code"], "CA");
    assert_eq!(car["last_sequence"], 1);
    assert!(car["perception_age_s"].as_f64().unwrap() > 0.0);
    assert!(car["last_accel_mps2"].is_number());
    assert!(car["reason"].is_object());

    let reply = api.get("/v1/vehicles/car-1").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(&reply.json(), car);
    api.get("/v1/vehicles/car-2")
        .await
        .assert_error(StatusCode::NOT_FOUND, "unknown_vehicle");
}

#[tokio::test]
async fn the_audit_log_needs_a_token_and_pages_newest_first() {
    let api = Api::new("audit");
    api.get("/v1/audit")
        .await
        .assert_error(StatusCode::UNAUTHORIZED, "unauthorized");
    let (rule, _) = stop_half_lane();
    api.write(Method::PUT, "/v1/rules/NJ", &rule).await;
    api.write(
        Method::PUT,
        "/v1/params",
        &params_json(&ControllerParams::EXPERIMENTAL),
    )
    .await;
    let audit = async |uri: &str| api.get_with_token(uri, TOKEN).await;
    let reply = audit("/v1/audit").await;
    assert_eq!(reply.status, StatusCode::OK);
    let page = reply.json();
    let entries = page["entries"].as_array().unwrap();
    assert_eq!(entries.len(), 2);
    assert!(page.get("next_before").is_none());
    assert_eq!(entries[0]["action"], "put_params");
    assert_eq!(entries[0]["target"], "params");
    assert_eq!(entries[0]["before"], Value::Null);
    assert_eq!(
        entries[0]["after"],
        params_json(&ControllerParams::EXPERIMENTAL)
    );
    assert_eq!(entries[1]["action"], "put_rule");
    assert_eq!(entries[1]["target"], "rules/NJ");
    assert_eq!(entries[1]["actor"], "alice");
    assert_eq!(entries[1]["after"], rule);
    assert_eq!(entries[1]["revision"], 1);

    let first = audit("/v1/audit?limit=1").await.json();
    assert_eq!(first["entries"].as_array().unwrap().len(), 1);
    let before = first["next_before"].as_i64().unwrap();
    let second = audit(&format!("/v1/audit?limit=1&before={before}"))
        .await
        .json();
    assert_eq!(second["entries"][0]["target"], "rules/NJ");
    audit("/v1/audit?limit=lots")
        .await
        .assert_error(StatusCode::BAD_REQUEST, "bad_request");
}

#[tokio::test]
async fn health_readiness_and_metrics() {
    let api = Api::new("ops");
    let reply = api.get("/healthz").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert_eq!(reply.json(), json!({"status": "ok"}));
    assert_eq!(api.get("/readyz").await.status, StatusCode::OK);
    api.state.ready.store(false, Ordering::Release);
    api.get("/readyz")
        .await
        .assert_error(StatusCode::SERVICE_UNAVAILABLE, "not_ready");
    assert_eq!(api.get("/healthz").await.status, StatusCode::OK);

    mode_after_perception(&api, 1);
    let reply = api.get("/metrics").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert!(reply
        .header("content-type")
        .is_some_and(|t| t.starts_with("text/plain; version=0.0.4")));
    let text = String::from_utf8(reply.body.clone()).unwrap();
    assert!(text.contains("# TYPE crosswalk_vehicles gauge"), "{text}");
    assert!(text.contains("crosswalk_vehicles 1"), "{text}");
}

#[tokio::test]
async fn unknown_routes_and_methods_are_json() {
    let api = Api::new("fallbacks");
    api.get("/v2/rules")
        .await
        .assert_error(StatusCode::NOT_FOUND, "not_found");
    api.get("/v1/rules/CA/extra")
        .await
        .assert_error(StatusCode::NOT_FOUND, "not_found");
    let reply = api
        .send(
            request(Method::POST, "/v1/rules")
                .body(Body::empty())
                .unwrap(),
        )
        .await;
    reply.assert_error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed");
    assert!(
        reply.header("allow").is_some_and(|a| a.contains("GET")),
        "{:?}",
        reply.headers
    );
    api.send(
        request(Method::PATCH, "/v1/params")
            .body(Body::empty())
            .unwrap(),
    )
    .await
    .assert_error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed");
    api.send(
        request(Method::DELETE, "/v1/params")
            .body(Body::empty())
            .unwrap(),
    )
    .await
    .assert_error(StatusCode::METHOD_NOT_ALLOWED, "method_not_allowed");
}

#[tokio::test]
async fn openapi_lists_every_route_and_docs_renders_it() {
    let api = Api::new("openapi");
    let reply = api.get("/openapi.json").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert!(reply
        .header("content-type")
        .is_some_and(|t| t.starts_with("application/json")));
    let doc = reply.json();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let routes: &[(&str, &[&str])] = &[
        ("/v1/rules", &["get"]),
        ("/v1/rules/{state}", &["get", "put"]),
        ("/v1/rules/{state}/override", &["get", "delete"]),
        ("/v1/params", &["get", "put"]),
        ("/v1/vehicles", &["get"]),
        ("/v1/vehicles/{id}", &["get"]),
        ("/v1/audit", &["get"]),
        ("/healthz", &["get"]),
        ("/readyz", &["get"]),
        ("/metrics", &["get"]),
        ("/openapi.json", &["get"]),
        ("/docs", &["get"]),
        ("/console", &["get"]),
    ];
    let paths = doc["paths"].as_object().unwrap();
    assert_eq!(
        paths.len(),
        routes.len(),
        "{:?}",
        paths.keys().collect::<Vec<_>>()
    );
    for (path, methods) in routes {
        let item = paths.get(*path).unwrap_or_else(|| panic!("{path} missing"));
        for method in *methods {
            assert!(item.get(*method).is_some(), "{method} {path} missing");
        }
        // Every route really is served (and is not the 404 fallback).
        if !path.contains('{') {
            assert_ne!(api.get(path).await.status, StatusCode::NOT_FOUND, "{path}");
        }
    }
    // Operation ids are unique (clients generate method names from them).
    let mut ids: Vec<&str> = paths
        .values()
        .flat_map(|item| item.as_object().unwrap().values())
        .filter_map(|op| op["operationId"].as_str())
        .collect();
    let count = ids.len();
    ids.sort_unstable();
    ids.dedup();
    assert_eq!(ids.len(), count, "{ids:?}");
    assert_eq!(count, 16);
    // Writes and the audit log declare the bearer scheme.
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"],
        "bearer"
    );
    for (path, method) in [
        ("/v1/rules/{state}", "put"),
        ("/v1/rules/{state}/override", "delete"),
        ("/v1/params", "put"),
        ("/v1/audit", "get"),
    ] {
        assert!(
            doc["paths"][path][method]["security"].is_array(),
            "{method} {path}"
        );
    }

    let reply = api.get("/docs").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert!(reply
        .header("content-type")
        .is_some_and(|t| t.starts_with("text/html")));
    let html = String::from_utf8(reply.body.clone()).unwrap();
    assert!(html.contains("url: \"openapi.json\""), "{html}");
    // Everything the page loads comes from this server, by relative URLs (no CDN, and
    // a path-prefixing proxy keeps working), and is served.
    let mut loaded = Vec::new();
    for attribute in ["src=\"", "href=\""] {
        for (_, rest) in html
            .match_indices(attribute)
            .map(|(i, _)| html.split_at(i + attribute.len()))
        {
            loaded.push(rest.split('"').next().unwrap_or_default().to_owned());
        }
    }
    assert!(
        !html.contains("https://") && !html.contains("http://"),
        "{html}"
    );
    assert_eq!(loaded.len(), 3, "{loaded:?}");
    for url in loaded {
        assert!(!url.starts_with('/'), "{url} is not relative");
        let reply = api.get(&format!("/{url}")).await;
        assert_eq!(reply.status, StatusCode::OK, "{url}");
        assert!(
            reply.body.len() > 1_000,
            "{url}: {} bytes",
            reply.body.len()
        );
        let kind = reply.header("content-type").unwrap_or_default().to_owned();
        let expected = match url.rsplit('.').next() {
            Some("js") => "javascript",
            Some("css") => "text/css",
            _ => "application/json",
        };
        assert!(kind.contains(expected), "{url}: {kind}");
    }
    // Only the page's own files are served from the distribution.
    api.get("/docs/index.html")
        .await
        .assert_error(StatusCode::NOT_FOUND, "not_found");
}

/// The property names of a component schema.
fn schema_properties(doc: &Value, name: &str) -> Vec<String> {
    let mut names: Vec<String> = doc["components"]["schemas"][name]["properties"]
        .as_object()
        .unwrap_or_else(|| panic!("schema {name} has no properties"))
        .keys()
        .cloned()
        .collect();
    names.sort();
    names
}

fn keys(value: &Value) -> Vec<String> {
    let mut names: Vec<String> = value.as_object().unwrap().keys().cloned().collect();
    names.sort();
    names
}

#[tokio::test]
async fn the_schemas_describe_what_the_api_returns() {
    let api = Api::new("schemas");
    let doc = api.get("/openapi.json").await.json();
    let params = api.get("/v1/params").await.json();
    assert_eq!(schema_properties(&doc, "ControllerParams"), keys(&params));
    let rule = api.get("/v1/rules/CA").await.json();
    assert_eq!(schema_properties(&doc, "EffectiveRule"), keys(&rule));
    assert_eq!(
        schema_properties(&doc, "RightOfWayRule"),
        keys(&rule["rule"])
    );
    mode_after_perception(&api, 1);
    let vehicle = api.get("/v1/vehicles/car-1").await.json();
    assert_eq!(schema_properties(&doc, "Vehicle"), keys(&vehicle));
    let (body, _) = stop_half_lane();
    api.write(Method::PUT, "/v1/rules/CA", &body).await;
    let page = api.get_with_token("/v1/audit?limit=1", TOKEN).await.json();
    assert_eq!(
        schema_properties(&doc, "AuditEntry"),
        keys(&page["entries"][0])
    );
    assert_eq!(schema_properties(&doc, "AuditPage"), keys(&page));
    let error = api.get("/v1/rules/ZZ").await.json();
    for key in keys(&error) {
        assert!(schema_properties(&doc, "ErrorBody").contains(&key), "{key}");
    }
}

#[tokio::test]
async fn acknowledged_writes_survive_a_restart() {
    let dir = TempDir::new("restart");
    let (rule, expected) = stop_half_lane();
    let params = ControllerParams {
        max_time_advantage_s: 3.0,
        ..ControllerParams::EXPERIMENTAL
    };
    {
        let (state, _) = state_in(dir.path(), tokens());
        let api = Api {
            state,
            changes: Arc::new(Mutex::new(Vec::new())),
            _dir: None,
        };
        assert_eq!(
            api.write(Method::PUT, "/v1/rules/GA", &rule).await.status,
            StatusCode::OK
        );
        assert_eq!(
            api.write(Method::PUT, "/v1/params", &params_json(&params))
                .await
                .status,
            StatusCode::OK
        );
        // Everything (router, state, store connection) is dropped here.
    }
    let (state, changes) = state_in(dir.path(), tokens());
    let api = Api {
        state,
        changes,
        _dir: None,
    };
    let reply = api.get("/v1/rules/GA").await;
    assert_eq!(reply.etag(), Some("\"1\""));
    assert_eq!(reply.json()["rule"], rule);
    assert_eq!(reply.json()["overridden"], true);
    assert_eq!(
        api.state.settings.snapshot().rule_only(code("GA")),
        Some(expected)
    );
    let reply = api.get("/v1/params").await;
    assert_eq!(reply.etag(), Some("\"2\""));
    assert_eq!(reply.json(), params_json(&params));
    // The ETags carried over: a client's "2" still writes.
    let reply = api
        .send(json_request(
            Method::PUT,
            "/v1/params",
            &params_json(&ControllerParams::SIMULATION),
            &[("authorization", &bearer(TOKEN)), ("if-match", "\"2\"")],
        ))
        .await;
    assert_eq!(reply.etag(), Some("\"3\""));
    drop(api);
    drop(dir);
}

#[test]
fn config_changes_round_trip_as_json_and_apply() {
    let (_, rule) = stop_half_lane();
    let changes = [
        ConfigChange::RuleSet {
            state_code: code("CA"),
            rule,
            revision: 4,
        },
        ConfigChange::RuleDeleted {
            state_code: code("CA"),
            revision: 5,
        },
        ConfigChange::ParamsSet {
            params: ControllerParams::EXPERIMENTAL,
            revision: 6,
        },
    ];
    for change in &changes {
        let text = serde_json::to_string(change).unwrap();
        let back: ConfigChange = serde_json::from_str(&text).unwrap();
        assert_eq!(&back, change, "{text}");
    }
    assert_eq!(
        serde_json::to_value(&changes[0]).unwrap(),
        json!({"kind": "rule_set", "state_code": "CA", "rule": stop_half_lane().0, "revision": 4})
    );
    assert!(serde_json::from_value::<ConfigChange>(
        json!({"kind": "rule_deleted", "state_code": "CAL", "revision": 1})
    )
    .is_err());

    let base = crosswalk_controller::settings::Settings::new(
        Arc::new(RuleTable::shipped()),
        ControllerParams::SIMULATION.validate().unwrap(),
    );
    let set = changes[0].apply_to(&base).unwrap();
    assert_eq!(set.rule(code("CA")).unwrap().revision, 4);
    let deleted = changes[1].apply_to(&set).unwrap();
    assert!(!deleted.rule(code("CA")).unwrap().overridden);
    let params = changes[2].apply_to(&deleted).unwrap();
    assert_eq!(params.params_revision(), 6);
    let unknown = ConfigChange::RuleDeleted {
        state_code: code("ZZ"),
        revision: 1,
    };
    assert!(unknown.apply_to(&base).is_err());
    let bad = ConfigChange::ParamsSet {
        params: ControllerParams {
            comfort_accel_mps2: f64::NAN,
            ..ControllerParams::SIMULATION
        },
        revision: 7,
    };
    assert!(bad.apply_to(&base).is_err());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn serves_over_tcp_and_shuts_down_gracefully() {
    let api = Api::new("tcp");
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, api.state.clone(), async move {
        let _ = stopped.await;
    }));
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(10))
        .no_proxy()
        .build()
        .unwrap();
    let base = format!("http://{addr}");

    let health = client.get(format!("{base}/healthz")).send().await.unwrap();
    assert_eq!(health.status(), reqwest::StatusCode::OK);
    let (rule, expected) = stop_half_lane();
    let put = client
        .put(format!("{base}/v1/rules/WA"))
        .bearer_auth(TOKEN)
        .header("if-match", "\"0\"")
        .json(&rule)
        .send()
        .await
        .unwrap();
    assert_eq!(put.status(), reqwest::StatusCode::OK);
    assert_eq!(
        put.headers().get("etag").and_then(|v| v.to_str().ok()),
        Some("\"1\"")
    );
    let got: Value = client
        .get(format!("{base}/v1/rules/WA"))
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    assert_eq!(got["rule"], rule);
    assert_eq!(
        api.state.settings.snapshot().rule_only(code("WA")),
        Some(expected)
    );
    let refused = client
        .put(format!("{base}/v1/params"))
        .json(&params_json(&ControllerParams::SIMULATION))
        .send()
        .await
        .unwrap();
    assert_eq!(refused.status(), reqwest::StatusCode::UNAUTHORIZED);
    let error: Value = refused.json().await.unwrap();
    assert_eq!(error["error"], "unauthorized");

    stop.send(()).unwrap();
    let result = tokio::time::timeout(Duration::from_secs(10), server)
        .await
        .expect("serve did not stop within 10 s of the shutdown signal")
        .unwrap();
    assert!(result.is_ok(), "{result:?}");
    // Nothing listens any more.
    assert!(client.get(format!("{base}/healthz")).send().await.is_err());
}

/// Reads a server-sent event stream's next event: its `event:` name and `data:` JSON.
async fn next_event(response: &mut reqwest::Response, buffer: &mut String) -> (String, Value) {
    loop {
        if let Some(end) = buffer.find("\n\n") {
            let block: String = buffer.drain(..end + 2).collect();
            let mut kind = String::new();
            let mut data = String::new();
            for line in block.lines() {
                if let Some(name) = line.strip_prefix("event:") {
                    kind = name.trim().to_owned();
                } else if let Some(text) = line.strip_prefix("data:") {
                    data.push_str(text.trim_start());
                }
            }
            if data.is_empty() {
                // A keep-alive comment.
                continue;
            }
            return (kind, serde_json::from_str(&data).unwrap());
        }
        let chunk = tokio::time::timeout(Duration::from_secs(10), response.chunk())
            .await
            .expect("no event within 10 s")
            .unwrap()
            .expect("the stream ended");
        buffer.push_str(std::str::from_utf8(&chunk).unwrap());
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fleet_events_send_the_fleet_then_only_what_changes_and_end_at_shutdown() {
    let api = Api::new("fleet-events");
    assert_eq!(mode_after_perception(&api, 1), wire::Mode::Driving);
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(serve(listener, api.state.clone(), async move {
        let _ = stopped.await;
    }));
    let client = reqwest::Client::builder().no_proxy().build().unwrap();
    let url = format!("http://{addr}/v1/fleet/events");
    let mut stream = client.get(&url).send().await.unwrap();
    assert_eq!(stream.status(), reqwest::StatusCode::OK);
    assert_eq!(
        stream.headers()["content-type"].to_str().unwrap(),
        "text/event-stream"
    );
    let mut buffer = String::new();
    let (kind, first) = next_event(&mut stream, &mut buffer).await;
    assert_eq!(kind, "snapshot");
    assert_eq!(first["vehicles"].as_array().unwrap().len(), 1, "{first}");
    assert_eq!(first["vehicles"][0]["vehicle_id"], "car-1");
    assert_eq!(first["vehicles"][0]["mode"], "driving");

    // A second vehicle joins and the first changes mode: only those are sent.
    let rule = json!({"obligation": "stop", "zone": {"kind": "full_roadway"}});
    assert_eq!(
        api.write(Method::PUT, "/v1/rules/CA", &rule).await.status,
        StatusCode::OK
    );
    let now = Now {
        mono_ns: 40_000_000,
        wall_ns: WALL_NS,
    };
    let settings = api.state.settings.snapshot();
    assert_ne!(mode_after_perception(&api, 2), wire::Mode::Driving);
    let mut second = wire::Perception::decode(perception(1).as_slice()).unwrap();
    second.vehicle_id = "car-2".into();
    assert!(matches!(
        api.state
            .fleet
            .on_perception("car-2", &second.encode_to_vec(), &settings, now),
        PerceptionOutcome::Applied(_)
    ));
    let (kind, changes) = next_event(&mut stream, &mut buffer).await;
    assert_eq!(kind, "changes");
    let ids: Vec<&str> = changes["vehicles"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v["vehicle_id"].as_str().unwrap())
        .collect();
    assert_eq!(ids, ["car-1", "car-2"], "{changes}");
    assert_ne!(changes["vehicles"][0]["mode"], "driving", "{changes}");
    assert!(changes.get("removed").is_none(), "{changes}");

    // A vehicle forgotten is sent as removed, and the other, unchanged, is not sent.
    assert!(api.state.fleet.forget("car-2"));
    let (kind, changes) = next_event(&mut stream, &mut buffer).await;
    assert_eq!(kind, "changes");
    assert_eq!(changes["vehicles"], json!([]), "{changes}");
    assert_eq!(changes["removed"], json!(["car-2"]), "{changes}");

    // The streams are bounded: with one open, seven more, then the ninth is refused.
    let mut open = Vec::new();
    for _ in 1..crosswalk_controller::http::MAX_EVENT_STREAMS {
        let extra = client.get(&url).send().await.unwrap();
        assert_eq!(extra.status(), reqwest::StatusCode::OK);
        open.push(extra);
    }
    let refused = client.get(&url).send().await.unwrap();
    assert_eq!(refused.status(), reqwest::StatusCode::SERVICE_UNAVAILABLE);
    let error: Value = refused.json().await.unwrap();
    assert_eq!(error["error"], "too_many_streams");
    // A stream closed by its client frees its slot.
    drop(open.pop());
    let mut freed = None;
    for _ in 0..100 {
        let again = client.get(&url).send().await.unwrap();
        if again.status() == reqwest::StatusCode::OK {
            freed = Some(again);
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert!(freed.is_some(), "a closed stream's slot was never freed");

    // Open streams do not hold the server up when it stops: they end.
    stop.send(()).unwrap();
    let result = tokio::time::timeout(Duration::from_secs(10), server)
        .await
        .expect("serve did not stop within 10 s with event streams open")
        .unwrap();
    assert!(result.is_ok(), "{result:?}");
}

#[tokio::test]
async fn the_console_is_served_from_the_binary_by_relative_urls_under_a_strict_policy() {
    let api = Api::new("console");
    let reply = api.get("/console").await;
    assert_eq!(reply.status, StatusCode::OK);
    assert!(reply
        .header("content-type")
        .is_some_and(|t| t.starts_with("text/html")));
    let policy = reply
        .header("content-security-policy")
        .unwrap_or_default()
        .to_owned();
    // The page may load and talk to this server only.
    for directive in [
        "default-src 'none'",
        "script-src 'self'",
        "connect-src 'self'",
    ] {
        assert!(policy.contains(directive), "{policy}");
    }
    let html = String::from_utf8(reply.body.clone()).unwrap();
    assert!(
        !html.contains("http://") && !html.contains("https://"),
        "{html}"
    );
    let mut loaded: Vec<String> = ["src=\"", "href=\""]
        .iter()
        .flat_map(|attribute| {
            html.match_indices(attribute)
                .map(|(i, _)| {
                    html[i + attribute.len()..]
                        .split('"')
                        .next()
                        .unwrap_or_default()
                        .to_owned()
                })
                .collect::<Vec<_>>()
        })
        .filter(|url| !url.starts_with('#'))
        .collect();
    loaded.sort();
    assert_eq!(
        loaded,
        [
            "console/console.css",
            "console/console.js",
            "docs",
            "openapi.json"
        ],
        "{html}"
    );
    for url in &loaded {
        let reply = api.get(&format!("/{url}")).await;
        assert_eq!(reply.status, StatusCode::OK, "{url}");
    }
    // The script asks the API by relative URLs too, so a path prefix keeps working.
    let script = String::from_utf8(api.get("/console/console.js").await.body).unwrap();
    // The SVG namespace is a name, not a place the page loads from.
    let script = script.replace("\"http://www.w3.org/2000/svg\"", "SVG_NS");
    for absolute in [
        "fetch(\"/",
        "fetch('/",
        "\"/v1/",
        "'/v1/",
        "http://",
        "https://",
    ] {
        assert!(!script.contains(absolute), "the script has {absolute}");
    }
    // The map has one shape for each jurisdiction of the shipped table, by its code.
    let map = api.get("/console/us-states.svg").await;
    assert_eq!(map.header("content-type"), Some("image/svg+xml"));
    let svg = String::from_utf8(map.body).unwrap();
    let mut drawn: Vec<&str> = svg
        .match_indices("<path class=\"state\" data-state=\"")
        .map(|(i, prefix)| &svg[i + prefix.len()..i + prefix.len() + 2])
        .collect();
    drawn.sort_unstable();
    let mut table: Vec<String> = RuleTable::shipped()
        .iter()
        .map(|row| row.state_code.as_str().to_owned())
        .collect();
    table.sort_unstable();
    assert_eq!(drawn, table);
    api.get("/console/index.html")
        .await
        .assert_error(StatusCode::NOT_FOUND, "not_found");
    // `/console/` would resolve the page's relative URLs one level too deep.
    let slash = api.get("/console/").await;
    assert_eq!(slash.status, StatusCode::PERMANENT_REDIRECT);
    assert_eq!(slash.header("location"), Some("../console"));
}
