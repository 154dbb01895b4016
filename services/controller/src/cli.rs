//! The `crosswalk-controller` command line: `serve` runs the service; `rules`, `params`
//! and `healthcheck` answer what an operator asks before and after deploying (which rule
//! applies where, whether a parameter file is valid, whether an instance is healthy).
//!
//! Exit codes: 0 on success, 2 for bad arguments or input (a flag, a parameter file, a
//! state code), 1 when the service or the machine fails (the bus, the store, the HTTP
//! port, standard output).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};

use crosswalk_bus::ConfigError;
use crosswalk_law::policy::PolicyKind;
use crosswalk_law::rule_table::{RuleTable, RuleTableError, StateCode};
use crosswalk_law::ControllerParams;

use crate::bus::BusError;
use crate::service::ServiceError;

/// Why a command did not complete.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{}: {source}", path.display())]
    ReadParams {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {message}", path.display())]
    BadParams { path: PathBuf, message: String },
    #[error("--state: {0}")]
    StateCode(#[from] RuleTableError),
    #[error("no rule for state {0}")]
    NoRule(StateCode),
    #[error("the tokio runtime: {0}")]
    Runtime(#[source] std::io::Error),
    #[error(transparent)]
    Service(#[from] ServiceError),
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("writing to standard output: {0}")]
    Stdout(#[from] std::io::Error),
    #[error("{}: {source}", path.display())]
    ReadFleet {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    BadFleet {
        path: PathBuf,
        #[source]
        source: crosswalk_bus::acl::RegistryError,
    },
    #[error("writing {}: {source}", path.display())]
    WriteRouterConfig {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{} is not what {} makes: make it again with --out", out.display(), fleet.display())]
    RouterConfigStale { out: PathBuf, fleet: PathBuf },
}

impl CliError {
    /// 2 for what the caller gave, 1 for what failed while running.
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Config(_)
            | CliError::ReadParams { .. }
            | CliError::BadParams { .. }
            | CliError::StateCode(_)
            | CliError::NoRule(_)
            | CliError::ReadFleet { .. }
            | CliError::BadFleet { .. }
            | CliError::Service(ServiceError::Tokens(_))
            | CliError::Service(ServiceError::Registry { .. })
            | CliError::Service(ServiceError::Tls(_))
            | CliError::Service(ServiceError::Bus(BusError::Config(_))) => 2,
            CliError::Runtime(_)
            | CliError::Service(_)
            | CliError::Json(_)
            | CliError::Stdout(_)
            | CliError::WriteRouterConfig { .. }
            | CliError::RouterConfigStale { .. } => 1,
        }
    }
}

#[derive(Debug, Parser)]
#[command(
    name = "crosswalk-controller",
    version,
    about = "Hybrid crosswalk controller"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum Profile {
    Simulation,
    Experimental,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the controller service on Zenoh.
    Serve {
        #[command(flatten)]
        args: Box<crate::config::ServeArgs>,
        /// Controller parameters (JSON, every field): validated as a whole. Default: the
        /// paper's simulation table with the guarded profile.
        #[arg(long)]
        params: Option<PathBuf>,
        /// The policy that drives the vehicles, `hybrid` or `pomdp`: replaces the
        /// `policy` of the default parameters (parameters stored through `/v1/params`
        /// still take precedence, as they do over `--params`).
        #[arg(long, value_parser = clap::value_parser!(PolicyKind))]
        policy: Option<PolicyKind>,
    },
    /// Print the shipped right-of-way rule table (or one state's row).
    Rules {
        /// Two-letter state code (USPS, or DC).
        #[arg(long)]
        state: Option<String>,
        #[arg(long)]
        json: bool,
    },
    /// Probe a running service's HTTP endpoint (a container healthcheck needing no curl):
    /// exits 0 on a 200 answer, 1 otherwise.
    Healthcheck {
        #[arg(long, default_value = "http://127.0.0.1:8080/healthz")]
        url: String,
        /// Give up after this long, ms.
        #[arg(long, default_value_t = 2000)]
        timeout_ms: u64,
        /// For an https URL: the CA certificates (PEM) to check the server's certificate
        /// with; no other is trusted.
        #[arg(long)]
        ca_file: Option<PathBuf>,
        /// For an https URL: the name the server's certificate must carry, when it is
        /// not the URL's host (e.g. probing 127.0.0.1 of a server named in DNS).
        #[arg(long, requires = "ca_file")]
        server_name: Option<String>,
    },
    /// Make the Zenoh router's configuration, its access control included, from a fleet
    /// registry (TOML: controllers, monitors, gateways, vehicles); see docs/service.md,
    /// "Trust".
    Acl {
        /// The fleet registry.
        #[arg(long)]
        fleet: PathBuf,
        /// Write the configuration here (replacing the file whole) instead of printing it.
        #[arg(long, conflicts_with = "check")]
        out: Option<PathBuf>,
        /// Exit 1 unless this file is what the registry makes (a deployment's check that
        /// its router configuration was not edited by hand or left behind).
        #[arg(long)]
        check: Option<PathBuf>,
    },
    /// Print a parameter table, or validate a parameter file (JSON).
    Params {
        #[arg(long, value_enum, default_value = "simulation")]
        profile: Profile,
        /// A JSON file with every parameter: validated as a whole.
        #[arg(long)]
        check: Option<PathBuf>,
    },
}

/// The command-line parser, for tools that check deployment files against it.
pub fn command() -> clap::Command {
    Cli::command()
}

/// Runs the command line; returns the process exit code.
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            let code = if err.use_stderr() { 2 } else { 0 };
            let _ = err.print();
            return code;
        }
    };
    let done = match cli.command {
        Command::Healthcheck {
            url,
            timeout_ms,
            ca_file,
            server_name,
        } => {
            return healthcheck(
                &url,
                Duration::from_millis(timeout_ms),
                ca_file.as_deref(),
                server_name,
            )
        }
        Command::Serve {
            args,
            params,
            policy,
        } => serve(*args, params, policy),
        Command::Rules { state, json } => rules(state, json),
        Command::Params { profile, check } => print_params(profile, check),
        Command::Acl { fleet, out, check } => acl(&fleet, out.as_deref(), check.as_deref()),
    };
    match done {
        Ok(()) => 0,
        Err(err) => {
            eprintln!("error: {err}");
            err.exit_code()
        }
    }
}

/// 0 when `url` answers 200; 1 when it answers anything else or nothing; 2 for a URL
/// that is not one.
fn healthcheck(
    url: &str,
    timeout: Duration,
    ca_file: Option<&Path>,
    server_name: Option<String>,
) -> i32 {
    use crate::http::probe::{self, ProbeError, ProbeTls};
    let tls = match ca_file.map(|path| ProbeTls::from_ca_file(path, server_name)) {
        None => None,
        Some(Ok(tls)) => Some(tls),
        Some(Err(err)) => {
            eprintln!("error: --ca-file: {err}");
            return 2;
        }
    };
    if tls.is_some() && url.starts_with("http://") {
        eprintln!("error: --ca-file is for https:// URLs");
        return 2;
    }
    match probe::get_status(url, timeout, tls.as_ref()) {
        Ok(200) => 0,
        Ok(status) => {
            eprintln!("unhealthy: {url} answered {status}");
            1
        }
        Err(ProbeError::BadUrl(message)) => {
            eprintln!("error: --url: {message}");
            2
        }
        Err(ProbeError::Tls(message)) if tls.is_none() => {
            eprintln!("error: {message}");
            2
        }
        Err(err) => {
            eprintln!("unhealthy: {url}: {err}");
            1
        }
    }
}

fn read_params(path: &Path) -> Result<ControllerParams, CliError> {
    let text = std::fs::read_to_string(path).map_err(|source| CliError::ReadParams {
        path: path.to_path_buf(),
        source,
    })?;
    params_from_json(&text).map_err(|message| CliError::BadParams {
        path: path.to_path_buf(),
        message,
    })
}

/// A parameter file's text, parsed and validated as a whole; the error quotes the text
/// near a syntax error.
pub fn params_from_json(text: &str) -> Result<ControllerParams, String> {
    let raw: ControllerParams =
        serde_json::from_str(text).map_err(|e| format!("{e}{}", near(text, &e)))?;
    raw.validate().map_err(|e| e.to_string())?;
    Ok(raw)
}

fn serve(
    args: crate::config::ServeArgs,
    params: Option<PathBuf>,
    policy: Option<PolicyKind>,
) -> Result<(), CliError> {
    let config = args.validate()?;
    let mut params = match params {
        Some(path) => read_params(&path)?,
        None => ControllerParams::default(),
    };
    if let Some(policy) = policy {
        params.policy = policy;
    }
    init_tracing(config.log_format);
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(CliError::Runtime)?;
    runtime.block_on(async move {
        let instance = crate::service::open(&config, params)?;
        let http = crate::service::bind_http(&config).await?;
        crate::service::run(config, instance, http, crate::service::signal()).await?;
        Ok(())
    })
}

fn acl(fleet: &Path, out: Option<&Path>, check: Option<&Path>) -> Result<(), CliError> {
    let text = std::fs::read_to_string(fleet).map_err(|source| CliError::ReadFleet {
        path: fleet.to_owned(),
        source,
    })?;
    let registry =
        crosswalk_bus::acl::Registry::parse(&text).map_err(|source| CliError::BadFleet {
            path: fleet.to_owned(),
            source,
        })?;
    let config = registry.router_config(&fleet.display().to_string());
    if let Some(path) = check {
        let current = std::fs::read_to_string(path).unwrap_or_default();
        if current != config {
            return Err(CliError::RouterConfigStale {
                out: path.to_owned(),
                fleet: fleet.to_owned(),
            });
        }
        return Ok(());
    }
    let Some(path) = out else {
        std::io::stdout().lock().write_all(config.as_bytes())?;
        return Ok(());
    };
    // Whole or not at all: a router restarted meanwhile reads the old file or the new.
    let write = |path: &Path| -> std::io::Result<()> {
        let tmp = path.with_extension("json5.new");
        std::fs::write(&tmp, &config)?;
        std::fs::rename(&tmp, path)
    };
    write(path).map_err(|source| CliError::WriteRouterConfig {
        path: path.to_owned(),
        source,
    })
}

fn init_tracing(format: crate::config::LogFormat) {
    use tracing_subscriber::EnvFilter;
    let filter = EnvFilter::try_from_default_env().unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr);
    let _ = match format {
        crate::config::LogFormat::Text => builder.try_init(),
        crate::config::LogFormat::Json => builder.json().try_init(),
    };
}

fn rules(state: Option<String>, json: bool) -> Result<(), CliError> {
    let mut out = std::io::stdout().lock();
    let table = RuleTable::shipped();
    let rows: Vec<_> = match state {
        Some(code) => {
            let code = StateCode::parse(&code)?;
            vec![table.get(code).ok_or(CliError::NoRule(code))?]
        }
        None => table.iter().collect(),
    };
    if json {
        writeln!(out, "{}", serde_json::to_string_pretty(&rows)?)?;
        return Ok(());
    }
    for row in rows {
        writeln!(
            out,
            "{}  {:<22} {:<6} {:<60} {}",
            row.state_code,
            row.state_name,
            format!("{:?}", row.rule.obligation).to_lowercase(),
            serde_json::to_string(&row.rule.zone)?,
            if row.verified { "" } else { "UNVERIFIED" }
        )?;
    }
    Ok(())
}

fn print_params(profile: Profile, check: Option<PathBuf>) -> Result<(), CliError> {
    let params = match check {
        Some(path) => read_params(&path)?,
        None => match profile {
            Profile::Simulation => ControllerParams::SIMULATION,
            Profile::Experimental => ControllerParams::EXPERIMENTAL,
        },
    };
    writeln!(
        std::io::stdout().lock(),
        "{}",
        serde_json::to_string_pretty(&params)?
    )?;
    Ok(())
}

/// The text around a JSON error, so the message names the field: serde_json reports only
/// a line and column for values it cannot read as numbers (`NaN`, `1e999`, `null`).
fn near(text: &str, err: &serde_json::Error) -> String {
    let Some(line) = err.line().checked_sub(1).and_then(|i| text.lines().nth(i)) else {
        return String::new();
    };
    let chars: Vec<char> = line.chars().collect();
    let column = err.column().min(chars.len());
    let start = column.saturating_sub(60);
    let end = (column + 20).min(chars.len());
    let snippet: String = chars[start..end].iter().collect();
    let snippet = snippet.trim();
    if snippet.is_empty() {
        String::new()
    } else {
        format!(", near `{snippet}`")
    }
}
