//! `run`: the live closed loop, a fleet driving endless crossings in real time against
//! the controller(s) on the bus. Its flags and loop are `bench`'s too.

use std::io::{IsTerminal, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use clap::Args;
use zenoh::{Session, Wait};

use super::bus::{connect, progress_bar};
use super::{check_seconds, print_json, rule_for, state_code, usage, CliError};
use crate::bus::{BusArgs, BusOptions};
use crate::live::{LiveConfig, LiveReport};
use crate::output::OutputError;

#[derive(Debug, Args)]
pub(crate) struct RunArgs {
    #[command(flatten)]
    live: LiveArgs,
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    bus: BusArgs,
}

/// `run` and `bench` flags.
#[derive(Debug, Clone, Args)]
pub(super) struct LiveArgs {
    /// Simulated vehicles.
    #[arg(long, default_value_t = 10)]
    vehicles: usize,
    /// Perceptions per vehicle per second.
    #[arg(long, default_value_t = 50.0, allow_negative_numbers = true)]
    rate_hz: f64,
    /// How long to run, s.
    #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
    duration: f64,
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Jurisdiction the vehicles drive in.
    #[arg(long, default_value = "CA")]
    state: String,
    /// Vehicle ids start with this (repeatable: vehicles take the prefixes in turn), so
    /// controllers started with `--vehicles 'a-$*'`, `--vehicles 'b-$*'` share the fleet.
    #[arg(long = "id-prefix")]
    id_prefixes: Vec<String>,
    /// How long a vehicle applies a command without a contract (from a controller that
    /// predates it) before it brakes on its own, ms. Commands with one say themselves.
    #[arg(long, default_value_t = 200)]
    command_timeout_ms: u64,
    /// Log each vehicle's command expiries, own FAIL_SAFE entries and recoveries here,
    /// as JSON lines.
    #[arg(long)]
    pub(super) events: Option<std::path::PathBuf>,
    /// `per-vehicle`: each vehicle on its own keys; `batch`: what falls due together
    /// goes in one PerceptionBatch per id prefix, as a fleet gateway sends.
    #[arg(long, value_enum, default_value = "per-vehicle")]
    keys: crate::live::KeyLayout,
    /// What falls due within this sends together, µs: a batch's interval, as a gateway
    /// batches. Default 250 on own keys and ROS 2, 1000 through batch keys.
    #[arg(long)]
    send_tick_us: Option<u64>,
}

impl LiveArgs {
    /// The run's configuration; the vehicles' physics are the controller's parameters.
    pub(super) fn config(
        &self,
        params: &crosswalk_law::ControllerParams,
    ) -> Result<LiveConfig, CliError> {
        if self.vehicles == 0 || self.vehicles > 100_000 {
            return Err(usage(format!(
                "--vehicles must be between 1 and 100000, got {}",
                self.vehicles
            )));
        }
        if !(self.rate_hz.is_finite() && (1.0..=1000.0).contains(&self.rate_hz)) {
            return Err(usage(format!(
                "--rate-hz must be between 1 and 1000, got {}",
                self.rate_hz
            )));
        }
        let duration = check_seconds("--duration", self.duration, 0.1, 86_400.0)?;
        let code = state_code(&self.state)?;
        if self.id_prefixes.len() > 64 {
            return Err(usage("--id-prefix: at most 64 prefixes"));
        }
        if let Some(bad) = self.id_prefixes.iter().find(|p| {
            p.is_empty()
                || p.len() > 64
                || p.chars().any(|c| {
                    matches!(c, '/' | '*' | '$' | '#' | '?' | '[' | ']')
                        || c.is_whitespace()
                        || c.is_control()
                })
        }) {
            return Err(usage(format!(
                "--id-prefix {bad:?}: a prefix is 1 to 64 characters of a key-expression chunk, without / * $ # ? [ ] or spaces"
            )));
        }
        if let Some(us) = self.send_tick_us.filter(|us| !(10..=100_000).contains(us)) {
            return Err(usage(format!(
                "--send-tick-us must be between 10 and 100000, got {us}"
            )));
        }
        if !(10..=60_000).contains(&self.command_timeout_ms) {
            return Err(usage(format!(
                "--command-timeout-ms must be between 10 and 60000, got {}",
                self.command_timeout_ms
            )));
        }
        Ok(LiveConfig {
            vehicles: self.vehicles,
            rate_hz: self.rate_hz,
            duration: Duration::from_secs_f64(duration),
            seed: self.seed,
            state_code: code,
            rule: rule_for(&self.state)?,
            params: params.validate()?,
            id_prefixes: self.id_prefixes.clone(),
            command_timeout: Duration::from_millis(self.command_timeout_ms),
            keys: self.keys,
            send_tick: self
                .send_tick_us
                .map_or(self.keys.send_tick(), Duration::from_micros),
        })
    }

    /// Checks what can be checked before touching the bus.
    pub(super) fn precheck(&self) -> Result<(), CliError> {
        self.config(&crosswalk_law::ControllerParams::SIMULATION)
            .map(|_| ())
    }
}

pub(super) fn live_run(
    session: &Session,
    bus: &BusOptions,
    config: &LiveConfig,
    events: Option<&Path>,
) -> Result<LiveReport, CliError> {
    let mut events = match events {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).map_err(|source| OutputError::Io {
                path: path.to_path_buf(),
                source,
            })?,
        )),
        None => None,
    };
    let seconds = config.duration.as_secs();
    let bar = progress_bar(seconds.max(1), "s");
    bar.set_message(format!(
        "{} vehicles at {} Hz",
        config.vehicles, config.rate_hz
    ));
    let terminal = std::io::stderr().is_terminal();
    let mut last_line = Instant::now();
    let mut progress = |elapsed: Duration, so_far: &LiveReport| {
        if terminal {
            bar.set_position(elapsed.as_secs());
            bar.set_message(format!(
                "{} vehicles, {} crossings, p99 {:.0} µs, {} missing",
                config.vehicles, so_far.crossings, so_far.latency_us.p99, so_far.missing_commands
            ));
        } else if last_line.elapsed() >= Duration::from_secs(5) {
            last_line = Instant::now();
            eprintln!(
                "{:>6.1} s  crossings {}  collisions {}  latency p50 {:.0} µs p99 {:.0} µs  missing {}",
                elapsed.as_secs_f64(),
                so_far.crossings,
                so_far.collisions,
                so_far.latency_us.p50,
                so_far.latency_us.p99,
                so_far.missing_commands
            );
        }
    };
    let report = crate::live::run(
        session,
        &bus.keys,
        config,
        &mut progress,
        events.as_mut().map(|w| w as &mut dyn Write),
    )?;
    bar.finish_and_clear();
    Ok(report)
}

pub(crate) fn run(args: RunArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let bus = args.bus.validate().map_err(|e| usage(e.to_string()))?;
    let (json, args) = (args.json, args.live);
    args.precheck()?;
    let (session, info) = connect(&bus)?;
    let config = args.config(&info.params)?;
    let report = live_run(&session, &bus, &config, args.events.as_deref())?;
    let _ = session.close().wait();
    if json {
        print_json(out, &report)?;
        return Ok(());
    }
    let l = &report.latency_us;
    let lines = [
        format!(
            "{} vehicles at {} Hz for {:.1} s against {} ({} decision)",
            report.vehicles,
            report.rate_hz,
            report.duration_s,
            info.instance_id,
            info.params.decision.as_str()
        ),
        format!("crossings            {}", report.crossings),
        format!(
            "collisions           {} ({} avoidable, {} unavoidable from the step-off)",
            report.collisions, report.contacts_avoidable, report.contacts_unavoidable
        ),
        format!("legality violations  {}", report.legality_violations),
        format!("min distance         {:.2} m", report.min_distance_m),
        format!("mean speed           {:.2} m/s", report.mean_speed_mps),
        format!(
            "latency              p50 {:.0} µs  p90 {:.0} µs  p99 {:.0} µs  max {:.0} µs",
            l.p50, l.p90, l.p99, l.max
        ),
        format!(
            "perceptions          {} sent, {} commands received, {} missing ({} while the fleet joined), {} late",
            report.perceptions_sent,
            report.commands_received,
            report.missing_commands,
            report.missing_while_fleet_joins,
            report.late_commands
        ),
        format!("messages             {:.0} /s", report.messages_per_s),
        format!(
            "command contract     {} expiries, {} steps on a fallback, {} commands ignored, {} refusals",
            report.command_expiries, report.fallback_steps, report.ignored_commands, report.refusals
        ),
        format!(
            "own fail-safe        {} entries, {} steps",
            report.vehicle_fail_safe_entries, report.vehicle_fail_safe_steps
        ),
    ];
    for line in lines {
        writeln!(out, "{line}")?;
    }
    Ok(())
}
