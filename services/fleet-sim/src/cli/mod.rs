//! The `crosswalk-fleet-sim` command line. Names and JSON fields are an interface:
//! people and scripts use them.

use std::io::Write;
use std::path::PathBuf;

use clap::{CommandFactory, Parser, Subcommand, ValueEnum};
use serde::Serialize;

use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{ControllerParams, DecisionProfile, Mode, RightOfWayRule};

use crate::paper_trials::replay_all;
use crate::scenario::{Profile, Side};
use crate::study::Method;
use crate::sweep::{gap_grid, summarise, sweep, SweepRow};
use crate::trial::{run_trial, TrialConfig};

mod bus;

#[derive(Debug, Parser)]
#[command(
    name = "crosswalk-fleet-sim",
    version,
    about = "Crossing simulator for the crosswalk controller"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

/// The command-line parser, for tools that check deployment files against it.
pub fn command() -> clap::Command {
    Cli::command()
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum ProfileArg {
    Simulation,
    Experimental,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SideArg {
    Same,
    Opposite,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum DecisionArg {
    Paper,
    Guarded,
}

/// A method of the study: the hybrid controller with a decision profile, or the POMDP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum MethodArg {
    HybridPaper,
    HybridGuarded,
    Pomdp,
}

impl From<MethodArg> for Method {
    fn from(arg: MethodArg) -> Method {
        match arg {
            MethodArg::HybridPaper => Method::Paper,
            MethodArg::HybridGuarded => Method::Guarded,
            MethodArg::Pomdp => Method::Pomdp,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Via {
    /// Link the law and run on every core.
    InProcess,
    /// Drive the controller(s) on the bus in lock-step.
    Zenoh,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum SweepDecision {
    Paper,
    Guarded,
    Both,
}

impl From<DecisionArg> for DecisionProfile {
    fn from(arg: DecisionArg) -> Self {
        match arg {
            DecisionArg::Paper => DecisionProfile::Paper,
            DecisionArg::Guarded => DecisionProfile::Guarded,
        }
    }
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one crossing.
    Trial {
        /// Parameter table (and its lane count).
        #[arg(long, value_enum)]
        profile: ProfileArg,
        /// Lanes across the road (default: the profile's).
        #[arg(long, allow_negative_numbers = true)]
        lanes: Option<u8>,
        /// The ego's lane, 0 = curb lane ("lane A").
        #[arg(long, default_value_t = 0, allow_negative_numbers = true)]
        lane: u8,
        /// The curb the pedestrian starts from.
        #[arg(long, value_enum, default_value = "same")]
        side: SideArg,
        /// The gap the pedestrian accepts, s.
        // Numeric flags take negative values so the range checks in `run`, not the
        // parser ("unexpected argument '-1'"), report them.
        #[arg(long, allow_negative_numbers = true)]
        gap: f64,
        /// Actuation delay of the plant, s (default: the profile's brake delay).
        #[arg(long, allow_negative_numbers = true)]
        plant_delay: Option<f64>,
        #[arg(long, value_enum, default_value = "guarded")]
        decision: DecisionArg,
        /// Jurisdiction whose right-of-way rule applies (USPS code or DC).
        #[arg(long, default_value = "CA")]
        state: String,
        #[arg(long)]
        json: bool,
    },
    /// Replay the six trials of the paper's experimental table with a 0.5 s delay.
    PaperTrials {
        /// Write trials.csv (every step of every trial), summary.json and the paper's
        /// Fig. 7 here.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    /// The paper's Monte Carlo study: in-process on every core, or through a running
    /// controller on the bus.
    Study {
        /// Crossings per method, spread evenly over the four cases.
        #[arg(long, default_value_t = 750)]
        crossings: usize,
        /// One hybrid decision profile (the same as --method hybrid-paper or
        /// hybrid-guarded).
        #[arg(long, value_enum, conflicts_with = "method")]
        decision: Option<DecisionArg>,
        /// Methods to run, comma-separated; all three when neither this nor --decision
        /// is given (through the bus without --controller-api: the method the
        /// controller is set to).
        #[arg(long, value_enum, value_delimiter = ',')]
        method: Vec<MethodArg>,
        #[arg(long, value_enum, default_value = "in-process")]
        via: Via,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = "CA")]
        state: String,
        /// Write study.csv (one row per crossing), summary.json and the figures here.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        lock_step: bus::LockStepArgs,
        #[command(flatten)]
        bus: crate::bus::BusArgs,
    },
    /// The live closed loop: a fleet driving endless crossings in real time against
    /// the controller(s) on the bus.
    Run {
        #[command(flatten)]
        live: bus::LiveArgs,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        bus: crate::bus::BusArgs,
    },
    /// The live closed loop as a load test, beside a raw Zenoh round trip to the same
    /// controller: latency overhead, missing commands, controller memory.
    Bench {
        #[command(flatten)]
        live: bus::LiveArgs,
        /// Raw round trips per second, measured during the run.
        #[arg(long, default_value_t = 200.0, allow_negative_numbers = true)]
        ping_rate_hz: f64,
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        bus: crate::bus::BusArgs,
    },
    /// Fit the POMDP's pedestrian chain (relevant or not, per 0.5 s) to this
    /// simulator's pedestrian model; the controller embeds the result.
    FitPedestrian {
        /// Write the rates here (JSON), e.g. services/controller/data/pedestrian_rates.json.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Simulated pedestrians per case (lane A/B x same/opposite side).
        #[arg(long, default_value_t = 5000)]
        pedestrians_per_case: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Jurisdiction whose rule decides relevance.
        #[arg(long, default_value = "CA")]
        state: String,
        #[arg(long)]
        json: bool,
    },
    /// Solve the POMDP (SPEC section 6) for the simulation table and the shipped
    /// pedestrian rates, `--repeat` times, and report the value iteration and its time.
    SolvePomdp {
        #[arg(long, default_value_t = 5)]
        repeat: u32,
        #[arg(long)]
        json: bool,
    },
    /// Sweep accepted gaps over the paper's four cases with the simulation table.
    /// Decide, on a dense grid of gaps, lanes, sides, speed limits, delays and lane
    /// counts, where physics lets the vehicle avoid contact, and run the profiles there.
    Envelope {
        #[arg(long, value_enum, default_value = "both")]
        decision: SweepDecision,
        /// Step of the accepted gap, 0 to 12 s.
        #[arg(long, default_value_t = 0.05, allow_negative_numbers = true)]
        gap_step: f64,
        /// Step of the speed limit, 3 to 15 m/s.
        #[arg(long, default_value_t = 0.5, allow_negative_numbers = true)]
        speed_step: f64,
        /// Step of the actuation delay, 0 to 0.5 s.
        #[arg(long, default_value_t = 0.1, allow_negative_numbers = true)]
        delay_step: f64,
        #[arg(long, default_value = "CA")]
        state: String,
        /// Write envelope.csv, summary.json and the heat maps here.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
    Sweep {
        #[arg(long, value_enum, default_value = "both")]
        decision: SweepDecision,
        /// Gap step, s; gaps run from one step to --max-gap.
        #[arg(long, default_value_t = 0.25, allow_negative_numbers = true)]
        gap_step: f64,
        #[arg(long, default_value_t = 10.0, allow_negative_numbers = true)]
        max_gap: f64,
        #[arg(long, default_value = "CA")]
        state: String,
        /// Write sweep.csv and summary.json here.
        #[arg(long)]
        out: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

/// Runs the command line; returns the exit code (2 for bad arguments).
pub fn main() -> i32 {
    run_with(std::env::args_os(), &mut std::io::stdout().lock())
}

/// The command line on these arguments (the first is the program name), writing what
/// it prints to `out`; returns the exit code.
pub fn run_with<I, T>(args: I, out: &mut dyn Write) -> i32
where
    I: IntoIterator<Item = T>,
    T: Into<std::ffi::OsString> + Clone,
{
    let cli = match Cli::try_parse_from(args) {
        Ok(cli) => cli,
        Err(err) => {
            let code = if err.use_stderr() { 2 } else { 0 };
            let _ = err.print();
            return code;
        }
    };
    match run(cli, out) {
        Ok(()) => 0,
        Err(CliError::Usage(message)) => {
            eprintln!("error: {message}");
            2
        }
        Err(CliError::Io(message)) => {
            eprintln!("error: {message}");
            1
        }
    }
}

pub(crate) enum CliError {
    Usage(String),
    Io(String),
}

pub(crate) fn usage(message: impl Into<String>) -> CliError {
    CliError::Usage(message.into())
}

pub(crate) fn io(err: impl std::fmt::Display) -> CliError {
    CliError::Io(err.to_string())
}

pub(crate) fn rule_for(state: &str) -> Result<RightOfWayRule, CliError> {
    let code = StateCode::parse(state).map_err(|e| usage(format!("--state: {e}")))?;
    RuleTable::shipped()
        .get(code)
        .map(|row| row.rule)
        .ok_or_else(|| usage(format!("--state: no rule for {code}")))
}

pub(crate) fn check_seconds(flag: &str, value: f64, low: f64, high: f64) -> Result<f64, CliError> {
    if value.is_finite() && value >= low && value <= high {
        Ok(value)
    } else {
        Err(usage(format!(
            "{flag} must be a number of seconds in [{low}, {high}], got {value}"
        )))
    }
}

fn modes_text(modes: &[Mode]) -> String {
    modes
        .iter()
        .map(|m| m.as_str())
        .collect::<Vec<_>>()
        .join(" > ")
}

#[derive(Serialize)]
struct TrialJson<'a> {
    profile: &'a str,
    decision: DecisionProfile,
    state: String,
    lanes: u8,
    lane: u8,
    side: Side,
    plant_delay_s: f64,
    #[serde(flatten)]
    outcome: &'a crate::trial::TrialOutcome,
}

fn run(cli: Cli, mut out: &mut dyn Write) -> Result<(), CliError> {
    match cli.command {
        Command::Trial {
            profile,
            lanes,
            lane,
            side,
            gap,
            plant_delay,
            decision,
            state,
            json,
        } => {
            let profile = match profile {
                ProfileArg::Simulation => Profile::Simulation,
                ProfileArg::Experimental => Profile::Experimental,
            };
            let side = match side {
                SideArg::Same => Side::Same,
                SideArg::Opposite => Side::Opposite,
            };
            let rule = rule_for(&state)?;
            let gap = check_seconds("--gap", gap, 0.01, 60.0)?;
            let plant_delay = check_seconds(
                "--plant-delay",
                plant_delay.unwrap_or(profile.plant_delay_s()),
                0.0,
                2.0,
            )?;
            let mut road = profile.road();
            if let Some(lanes) = lanes {
                road.lanes = lanes;
                road.check()
                    .map_err(|_| usage(format!("--lanes must be in 1..=16, got {lanes}")))?;
            }
            if lane >= road.ego_direction_lanes() {
                return Err(usage(format!(
                    "--lane {lane}: the ego's direction has lanes 0..{} on a {}-lane road",
                    road.ego_direction_lanes() - 1,
                    road.lanes
                )));
            }
            let params = ControllerParams {
                decision: decision.into(),
                ..profile.params()
            }
            .validate()
            .map_err(|e| usage(e.to_string()))?;
            let mut config = TrialConfig::new(params, rule, road, lane, side, gap);
            config.plant_delay_s = plant_delay;
            let outcome = run_trial(&config);
            if json {
                let record = TrialJson {
                    profile: profile.as_str(),
                    decision: params.decision,
                    state: state.to_ascii_uppercase(),
                    lanes: road.lanes,
                    lane,
                    side,
                    plant_delay_s: plant_delay,
                    outcome: &outcome,
                };
                writeln!(out, "{}", serde_json::to_string(&record).map_err(io)?).map_err(io)?;
            } else {
                let stop = outcome
                    .stop_distance_m
                    .map_or("never".to_owned(), |d| format!("{d:.2} m"));
                writeln!(out, "modes               {}", modes_text(&outcome.modes)).map_err(io)?;
                writeln!(out, "accepted gap        {:.2} s", outcome.accepted_gap_s).map_err(io)?;
                writeln!(out, "min distance        {:.2} m", outcome.min_distance_m).map_err(io)?;
                writeln!(out, "average speed       {:.2} m/s", outcome.avg_speed_mps)
                    .map_err(io)?;
                writeln!(
                    out,
                    "peak |accel|        {:.2} m/s^2",
                    outcome.peak_accel_mps2
                )
                .map_err(io)?;
                writeln!(out, "came to rest at d = {stop}").map_err(io)?;
                writeln!(out, "collision           {}", outcome.collision).map_err(io)?;
                writeln!(
                    out,
                    "legality violations {} (+{} in speed_up)",
                    outcome.legality_violations, outcome.legality_violations_speed_up
                )
                .map_err(io)?;
            }
        }
        Command::PaperTrials { out: out_dir, json } => {
            let results = replay_all();
            if let Some(dir) = &out_dir {
                write_trials(dir, &results)?;
            }
            if json {
                print_json(out, &results)?;
            } else {
                writeln!(
                    out,
                    "trial  gap_s  side      paper mode    entered       peak decel  came to rest (d)  modes"
                )
                .map_err(io)?;
                for r in &results {
                    let stop = r
                        .stop_distance_m
                        .map_or("never".to_owned(), |d| format!("{d:+.2} m"));
                    writeln!(
                        out,
                        "{:>5}  {:>5.1}  {:<8}  {:<12}  {:<12}  {:>6.2} m/s2  {:>16}  {}",
                        r.trial,
                        r.gap_s,
                        r.side.as_str(),
                        r.paper_mode.as_str(),
                        r.entered_mode.as_str(),
                        r.peak_decel_mps2,
                        stop,
                        modes_text(&r.modes)
                    )
                    .map_err(io)?;
                }
            }
        }
        Command::Study {
            crossings,
            decision,
            method,
            via,
            seed,
            state,
            out: out_dir,
            json,
            lock_step,
            bus,
        } => {
            let rule = rule_for(&state)?;
            let code = StateCode::parse(&state).map_err(|e| usage(format!("--state: {e}")))?;
            if crossings == 0 || crossings > 10_000_000 {
                return Err(usage(format!(
                    "--crossings must be between 1 and 10000000, got {crossings}"
                )));
            }
            let mut requested: Vec<Method> = match decision {
                Some(decision) => vec![Method::from(DecisionProfile::from(decision))],
                None => method.into_iter().map(Method::from).collect(),
            };
            requested.dedup();
            let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
            let started = std::time::Instant::now();
            let all = match via {
                Via::InProcess => {
                    let methods = if requested.is_empty() {
                        Method::ALL.to_vec()
                    } else {
                        requested
                    };
                    let mut all = Vec::new();
                    for method in methods {
                        all.extend(
                            crate::study::run_method(crossings, method, rule, seed, threads)
                                .map_err(|e| usage(e.to_string()))?,
                        );
                    }
                    all
                }
                Via::Zenoh => bus::study(
                    bus.validate().map_err(|e| usage(e.to_string()))?,
                    lock_step,
                    crossings,
                    requested,
                    rule,
                    code,
                    seed,
                )?,
            };
            let elapsed = started.elapsed().as_secs_f64();
            let cases = crate::study::summarise(&all);
            let summary = StudySummary {
                crossings: all.len(),
                crossings_per_s: all.len() as f64 / elapsed.max(1e-9),
                via,
                seed,
                cases,
            };
            if let Some(dir) = &out_dir {
                write_study(dir, &all, &summary)?;
                crate::figures::study_figures(&all, dir).map_err(io)?;
            }
            if json {
                print_json(out, &summary)?;
            } else {
                let how = match via {
                    Via::InProcess => format!("{threads} threads"),
                    Via::Zenoh => "through the bus".to_owned(),
                };
                writeln!(
                    out,
                    "{} crossings in {elapsed:.2} s ({:.0} crossings/s, {how}), seed {seed}",
                    summary.crossings, summary.crossings_per_s
                )
                .map_err(io)?;
                writeln!(out, "method   lane  side      crossings  collisions  uncleared  min dist  avg speed  p95 |a|  max |a|  hard braking  slowed  median decel (slowed)").map_err(io)?;
                for c in &summary.cases {
                    writeln!(
                        out,
                        "{:<8} {:<5} {:<8}  {:>9}  {:>10}  {:>9}  {:>6.2} m  {:>5.2} m/s  {:>7.2}  {:>7.2}  {:>11.1} %  {:>5.1} %  {:>10.2} m/s2",
                        c.method.as_str(),
                        c.lane,
                        c.side.as_str(),
                        c.crossings,
                        c.collisions,
                        c.uncleared,
                        c.min_distance_m,
                        c.avg_speed_mps,
                        c.peak_accel_mps2_p95,
                        c.peak_accel_mps2_max,
                        100.0 * c.hard_braking_share,
                        100.0 * c.slowed_share,
                        c.median_peak_decel_mps2_slowed
                    )
                    .map_err(io)?;
                }
            }
        }
        Command::Run { live, json, bus } => {
            let bus = bus.validate().map_err(|e| usage(e.to_string()))?;
            bus::run(&mut out, bus, live, json)?;
        }
        Command::Bench {
            live,
            ping_rate_hz,
            json,
            bus,
        } => {
            let bus = bus.validate().map_err(|e| usage(e.to_string()))?;
            bus::bench(&mut out, bus, live, ping_rate_hz, json)?;
        }
        Command::Envelope {
            decision,
            gap_step,
            speed_step,
            delay_step,
            state,
            out: out_dir,
            json,
        } => {
            let rule = rule_for(&state)?;
            let gap_step = check_seconds("--gap-step", gap_step, 0.01, 12.0)?;
            let delay_step = check_seconds("--delay-step", delay_step, 0.01, 0.5)?;
            if !(speed_step.is_finite() && (0.1..=12.0).contains(&speed_step)) {
                return Err(usage(format!(
                    "--speed-step must be a speed in [0.1, 12] m/s, got {speed_step}"
                )));
            }
            let decisions = sweep_decisions(decision);
            let grid = crate::envelope::EnvelopeGrid::new(gap_step, speed_step, delay_step);
            let cells = grid.cells();
            let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
            let started = std::time::Instant::now();
            let results = crate::envelope::run_envelope(&cells, decisions, rule, threads)
                .map_err(|e| usage(e.to_string()))?;
            let seconds = started.elapsed().as_secs_f64();
            let verdict = crate::envelope::summarise(&results, decisions);
            let summary = EnvelopeJson {
                verdict: &verdict,
                seconds,
                cells_per_s: results.len() as f64 / seconds.max(1e-9),
                threads,
                state: state.to_uppercase(),
                grid: &grid,
            };
            if let Some(dir) = &out_dir {
                write_envelope(dir, &results, &summary)?;
            }
            if json {
                print_json(out, &summary)?;
            } else {
                write_envelope_text(out, &summary)?;
                if let Some(dir) = &out_dir {
                    writeln!(
                        out,
                        "wrote {0}/envelope.csv, {0}/summary.json and the heat maps",
                        dir.display()
                    )
                    .map_err(io)?;
                }
            }
        }
        Command::SolvePomdp { repeat, json } => {
            if repeat == 0 || repeat > 1000 {
                return Err(usage(format!(
                    "--repeat must be between 1 and 1000, got {repeat}"
                )));
            }
            let params = crate::study::study_params(DecisionProfile::default())
                .map_err(|e| usage(e.to_string()))?;
            let rates = crosswalk_law::policy::pomdp::PedestrianRates::shipped().map_err(io)?;
            let model = crosswalk_law::policy::pomdp::model_for(&params, &rates).map_err(io)?;
            let mut times_ms = Vec::new();
            let mut last = None;
            for _ in 0..repeat {
                let started = std::time::Instant::now();
                let table = crosswalk_law::policy::pomdp::solve(&model).map_err(io)?;
                times_ms.push(started.elapsed().as_secs_f64() * 1e3);
                last = Some(table);
            }
            let table = last.ok_or_else(|| usage("nothing solved"))?;
            let mut sorted = times_ms.clone();
            sorted.sort_by(f64::total_cmp);
            let report = SolveReport {
                model_key: format!("{:016x}", model.key()),
                states: model.state_count(),
                actions: crosswalk_law::policy::pomdp::ACTION_COUNT,
                sweeps: table.iterations(),
                residual: table.residual(),
                bellman_residual: crosswalk_law::policy::pomdp::bellman_residual(&table),
                median_ms: sorted[sorted.len() / 2],
                min_ms: sorted[0],
                max_ms: sorted[sorted.len() - 1],
                times_ms,
            };
            if json {
                print_json(out, &report)?;
            } else {
                writeln!(
                    out,
                    "{} states x {} actions, {} sweeps to residual {:.2e} (Bellman residual of Q {:.2e})",
                    report.states, report.actions, report.sweeps, report.residual, report.bellman_residual
                )
                .map_err(io)?;
                writeln!(
                    out,
                    "solve time over {repeat} runs: median {:.1} ms, min {:.1} ms, max {:.1} ms (model {})",
                    report.median_ms, report.min_ms, report.max_ms, report.model_key
                )
                .map_err(io)?;
            }
        }
        Command::FitPedestrian {
            out: out_path,
            pedestrians_per_case,
            seed,
            state,
            json,
        } => {
            let rule = rule_for(&state)?;
            if pedestrians_per_case == 0 || pedestrians_per_case > 1_000_000 {
                return Err(usage(format!(
                    "--pedestrians-per-case must be between 1 and 1000000, got {pedestrians_per_case}"
                )));
            }
            let config = crate::fit::FitConfig {
                pedestrians_per_case,
                seed,
                rule,
                state_code: state.to_ascii_uppercase(),
                step_s: 0.5,
                command: format!(
                    "crosswalk-fleet-sim fit-pedestrian --pedestrians-per-case {pedestrians_per_case} --seed {seed} --state {}",
                    state.to_ascii_uppercase()
                ),
            };
            let rates = crate::fit::fit_pedestrian_rates(&config).map_err(io)?;
            if let Some(path) = &out_path {
                let mut text = serde_json::to_string_pretty(&rates).map_err(io)?;
                text.push('\n');
                if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                    std::fs::create_dir_all(dir)
                        .map_err(|e| io(format!("{}: {e}", dir.display())))?;
                }
                std::fs::write(path, text).map_err(|e| io(format!("{}: {e}", path.display())))?;
            }
            if json {
                print_json(out, &rates)?;
            } else {
                writeln!(
                    out,
                    "onset  P(c: false -> true) = {:.5} per {} s ({} of {} steps)",
                    rates.onset.probability,
                    rates.step_s,
                    rates.onset.transitions,
                    rates.onset.exposure_steps
                )
                .map_err(io)?;
                writeln!(
                    out,
                    "exit   P(c: true -> false) = {:.5} per {} s ({} of {} steps)",
                    rates.exit.probability,
                    rates.step_s,
                    rates.exit.transitions,
                    rates.exit.exposure_steps
                )
                .map_err(io)?;
                if let Some(path) = &out_path {
                    writeln!(out, "wrote {}", path.display()).map_err(io)?;
                }
            }
        }
        Command::Sweep {
            decision,
            gap_step,
            max_gap,
            state,
            out: out_dir,
            json,
        } => {
            let rule = rule_for(&state)?;
            let gap_step = check_seconds("--gap-step", gap_step, 0.01, 10.0)?;
            let max_gap = check_seconds("--max-gap", max_gap, gap_step, 60.0)?;
            let gaps = gap_grid(gap_step, max_gap);
            let decisions = sweep_decisions(decision);
            let mut rows: Vec<SweepRow> = Vec::new();
            for &decision in decisions {
                rows.extend(sweep(decision, rule, &gaps).map_err(|e| usage(e.to_string()))?);
            }
            let summaries = summarise(&rows, ControllerParams::SIMULATION.comfort_accel_mps2);
            if let Some(dir) = &out_dir {
                write_sweep(dir, &rows, &summaries)?;
            }
            if json {
                print_json(out, &summaries)?;
            } else {
                writeln!(
                    out,
                    "decision  lane  side      crossings  collisions  min dist  mean speed  max |a|  hard-brake  >a_cmf  illegal (+speed_up)"
                )
                .map_err(io)?;
                for s in &summaries {
                    writeln!(
                        out,
                        "{:<8}  {:<4}  {:<8}  {:>9}  {:>10}  {:>6.2} m  {:>6.2} m/s  {:>7.2}  {:>10}  {:>6}  {} (+{})",
                        s.decision.as_str(),
                        s.lane,
                        s.side.as_str(),
                        s.crossings,
                        s.collisions,
                        s.min_distance_m,
                        s.mean_avg_speed_mps,
                        s.max_peak_accel_mps2,
                        s.hard_braking,
                        s.above_comfort,
                        s.legality_violations,
                        s.legality_violations_speed_up
                    )
                    .map_err(io)?;
                }
                if let Some(dir) = &out_dir {
                    writeln!(
                        out,
                        "wrote {0}/sweep.csv and {0}/summary.json",
                        dir.display()
                    )
                    .map_err(io)?;
                }
            }
        }
    }
    Ok(())
}

fn sweep_decisions(decision: SweepDecision) -> &'static [DecisionProfile] {
    match decision {
        SweepDecision::Paper => &[DecisionProfile::Paper],
        SweepDecision::Guarded => &[DecisionProfile::Guarded],
        SweepDecision::Both => &[DecisionProfile::Paper, DecisionProfile::Guarded],
    }
}

/// `envelope --json`: the fields first, then how long the grid took.
#[derive(Serialize)]
struct EnvelopeJson<'a> {
    #[serde(flatten)]
    verdict: &'a crate::envelope::EnvelopeSummary,
    seconds: f64,
    cells_per_s: f64,
    threads: usize,
    state: String,
    grid: &'a crate::envelope::EnvelopeGrid,
}

fn write_envelope_text(out: &mut dyn Write, s: &EnvelopeJson<'_>) -> Result<(), CliError> {
    let v = s.verdict;
    writeln!(
        out,
        "{} cells ({} avoidable) in {:.1} s on {} threads ({:.0} cells/s), state {}",
        v.cells, v.avoidable, s.seconds, s.threads, s.cells_per_s, s.state
    )
    .map_err(io)?;
    writeln!(
        out,
        "decision  contacts where avoidable  contacts where unavoidable  closest where avoidable"
    )
    .map_err(io)?;
    for (name, avoidable) in &v.contacts_in_avoidable {
        writeln!(
            out,
            "{:<8}  {:>24}  {:>26}  {:>21.3} m",
            name,
            avoidable,
            v.contacts_in_unavoidable.get(name).copied().unwrap_or(0),
            v.min_margin_m.get(name).copied().unwrap_or(f64::NAN)
        )
        .map_err(io)?;
    }
    for c in &v.avoidable_contacts {
        writeln!(
            out,
            "  {} contact: gap {:.2} s, {} lanes, lane {}, {} side, {:.1} m/s, delay {:.2} s ({} would have kept {:.2} m)",
            c.decision.as_str(),
            c.cell.gap_s,
            c.cell.lanes,
            crate::scenario::lane_name(c.cell.lane),
            c.cell.side.as_str(),
            c.cell.speed_limit_mps,
            c.cell.delay_s,
            c.best_escape.as_str(),
            c.best_escape_margin_m
        )
        .map_err(io)?;
    }
    Ok(())
}

fn write_envelope(
    dir: &std::path::Path,
    results: &[crate::envelope::CellResult],
    summary: &EnvelopeJson<'_>,
) -> Result<(), CliError> {
    let mut csv = String::from(
        "gap_s,lanes,lane,side,speed_limit_mps,delay_s,avoidable,brake_margin_m,hold_margin_m,throttle_margin_m,decision,min_distance_m,contact,peak_accel_mps2\n",
    );
    for r in results {
        let c = &r.cell;
        for run in &r.runs {
            csv.push_str(&format!(
                "{:.2},{},{},{},{:.2},{:.2},{},{:.4},{:.4},{:.4},{},{:.4},{},{:.4}\n",
                c.gap_s,
                c.lanes,
                crate::scenario::lane_name(c.lane),
                c.side.as_str(),
                c.speed_limit_mps,
                c.delay_s,
                r.avoidable,
                r.escapes.brake_m,
                r.escapes.hold_m,
                r.escapes.throttle_m,
                run.decision.as_str(),
                run.min_distance_m,
                run.contact,
                run.peak_accel_mps2
            ));
        }
    }
    write_csv_and_summary(dir, "envelope.csv", &csv, summary)?;
    crate::figures::envelope_figures(results, dir).map_err(io)?;
    Ok(())
}

#[derive(Serialize)]
struct SolveReport {
    model_key: String,
    states: usize,
    actions: usize,
    sweeps: u32,
    residual: f64,
    bellman_residual: f64,
    median_ms: f64,
    min_ms: f64,
    max_ms: f64,
    times_ms: Vec<f64>,
}

#[derive(Serialize)]
struct StudySummary {
    crossings: usize,
    crossings_per_s: f64,
    via: Via,
    seed: u64,
    cases: Vec<crate::study::StudyCase>,
}

/// Columns every per-crossing CSV shares, after its own leading ones.
const OUTCOME_COLUMNS: &str = "accepted_gap_s,modes,min_distance_m,avg_speed_mps,peak_accel_mps2,collision,legality_violations,legality_violations_speed_up,stop_distance_m,peak_decel_mps2,min_speed_mps";

fn outcome_columns(o: &crate::trial::TrialOutcome) -> String {
    format!(
        "{:.4},{},{:.4},{:.4},{:.4},{},{},{},{},{:.4},{:.4}",
        o.accepted_gap_s,
        modes_text(&o.modes).replace(" > ", ">"),
        o.min_distance_m,
        o.avg_speed_mps,
        o.peak_accel_mps2,
        o.collision,
        o.legality_violations,
        o.legality_violations_speed_up,
        o.stop_distance_m
            .map_or(String::new(), |d| format!("{d:.4}")),
        o.peak_decel_mps2,
        o.min_speed_mps
    )
}

/// Writes `<csv_name>` (one row per crossing: `leading` columns, then the outcome's)
/// and `summary.json` into `dir`.
fn write_results<'a>(
    dir: &std::path::Path,
    csv_name: &str,
    leading_header: &str,
    rows: impl Iterator<Item = (String, &'a crate::trial::TrialOutcome)>,
    summary: &impl Serialize,
) -> Result<(), CliError> {
    let mut csv = format!("{leading_header},{OUTCOME_COLUMNS}\n");
    for (leading, outcome) in rows {
        csv.push_str(&format!("{leading},{}\n", outcome_columns(outcome)));
    }
    write_csv_and_summary(dir, csv_name, &csv, summary)
}

/// Writes `csv` as `<csv_name>` and `summary` as `summary.json` into `dir`, creating it.
fn write_csv_and_summary(
    dir: &std::path::Path,
    csv_name: &str,
    csv: &str,
    summary: &(impl Serialize + ?Sized),
) -> Result<(), CliError> {
    std::fs::create_dir_all(dir).map_err(|e| io(format!("{}: {e}", dir.display())))?;
    let csv_path = dir.join(csv_name);
    std::fs::write(&csv_path, csv).map_err(|e| io(format!("{}: {e}", csv_path.display())))?;
    let json_path = dir.join("summary.json");
    let text = serde_json::to_string_pretty(summary).map_err(io)?;
    std::fs::write(&json_path, text).map_err(|e| io(format!("{}: {e}", json_path.display())))?;
    Ok(())
}

/// Prints `value` as pretty JSON: what `--json` means for every command.
pub(crate) fn print_json(out: &mut dyn Write, value: &impl Serialize) -> Result<(), CliError> {
    writeln!(out, "{}", serde_json::to_string_pretty(value).map_err(io)?).map_err(io)
}

fn write_study(
    dir: &std::path::Path,
    crossings: &[crate::study::StudyCrossing],
    summary: &StudySummary,
) -> Result<(), CliError> {
    let rows = crossings.iter().map(|c| {
        (
            format!(
                "{},{},{},{}",
                c.index,
                c.method.as_str(),
                c.lane,
                c.side.as_str()
            ),
            &c.outcome,
        )
    });
    write_results(dir, "study.csv", "index,method,lane,side", rows, summary)
}

fn write_trials(
    dir: &std::path::Path,
    results: &[crate::paper_trials::PaperTrialResult],
) -> Result<(), CliError> {
    let mut csv = String::from("trial,time_s,distance_to_stop_m,speed_mps,commanded_accel_mps2,actual_accel_mps2,mode,pedestrian_lateral_position_m\n");
    for r in results {
        for t in &r.trace {
            csv.push_str(&format!(
                "{},{:.2},{:.4},{:.4},{:.4},{:.4},{},{:.4}\n",
                r.trial,
                t.time_s,
                t.distance_to_stop_m,
                t.speed_mps,
                t.commanded_accel_mps2,
                t.actual_accel_mps2,
                t.mode.as_str(),
                t.pedestrian_lateral_position_m
            ));
        }
    }
    write_csv_and_summary(dir, "trials.csv", &csv, results)?;
    let labelled: Vec<(String, Vec<crate::trial::TraceSample>)> = results
        .iter()
        .map(|r| {
            let curb = match r.side {
                Side::Same => "right curb",
                Side::Opposite => "left curb",
            };
            (
                format!("Trial {} ({:.1} s gap, {curb})", r.trial, r.gap_s),
                r.trace.clone(),
            )
        })
        .collect();
    crate::figures::trials_figure(&labelled, dir).map_err(io)?;
    Ok(())
}

fn write_sweep(
    dir: &std::path::Path,
    rows: &[SweepRow],
    summaries: &[crate::sweep::CaseSummary],
) -> Result<(), CliError> {
    let rows = rows.iter().map(|r| {
        (
            format!("{},{},{}", r.decision.as_str(), r.lane, r.side.as_str()),
            &r.outcome,
        )
    });
    write_results(dir, "sweep.csv", "decision,lane,side", rows, &summaries)
}
