//! The fuzz targets' bodies. Each function takes arbitrary bytes, feeds them to one of
//! the service's input paths the way the service does, and panics when a promise the
//! service makes about that path breaks: no panic of its own, no non-finite or
//! out-of-limit command, no 5xx or undocumented status, no acknowledged write lost.
//!
//! They live here, not in `fuzz/`, so that the workspace's tests replay the committed
//! seeds and every input a fuzzer ever crashed (`fuzz/seeds/`, `fuzz/regressions/`)
//! through the same code on every `cargo test`, without libFuzzer. `fuzz/` (a cargo-fuzz
//! crate outside the workspace) only wraps them.
//!
//! The HTTP target writes a SQLite store in a fresh directory under the system temp
//! directory per input (copied from one template per process, which stays); point
//! `TMPDIR` at a tmpfs when fuzzing it for long.

use std::collections::BTreeMap;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex, OnceLock};

use axum::body::Body;
use axum::http::{header, Method, Request};
use clap::FromArgMatches;
use tower::ServiceExt;

use crosswalk_controller::fleet::{Decision, Fleet, FleetLimits, LawClock, Now, PerceptionOutcome};
use crosswalk_controller::http::{router, settings_from_store, ApiState, Tokens};
use crosswalk_controller::metrics::Metrics;
use crosswalk_controller::settings::{LiveSettings, Settings};
use crosswalk_controller::store::Store;
use crosswalk_law::policy::pomdp::{PedestrianRates, PomdpModel, QTable};
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{
    step_in_place, ControllerParams, ControllerState, DecisionProfile, Params, PedestrianTrack,
    RightOfWayRule, RoadGeometry,
};
use crosswalk_proto::{self as wire, Message};

/// A fuzz target's body.
pub type Target = fn(&[u8]);

/// The fuzz targets, by the name of their file in `fuzz/fuzz_targets/`.
pub const TARGETS: [(&str, Target); 5] = [
    ("perception", perception),
    ("law_step", law_step),
    ("http_write", http_write),
    ("rule_table", rule_table),
    ("config_loaders", config_loaders),
];

/// Reads a fuzz input front to back; past its end every read is zero, so any input is a
/// whole case.
struct Input<'a> {
    data: &'a [u8],
    at: usize,
}

impl<'a> Input<'a> {
    fn new(data: &'a [u8]) -> Input<'a> {
        Input { data, at: 0 }
    }

    fn is_empty(&self) -> bool {
        self.at >= self.data.len()
    }

    fn u8(&mut self) -> u8 {
        let byte = self.data.get(self.at).copied().unwrap_or(0);
        self.at += 1;
        byte
    }

    fn u16(&mut self) -> u16 {
        u16::from_le_bytes([self.u8(), self.u8()])
    }

    fn u64(&mut self) -> u64 {
        let mut bytes = [0; 8];
        for byte in &mut bytes {
            *byte = self.u8();
        }
        u64::from_le_bytes(bytes)
    }

    /// Up to `len` bytes (fewer at the end of the input).
    fn bytes(&mut self, len: usize) -> &'a [u8] {
        let start = self.at.min(self.data.len());
        let end = start.saturating_add(len).min(self.data.len());
        self.at = end;
        &self.data[start..end]
    }

    fn rest(&mut self) -> &'a [u8] {
        self.bytes(usize::MAX)
    }

    /// A number in `[low, high]` most of the time, and now and then one of the values
    /// that break arithmetic: NaN, the infinities, -0, the extremes, a subnormal.
    fn number(&mut self, low: f64, high: f64) -> f64 {
        let selector = self.u8();
        if selector >= 0xF8 {
            return [
                f64::NAN,
                f64::INFINITY,
                f64::NEG_INFINITY,
                -0.0,
                f64::MAX,
                f64::MIN,
                f64::MIN_POSITIVE / 2.0,
                f64::from_bits(self.u64()),
            ][usize::from(selector - 0xF8)];
        }
        let fraction = f64::from(self.u16()) / f64::from(u16::MAX);
        low + (high - low) * fraction
    }
}

fn shipped_table() -> &'static Arc<RuleTable> {
    static TABLE: OnceLock<Arc<RuleTable>> = OnceLock::new();
    TABLE.get_or_init(|| Arc::new(RuleTable::shipped()))
}

/// One of the paper's two parameter tables with one of the two decision profiles.
fn preset_params(selector: u8) -> Params {
    let mut raw = if selector & 1 == 0 {
        ControllerParams::SIMULATION
    } else {
        ControllerParams::EXPERIMENTAL
    };
    raw.decision = if selector & 2 == 0 {
        DecisionProfile::Guarded
    } else {
        DecisionProfile::Paper
    };
    match raw.validate() {
        Ok(params) => params,
        Err(err) => panic!("a shipped parameter table is invalid: {err}"),
    }
}

/// The promise every command makes, whatever came in: a finite acceleration that the
/// tyres can give (no harder braking than `a_max`) and the powertrain can give (no more
/// than full throttle), and FAIL_SAFE when the input was refused.
fn check_accel(accel_mps2: f64, params: &Params, command: &dyn std::fmt::Debug) {
    let p = params.get();
    assert!(accel_mps2.is_finite(), "non-finite command {command:?}");
    assert!(
        accel_mps2 >= -p.max_accel_mps2,
        "brakes harder than a_max: {command:?}"
    );
    assert!(
        accel_mps2 <= p.full_throttle_accel_mps2,
        "beyond full throttle: {command:?}"
    );
}

fn check_command(command: &wire::AccelerationCommand, params: &Params, refused: bool) {
    check_accel(command.accel_mps2, params, command);
    if refused {
        assert_eq!(
            command.mode,
            wire::Mode::FailSafe as i32,
            "a refused input did not put the vehicle in FAIL_SAFE: {command:?}"
        );
    }
}

fn check_decision(decision: &Decision, params: &Params, refused: bool) {
    check_command(&decision.command, params, refused);
    if let Some(change) = &decision.mode_change {
        assert_eq!(
            change.to_mode, decision.command.mode,
            "the mode change disagrees with its command: {decision:?}"
        );
    }
}

/// The vehicles the `perception` target's frames name.
const FUZZ_VEHICLES: [&str; 6] = ["v0", "v1", "v2", "v3", "v4", "v5"];

fn check_outcome(fleet: &Fleet, vehicle_id: &str, outcome: PerceptionOutcome, params: &Params) {
    match outcome {
        PerceptionOutcome::Applied(decision) => {
            assert_eq!(decision.vehicle_id, vehicle_id);
            check_decision(&decision, params, false);
        }
        PerceptionOutcome::Rejected { decision, .. } => {
            assert_eq!(decision.vehicle_id, vehicle_id);
            check_decision(&decision, params, true);
        }
        PerceptionOutcome::OutOfOrder {
            last_applied,
            received,
        } => assert!(
            received <= last_applied,
            "dropped as out of order: {received} after {last_applied}"
        ),
        PerceptionOutcome::OverCapacity => {
            assert!(
                fleet.len() >= 4,
                "refused with room: {} vehicles",
                fleet.len()
            );
        }
    }
}

/// Perception messages as they come off the bus: protobuf decode, validation, and the
/// law's step, for a few vehicles of a small fleet, with the watchdog's tick between
/// them.
///
/// Input: a byte of settings (parameter table, profile, law clock), then frames of
/// `[vehicle, dt_ms (2), length (2), payload]`; a vehicle byte with its top bit set is a
/// watchdog tick instead, and one with its next bit set (0x40) makes the payload a
/// `PerceptionBatch`, whose perceptions for `v0` to `v5` are stepped as the bus steps
/// them.
pub fn perception(data: &[u8]) {
    let mut input = Input::new(data);
    let setup = input.u8();
    let params = preset_params(setup);
    let settings = Settings::new(Arc::clone(shipped_table()), params);
    let fleet = Fleet::new(FleetLimits {
        // Small, so that a fifth vehicle meets the capacity limit.
        max_vehicles: 4,
        law_clock: if setup & 4 == 0 {
            LawClock::Local
        } else {
            LawClock::Perception
        },
        ..FleetLimits::default()
    });
    let mut now = Now {
        mono_ns: 1_000_000_000,
        wall_ns: 1_800_000_000_000_000_000,
    };
    let mut frames = 0;
    while !input.is_empty() && frames < 64 {
        frames += 1;
        let vehicle = input.u8();
        let dt_ns = u64::from(input.u16()) * 1_000_000;
        now.mono_ns += dt_ns;
        now.wall_ns += dt_ns;
        if vehicle & 0x80 != 0 {
            let (decisions, _forgotten) = fleet.on_tick(&settings, now);
            for decision in &decisions {
                check_decision(decision, &params, false);
            }
            continue;
        }
        let length = usize::from(input.u16());
        let payload = input.bytes(length);
        if vehicle & 0x40 != 0 {
            let Ok(batch) = crosswalk_bus::wire::decode_batch(payload) else {
                continue;
            };
            assert!(batch.perceptions.len() <= wire::MAX_BATCH_PERCEPTIONS);
            for perception in &batch.perceptions {
                let id = perception.vehicle_id.as_str();
                // This fleet's filter: the bus checks the instance's `--vehicles`.
                if !crosswalk_bus::keys::is_vehicle_id(id) || !FUZZ_VEHICLES.contains(&id) {
                    continue;
                }
                let outcome = fleet.on_batched_perception(perception, &settings, now);
                check_outcome(&fleet, id, outcome, &params);
            }
        } else {
            let vehicle_id = FUZZ_VEHICLES[usize::from(vehicle) % FUZZ_VEHICLES.len()];
            let outcome = fleet.on_perception(vehicle_id, payload, &settings, now);
            check_outcome(&fleet, vehicle_id, outcome, &params);
        }
        assert!(fleet.len() <= 4, "the fleet outgrew its limit");
    }
}

/// The law alone, on numbers a perception could carry (in range, or the values that
/// break arithmetic): every command within limits, a stopped vehicle never told to
/// reverse, and the same ticks give the same commands, bit for bit.
///
/// Input: parameter and rule selectors, then ticks of `[dt_ms, distance, speed, flags,
/// pedestrians...]`.
pub fn law_step(data: &[u8]) {
    let mut input = Input::new(data);
    let params = preset_params(input.u8());
    let rule = match input.u8() % 5 {
        0 => RightOfWayRule::CONSERVATIVE,
        1 => shipped_rule("CA"),
        2 => shipped_rule("NY"),
        3 => shipped_rule("MA"),
        _ => shipped_rule("TX"),
    };
    let road = if input.u8() & 1 == 0 {
        RoadGeometry::TWO_LANES
    } else {
        RoadGeometry::FOUR_LANES
    };
    let ego_lane = input.u8() % road.lanes.max(1);

    struct Tick {
        dt_ns: u64,
        distance_to_stop_m: f64,
        speed_mps: f64,
        stale: bool,
        pedestrians: Vec<PedestrianTrack>,
    }
    let mut ticks = Vec::new();
    while !input.is_empty() && ticks.len() < 200 {
        let dt_ns = u64::from(input.u8()) * 1_000_000;
        let distance_to_stop_m = input.number(-20.0, 120.0);
        let speed_mps = input.number(0.0, 15.0);
        let flags = input.u8();
        let pedestrians = (0..flags % 4)
            .map(|_| PedestrianTrack {
                id: u64::from(input.u8() % 4),
                lateral_position_m: input.number(-12.0, 12.0),
                lateral_velocity_mps: input.number(-3.0, 3.0),
            })
            .collect();
        ticks.push(Tick {
            dt_ns,
            distance_to_stop_m,
            speed_mps,
            stale: flags & 0x80 != 0,
            pedestrians,
        });
    }

    let run = || {
        let mut state = ControllerState::new();
        let mut stamp_ns = 0u64;
        ticks
            .iter()
            .map(|tick| {
                stamp_ns += tick.dt_ns;
                let inputs = crosswalk_law::Inputs {
                    stamp_ns,
                    distance_to_stop_m: tick.distance_to_stop_m,
                    speed_mps: tick.speed_mps,
                    ego_lane,
                    road,
                    pedestrians: &tick.pedestrians,
                    input_stale: tick.stale,
                    rejected: None,
                };
                let command = step_in_place(&mut state, &inputs, &params, &rule);
                check_accel(command.accel_mps2, &params, &command);
                if !tick.stale && tick.speed_mps == 0.0 && inputs.check().is_ok() {
                    assert!(
                        command.accel_mps2 >= 0.0,
                        "told a stopped vehicle to reverse: {command:?}"
                    );
                }
                (command.accel_mps2.to_bits(), command.mode)
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(run(), run(), "the same ticks gave different commands");
}

fn shipped_rule(code: &str) -> RightOfWayRule {
    StateCode::parse(code)
        .ok()
        .and_then(|code| shipped_table().get(code))
        .map_or(RightOfWayRule::CONSERVATIVE, |row| row.rule)
}

/// The statuses the OpenAPI document gives an operation, by method and path template.
fn documented_statuses(method: &str, path: &str) -> Vec<u16> {
    static DOCUMENT: OnceLock<serde_json::Value> = OnceLock::new();
    let document = DOCUMENT.get_or_init(|| {
        serde_json::to_value(crosswalk_controller::http::openapi()).unwrap_or_default()
    });
    document["paths"][path][method]["responses"]
        .as_object()
        .map(|responses| responses.keys().filter_map(|k| k.parse().ok()).collect())
        .unwrap_or_default()
}

fn runtime() -> &'static tokio::runtime::Runtime {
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

const TOKEN: &str = "fuzz-0123456789abcdef";

/// A fresh directory that goes when dropped.
struct ScratchDir(std::path::PathBuf);

impl ScratchDir {
    fn new() -> ScratchDir {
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
fn template_store() -> &'static std::path::Path {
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

fn api_state(dir: &std::path::Path) -> ApiState {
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
        tokens: Arc::new(tokens),
        now: Arc::new(|| Now {
            mono_ns: 10_000_000_000,
            wall_ns: 1_800_000_000_000_000_000,
        }),
        on_change: Arc::new(|_| {}),
        ready: Arc::new(AtomicBool::new(true)),
    }
}

/// What the fuzzer's acknowledged writes say the store must now hold.
#[derive(Debug, Default, PartialEq)]
struct Acknowledged {
    rules: BTreeMap<StateCode, RightOfWayRule>,
    params: Option<ControllerParams>,
}

/// Writes to the operator API, `PUT`/`DELETE /v1/rules/{state}` and `PUT /v1/params`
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
            let code = std::str::from_utf8(raw)
                .ok()
                .and_then(|text| StateCode::parse(text).ok())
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
                "/v1/rules/{state}",
                format!("/v1/rules/{path_state}"),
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

/// The rule-table loader on any text: a table or an error, and a table it accepts has
/// only valid rules, each under its own state code.
pub fn rule_table(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(table) = RuleTable::from_csv(text) {
        for row in table.iter() {
            assert!(
                row.rule.validate().is_ok(),
                "the loader accepted an invalid rule: {row:?}"
            );
            assert_eq!(
                table.get(row.state_code).map(|found| found.state_code),
                Some(row.state_code)
            );
        }
    }
}

fn pomdp_model() -> &'static Option<PomdpModel> {
    static MODEL: OnceLock<Option<PomdpModel>> = OnceLock::new();
    MODEL.get_or_init(|| {
        let rates = PedestrianRates::shipped().ok()?;
        PomdpModel::new(&preset_params(0), &rates).ok()
    })
}

/// The files and flags an operator hands the service: a parameter file, a token file,
/// a pedestrian-rates file, a cached Q-table, and `serve`'s command line (with the Zenoh
/// configuration it builds). Each either loads or is refused with an error; what loads
/// is valid.
///
/// Input: a selector byte, then the file (or NUL-separated arguments).
pub fn config_loaders(data: &[u8]) {
    let mut input = Input::new(data);
    let selector = input.u8() % 5;
    let contents = input.rest();
    match selector {
        0 => {
            let Ok(text) = std::str::from_utf8(contents) else {
                return;
            };
            if let Ok(params) = crosswalk_controller::cli::params_from_json(text) {
                assert!(params.validate().is_ok(), "loaded invalid params");
            }
        }
        1 => {
            let Ok(text) = std::str::from_utf8(contents) else {
                return;
            };
            if let Ok(tokens) = Tokens::parse(text) {
                assert_eq!(tokens.names().count(), tokens.len());
            }
        }
        2 => {
            let Ok(text) = std::str::from_utf8(contents) else {
                return;
            };
            if let Ok(rates) = PedestrianRates::from_json(text) {
                assert!(rates.validate().is_ok());
            }
        }
        3 => {
            if let Some(model) = pomdp_model() {
                if let Ok(table) = QTable::from_bytes(contents, model) {
                    assert_eq!(
                        QTable::from_bytes(&table.to_bytes(), model).ok().as_ref(),
                        Some(&table),
                        "a loaded Q-table does not survive its own round trip"
                    );
                }
            }
        }
        _ => {
            let mut argv = vec!["crosswalk-controller".to_owned(), "serve".to_owned()];
            argv.extend(
                contents
                    .split(|b| *b == 0)
                    .take(32)
                    .map(|arg| String::from_utf8_lossy(arg).into_owned()),
            );
            // Flags naming files are left out: a fuzzer would have the loader read
            // /dev/zero. The files themselves are the other selectors' inputs.
            if argv
                .iter()
                .any(|arg| arg.contains("-file") || arg.contains("zenoh-config"))
            {
                return;
            }
            let Ok(matches) = crosswalk_controller::cli::command().try_get_matches_from(argv)
            else {
                return;
            };
            let Some(("serve", serve)) = matches.subcommand() else {
                return;
            };
            let Ok(args) = crosswalk_controller::config::ServeArgs::from_arg_matches(serve) else {
                return;
            };
            if let Ok(config) = args.validate() {
                let _ = crosswalk_bus::zenoh_config(&config.zenoh);
            }
        }
    }
}

/// Hand-made inputs that reach deep into each target: the fuzzers' seed corpus
/// (`fuzz/seeds/<target>/`), which the tests check is in step with this function.
pub fn seeds() -> Vec<(&'static str, String, Vec<u8>)> {
    let mut seeds = Vec::new();
    let seed_perception =
        |vehicle: u8, sequence: u64, distance: f64, pedestrians| wire::Perception {
            vehicle_id: format!("v{vehicle}"),
            sequence,
            stamp_ns: 1_800_000_000_000_000_000 + sequence * 20_000_000,
            distance_to_stop_m: distance,
            speed_mps: 4.5,
            lane: 0,
            road: Some(wire::RoadGeometry {
                lanes: 4,
                lane_width_m: 3.5,
                crosswalk_width_m: 3.0,
            }),
            state_code: "CA".into(),
            pedestrians,
        };
    let perception_frame = |vehicle: u8, sequence: u64, distance: f64, pedestrians| {
        let payload = seed_perception(vehicle, sequence, distance, pedestrians).encode_to_vec();
        let mut frame = vec![vehicle];
        frame.extend_from_slice(&20u16.to_le_bytes());
        frame.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        frame.extend_from_slice(&payload);
        frame
    };
    let walker = wire::PedestrianTrack {
        id: 7,
        lateral_position_m: -6.0,
        lateral_velocity_mps: 1.4,
    };
    let mut approach = vec![0u8];
    for sequence in 1..=20 {
        approach.extend(perception_frame(
            0,
            sequence,
            30.0 - sequence as f64,
            vec![walker],
        ));
    }
    approach.extend([0x80, 0xF4, 0x01]);
    seeds.push(("perception", "approach-with-walker".to_owned(), approach));
    let batch_frame = |sequence: u64| {
        let payload = wire::PerceptionBatch {
            perceptions: (0..3u8)
                .map(|vehicle| {
                    let distance = 25.0 - sequence as f64 - f64::from(vehicle);
                    seed_perception(vehicle, sequence, distance, vec![walker])
                })
                .collect(),
        }
        .encode_to_vec();
        let mut frame = vec![0x40];
        frame.extend_from_slice(&20u16.to_le_bytes());
        frame.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        frame.extend_from_slice(&payload);
        frame
    };
    let mut batched = vec![0u8];
    for sequence in 1..=10 {
        batched.extend(batch_frame(sequence));
    }
    batched.extend([0x80, 0xF4, 0x01]);
    seeds.push(("perception", "batch-of-three".to_owned(), batched));
    let mut fleet = vec![4u8];
    for vehicle in 0..6 {
        fleet.extend(perception_frame(vehicle, 1, 20.0, vec![]));
    }
    fleet.extend(perception_frame(0, 1, 20.0, vec![]));
    seeds.push(("perception", "full-fleet-and-replay".to_owned(), fleet));

    let mut law = vec![0u8, 1, 1, 0];
    for tick in 0..40u16 {
        law.push(50);
        law.push(0);
        law.extend_from_slice(&(40_000u16.saturating_sub(tick * 900)).to_le_bytes());
        law.push(0);
        law.extend_from_slice(&20_000u16.to_le_bytes());
        law.push(1);
        law.push(0);
        law.push(0);
        law.extend_from_slice(&(10_000 + tick * 300).to_le_bytes());
        law.push(0);
        law.extend_from_slice(&48_000u16.to_le_bytes());
    }
    seeds.push(("law_step", "walker-crosses-ahead".to_owned(), law));

    let request = |operation: u8, state: u8, headers: u8, body: &str| {
        let mut bytes = vec![operation, state, headers];
        bytes.extend_from_slice(&(body.len() as u16).to_le_bytes());
        bytes.extend_from_slice(body.as_bytes());
        bytes
    };
    let authorized_json = 2 | (3 << 2);
    let rule = r#"{"obligation":"yield","zone":{"kind":"half_roadway","extra_lane":true,"extra_margin_m":1.5}}"#;
    let params = match serde_json::to_string(&ControllerParams::EXPERIMENTAL) {
        Ok(text) => text,
        Err(err) => panic!("the experimental table does not serialize: {err}"),
    };
    let mut writes = request(0, 4, authorized_json, rule);
    writes.extend(request(2, 4, 0, ""));
    writes.extend(request(3, 0, authorized_json | (4 << 4), &params));
    writes.extend(request(1, 4, authorized_json | (5 << 4), ""));
    writes.extend(request(4, 0, 0, ""));
    seeds.push(("http_write", "rule-params-delete".to_owned(), writes));
    seeds.push((
        "http_write",
        "lanes-rule-unauthorized".to_owned(),
        [
            request(
                0,
                10,
                3 << 2,
                r#"{"obligation":"stop","zone":{"kind":"lanes","adjacent":1}}"#,
            ),
            request(
                0,
                10,
                authorized_json,
                r#"{"obligation":"stop","zone":{"kind":"lanes","adjacent":99}}"#,
            ),
        ]
        .concat(),
    ));

    seeds.push((
        "rule_table",
        "shipped".to_owned(),
        crosswalk_law::rule_table::SHIPPED_CSV.as_bytes().to_vec(),
    ));

    let file = |selector: u8, contents: &[u8]| [&[selector][..], contents].concat();
    seeds.push((
        "config_loaders",
        "params".to_owned(),
        file(0, params.as_bytes()),
    ));
    seeds.push((
        "config_loaders",
        "tokens".to_owned(),
        file(
            1,
            b"# operators\nalice:alice-0123456789abcdef\nbob-fedcba9876543210\n",
        ),
    ));
    seeds.push((
        "config_loaders",
        "rates".to_owned(),
        file(
            2,
            crosswalk_law::policy::pomdp::rates::SHIPPED_RATES_JSON.as_bytes(),
        ),
    ));
    seeds.push((
        "config_loaders",
        "serve-flags".to_owned(),
        file(
            4,
            b"--prefix\0fleet/v1\0--connect\0tcp/127.0.0.1:7447\0--no-multicast-scouting\0--stale-after-ms\x00300",
        ),
    ));
    seeds
}
