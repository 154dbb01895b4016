//! The simulator's side of the bus: the Zenoh session, the controllers it finds there,
//! and the wire form of what a simulated vehicle perceives and is told.

use std::time::{Duration, Instant};

use clap::Args;
use serde::Deserialize;
use zenoh::{Session, Wait};

use crosswalk_controller::config::{ConfigError, ZenohArgs, ZenohOptions};
use crosswalk_controller::law::{ControllerParams, Mode};
use crosswalk_controller::rule_table::StateCode;
use crosswalk_proto as wire;

use crate::trial::Observation;

/// How the simulator joins the bus: the controller's Zenoh flags, and its prefix.
#[derive(Debug, Clone, Args)]
pub struct BusArgs {
    /// Key-expression prefix of every key (the controller's `--prefix`).
    #[arg(long, default_value = "crosswalk/v1")]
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
    pub prefix: String,
    pub zenoh: ZenohOptions,
    pub controller_wait: Duration,
}

impl BusArgs {
    pub fn validate(self) -> Result<BusOptions, ConfigError> {
        crosswalk_controller::config::check_prefix(&self.prefix)?;
        if !(self.controller_wait_s.is_finite() && (0.0..=600.0).contains(&self.controller_wait_s))
        {
            return Err(ConfigError {
                flag: "controller-wait-s",
                message: format!("must be in [0, 600], got {}", self.controller_wait_s),
            });
        }
        Ok(BusOptions {
            prefix: self.prefix,
            zenoh: self.zenoh.validate()?,
            controller_wait: Duration::from_secs_f64(self.controller_wait_s),
        })
    }
}

/// Something the bus or the controller on it did not do.
#[derive(Debug, thiserror::Error)]
pub enum BusError {
    #[error("zenoh: {0}")]
    Zenoh(String),
    #[error("events log: {0}")]
    Events(String),
    #[error("no controller on {prefix}/controller/* within {waited:?}: start `crosswalk-controller serve` with the same --prefix and Zenoh endpoints")]
    NoController { prefix: String, waited: Duration },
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
    #[error("operator API {url}: {message}")]
    Api { url: String, message: String },
}

pub fn zenoh_error(err: zenoh::Error) -> BusError {
    BusError::Zenoh(err.to_string())
}

/// Opens the session with the same configuration rules as the controller.
pub fn open(options: &BusOptions) -> Result<Session, BusError> {
    let config = crosswalk_controller::bus::zenoh_config(&options.zenoh)
        .map_err(|e| BusError::Zenoh(e.to_string()))?;
    zenoh::open(config).wait().map_err(zenoh_error)
}

/// What a controller says about itself on `<prefix>/controller/<id>/info`.
#[derive(Debug, Clone, Deserialize)]
pub struct ControllerInfo {
    pub instance_id: String,
    pub version: String,
    pub law_clock: String,
    pub vehicles: u64,
    pub rss_bytes: Option<u64>,
    pub params_revision: u64,
    pub params: ControllerParams,
    pub overridden_states: Vec<String>,
}

/// The controllers alive on the bus (their liveliness tokens), waiting up to
/// `options.controller_wait` for the first.
pub fn find_controllers(session: &Session, options: &BusOptions) -> Result<Vec<String>, BusError> {
    let deadline = Instant::now() + options.controller_wait;
    let selector = format!("{}/controller/*", options.prefix);
    loop {
        let replies = session
            .liveliness()
            .get(&selector)
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(zenoh_error)?;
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
                prefix: options.prefix.clone(),
                waited: options.controller_wait,
            });
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Asks one controller for its [`ControllerInfo`].
pub fn controller_info(
    session: &Session,
    prefix: &str,
    instance: &str,
) -> Result<ControllerInfo, BusError> {
    let key = format!("{prefix}/controller/{instance}/info");
    let replies = session
        .get(&key)
        .timeout(Duration::from_secs(5))
        .wait()
        .map_err(zenoh_error)?;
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

pub fn perception_key(prefix: &str, vehicle_id: &str) -> String {
    format!("{prefix}/vehicle/{vehicle_id}/perception")
}

/// A simulated vehicle's perception publisher, on a declared key expression, so this
/// session resolves its route once rather than on every put. That is the sending side
/// only: the declaration does not reach the controller (Zenoh 1.10.2 peer to peer,
/// eclipse-zenoh/zenoh#2077), which declares the key itself to route it fast; see
/// [`declare_command_key`] for this side's share.
pub fn perception_publisher(
    session: &Session,
    prefix: &str,
    vehicle_id: &str,
    congestion: zenoh::qos::CongestionControl,
) -> Result<zenoh::pubsub::Publisher<'static>, BusError> {
    let key = session
        .declare_keyexpr(perception_key(prefix, vehicle_id))
        .wait()
        .map_err(zenoh_error)?;
    session
        .declare_publisher(key)
        .priority(zenoh::qos::Priority::RealTime)
        .congestion_control(congestion)
        .wait()
        .map_err(zenoh_error)
}

pub fn command_key(prefix: &str, vehicle_id: &str) -> String {
    format!("{prefix}/vehicle/{vehicle_id}/command")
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
    prefix: &str,
    vehicle_id: &str,
) -> Result<zenoh::key_expr::KeyExpr<'static>, BusError> {
    session
        .declare_keyexpr(command_key(prefix, vehicle_id))
        .wait()
        .map_err(zenoh_error)
}

/// Where a batch source puts its `PerceptionBatch`es.
pub fn batch_perception_key(prefix: &str, source_id: &str) -> String {
    format!("{prefix}/batch/{source_id}/perception")
}

/// Where the controller answers a batch source with `CommandBatch`es.
pub fn batch_command_key(prefix: &str, source_id: &str) -> String {
    format!("{prefix}/batch/{source_id}/command")
}

/// Every command key of the vehicles whose ids start with `id_prefix`.
pub fn command_keyexpr(prefix: &str, id_prefix: &str) -> String {
    format!("{prefix}/vehicle/{id_prefix}$*/command")
}

/// The vehicle id in a command key.
pub fn vehicle_id_of<'k>(prefix: &str, key: &'k str) -> Option<&'k str> {
    key.strip_prefix(prefix)?
        .strip_prefix("/vehicle/")?
        .strip_suffix("/command")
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
    wire::Perception {
        vehicle_id: vehicle_id.to_owned(),
        sequence,
        stamp_ns: observation.stamp_ns,
        distance_to_stop_m: observation.distance_to_stop_m,
        speed_mps: observation.speed_mps,
        lane: u32::from(observation.ego_lane),
        road: Some(wire::RoadGeometry {
            lanes: u32::from(observation.road.lanes),
            lane_width_m: observation.road.lane_width_m,
            crosswalk_width_m: observation.road.crosswalk_width_m,
        }),
        state_code: state_code.as_str().to_owned(),
        pedestrians: observation
            .pedestrian
            .iter()
            .map(|p| wire::PedestrianTrack {
                id: p.id,
                lateral_position_m: p.lateral_position_m,
                lateral_velocity_mps: p.lateral_velocity_mps,
            })
            .collect(),
    }
}

/// The law's mode for a wire mode (`None`: unspecified or unknown).
pub fn law_mode(mode: wire::Mode) -> Option<Mode> {
    match mode {
        wire::Mode::Driving => Some(Mode::Driving),
        wire::Mode::Yielding => Some(Mode::Yielding),
        wire::Mode::HardBraking => Some(Mode::HardBraking),
        wire::Mode::SpeedUp => Some(Mode::SpeedUp),
        wire::Mode::FailSafe => Some(Mode::FailSafe),
        wire::Mode::Unspecified => None,
    }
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
