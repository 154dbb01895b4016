//! The `crosswalk-fleet-sim` command line. Names and JSON fields are an interface:
//! people and scripts use them.
//!
//! One file per subcommand, each with its flags (a clap `Args` struct) and its `run`;
//! this file parses, dispatches, and turns errors into exit codes: 2 for bad arguments,
//! 1 for anything that failed while running.

use std::io::Write;

use clap::{Args, CommandFactory, Parser, Subcommand, ValueEnum};

use crosswalk_law::policy::pomdp::{PomdpError, RatesError, SolveError};
use crosswalk_law::rule_table::{RuleTable, StateCode};
use crosswalk_law::{DecisionProfile, ParamsError, RightOfWayRule};

use crate::bus::BusError;
use crate::figures::FigureError;
use crate::output::OutputError;
use crate::shard::{MergeError, Shard, MAX_SHARDS};
use crate::study::StudyError;

mod bench;
mod bus;
mod envelope;
mod fit_pedestrian;
mod merge;
mod paper_trials;
mod run;
mod solve_pomdp;
mod study;
mod sweep;
mod trial;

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

#[derive(Debug, Subcommand)]
enum Command {
    /// Run one crossing.
    Trial(trial::TrialArgs),
    /// Replay the six trials of the paper's experimental table with a 0.5 s delay.
    PaperTrials(paper_trials::PaperTrialsArgs),
    /// The paper's Monte Carlo study: in-process on every core, or through a running
    /// controller on the bus.
    Study(study::StudyArgs),
    /// The live closed loop: a fleet driving endless crossings in real time against
    /// the controller(s) on the bus.
    Run(run::RunArgs),
    /// The live closed loop as a load test, beside a raw Zenoh round trip to the same
    /// controller: latency overhead, missing commands, controller memory.
    Bench(bench::BenchArgs),
    /// Fit the POMDP's pedestrian chain (relevant or not, per 0.5 s) to this
    /// simulator's pedestrian model; the law crate embeds the result.
    FitPedestrian(fit_pedestrian::FitPedestrianArgs),
    /// Solve the POMDP (SPEC section 6) for the simulation table and the shipped
    /// pedestrian rates, `--repeat` times, and report the value iteration and its time.
    SolvePomdp(solve_pomdp::SolvePomdpArgs),
    /// Decide, on a dense grid of gaps, lanes, sides, speed limits, delays and lane
    /// counts, where physics lets the vehicle avoid contact, and run the profiles there.
    Envelope(envelope::EnvelopeArgs),
    /// Sweep accepted gaps over the paper's four cases with the simulation table.
    Sweep(sweep::SweepArgs),
    /// Join the parts of a sharded study or envelope (`study --shard K/N`, `envelope
    /// --shard K/N`) into the single run's tables, summary and figures.
    Merge(merge::MergeArgs),
}

/// Why a command did not complete.
#[derive(Debug, thiserror::Error)]
pub(crate) enum CliError {
    /// Bad arguments: exit code 2.
    #[error("{0}")]
    Usage(String),
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error(transparent)]
    Output(#[from] OutputError),
    #[error(transparent)]
    Figure(#[from] FigureError),
    #[error("the study: {0}")]
    Study(#[from] StudyError),
    #[error("merging the parts: {0}")]
    Merge(#[from] MergeError),
    #[error("the POMDP: {0}")]
    Pomdp(#[from] PomdpError),
    #[error("solving the POMDP: {0}")]
    Solve(#[from] SolveError),
    #[error("the pedestrian rates: {0}")]
    Rates(#[from] RatesError),
    #[error("the parameters: {0}")]
    Params(#[from] ParamsError),
    #[error("encoding JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("writing to standard output: {0}")]
    Stdout(#[from] std::io::Error),
}

pub(crate) fn usage(message: impl Into<String>) -> CliError {
    CliError::Usage(message.into())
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
    match dispatch(cli.command, out) {
        Ok(()) => 0,
        Err(err) => {
            eprintln!("error: {err}");
            match err {
                CliError::Usage(_) => 2,
                _ => 1,
            }
        }
    }
}

fn dispatch(command: Command, out: &mut dyn Write) -> Result<(), CliError> {
    match command {
        Command::Trial(args) => trial::run(args, out),
        Command::PaperTrials(args) => paper_trials::run(args, out),
        Command::Study(args) => study::run(args, out),
        Command::Run(args) => run::run(args, out),
        Command::Bench(args) => bench::run(args, out),
        Command::FitPedestrian(args) => fit_pedestrian::run(args, out),
        Command::SolvePomdp(args) => solve_pomdp::run(args, out),
        Command::Envelope(args) => envelope::run(args, out),
        Command::Sweep(args) => sweep::run(args, out),
        Command::Merge(args) => merge::run(args, out),
    }
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum DecisionArg {
    Paper,
    Guarded,
}

impl From<DecisionArg> for DecisionProfile {
    fn from(arg: DecisionArg) -> Self {
        match arg {
            DecisionArg::Paper => DecisionProfile::Paper,
            DecisionArg::Guarded => DecisionProfile::Guarded,
        }
    }
}

/// One decision profile, or both, for the commands that compare them.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum ProfilesArg {
    Paper,
    Guarded,
    Both,
}

impl ProfilesArg {
    pub(crate) fn profiles(self) -> &'static [DecisionProfile] {
        match self {
            ProfilesArg::Paper => &[DecisionProfile::Paper],
            ProfilesArg::Guarded => &[DecisionProfile::Guarded],
            ProfilesArg::Both => &[DecisionProfile::Paper, DecisionProfile::Guarded],
        }
    }
}

/// The shipped rule of the jurisdiction `--state` names.
pub(crate) fn rule_for(state: &str) -> Result<RightOfWayRule, CliError> {
    let code = state_code(state)?;
    RuleTable::shipped()
        .get(code)
        .map(|row| row.rule)
        .ok_or_else(|| usage(format!("--state: no rule for {code}")))
}

pub(crate) fn state_code(state: &str) -> Result<StateCode, CliError> {
    StateCode::parse(state).map_err(|e| usage(format!("--state: {e}")))
}

/// Which part of a sharded run this process runs: `--shard K/N`, or `--shards N` with K
/// from `JOB_COMPLETION_INDEX`, the variable a Kubernetes Indexed Job sets in each pod.
#[derive(Debug, Clone, Args)]
pub(crate) struct ShardArgs {
    /// Run only part K of N (0-based) of the same run, into --out; `merge` joins the
    /// parts into what the single run writes.
    #[arg(long, value_parser = Shard::parse, conflicts_with = "shards")]
    shard: Option<Shard>,
    /// Run part $JOB_COMPLETION_INDEX of N (as an Indexed Job's pod does).
    #[arg(long, value_name = "N")]
    shards: Option<usize>,
}

/// The variable that numbers a Kubernetes Indexed Job's pods from 0.
pub(crate) const COMPLETION_INDEX_VAR: &str = "JOB_COMPLETION_INDEX";

impl ShardArgs {
    pub(crate) fn shard(&self) -> Result<Option<Shard>, CliError> {
        let Some(count) = self.shards else {
            return Ok(self.shard);
        };
        if count == 0 || count > MAX_SHARDS {
            return Err(usage(format!(
                "--shards must be in 1..={MAX_SHARDS}, got {count}"
            )));
        }
        let index = std::env::var(COMPLETION_INDEX_VAR).map_err(|_| {
            usage(format!(
                "--shards {count} takes the part from {COMPLETION_INDEX_VAR}, which is not set \
                 (give --shard K/{count} outside an Indexed Job)"
            ))
        })?;
        Shard::parse(&format!("{}/{count}", index.trim()))
            .map(Some)
            .map_err(|e| usage(format!("{COMPLETION_INDEX_VAR}: {e}")))
    }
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

/// Prints `value` as pretty JSON: what `--json` means for every command.
pub(crate) fn print_json(
    out: &mut dyn Write,
    value: &(impl serde::Serialize + ?Sized),
) -> Result<(), CliError> {
    writeln!(out, "{}", serde_json::to_string_pretty(value)?)?;
    Ok(())
}

/// How many threads the in-process commands spread over.
pub(crate) fn threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
