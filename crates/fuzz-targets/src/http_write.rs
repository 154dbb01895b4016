//! The `http_write` target: writes to the operator API on a real store.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, OnceLock};

use axum::body::Body;
use axum::http::{header, Method, Request};
use tower::ServiceExt;

use crosswalk_controller::fleet::{Fleet, FleetLimits, Now};
use crosswalk_controller::http::{router, settings_from_store, ApiState, TokenSource, Tokens};
use crosswalk_controller::metrics::Metrics;
use crosswalk_controller::settings::LiveSettings;
use crosswalk_controller::store::Store;
use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{ControllerParams, RightOfWayRule};

use crate::checks::*;
use crate::input::Input;

/// The statuses the OpenAPI document gives an operation, by method and path template.
pub(crate) fn documented_statuses(method: &str, path: &str) -> Vec<u16> {
    static DOCUMENT: OnceLock<serde_json::Value> = OnceLock::new();
    let document = DOCUMENT.get_or_init(crosswalk_controller::http::openapi);
    document["paths"][path][method]["responses"]
        .as_object()
        .map(|responses| responses.keys().filter_map(|k| k.parse().ok()).collect())
        .unwrap_or_default()
}

pub(crate) fn runtime() -> &'static tokio::runtime::Runtime {
    static RUNTIME: OnceLock<tokio::runtime::Runtime> = OnceLock::new();
    RUNTIME.get_or_init(|| {
        match tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
        {
            Ok(runtime) => runtime,
            Err(err) => panic!("no tokio runtime for the HTTP target: {err}"),
        }
    })
}

pub(crate) const TOKEN: &str = "fuzz-0123456789abcdef";

/// A fresh directory that goes when dropped.
pub(crate) struct ScratchDir(std::path::PathBuf);

impl ScratchDir {
    pub(crate) fn new() -> ScratchDir {
        static COUNTER: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
        let n = COUNTER.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        ScratchDir(
            std::env::temp_dir().join(format!("crosswalk-fuzz-http-{}-{n}", std::process::id())),
        )
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A store made once per process, closed, to be copied into each input's directory: a
/// fresh store's schema migration would otherwise be much of each input's time.
pub(crate) fn template_store() -> &'static std::path::Path {
    static TEMPLATE: OnceLock<std::path::PathBuf> = OnceLock::new();
    TEMPLATE.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!(
            "crosswalk-fuzz-http-template-{}",
            std::process::id()
        ));
        match Store::open(&dir) {
            Ok(store) => store.path().to_owned(),
            Err(err) => panic!("cannot make a template store in {}: {err}", dir.display()),
        }
    })
}

pub(crate) fn api_state(dir: &std::path::Path) -> ApiState {
    let template = template_store();
    let copied = std::fs::create_dir_all(dir).and_then(|()| {
        let name = template.file_name().unwrap_or_default();
        std::fs::copy(template, dir.join(name))
    });
    if let Err(err) = copied {
        panic!(
            "cannot copy the template store into {}: {err}",
            dir.display()
        );
    }
    let store = match Store::open(dir) {
        Ok(store) => store,
        Err(err) => panic!("cannot open a store in {}: {err}", dir.display()),
    };
    let stored = match store.load() {
        Ok(stored) => stored,
        Err(err) => panic!("cannot load a fresh store: {err}"),
    };
    let settings = match settings_from_store(
        Arc::clone(shipped_table()),
        &stored,
        ControllerParams::SIMULATION,
    ) {
        Ok(settings) => settings,
        Err(err) => panic!("a fresh store gives no settings: {err}"),
    };
    let tokens = match Tokens::parse(&format!("fuzzer:{TOKEN}\n")) {
        Ok(tokens) => tokens,
        Err(err) => panic!("the fuzzer's token: {err}"),
    };
    ApiState {
        settings: Arc::new(LiveSettings::new(settings)),
        store: Arc::new(Mutex::new(store)),
        fleet: Arc::new(Fleet::new(FleetLimits::default())),
        metrics: Arc::new(Metrics::default()),
        tokens: Arc::new(TokenSource::new(tokens)),
        now: Arc::new(|| Now {
            mono_ns: 10_000_000_000,
            wall_ns: 1_800_000_000_000_000_000,
        }),
        on_change: Arc::new(|_| {}),
        ready: Arc::new(AtomicBool::new(true)),
        reads_need_token: false,
    }
}

/// What the fuzzer's acknowledged writes say the store must now hold.
#[derive(Debug, Default, PartialEq)]
pub(crate) struct Acknowledged {
    rules: BTreeMap<StateCode, RightOfWayRule>,
    params: Option<ControllerParams>,
}

/// Writes to the operator API, `PUT /v1/rules/{state}`, `DELETE
/// /v1/rules/{state}/override` and `PUT /v1/params`
/// (with reads between), through the real router on a real store: every answer has a
/// status the OpenAPI document gives the operation, never a 5xx, errors carry the JSON
/// error body, and after the last request a store reopened from disk holds exactly the
/// acknowledged writes.
///
/// Input: requests of `[operation, state, headers, length (2), body]`.
pub fn http_write(data: &[u8]) {
    let dir = ScratchDir::new();
    let state = api_state(&dir.0);
    let app = router(state.clone());
    let mut input = Input::new(data);
    let mut acknowledged = Acknowledged::default();
    let codes: Vec<StateCode> = shipped_table().iter().map(|row| row.state_code).collect();
    let mut requests = 0;
    while !input.is_empty() && requests < 8 {
        requests += 1;
        let operation = input.u8() % 5;
        let state_byte = input.u8();
        let (path_state, code) = if state_byte & 0x80 == 0 {
            let code = codes[usize::from(state_byte) % codes.len()];
            (code.as_str().to_owned(), Some(code))
        } else {
            // Any two bytes, percent-encoded: unknown states, lower case, non-UTF-8.
            let raw = input.bytes(2);
            let text: String = raw.iter().map(|b| format!("%{b:02X}")).collect();
            // A path names a state only by its own, upper-case code.
            let code = std::str::from_utf8(raw)
                .ok()
                .and_then(|text| StateCode::parse(text).ok().filter(|c| c.as_str() == text))
                .filter(|code| shipped_table().get(*code).is_some());
            (text, code)
        };
        let headers = input.u8();
        let length = usize::from(input.u16());
        let body = input.bytes(length).to_vec();

        let (method, template, uri) = match operation {
            0 => (
                "put",
                "/v1/rules/{state}",
                format!("/v1/rules/{path_state}"),
            ),
            1 => (
                "delete",
                "/v1/rules/{state}/override",
                format!("/v1/rules/{path_state}/override"),
            ),
            2 => (
                "get",
                "/v1/rules/{state}",
                format!("/v1/rules/{path_state}"),
            ),
            3 => ("put", "/v1/params", "/v1/params".to_owned()),
            _ => ("get", "/v1/params", "/v1/params".to_owned()),
        };
        let mut request = Request::builder().method(match method {
            "put" => Method::PUT,
            "delete" => Method::DELETE,
            _ => Method::GET,
        });
        request = request.uri(&uri);
        request = match headers & 3 {
            0 => request,
            1 => request.header(header::AUTHORIZATION, "Bearer wrong-token-0000000000"),
            _ => request.header(header::AUTHORIZATION, format!("Bearer {TOKEN}")),
        };
        request = match (headers >> 2) & 3 {
            0 => request,
            1 => request.header(header::CONTENT_TYPE, "text/plain"),
            2 => request.header(header::CONTENT_TYPE, "application/merge-patch+json"),
            _ => request.header(header::CONTENT_TYPE, "application/json"),
        };
        request = match (headers >> 4) & 7 {
            0..=2 => request,
            3 => request.header(header::IF_MATCH, "*"),
            4 => request.header(header::IF_MATCH, "\"0\""),
            5 => request.header(header::IF_MATCH, "\"1\""),
            6 => request.header(header::IF_MATCH, "\"2\""),
            _ => request.header(header::IF_MATCH, "W/\"x\", garbage"),
        };
        let Ok(request) = request.body(Body::from(body.clone())) else {
            continue;
        };
        let (status, answer) = runtime().block_on(async {
            let response = match app.clone().oneshot(request).await {
                Ok(response) => response,
                Err(never) => match never {},
            };
            let status = response.status();
            let bytes = axum::body::to_bytes(response.into_body(), usize::MAX)
                .await
                .unwrap_or_default();
            (status, bytes)
        });

        let documented = documented_statuses(method, template);
        assert!(
            documented.contains(&status.as_u16()),
            "{method} {uri} answered {status}, documented: {documented:?}"
        );
        assert!(
            !status.is_server_error(),
            "{method} {uri} answered {status}: {}",
            String::from_utf8_lossy(&answer)
        );
        if status.is_client_error() {
            let error: serde_json::Value = match serde_json::from_slice(&answer) {
                Ok(error) => error,
                Err(err) => panic!("{method} {uri} {status}: the body is not JSON: {err}"),
            };
            assert!(
                error["error"].is_string() && error["detail"].is_string(),
                "{method} {uri} {status}: not an error body: {error}"
            );
        }
        if status.is_success() {
            match (operation, code) {
                (0, Some(code)) => {
                    let rule: RightOfWayRule = match serde_json::from_slice(&body) {
                        Ok(rule) => rule,
                        Err(err) => panic!("accepted a rule body that does not parse: {err}"),
                    };
                    acknowledged.rules.insert(code, rule);
                }
                (1, Some(code)) => {
                    acknowledged.rules.remove(&code);
                }
                (3, _) => {
                    let params: ControllerParams = match serde_json::from_slice(&body) {
                        Ok(params) => params,
                        Err(err) => panic!("accepted a params body that does not parse: {err}"),
                    };
                    assert!(
                        params.validate().is_ok(),
                        "accepted invalid params {params:?}"
                    );
                    acknowledged.params = Some(params);
                }
                (0 | 1, None) => panic!("{method} {uri} succeeded for no state of the table"),
                _ => {}
            }
        }
    }
    drop(app);
    drop(state);

    let reopened = match Store::open(&dir.0).and_then(|store| store.load()) {
        Ok(stored) => stored,
        Err(err) => panic!("the store does not reopen after the writes: {err}"),
    };
    let held = Acknowledged {
        rules: reopened
            .rules
            .iter()
            .map(|(code, stored)| (*code, stored.value))
            .collect(),
        params: reopened.params.map(|stored| stored.value),
    };
    assert_eq!(
        held, acknowledged,
        "the reopened store is not the acknowledged writes"
    );
}
