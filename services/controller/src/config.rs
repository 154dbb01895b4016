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
    /// File of API tokens for writes, one `name:token` (or bare token) per line.
    #[arg(long, env = "CROSSWALK_API_TOKENS_FILE")]
    pub api_tokens_file: Option<PathBuf>,
    /// API tokens for writes, comma separated (`name:token,...`).
    #[arg(long, env = "CROSSWALK_API_TOKENS", hide_env_values = true)]
    pub api_tokens: Option<String>,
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
    pub control_period: Duration,
    pub max_vehicles: usize,
    pub forget_after: Duration,
    pub law_clock: crate::fleet::LawClock,
    pub instance_id: String,
    pub log_format: LogFormat,
    /// `None`: the HTTP API is off.
    pub http: Option<std::net::SocketAddr>,
    pub data_dir: PathBuf,
    pub api_tokens_file: Option<PathBuf>,
    pub api_tokens: Option<String>,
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
            control_period: Duration::from_secs_f64(1.0 / self.control_rate_hz),
            max_vehicles: self.max_vehicles,
            forget_after,
            law_clock: self.law_clock,
            instance_id,
            log_format: self.log_format,
            http,
            data_dir: self.data_dir,
            api_tokens_file: self.api_tokens_file,
            api_tokens: self.api_tokens,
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
            (&["--control-rate-hz", "0"][..], "control-rate-hz"),
            (&["--control-rate-hz", "NaN"][..], "control-rate-hz"),
            (&["--connect", "nowhere"][..], "connect"),
            (&["--instance-id", "a b"][..], "instance-id"),
            (&["--http", "localhost"][..], "http"),
        ] {
            assert_eq!(parse(args).unwrap_err().flag, flag, "{args:?}");
        }
        let shard = parse(&["--vehicles", "shard-a-$*", "--prefix", "fleet/a"]).unwrap();
        assert_eq!(shard.status_keyexpr(), "fleet/a/vehicle/shard-a-$*/status");
    }
}
