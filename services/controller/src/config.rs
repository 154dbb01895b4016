//! The controller service's configuration, parsed and validated in one place.

use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};

/// Zenoh session role.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ZenohMode {
    Peer,
    Client,
    Router,
}

impl ZenohMode {
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// How to join the Zenoh network: the same flags for every crosswalk process.
#[derive(Debug, Clone, Args)]
pub struct ZenohArgs {
    /// Zenoh configuration file (JSON5), as for any Zenoh application.
    #[arg(long, env = "ZENOH_CONFIG")]
    pub zenoh_config: Option<PathBuf>,
    /// Zenoh endpoint to connect to (repeatable), e.g. `tcp/127.0.0.1:7447`.
    #[arg(long)]
    pub connect: Vec<String>,
    /// Zenoh endpoint to listen on (repeatable).
    #[arg(long)]
    pub listen: Vec<String>,
    /// Zenoh mode (overrides the file).
    #[arg(long, value_enum)]
    pub mode: Option<ZenohMode>,
    /// Disable Zenoh multicast scouting (tests and explicit deployments).
    #[arg(long)]
    pub no_multicast_scouting: bool,
    /// User name for Zenoh user/password authentication (the router's ACL grants by it).
    #[arg(long, env = "CROSSWALK_ZENOH_USER", requires = "zenoh_password_file")]
    pub zenoh_user: Option<String>,
    /// File holding the Zenoh password (a mounted secret): its first line, trimmed.
    #[arg(long, env = "CROSSWALK_ZENOH_PASSWORD_FILE", requires = "zenoh_user")]
    pub zenoh_password_file: Option<PathBuf>,
}

/// A password read from a file: kept out of `Debug` output and logs.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl std::fmt::Debug for Secret {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Secret(..)")
    }
}

/// Zenoh user/password credentials.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZenohCredentials {
    pub user: String,
    pub password: Secret,
}

/// The validated Zenoh flags.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ZenohOptions {
    pub zenoh_config: Option<PathBuf>,
    pub connect: Vec<String>,
    pub listen: Vec<String>,
    pub mode: Option<ZenohMode>,
    pub multicast_scouting: bool,
    pub credentials: Option<ZenohCredentials>,
}

fn read_password(path: &std::path::Path) -> Result<Secret, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| error("zenoh-password-file", format!("{}: {e}", path.display())))?;
    let password = text.lines().next().unwrap_or("").trim();
    if password.is_empty() {
        return Err(error(
            "zenoh-password-file",
            format!("{}: the first line is empty", path.display()),
        ));
    }
    Ok(Secret(password.to_owned()))
}

impl ZenohArgs {
    pub fn validate(self) -> Result<ZenohOptions, ConfigError> {
        for (flag, endpoints) in [("connect", &self.connect), ("listen", &self.listen)] {
            if let Some(bad) = endpoints
                .iter()
                .find(|e| !e.contains('/') || e.chars().any(char::is_whitespace))
            {
                return Err(error(
                    flag,
                    format!("{bad:?} is not a Zenoh endpoint like tcp/127.0.0.1:7447"),
                ));
            }
        }
        let credentials = match (self.zenoh_user, self.zenoh_password_file) {
            (None, None) => None,
            (Some(user), Some(path)) => {
                if user.is_empty() || user.contains(':') || user.chars().any(char::is_whitespace) {
                    return Err(error(
                        "zenoh-user",
                        format!("{user:?}: a user name is non-empty, without ':' or spaces"),
                    ));
                }
                Some(ZenohCredentials {
                    user,
                    password: read_password(&path)?,
                })
            }
            (Some(_), None) => {
                return Err(error(
                    "zenoh-password-file",
                    "--zenoh-user needs a password file",
                ))
            }
            (None, Some(_)) => {
                return Err(error(
                    "zenoh-user",
                    "--zenoh-password-file needs a user name",
                ))
            }
        };
        Ok(ZenohOptions {
            zenoh_config: self.zenoh_config,
            connect: self.connect,
            listen: self.listen,
            mode: self.mode,
            multicast_scouting: !self.no_multicast_scouting,
            credentials,
        })
    }
}

/// `crosswalk-controller serve` flags.
#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Key-expression prefix of every key the service uses.
    #[arg(long, default_value = "crosswalk/v1")]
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

/// A configuration value that cannot work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--{flag}: {message}")]
pub struct ConfigError {
    pub flag: &'static str,
    pub message: String,
}

fn error(flag: &'static str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        flag,
        message: message.into(),
    }
}

/// The validated configuration.
#[derive(Debug, Clone)]
pub struct ServiceConfig {
    pub prefix: String,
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

/// Characters a key-expression chunk may not hold literally (Zenoh reserves them).
fn bad_chunk_char(c: char) -> bool {
    matches!(c, '/' | '#' | '?' | '[' | ']') || c.is_whitespace() || c.is_control()
}

/// `--prefix` must be a key expression of literal chunks: every crosswalk process checks
/// it the same way.
pub fn check_prefix(prefix: &str) -> Result<(), ConfigError> {
    let chunks: Vec<&str> = prefix.split('/').collect();
    if prefix.is_empty()
        || chunks
            .iter()
            .any(|c| c.is_empty() || c.contains(['*', '$']) || c.chars().any(bad_chunk_char))
    {
        return Err(error(
            "prefix",
            format!("{prefix:?} is not a key expression of literal chunks (like crosswalk/v1)"),
        ));
    }
    Ok(())
}

fn check_vehicle_filter(filter: &str) -> Result<(), ConfigError> {
    let ok = !filter.is_empty()
        && !filter.chars().any(bad_chunk_char)
        && !filter.contains("**")
        && (filter == "*" || !filter.replace("$*", "").contains(['*', '$']));
    if ok {
        Ok(())
    } else {
        Err(error(
            "vehicles",
            format!("{filter:?} is not one key-expression chunk (use *, an id, or a pattern with $* like shard-a-$*)"),
        ))
    }
}

impl ServeArgs {
    pub fn validate(self) -> Result<ServiceConfig, ConfigError> {
        check_prefix(&self.prefix)?;
        check_vehicle_filter(&self.vehicles)?;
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
            Some(id)
                if id.is_empty() || id.chars().any(bad_chunk_char) || id.contains(['*', '$']) =>
            {
                return Err(error(
                    "instance-id",
                    format!("{id:?} is not a key-expression chunk"),
                ));
            }
            Some(id) => id,
            None => default_instance_id(),
        };
        Ok(ServiceConfig {
            prefix: self.prefix,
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
        .filter(|h| !h.is_empty() && !h.chars().any(bad_chunk_char) && !h.contains(['*', '$']))
        .unwrap_or_else(|| "controller".to_owned());
    format!("{host}-{}", std::process::id())
}

impl ServiceConfig {
    pub fn perception_keyexpr(&self) -> String {
        format!("{}/vehicle/{}/perception", self.prefix, self.vehicles)
    }

    pub fn status_keyexpr(&self) -> String {
        format!("{}/vehicle/{}/status", self.prefix, self.vehicles)
    }

    /// One vehicle's perception key: what [`Self::perception_keyexpr`] matches.
    pub fn perception_key(&self, vehicle_id: &str) -> String {
        format!("{}/vehicle/{vehicle_id}/perception", self.prefix)
    }

    pub fn command_key(&self, vehicle_id: &str) -> String {
        format!("{}/vehicle/{vehicle_id}/command", self.prefix)
    }

    pub fn mode_key(&self, vehicle_id: &str) -> String {
        format!("{}/vehicle/{vehicle_id}/mode", self.prefix)
    }

    /// What a batch source publishes on: a [`crosswalk_proto::PerceptionBatch`] per
    /// message. The source id is filtered like a vehicle id, so a sharded fleet's
    /// gateway names its batches after the shard.
    pub fn batch_keyexpr(&self) -> String {
        format!("{}/batch/{}/perception", self.prefix, self.vehicles)
    }

    pub fn batch_perception_key(&self, source_id: &str) -> String {
        format!("{}/batch/{source_id}/perception", self.prefix)
    }

    pub fn batch_command_key(&self, source_id: &str) -> String {
        format!("{}/batch/{source_id}/command", self.prefix)
    }

    /// The source id in a batch key of this prefix.
    pub fn batch_source_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/batch/")?;
        let (id, _) = rest.split_once('/')?;
        (!id.is_empty()).then_some(id)
    }

    pub fn liveliness_key(&self) -> String {
        format!("{}/controller/{}", self.prefix, self.instance_id)
    }

    /// Echoes every payload put here back on [`Self::pong_key`], untouched: the raw
    /// round trip a load test compares the controller's latency with.
    pub fn ping_key(&self) -> String {
        format!("{}/ping", self.liveliness_key())
    }

    pub fn pong_key(&self) -> String {
        format!("{}/pong", self.liveliness_key())
    }

    /// Queryable: this instance's version, law clock, parameters, vehicles and memory.
    pub fn info_key(&self) -> String {
        format!("{}/info", self.liveliness_key())
    }

    /// The vehicle id in a perception or status key of this prefix.
    pub fn vehicle_id_of<'k>(&self, key: &'k str) -> Option<&'k str> {
        let rest = key.strip_prefix(&self.prefix)?.strip_prefix("/vehicle/")?;
        let (id, _) = rest.split_once('/')?;
        (!id.is_empty()).then_some(id)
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
        assert_eq!(config.command_key("v7"), "crosswalk/v1/vehicle/v7/command");
        assert_eq!(
            config.perception_key("v7"),
            "crosswalk/v1/vehicle/v7/perception"
        );
        assert_eq!(config.liveliness_key(), "crosswalk/v1/controller/c1");
        assert_eq!(config.stale_after, Duration::from_millis(200));
        assert_eq!(config.control_period, Duration::from_millis(20));
        assert!(config.zenoh.multicast_scouting);
        assert_eq!(
            config.vehicle_id_of("crosswalk/v1/vehicle/v7/perception"),
            Some("v7")
        );
        assert_eq!(config.vehicle_id_of("other/vehicle/v7/perception"), None);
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
        assert!(parse(&["--vehicles", "shard-a-$*"]).is_ok());
    }
}
