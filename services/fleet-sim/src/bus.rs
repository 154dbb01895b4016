//! The simulator's side of the bus: the Zenoh session, the controllers it finds there,
//! and the keys a simulated vehicle publishes and listens on.

use std::time::{Duration, Instant};

use clap::Args;
use serde::{Deserialize, Serialize};
use zenoh::{Session, Wait};

use crosswalk_bus::keys::DEFAULT_PREFIX;
use crosswalk_bus::wire::Perceived;
use crosswalk_bus::{ConfigError, KeySpace, SessionError, ZenohArgs, ZenohOptions};
use crosswalk_law::rule_table::StateCode;
use crosswalk_law::ControllerParams;
use crosswalk_proto as wire;

use crate::trial::Observation;

/// How the simulator joins the bus: the controller's Zenoh flags, and its prefix.
#[derive(Debug, Clone, Args)]
pub struct BusArgs {
    /// Key-expression prefix of every key (the controller's `--prefix`).
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// How long to wait for a controller to appear on the bus, s.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    pub controller_wait_s: f64,
}

/// The validated [`BusArgs`].
#[derive(Debug, Clone)]
pub struct BusOptions {
    pub keys: KeySpace,
    pub zenoh: ZenohOptions,
    pub controller_wait: Duration,
}

impl BusArgs {
    pub fn validate(self) -> Result<BusOptions, ConfigError> {
        let keys = KeySpace::new(self.prefix)
            .map_err(|bad| ConfigError::new("prefix", bad.to_string()))?;
        if !(self.controller_wait_s.is_finite() && (0.0..=600.0).contains(&self.controller_wait_s))
        {
            return Err(ConfigError::new(
                "controller-wait-s",
                format!("must be in [0, 600], got {}", self.controller_wait_s),
            ));
        }
        Ok(BusOptions {
            keys,
            zenoh: self.zenoh.validate()?,
            controller_wait: Duration::from_secs_f64(self.controller_wait_s),
        })
    }
}

/// Something the bus or the controller on it did not do.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error("zenoh: {0}")]
    Zenoh(#[source] zenoh::Error),
    #[error("events log: {0}")]
    Events(#[source] std::io::Error),
    #[error("no controller on {selector} within {waited:?}: start `crosswalk-controller serve` with the same --prefix and Zenoh endpoints")]
    NoController { selector: String, waited: Duration },
    #[error("controller {instance}: {message}")]
    Misconfigured { instance: String, message: String },
    #[error("vehicle {vehicle_id}: no command answered perception {sequence} within {waited:?}")]
    NoReply {
        vehicle_id: String,
        sequence: u64,
        waited: Duration,
    },
    #[error("vehicle {vehicle_id}: the controller answered perception {sequence} with FAIL_SAFE (it judged the input stale or invalid); a lock-step run needs --stale-after-ms well above the bus round trip")]
    FailSafe { vehicle_id: String, sequence: u64 },
    #[error("vehicle {vehicle_id}: the controller refused it, overloaded (its decisions lagged past --decision-lag-budget-ms); a lock-step run, which waits for every answer, needs a budget as long as its --stale-after-ms")]
    Refused { vehicle_id: String },
    #[error("a ROS 2 message: {0}")]
    Ros2Cdr(#[from] crosswalk_ros2::cdr::CdrError),
    #[error("the ROS 2 messages: {0}")]
    Ros2Types(#[from] crosswalk_ros2::msg::MsgError),
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    #[error("operator API {url}: {message}")]
    Api { url: String, message: String },
}

/// Opens the session with the same configuration rules as the controller.
pub fn open(options: &BusOptions) -> Result<Session, BusError> {
    let config = crosswalk_bus::zenoh_config(&options.zenoh)?;
    zenoh::open(config).wait().map_err(BusError::Zenoh)
}

/// What a controller says about itself on `<prefix>/controller/<id>/info`.
#[derive(Debug, Clone, Deserialize)]
pub struct ControllerInfo {
    pub instance_id: String,
    pub version: String,
    pub law_clock: String,
    pub vehicles: u64,
    pub rss_bytes: Option<u64>,
    /// The process's CPU time so far, s, and the perceptions it has applied: absent
    /// from a controller that does not say.
    #[serde(default)]
    pub cpu_seconds: Option<f64>,
    #[serde(default)]
    pub perceptions_applied: Option<u64>,
    pub params_revision: u64,
    pub params: ControllerParams,
    pub overridden_states: Vec<String>,
    /// Absent from a controller without the intake queue.
    #[serde(default)]
    pub decisions: Option<DecisionInfo>,
}

/// The controller's own-key perceptions since it started: how long they waited to be
/// decided (bucket bounds of its histogram), and what overload did to them.
#[derive(Debug, Clone, Copy, Default, Deserialize, Serialize, PartialEq)]
pub struct DecisionInfo {
    pub decided: u64,
    pub age_p50_le_us: Option<u64>,
    pub age_p99_le_us: Option<u64>,
    pub coalesced: u64,
    pub stale: u64,
    pub refused: u64,
    pub shed: u64,
    pub overloaded: bool,
}

/// The controllers alive on the bus (their liveliness tokens), waiting up to
/// `options.controller_wait` for the first.
pub fn find_controllers(session: &Session, options: &BusOptions) -> Result<Vec<String>, BusError> {
    let deadline = Instant::now() + options.controller_wait;
    let selector = options.keys.controllers();
    loop {
        let replies = session
            .liveliness()
            .get(&selector)
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(BusError::Zenoh)?;
        let mut found = Vec::new();
        while let Ok(reply) = replies.recv() {
            if let Ok(sample) = reply.result() {
                if let Some(id) = sample.key_expr().as_str().rsplit('/').next() {
                    found.push(id.to_owned());
                }
            }
        }
        if !found.is_empty() {
            found.sort();
            found.dedup();
            return Ok(found);
        }
        if Instant::now() >= deadline {
            return Err(BusError::NoController {
                selector: options.keys.controllers(),
                waited: options.controller_wait,
            });
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Asks one controller for its [`ControllerInfo`].
pub fn controller_info(
    session: &Session,
    keys: &KeySpace,
    instance: &str,
) -> Result<ControllerInfo, BusError> {
    let key = keys.info(instance);
    let replies = session
        .get(&key)
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(BusError::Zenoh)?;
    let misconfigured = |message: String| BusError::Misconfigured {
        instance: instance.to_owned(),
        message,
    };
    let reply = replies
        .recv()
        .map_err(|_| misconfigured(format!("no answer on {key}")))?;
    let sample = reply
        .result()
        .map_err(|e| misconfigured(format!("{key}: {:?}", e.payload().to_bytes())))?;
    serde_json::from_slice(&sample.payload().to_bytes())
        .map_err(|e| misconfigured(format!("{key}: not a controller's info: {e}")))
}

/// A simulated vehicle's perception publisher, on a declared key expression, so this
/// session resolves its route once rather than on every put. That is the sending side
/// only: the declaration does not reach the controller (Zenoh 1.10.2 peer to peer,
/// eclipse-zenoh/zenoh#2077), which declares the key itself to route it fast; see
/// [`declare_command_key`] for this side's share.
pub fn perception_publisher(
    session: &Session,
    keys: &KeySpace,
    vehicle_id: &str,
    congestion: zenoh::qos::CongestionControl,
) -> Result<zenoh::pubsub::Publisher<'static>, BusError> {
    let key = session
        .declare_keyexpr(keys.perception(vehicle_id))
        .wait()
        .map_err(BusError::Zenoh)?;
    session
        .declare_publisher(key)
        .priority(zenoh::qos::Priority::RealTime)
        .congestion_control(congestion)
        .wait()
        .map_err(BusError::Zenoh)
}

/// Declares a simulated vehicle's command key in this session, where its commands
/// arrive; keep it while the vehicle runs (dropping it undeclares it).
///
/// Zenoh 1.10.2, peer to peer, routes an arriving sample through the receiving
/// session's own resource for its key; the controller's declaration stays in the
/// controller's session. Without one here, every command would find no route cached and
/// be matched against every key under `<prefix>/vehicle` the session knows: per command
/// that grows with the fleet. Declared here, its route is computed once and kept.
pub fn declare_command_key(
    session: &Session,
    keys: &KeySpace,
    vehicle_id: &str,
) -> Result<zenoh::key_expr::KeyExpr<'static>, BusError> {
    session
        .declare_keyexpr(keys.command(vehicle_id))
        .wait()
        .map_err(BusError::Zenoh)
}

/// Every command key of the vehicles whose ids start with `id_prefix`.
pub fn command_keyexpr(keys: &KeySpace, id_prefix: &str) -> String {
    keys.command(&format!("{id_prefix}$*"))
}

/// A run's vehicle ids start with this: unique per process and start time, so a rerun
/// never meets the vehicles a controller still remembers from the last one.
pub fn run_nonce(kind: &str) -> String {
    let wall_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    format!("{kind}-{:x}-{:x}-", std::process::id(), wall_ns % (1 << 40))
}

/// The perception message for one observation.
pub fn perception(
    vehicle_id: &str,
    sequence: u64,
    observation: &Observation,
    state_code: StateCode,
) -> wire::Perception {
    let perceived = Perceived {
        stamp_ns: observation.stamp_ns,
        distance_to_stop_m: observation.distance_to_stop_m,
        speed_mps: observation.speed_mps,
        ego_lane: observation.ego_lane,
        road: observation.road,
        pedestrians: observation.pedestrians.as_slice(),
    };
    crosswalk_bus::wire::perception(vehicle_id, sequence, state_code, &perceived)
}

/// The controller's operator API, for a run that must set the parameters it studies.
#[derive(Debug, Clone)]
pub struct OperatorApi {
    pub url: String,
    pub token: Option<String>,
}

impl OperatorApi {
    fn error(&self, message: impl Into<String>) -> BusError {
        BusError::Api {
            url: self.url.clone(),
            message: message.into(),
        }
    }

    /// Replaces the controller's parameters (as an operator would) and returns the
    /// ones it had.
    pub fn put_params(&self, params: &ControllerParams) -> Result<ControllerParams, BusError> {
        let client = reqwest::blocking::Client::builder()
            .timeout(Duration::from_secs(10))
            .build()
            .map_err(|e| self.error(e.to_string()))?;
        let url = format!("{}/v1/params", self.url.trim_end_matches('/'));
        let previous: ControllerParams = client
            .get(&url)
            .send()
            .and_then(|r| r.error_for_status())
            .and_then(|r| r.json())
            .map_err(|e| self.error(format!("GET /v1/params: {e}")))?;
        let mut put = client.put(&url).json(params);
        if let Some(token) = &self.token {
            put = put.bearer_auth(token);
        }
        let response = put
            .send()
            .map_err(|e| self.error(format!("PUT /v1/params: {e}")))?;
        if !response.status().is_success() {
            let status = response.status();
            let body = response.text().unwrap_or_default();
            return Err(self.error(format!("PUT /v1/params: {status}: {body}")));
        }
        Ok(previous)
    }
}
