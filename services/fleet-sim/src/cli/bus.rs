//! The commands that drive a controller on the bus: `study --via zenoh`, `run`, `bench`.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use zenoh::{Session, Wait};

use crosswalk_law::policy::PolicyKind;
use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{Params, RightOfWayRule};

use super::{io, print_json, rule_for, usage, CliError};
use crate::bus::{
    controller_info, find_controllers, BusError, BusOptions, ControllerInfo, OperatorApi,
};
use crate::bus_study::{check_controllers, run_study_via_bus, LockStep};
use crate::live::{perception_size, raw_round_trips, LatencyUs, LiveConfig, LiveReport};
use crate::study::{method_params, Method, StudyCrossing};

fn failed(err: BusError) -> CliError {
    CliError::Io(err.to_string())
}

/// `study --via zenoh` flags.
#[derive(Debug, Clone, Args)]
pub(crate) struct LockStepArgs {
    /// Crossings in flight at once through the bus.
    #[arg(long, default_value_t = 512)]
    in_flight: usize,
    /// A perception unanswered this long fails the study, s.
    #[arg(long, default_value_t = 5.0, allow_negative_numbers = true)]
    reply_timeout_s: f64,
    /// The controller's operator API (like http://127.0.0.1:8080): the study sets the
    /// parameters of each method it runs there, and restores them at the end.
    #[arg(long)]
    controller_api: Option<String>,
    /// Bearer token for the operator API.
    #[arg(long, env = "CROSSWALK_API_TOKEN", hide_env_values = true)]
    api_token: Option<String>,
}

impl LockStepArgs {
    fn lock_step(&self) -> Result<LockStep, CliError> {
        if self.in_flight == 0 || self.in_flight > 100_000 {
            return Err(usage(format!(
                "--in-flight must be between 1 and 100000, got {}",
                self.in_flight
            )));
        }
        let timeout = super::check_seconds("--reply-timeout-s", self.reply_timeout_s, 0.01, 600.0)?;
        Ok(LockStep {
            in_flight: self.in_flight,
            reply_timeout: Duration::from_secs_f64(timeout),
            ..LockStep::default()
        })
    }

    fn api(&self) -> Result<Option<OperatorApi>, CliError> {
        let Some(url) = &self.controller_api else {
            return Ok(None);
        };
        if !(url.starts_with("http://") || url.starts_with("https://")) {
            return Err(usage(format!(
                "--controller-api {url:?}: give a URL like http://127.0.0.1:8080"
            )));
        }
        Ok(Some(OperatorApi {
            url: url.clone(),
            token: self.api_token.clone(),
        }))
    }
}

fn connect(bus: &BusOptions) -> Result<(Session, Vec<String>, ControllerInfo), CliError> {
    let session = crate::bus::open(bus).map_err(failed)?;
    let instances = find_controllers(&session, bus).map_err(failed)?;
    let first = instances
        .first()
        .ok_or_else(|| CliError::Io("no controller on the bus".to_owned()))?;
    let info = controller_info(&session, &bus.keys, first).map_err(failed)?;
    Ok((session, instances, info))
}

fn progress_bar(length: u64, unit: &str) -> ProgressBar {
    if !std::io::stderr().is_terminal() {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(length);
    let template =
        format!("{{msg}} [{{bar:40}}] {{pos}}/{{len}} {unit} ({{elapsed}}, eta {{eta}})");
    if let Ok(style) = ProgressStyle::with_template(&template) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar
}

/// Waits until every controller reports `params` (a write reaches the other instances
/// through the configuration topic).
fn await_params(
    session: &Session,
    bus: &BusOptions,
    params: &Params,
    code: StateCode,
) -> Result<(), CliError> {
    let deadline = Instant::now() + Duration::from_secs(5);
    loop {
        match check_controllers(session, bus, params.get(), code) {
            Ok(_) => return Ok(()),
            Err(BusError::Misconfigured { .. }) if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(50));
            }
            Err(err) => return Err(failed(err)),
        }
    }
}

/// The study through the bus, method by method.
#[allow(clippy::too_many_arguments)]
pub(crate) fn study(
    bus: BusOptions,
    args: LockStepArgs,
    crossings: usize,
    requested: Vec<Method>,
    rule: RightOfWayRule,
    code: StateCode,
    seed: u64,
) -> Result<Vec<StudyCrossing>, CliError> {
    let lock_step = args.lock_step()?;
    let api = args.api()?;
    let (session, _, info) = connect(&bus)?;
    let methods = match (requested.is_empty(), &api) {
        (false, _) => requested,
        (true, Some(_)) => Method::ALL.to_vec(),
        (true, None) => vec![match info.params.policy {
            PolicyKind::Hybrid => Method::from(info.params.decision),
            PolicyKind::Pomdp => Method::Pomdp,
        }],
    };
    let mut previous = None;
    let run_all = || -> Result<Vec<StudyCrossing>, CliError> {
        let mut all = Vec::new();
        for method in methods {
            let params = method_params(method).map_err(|e| usage(e.to_string()))?;
            if let Some(api) = &api {
                let before = api.put_params(params.get()).map_err(failed)?;
                previous.get_or_insert(before);
                await_params(&session, &bus, &params, code)?;
            } else {
                check_controllers(&session, &bus, params.get(), code).map_err(failed)?;
            }
            let bar = progress_bar(crossings as u64, "crossings");
            bar.set_message(format!("{} via zenoh", method.as_str()));
            let mut tick = |done: usize| bar.set_position(done as u64);
            let (results, stats) = run_study_via_bus(
                &session, &bus, lock_step, crossings, method, rule, code, seed, &mut tick,
            )
            .map_err(failed)?;
            bar.finish_and_clear();
            if stats.recovered_commands > 0 {
                eprintln!(
                    "{}: {} of {} commands lost on the bus, fetched from the status queryable",
                    method.as_str(),
                    stats.recovered_commands,
                    stats.round_trips
                );
            }
            all.extend(results);
        }
        Ok(all)
    };
    let outcome = run_all();
    // Leave the controller as the operator had it, whether or not the study finished.
    if let (Some(api), Some(before)) = (&api, previous) {
        api.put_params(&before).map_err(failed)?;
    }
    let _ = session.close().wait();
    outcome
}

/// `run` and `bench` flags.
#[derive(Debug, Clone, Args)]
pub(crate) struct LiveArgs {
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
    /// A vehicle without a command this long enters its own FAIL_SAFE and brakes, ms.
    #[arg(long, default_value_t = 200)]
    command_timeout_ms: u64,
    /// Log each vehicle's own FAIL_SAFE entry and recovery here, as JSON lines.
    #[arg(long)]
    events: Option<std::path::PathBuf>,
    /// `per-vehicle`: each vehicle on its own keys; `batch`: what falls due together
    /// goes in one PerceptionBatch per id prefix, as a fleet gateway sends.
    #[arg(long, value_enum, default_value = "per-vehicle")]
    keys: crate::live::KeyLayout,
}

impl LiveArgs {
    /// The run's configuration; the vehicles' physics are the controller's parameters.
    fn config(&self, params: &crosswalk_law::ControllerParams) -> Result<LiveConfig, CliError> {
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
        let duration = super::check_seconds("--duration", self.duration, 0.1, 86_400.0)?;
        let code = StateCode::parse(&self.state).map_err(|e| usage(format!("--state: {e}")))?;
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
            params: params
                .validate()
                .map_err(|e| CliError::Io(format!("the controller's parameters: {e}")))?,
            id_prefixes: self.id_prefixes.clone(),
            command_timeout: Duration::from_millis(self.command_timeout_ms),
            keys: self.keys,
        })
    }

    /// Checks what can be checked before touching the bus.
    fn precheck(&self) -> Result<(), CliError> {
        self.config(&crosswalk_law::ControllerParams::SIMULATION)
            .map(|_| ())
    }
}

fn live_run(
    session: &Session,
    bus: &BusOptions,
    config: &LiveConfig,
    events: Option<&std::path::Path>,
) -> Result<LiveReport, CliError> {
    let mut events = match events {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path)
                .map_err(|e| CliError::Io(format!("--events {}: {e}", path.display())))?,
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
    )
    .map_err(failed)?;
    bar.finish_and_clear();
    Ok(report)
}

pub(crate) fn run(
    out: &mut dyn Write,
    bus: BusOptions,
    args: LiveArgs,
    json: bool,
) -> Result<(), CliError> {
    args.precheck()?;
    let (session, _, info) = connect(&bus)?;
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
        format!("collisions           {}", report.collisions),
        format!("legality violations  {}", report.legality_violations),
        format!("min distance         {:.2} m", report.min_distance_m),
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
            "own fail-safe        {} entries, {} steps",
            report.vehicle_fail_safe_entries, report.vehicle_fail_safe_steps
        ),
    ];
    for line in lines {
        writeln!(out, "{line}").map_err(io)?;
    }
    Ok(())
}

#[derive(Serialize)]
struct BenchLatency {
    p50: f64,
    p90: f64,
    p99: f64,
    max: f64,
}

impl From<LatencyUs> for BenchLatency {
    fn from(latency: LatencyUs) -> BenchLatency {
        BenchLatency {
            p50: latency.p50,
            p90: latency.p90,
            p99: latency.p99,
            max: latency.max,
        }
    }
}

/// `latency_us` split at the command's stamp.
#[derive(Serialize)]
struct BenchLegs {
    to_controller: BenchLatency,
    from_controller: BenchLatency,
}

#[derive(Serialize)]
struct BenchRtt {
    p50: f64,
    p99: f64,
    samples: u64,
}

#[derive(Serialize)]
struct BenchReport {
    vehicles: usize,
    rate_hz: f64,
    duration_s: f64,
    latency_us: BenchLatency,
    legs_us: BenchLegs,
    raw_rtt_us: BenchRtt,
    overhead_ratio: f64,
    missing_commands: u64,
    /// Of those, the misses before every vehicle had had its first command: the fleet,
    /// started in one instant, joining.
    missing_while_fleet_joins: u64,
    fleet_joined_after_s: Option<f64>,
    late_commands: u64,
    messages_per_s: f64,
    controller: String,
    controller_rss_mb: Option<f64>,
    payload_bytes: usize,
    /// How the perceptions and commands travelled: `per-vehicle` or `batch`.
    keys: &'static str,
}

pub(crate) fn bench(
    out: &mut dyn Write,
    bus: BusOptions,
    args: LiveArgs,
    ping_rate_hz: f64,
    json: bool,
) -> Result<(), CliError> {
    args.precheck()?;
    if !(ping_rate_hz.is_finite() && (1.0..=10_000.0).contains(&ping_rate_hz)) {
        return Err(usage(format!(
            "--ping-rate-hz must be between 1 and 10000, got {ping_rate_hz}"
        )));
    }
    let (session, _, info) = connect(&bus)?;
    let config = args.config(&info.params)?;
    let payload_bytes = perception_size(&config);
    let until = Instant::now() + config.duration;
    let (report, rtt) = std::thread::scope(|scope| {
        let pinger = scope.spawn(|| {
            raw_round_trips(
                &session,
                &bus.keys,
                &info.instance_id,
                payload_bytes,
                ping_rate_hz,
                until,
            )
        });
        let report = live_run(&session, &bus, &config, args.events.as_deref());
        let rtt = pinger
            .join()
            .unwrap_or_else(|_| Err(BusError::Panicked("round-trip")));
        (report, rtt)
    });
    let report = report?;
    let rtt = LatencyUs::of(&rtt.map_err(failed)?);
    // An overloaded controller may still be working through its backlog: a few tries,
    // and a run whose controller never answers still reports what it measured.
    let after = (0..3).find_map(|_| controller_info(&session, &bus.keys, &info.instance_id).ok());
    if after.is_none() {
        eprintln!(
            "warning: controller {} did not answer its info query after the run: memory unknown",
            info.instance_id
        );
    }
    let _ = session.close().wait();
    let bench = BenchReport {
        vehicles: report.vehicles,
        rate_hz: report.rate_hz,
        duration_s: report.duration_s,
        latency_us: report.latency_us.into(),
        legs_us: BenchLegs {
            to_controller: report.legs_us.to_controller.into(),
            from_controller: report.legs_us.from_controller.into(),
        },
        raw_rtt_us: BenchRtt {
            p50: rtt.p50,
            p99: rtt.p99,
            samples: rtt.samples,
        },
        overhead_ratio: if rtt.p50 > 0.0 {
            report.latency_us.p50 / rtt.p50
        } else {
            f64::NAN
        },
        missing_commands: report.missing_commands,
        missing_while_fleet_joins: report.missing_while_fleet_joins,
        fleet_joined_after_s: report.fleet_joined_after_s,
        late_commands: report.late_commands,
        messages_per_s: report.messages_per_s,
        controller: info.instance_id,
        controller_rss_mb: after
            .and_then(|a| a.rss_bytes)
            .map(|b| b as f64 / (1024.0 * 1024.0)),
        payload_bytes,
        keys: config.keys.as_str(),
    };
    if json {
        print_json(out, &bench)?;
        return Ok(());
    }
    let l = &bench.latency_us;
    let rss = bench
        .controller_rss_mb
        .map_or("unknown".to_owned(), |mb| format!("{mb:.1} MiB"));
    let lines = [
        format!(
            "{} vehicles at {} Hz for {:.1} s against {}, {} keys",
            bench.vehicles, bench.rate_hz, bench.duration_s, bench.controller, bench.keys
        ),
        format!(
            "end to end     p50 {:.0} µs  p90 {:.0} µs  p99 {:.0} µs  max {:.0} µs",
            l.p50, l.p90, l.p99, l.max
        ),
        format!(
            "  to it        p50 {:.0} µs  p99 {:.0} µs; back p50 {:.0} µs  p99 {:.0} µs",
            bench.legs_us.to_controller.p50,
            bench.legs_us.to_controller.p99,
            bench.legs_us.from_controller.p50,
            bench.legs_us.from_controller.p99
        ),
        format!(
            "raw round trip p50 {:.0} µs  p99 {:.0} µs ({} bytes, {} samples)",
            bench.raw_rtt_us.p50, bench.raw_rtt_us.p99, payload_bytes, bench.raw_rtt_us.samples
        ),
        format!("overhead ratio {:.2}", bench.overhead_ratio),
        format!(
            "missing        {} ({} late; {} while the fleet joined, {})",
            bench.missing_commands,
            bench.late_commands,
            bench.missing_while_fleet_joins,
            bench
                .fleet_joined_after_s
                .map_or("some vehicle never answered".to_owned(), |s| format!(
                    "joined after {s:.2} s"
                ))
        ),
        format!("messages       {:.0} /s", bench.messages_per_s),
        format!("controller RSS {rss}"),
    ];
    for line in lines {
        writeln!(out, "{line}").map_err(io)?;
    }
    Ok(())
}
