//! How a crosswalk process joins the Zenoh network: the same flags for every one of
//! them, and the Zenoh configuration they make.
//!
//! As for any Zenoh application, the integrator's JSON5 file (`--zenoh-config` or
//! `ZENOH_CONFIG`) is the base, and the command line overrides it: `--connect`,
//! `--listen`, `--mode`, `--no-multicast-scouting`, and the user and password the
//! router's access control identifies the process by.

use std::path::{Path, PathBuf};

use clap::{Args, ValueEnum};
use zenoh::qos::Priority;
use zenoh::Config;

/// A flag whose value cannot work, named as on the command line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("--{flag}: {message}")]
pub struct ConfigError {
    pub flag: &'static str,
    pub message: String,
}

impl ConfigError {
    pub fn new(flag: &'static str, message: impl Into<String>) -> ConfigError {
        ConfigError {
            flag,
            message: message.into(),
        }
    }
}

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

impl ZenohOptions {
    /// No file, no endpoints, multicast scouting on: Zenoh's own defaults.
    pub fn zenoh_defaults() -> ZenohOptions {
        ZenohOptions {
            zenoh_config: None,
            connect: Vec::new(),
            listen: Vec::new(),
            mode: None,
            multicast_scouting: true,
            credentials: None,
        }
    }
}

fn read_password(path: &Path) -> Result<Secret, ConfigError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| ConfigError::new("zenoh-password-file", format!("{}: {e}", path.display())))?;
    let password = text.lines().next().unwrap_or("").trim();
    if password.is_empty() {
        return Err(ConfigError::new(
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
                return Err(ConfigError::new(
                    flag,
                    format!("{bad:?} is not a Zenoh endpoint like tcp/127.0.0.1:7447"),
                ));
            }
        }
        let credentials = match (self.zenoh_user, self.zenoh_password_file) {
            (None, None) => None,
            (Some(user), Some(path)) => {
                if user.is_empty() || user.contains(':') || user.chars().any(char::is_whitespace) {
                    return Err(ConfigError::new(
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
                return Err(ConfigError::new(
                    "zenoh-password-file",
                    "--zenoh-user needs a password file",
                ))
            }
            (None, Some(_)) => {
                return Err(ConfigError::new(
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

/// A Zenoh configuration that could not be made.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error("zenoh configuration {}: {source}", path.display())]
    File {
        path: PathBuf,
        #[source]
        source: zenoh::Error,
    },
    #[error("zenoh configuration, {key}: {source}")]
    Setting {
        key: &'static str,
        #[source]
        source: zenoh::Error,
    },
}

/// The priority of a batch source's answers (`CommandBatch`), dropped on congestion like
/// a vehicle's own command but not in its queue.
///
/// A batch's answers go out as back-to-back messages of up to 32 KiB, and Zenoh's default
/// queue of two 64 KiB batches per priority drops some of a large batch's answers
/// whenever the transmit task falls a millisecond behind. A deep queue holds such a
/// burst while the link drains it; the real-time queue stays shallow for the vehicles
/// on their own keys, where holding a command late is worse than dropping it.
pub const BATCH_ANSWER_PRIORITY: Priority = Priority::InteractiveHigh;

/// Batches of 64 KiB the queue of [`BATCH_ANSWER_PRIORITY`] holds (Zenoh's most, 1 MiB a
/// link), where the integrator's file leaves Zenoh's default (2).
pub const BATCH_ANSWER_QUEUE_BATCHES: usize = 16;

/// Where Zenoh's configuration sizes the queue of [`BATCH_ANSWER_PRIORITY`].
pub const BATCH_ANSWER_QUEUE_KEY: &str = "transport/link/tx/queue/size/interactive_high";

fn json_array(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(","))
}

fn json_string(text: &str) -> String {
    serde_json::Value::from(text).to_string()
}

fn set(config: &mut Config, key: &'static str, value: &str) -> Result<(), SessionError> {
    config
        .insert_json5(key, value)
        .map_err(|source| SessionError::Setting { key, source })
}

/// The Zenoh configuration: the integrator's JSON5 file (or Zenoh's defaults), then the
/// command-line overrides.
pub fn zenoh_config(options: &ZenohOptions) -> Result<Config, SessionError> {
    let mut config = match &options.zenoh_config {
        Some(path) => Config::from_file(path).map_err(|source| SessionError::File {
            path: path.clone(),
            source,
        })?,
        None => Config::default(),
    };
    if let Some(mode) = options.mode {
        set(&mut config, "mode", &json_string(mode.as_str()))?;
    }
    if !options.connect.is_empty() {
        set(
            &mut config,
            "connect/endpoints",
            &json_array(&options.connect),
        )?;
    }
    if !options.listen.is_empty() {
        set(
            &mut config,
            "listen/endpoints",
            &json_array(&options.listen),
        )?;
    }
    if !options.multicast_scouting {
        set(&mut config, "scouting/multicast/enabled", "false")?;
    }
    // A file that sets its own size keeps it; only Zenoh's default is raised.
    if config.get_json(BATCH_ANSWER_QUEUE_KEY).ok()
        == Config::default().get_json(BATCH_ANSWER_QUEUE_KEY).ok()
    {
        set(
            &mut config,
            BATCH_ANSWER_QUEUE_KEY,
            &BATCH_ANSWER_QUEUE_BATCHES.to_string(),
        )?;
    }
    if let Some(credentials) = &options.credentials {
        set(
            &mut config,
            "transport/auth/usrpwd/user",
            &json_string(&credentials.user),
        )?;
        set(
            &mut config,
            "transport/auth/usrpwd/password",
            &json_string(credentials.password.expose()),
        )?;
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    const REAL_TIME_QUEUE_KEY: &str = "transport/link/tx/queue/size/real_time";

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        zenoh: ZenohArgs,
    }

    fn parse(args: &[&str]) -> Result<ZenohOptions, ConfigError> {
        let mut all = vec!["test"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all).unwrap().zenoh.validate()
    }

    fn options(file: Option<PathBuf>) -> ZenohOptions {
        ZenohOptions {
            zenoh_config: file,
            multicast_scouting: false,
            ..ZenohOptions::zenoh_defaults()
        }
    }

    #[test]
    fn flags_override_the_file() {
        let options = parse(&[
            "--connect",
            "tcp/127.0.0.1:7447",
            "--listen",
            "tcp/127.0.0.1:0",
            "--mode",
            "client",
            "--no-multicast-scouting",
        ])
        .unwrap();
        let config = zenoh_config(&options).unwrap();
        assert_eq!(config.get_json("mode").unwrap(), "\"client\"");
        assert_eq!(
            config.get_json("connect/endpoints").unwrap(),
            "[\"tcp/127.0.0.1:7447\"]"
        );
        assert_eq!(
            config.get_json("scouting/multicast/enabled").unwrap(),
            "false"
        );
        assert_eq!(
            parse(&["--connect", "nowhere"]).unwrap_err().flag,
            "connect"
        );
        assert_eq!(parse(&["--listen", "tcp/a b"]).unwrap_err().flag, "listen");
    }

    #[test]
    fn credentials_come_from_the_first_line_of_the_password_file() {
        let file =
            std::env::temp_dir().join(format!("crosswalk-zenoh-password-{}", std::process::id()));
        std::fs::write(&file, "  s3cret-pass \nignored\n").unwrap();
        let path = file.to_str().unwrap();
        let parsed = parse(&["--zenoh-user", "controller", "--zenoh-password-file", path]);
        let empty = {
            std::fs::write(&file, "\n").unwrap();
            parse(&["--zenoh-user", "controller", "--zenoh-password-file", path])
        };
        std::fs::remove_file(&file).ok();
        let credentials = parsed.unwrap().credentials.unwrap();
        assert_eq!(credentials.user, "controller");
        assert_eq!(credentials.password.expose(), "s3cret-pass");
        assert_eq!(format!("{:?}", credentials.password), "Secret(..)");
        assert_eq!(empty.unwrap_err().flag, "zenoh-password-file");
    }

    #[test]
    fn the_batch_answers_queue_is_deepened_unless_the_integrators_file_sizes_it() {
        let raised = zenoh_config(&options(None)).unwrap();
        assert_eq!(
            raised.get_json(BATCH_ANSWER_QUEUE_KEY).unwrap(),
            BATCH_ANSWER_QUEUE_BATCHES.to_string()
        );
        assert_eq!(
            raised.get_json(REAL_TIME_QUEUE_KEY).unwrap(),
            Config::default().get_json(REAL_TIME_QUEUE_KEY).unwrap(),
            "a vehicle's own commands keep Zenoh's shallow queue"
        );
        let file = std::env::temp_dir().join(format!(
            "crosswalk-batch-answer-queue-{}.json5",
            std::process::id()
        ));
        std::fs::write(
            &file,
            "{ transport: { link: { tx: { queue: { size: { interactive_high: 4 } } } } } }",
        )
        .unwrap();
        let kept = zenoh_config(&options(Some(file.clone())));
        std::fs::remove_file(&file).ok();
        assert_eq!(kept.unwrap().get_json(BATCH_ANSWER_QUEUE_KEY).unwrap(), "4");
    }

    #[test]
    fn a_missing_file_is_an_error_naming_it() {
        let missing = PathBuf::from("/nonexistent/crosswalk-zenoh.json5");
        let err = zenoh_config(&options(Some(missing))).unwrap_err();
        assert!(
            err.to_string()
                .contains("/nonexistent/crosswalk-zenoh.json5"),
            "{err}"
        );
        assert!(std::error::Error::source(&err).is_some());
    }
}
