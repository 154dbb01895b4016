//! The controller service's configuration, parsed and validated in one place.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};
use crosswalk_bus::keys::{is_literal_chunk, is_vehicle_filter, KeySpace, DEFAULT_PREFIX};
use crosswalk_bus::{ConfigError, ZenohArgs, ZenohOptions};

/// `crosswalk-controller serve` flags.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Key-expression prefix of every key the service uses.
    #[arg(long, default_value = DEFAULT_PREFIX)]
    pub prefix: String,
    /// Which vehicle ids this instance controls: one key-expression chunk, e.g. `*`
    /// (all) or `shard-a-$*` (ids starting `shard-a-`), so a fleet shards across instances.
    #[arg(long, default_value = "*")]
    pub vehicles: String,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
    /// Without a fresh valid perception for this long a vehicle is in FAIL_SAFE, ms.
    #[arg(long, default_value_t = 200)]
    pub stale_after_ms: u64,
    /// How long a vehicle may apply a command before its fallback takes over, ms: each
    /// command's `valid_until_ns` is this far ahead on the vehicle's clock.
    #[arg(long, default_value_t = 200)]
    pub command_horizon_ms: u64,
    /// A perception on a vehicle's own key that waited this long to be decided puts the
    /// controller in overload: vehicles it does not serve yet are refused until the
    /// wait is back under half of it, ms.
    #[arg(long, default_value_t = 25)]
    pub decision_lag_budget_ms: u64,
    /// Rate at which the watchdog runs and fail-safe commands flow, Hz.
    #[arg(long, default_value_t = 50.0)]
    pub control_rate_hz: f64,
    /// Most vehicles this instance tracks.
    #[arg(long, default_value_t = 20_000)]
    pub max_vehicles: usize,
    /// A vehicle silent this long is forgotten and its fail-safe commands stop, s.
    #[arg(long, default_value_t = 60)]
    pub forget_after_s: u64,
    /// Whose clock the law runs on: `local` (the controller's, for vehicles on the road)
    /// or `perception` (each perception's `stamp_ns`, for simulation and log replay).
    #[arg(long, value_enum, default_value = "local")]
    pub law_clock: crate::fleet::LawClock,
    /// The perceptions' `stamp_ns` are the instants they describe, in ns since the Unix
    /// epoch on a clock synchronised with this host's (PTP, NTP): the law is given each
    /// one's age at receipt and predicts the vehicle forward by it (SPEC section 5.9).
    /// Without it a perception counts as fresh when it arrives.
    #[arg(long)]
    pub perception_age_from_stamps: bool,
    /// Name of this instance in its liveliness token (default: host name and process id).
    #[arg(long)]
    pub instance_id: Option<String>,
    /// Log format.
    #[arg(long, value_enum, default_value = "text")]
    pub log_format: LogFormat,
    /// Address of the operator HTTP API, or `off`.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: String,
    /// Where the rules, parameters and audit log are kept (SQLite).
    #[arg(long, default_value = "crosswalk-data")]
    pub data_dir: PathBuf,
    /// File of API tokens, one `name:scopes:token`, `name:token` (every scope)
    /// or bare token per line.
    #[arg(long, env = "CROSSWALK_API_TOKENS_FILE")]
    pub api_tokens_file: Option<PathBuf>,
    /// API tokens, comma separated (`name:scopes:token,name:token,...`).
    #[arg(long, env = "CROSSWALK_API_TOKENS", hide_env_values = true)]
    pub api_tokens: Option<String>,
    /// Serve the operator API over TLS with this certificate chain (PEM, the server's
    /// certificate first); needs --api-tls-key. Read again on SIGHUP.
    #[arg(long, requires = "api_tls_key")]
    pub api_tls_cert: Option<PathBuf>,
    /// The private key of --api-tls-cert (PEM: PKCS #8, PKCS #1 or SEC 1).
    #[arg(long, requires = "api_tls_cert")]
    pub api_tls_key: Option<PathBuf>,
    /// Reading the vehicles, rules, parameters and metrics needs a token with the `read`
    /// scope (health, readiness and the API document stay open for probes).
    #[arg(long)]
    pub api_reads_need_token: bool,
    /// The fleet registry the router's access control is made from (`acl --fleet`): with
    /// it, a batch is answered only for the vehicles its gateway speaks for (the ids
    /// under the gateway's `vehicle_prefixes`), which the router cannot check because the
    /// ids are inside the message. Read again on SIGHUP.
    #[arg(long, env = "CROSSWALK_FLEET_REGISTRY")]
    pub fleet_registry: Option<PathBuf>,
    #[command(flatten)]
    pub ros2: Ros2Args,
}

/// The ROS 2 distribution the rmw_zenoh interface speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Ros2Distro {
    /// Humble: no type hash in the keys.
    Humble,
    /// Jazzy and later: REP-2016 type hashes in the keys.
    Jazzy,
}

impl From<Ros2Distro> for crosswalk_ros2::rmw::Distro {
    fn from(distro: Ros2Distro) -> Self {
        match distro {
            Ros2Distro::Humble => crosswalk_ros2::rmw::Distro::Humble,
            Ros2Distro::Jazzy => crosswalk_ros2::rmw::Distro::Jazzy,
        }
    }
}

/// `serve`'s ROS 2 flags: the same fleet, for ROS 2 nodes on rmw_zenoh and for DDS topics
/// that zenoh-bridge-ros2dds puts on Zenoh.
#[derive(Debug, Clone, Args)]
pub struct Ros2Args {
    /// Serve ROS 2 nodes on rmw_zenoh too: `jazzy` (Jazzy and later) or `humble`.
    #[arg(long, value_enum)]
    pub ros2: Option<Ros2Distro>,
    /// The ROS 2 domain of the rmw_zenoh interface.
    #[arg(long, env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub ros2_domain: u32,
    /// Serve DDS topics bridged by zenoh-bridge-ros2dds too, under the bridge's
    /// `namespace` option (`/` for none).
    #[arg(long)]
    pub ros2_bridge_namespace: Option<String>,
    /// The vehicle whose ROS 2 topics have no namespace (`/crosswalk/perception`): a
    /// stack that is one vehicle. Without it, the namespace names the vehicle.
    #[arg(long)]
    pub ros2_vehicle: Option<String>,
}

/// The validated [`Ros2Args`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Ros2Options {
    /// The rmw_zenoh interface, if on.
    pub rmw: Option<crosswalk_ros2::rmw::Distro>,
    pub domain: u32,
    /// The zenoh-bridge-ros2dds interface, if on: its namespace (empty for none).
    pub bridge_namespace: Option<String>,
    pub root_vehicle: Option<String>,
}

impl Ros2Options {
    pub fn enabled(&self) -> bool {
        self.rmw.is_some() || self.bridge_namespace.is_some()
    }
}

/// ROS 2's largest domain id that maps to valid DDS ports (REP-2000's range).
const MAX_ROS2_DOMAIN: u32 = 232;

impl Ros2Args {
    pub fn validate(self) -> Result<Ros2Options, ConfigError> {
        if self.ros2_domain > MAX_ROS2_DOMAIN {
            return Err(error(
                "ros2-domain",
                format!(
                    "{} is not a ROS 2 domain (0 to {MAX_ROS2_DOMAIN})",
                    self.ros2_domain
                ),
            ));
        }
        let bridge_namespace = match self.ros2_bridge_namespace {
            None => None,
            Some(namespace) => {
                let trimmed = namespace.trim_matches('/');
                if !trimmed.is_empty() && !trimmed.split('/').all(is_literal_chunk) {
                    return Err(error(
                        "ros2-bridge-namespace",
                        format!("{namespace:?} is not a ROS 2 namespace like / or /robot_a"),
                    ));
                }
                Some(trimmed.to_owned())
            }
        };
        if let Some(vehicle) = &self.ros2_vehicle {
            if !crosswalk_bus::keys::is_vehicle_id(vehicle) {
                return Err(error(
                    "ros2-vehicle",
                    format!("{vehicle:?} is not a vehicle id (one key chunk, at most 128 bytes)"),
                ));
            }
            if self.ros2.is_none() && bridge_namespace.is_none() {
                return Err(error(
                    "ros2-vehicle",
                    "needs --ros2 or --ros2-bridge-namespace",
                ));
            }
        }
        Ok(Ros2Options {
            rmw: self.ros2.map(Into::into),
            domain: self.ros2_domain,
            bridge_namespace,
            root_vehicle: self.ros2_vehicle,
        })
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    Text,
    Json,
}

fn error(flag: &'static str, message: impl Into<String>) -> ConfigError {
    ConfigError::new(flag, message)
}

/// The validated configuration.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub keys: KeySpace,
    /// The vehicle ids this instance serves: one key-expression chunk.
    pub vehicles: String,
    pub zenoh: ZenohOptions,
    pub stale_after: Duration,
    pub command_horizon: Duration,
    pub decision_lag_budget: Duration,
    pub control_period: Duration,
    pub max_vehicles: usize,
    pub forget_after: Duration,
    pub law_clock: crate::fleet::LawClock,
    pub perception_age_from_stamps: bool,
    pub instance_id: String,
    pub log_format: LogFormat,
    /// `None`: the HTTP API is off.
    pub http: Option<std::net::SocketAddr>,
    pub data_dir: PathBuf,
    pub api_tokens_file: Option<PathBuf>,
    pub api_tokens: Option<String>,
    pub api_reads_need_token: bool,
    /// The API's certificate chain and key files: `None`, plain HTTP.
    pub api_tls: Option<(PathBuf, PathBuf)>,
    pub fleet_registry: Option<PathBuf>,
    pub ros2: Ros2Options,
}

impl ServeArgs {
    pub fn validate(self) -> Result<ServiceConfig, ConfigError> {
        let keys = KeySpace::new(self.prefix).map_err(|bad| error("prefix", bad.to_string()))?;
        if !is_vehicle_filter(&self.vehicles) {
            return Err(error(
                "vehicles",
                format!("{:?} is not one key-expression chunk (use *, an id, or a pattern with $* like shard-a-$*)", self.vehicles),
            ));
        }
        if !(self.stale_after_ms >= 10 && self.stale_after_ms <= 60_000) {
            return Err(error("stale-after-ms", "must be between 10 and 60000"));
        }
        if !(20..=10_000).contains(&self.command_horizon_ms) {
            return Err(error("command-horizon-ms", "must be between 20 and 10000"));
        }
        if !(1..=self.stale_after_ms).contains(&self.decision_lag_budget_ms) {
            return Err(error(
                "decision-lag-budget-ms",
                "must be between 1 and --stale-after-ms",
            ));
        }
        if !(self.control_rate_hz.is_finite() && (1.0..=1000.0).contains(&self.control_rate_hz)) {
            return Err(error("control-rate-hz", "must be between 1 and 1000"));
        }
        if self.max_vehicles == 0 || self.max_vehicles > 1_000_000 {
            return Err(error("max-vehicles", "must be between 1 and 1000000"));
        }
        if self.forget_after_s == 0 || self.forget_after_s > 86_400 {
            return Err(error("forget-after-s", "must be between 1 and 86400"));
        }
        let stale_after = Duration::from_millis(self.stale_after_ms);
        let forget_after = Duration::from_secs(self.forget_after_s);
        if forget_after <= stale_after {
            return Err(error(
                "forget-after-s",
                "must be longer than --stale-after-ms",
            ));
        }
        let zenoh = self.zenoh.validate()?;
        let ros2 = self.ros2.validate()?;
        let http = match self.http.as_str() {
            "off" => None,
            text => Some(text.parse().map_err(|_| {
                error(
                    "http",
                    format!("{text:?} is not an address like 127.0.0.1:8080 (or off)"),
                )
            })?),
        };
        let instance_id = match self.instance_id {
            Some(id) if !is_literal_chunk(&id) => {
                return Err(error(
                    "instance-id",
                    format!("{id:?} is not a key-expression chunk"),
                ));
            }
            Some(id) => id,
            None => default_instance_id(),
        };
        Ok(ServiceConfig {
            keys,
            vehicles: self.vehicles,
            zenoh,
            stale_after,
            command_horizon: Duration::from_millis(self.command_horizon_ms),
            decision_lag_budget: Duration::from_millis(self.decision_lag_budget_ms),
            control_period: Duration::from_secs_f64(1.0 / self.control_rate_hz),
            max_vehicles: self.max_vehicles,
            forget_after,
            law_clock: self.law_clock,
            perception_age_from_stamps: self.perception_age_from_stamps,
            instance_id,
            log_format: self.log_format,
            http,
            data_dir: self.data_dir,
            api_tokens_file: self.api_tokens_file,
            api_tokens: self.api_tokens,
            api_reads_need_token: self.api_reads_need_token,
            api_tls: self.api_tls_cert.zip(self.api_tls_key),
            fleet_registry: self.fleet_registry,
            ros2,
        })
    }
}

fn default_instance_id() -> String {
    let host = std::fs::read_to_string("/etc/hostname")
        .ok()
        .map(|h| h.trim().to_owned())
        .filter(|h| is_literal_chunk(h))
        .unwrap_or_else(|| "controller".to_owned());
    format!("{host}-{}", std::process::id())
}

impl ServiceConfig {
    /// Every perception key this instance serves.
    pub fn perception_keyexpr(&self) -> String {
        self.keys.perception(&self.vehicles)
    }

    /// Every status key this instance answers.
    pub fn status_keyexpr(&self) -> String {
        self.keys.status(&self.vehicles)
    }

    /// Every batch this instance serves: the source id is filtered like a vehicle id, so
    /// a sharded fleet's gateway names its batches after the shard.
    pub fn batch_keyexpr(&self) -> String {
        self.keys.batch_perception(&self.vehicles)
    }

    /// This instance's liveliness token.
    pub fn liveliness_key(&self) -> String {
        self.keys.controller(&self.instance_id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    fn parse(args: &[&str]) -> Result<ServiceConfig, ConfigError> {
        let mut all = vec!["test"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all).unwrap().serve.validate()
    }

    #[test]
    fn defaults_are_a_working_configuration() {
        let config = parse(&["--instance-id", "c1"]).unwrap();
        assert_eq!(
            config.perception_keyexpr(),
            "crosswalk/v1/vehicle/*/perception"
        );
        assert_eq!(config.batch_keyexpr(), "crosswalk/v1/batch/*/perception");
        assert_eq!(config.liveliness_key(), "crosswalk/v1/controller/c1");
        assert_eq!(config.stale_after, Duration::from_millis(200));
        assert_eq!(config.control_period, Duration::from_millis(20));
        assert_eq!(config.decision_lag_budget, Duration::from_millis(25));
        assert!(config.zenoh.multicast_scouting);
    }

    #[test]
    fn bad_values_name_their_flag() {
        for (args, flag) in [
            (&["--prefix", "a//b"][..], "prefix"),
            (&["--prefix", "a/*"][..], "prefix"),
            (&["--vehicles", "a/b"][..], "vehicles"),
            (&["--vehicles", "**"][..], "vehicles"),
            (&["--stale-after-ms", "1"][..], "stale-after-ms"),
            (
                &["--decision-lag-budget-ms", "0"][..],
                "decision-lag-budget-ms",
            ),
            (
                &["--decision-lag-budget-ms", "300"][..],
                "decision-lag-budget-ms",
            ),
            (&["--control-rate-hz", "0"][..], "control-rate-hz"),
            (&["--control-rate-hz", "NaN"][..], "control-rate-hz"),
            (&["--connect", "nowhere"][..], "connect"),
            (&["--instance-id", "a b"][..], "instance-id"),
            (&["--http", "localhost"][..], "http"),
            (&["--ros2-domain", "233"][..], "ros2-domain"),
            (
                &["--ros2", "jazzy", "--ros2-vehicle", "a/b"][..],
                "ros2-vehicle",
            ),
            (&["--ros2-vehicle", "car_1"][..], "ros2-vehicle"),
            (
                &["--ros2-bridge-namespace", "/a b"][..],
                "ros2-bridge-namespace",
            ),
        ] {
            assert_eq!(parse(args).unwrap_err().flag, flag, "{args:?}");
        }
        let ros2 = parse(&[
            "--ros2",
            "humble",
            "--ros2-domain",
            "7",
            "--ros2-bridge-namespace",
            "/robot_a/",
            "--ros2-vehicle",
            "car_1",
        ])
        .unwrap()
        .ros2;
        assert_eq!(ros2.rmw, Some(crosswalk_ros2::rmw::Distro::Humble));
        assert_eq!(ros2.domain, 7);
        assert_eq!(ros2.bridge_namespace.as_deref(), Some("robot_a"));
        assert_eq!(ros2.root_vehicle.as_deref(), Some("car_1"));
        assert!(!parse(&[]).unwrap().ros2.enabled());
        let shard = parse(&["--vehicles", "shard-a-$*", "--prefix", "fleet/a"]).unwrap();
        assert_eq!(shard.status_keyexpr(), "fleet/a/vehicle/shard-a-$*/status");
    }
}
