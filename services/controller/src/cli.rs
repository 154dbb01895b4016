//! The `crosswalk-controller` command line. The Zenoh service lands here next; for now
//! it answers what an operator asks before deploying: which rule applies where, and
//! whether a parameter file is valid.

use std::io::Write;
use std::time::Duration;

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};

use crosswalk_law::policy::PolicyKind;
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::ControllerParams;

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
        params: Option<std::path::PathBuf>,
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
    },
    /// Print a parameter table, or validate a parameter file (JSON).
    Params {
        #[arg(long, value_enum, default_value = "simulation")]
        profile: Profile,
        /// A JSON file with every parameter: validated as a whole.
        #[arg(long)]
        check: Option<std::path::PathBuf>,
    },
}

/// The command-line parser, for tools that check deployment files against it.
pub fn command() -> clap::Command {
    Cli::command()
}

/// Runs the command line; returns the process exit code (2 for bad arguments or input).
pub fn main() -> i32 {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(err) => {
            let code = if err.use_stderr() { 2 } else { 0 };
            let _ = err.print();
            return code;
        }
    };
    if let Command::Healthcheck { url, timeout_ms } = &cli.command {
        return match crate::http::probe::get_status(url, Duration::from_millis(*timeout_ms)) {
            Ok(200) => 0,
            Ok(status) => {
                eprintln!("unhealthy: {url} answered {status}");
                1
            }
            Err(crate::http::probe::ProbeError::BadUrl(message)) => {
                eprintln!("error: --url: {message}");
                2
            }
            Err(err) => {
                eprintln!("unhealthy: {url}: {err}");
                1
            }
        };
    }
    match run(cli) {
        Ok(()) => 0,
        Err(message) => {
            eprintln!("error: {message}");
            2
        }
    }
}

fn read_params(path: &std::path::Path) -> Result<ControllerParams, String> {
    let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
    params_from_json(&text).map_err(|e| format!("{}: {e}", path.display()))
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
    params: Option<std::path::PathBuf>,
    policy: Option<PolicyKind>,
) -> Result<(), String> {
    let config = args.validate().map_err(|e| e.to_string())?;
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
        .map_err(|e| format!("tokio runtime: {e}"))?;
    runtime.block_on(async move {
        let instance = crate::service::open(&config, params).map_err(|e| e.to_string())?;
        let http = crate::service::bind_http(&config)
            .await
            .map_err(|e| e.to_string())?;
        crate::service::run(config, instance, http, crate::service::signal())
            .await
            .map_err(|e| e.to_string())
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

fn run(cli: Cli) -> Result<(), String> {
    let mut out = std::io::stdout().lock();
    match cli.command {
        Command::Serve {
            args,
            params,
            policy,
        } => {
            drop(out);
            return serve(*args, params, policy);
        }
        Command::Rules { state, json } => {
            let table = RuleTable::shipped();
            let rows: Vec<_> = match state {
                Some(code) => {
                    let code = StateCode::parse(&code).map_err(|e| e.to_string())?;
                    vec![table
                        .get(code)
                        .ok_or_else(|| format!("no rule for state {code}"))?]
                }
                None => table.iter().collect(),
            };
            if json {
                let text = serde_json::to_string_pretty(&rows).map_err(|e| e.to_string())?;
                writeln!(out, "{text}").map_err(|e| e.to_string())?;
            } else {
                for row in rows {
                    writeln!(
                        out,
                        "{}  {:<22} {:<6} {:<60} {}",
                        row.state_code,
                        row.state_name,
                        format!("{:?}", row.rule.obligation).to_lowercase(),
                        serde_json::to_string(&row.rule.zone).map_err(|e| e.to_string())?,
                        if row.verified { "" } else { "UNVERIFIED" }
                    )
                    .map_err(|e| e.to_string())?;
                }
            }
        }
        Command::Healthcheck { .. } => unreachable!("answered before run"),
        Command::Params { profile, check } => {
            let params = match check {
                Some(path) => read_params(&path)?,
                None => match profile {
                    Profile::Simulation => ControllerParams::SIMULATION,
                    Profile::Experimental => ControllerParams::EXPERIMENTAL,
                },
            };
            let text = serde_json::to_string_pretty(&params).map_err(|e| e.to_string())?;
            writeln!(out, "{text}").map_err(|e| e.to_string())?;
        }
    }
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
