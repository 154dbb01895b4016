//! `study`: the paper's Monte Carlo study (SPEC section 4), in-process on every core or
//! through the controller(s) on the bus in lock-step, with Fig. 4 and Fig. 5.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use clap::{Args, ValueEnum};
use serde::Serialize;
use zenoh::{Session, Wait};

use crosswalk_law::policy::PolicyKind;
use crosswalk_law::rule_table::StateCode;
use crosswalk_law::{DecisionProfile, Params, RightOfWayRule};

use super::bus::{connect, progress_bar};
use super::{
    check_seconds, print_json, rule_for, state_code, threads, usage, CliError, DecisionArg,
    ShardArgs,
};
use crate::bus::{BusArgs, BusError, BusOptions, OperatorApi};
use crate::bus_study::{check_controllers, run_study_via_bus, LockStep};
use crate::output::{create_dir, write_compact_json, write_crossings};
use crate::shard::{Shard, StudyPart};
use crate::study::{method_params, run_method_part, Method, StudyCase, StudyCrossing};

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

#[derive(Debug, Args)]
pub(crate) struct StudyArgs {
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
    /// With --shard, the part's file (study-part-K-of-N.json) instead.
    #[arg(long)]
    out: Option<PathBuf>,
    /// A part of the study (each method's crossings K*C/N up to (K+1)*C/N), in-process.
    #[command(flatten)]
    shard: ShardArgs,
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    lock_step: LockStepArgs,
    #[command(flatten)]
    bus: BusArgs,
}

/// `study --via zenoh` flags.
#[derive(Debug, Clone, Args)]
struct LockStepArgs {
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
        let timeout = check_seconds("--reply-timeout-s", self.reply_timeout_s, 0.01, 600.0)?;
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

/// `summary.json`: what the crossings did, the same for the same study however it was
/// run (its speed is in the `--json` report only).
#[derive(Serialize)]
pub(crate) struct StudySummary {
    crossings: usize,
    via: Via,
    seed: u64,
    cases: Vec<StudyCase>,
}

impl StudySummary {
    fn new(all: &[StudyCrossing], via: Via, seed: u64) -> StudySummary {
        StudySummary {
            crossings: all.len(),
            via,
            seed,
            cases: crate::study::summarise(all),
        }
    }

    /// The summary of crossings run in-process, whole or in parts.
    pub(crate) fn in_process(all: &[StudyCrossing], seed: u64) -> StudySummary {
        StudySummary::new(all, Via::InProcess, seed)
    }
}

/// What `--json` prints: the summary and how fast it ran.
#[derive(Serialize)]
struct StudyReport<'a> {
    crossings_per_s: f64,
    /// In-process: the crossings stepped; each other one had the same step-off as a
    /// stepped one of its case and took its outcome.
    #[serde(skip_serializing_if = "Option::is_none")]
    stepped_crossings: Option<usize>,
    #[serde(flatten)]
    summary: &'a StudySummary,
}

pub(crate) fn run(args: StudyArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let rule = rule_for(&args.state)?;
    let code = state_code(&args.state)?;
    let crossings = args.crossings;
    if crossings == 0 || crossings > 10_000_000 {
        return Err(usage(format!(
            "--crossings must be between 1 and 10000000, got {crossings}"
        )));
    }
    let mut requested: Vec<Method> = match args.decision {
        Some(decision) => vec![Method::from(DecisionProfile::from(decision))],
        None => args.method.into_iter().map(Method::from).collect(),
    };
    requested.dedup();
    let threads = threads();
    let seed = args.seed;
    if let Some(shard) = args.shard.shard()? {
        if args.via != Via::InProcess {
            return Err(usage("--shard runs in-process only"));
        }
        let Some(dir) = &args.out else {
            return Err(usage("--shard needs --out, where the part's file goes"));
        };
        let methods = if requested.is_empty() {
            Method::ALL.to_vec()
        } else {
            requested
        };
        let state = code.to_string();
        return run_part(
            dir, shard, crossings, methods, rule, state, seed, args.json, out,
        );
    }
    let started = Instant::now();
    let (all, stepped_crossings) = match args.via {
        Via::InProcess => {
            let methods = if requested.is_empty() {
                Method::ALL.to_vec()
            } else {
                requested
            };
            let mut all = Vec::new();
            let mut stepped = 0;
            for method in methods {
                let run = run_method_part(crossings, 0..crossings, method, rule, seed, threads)?;
                all.extend(run.crossings);
                stepped += run.stepped;
            }
            (all, Some(stepped))
        }
        Via::Zenoh => {
            let bus = args.bus.validate().map_err(|e| usage(e.to_string()))?;
            let all = via_bus(bus, &args.lock_step, crossings, requested, rule, code, seed)?;
            (all, None)
        }
    };
    let elapsed = started.elapsed().as_secs_f64();
    let summary = StudySummary::new(&all, args.via, seed);
    let crossings_per_s = all.len() as f64 / elapsed.max(1e-9);
    if let Some(dir) = &args.out {
        write_study(dir, &all, &summary)?;
    }
    if args.json {
        return print_json(
            out,
            &StudyReport {
                crossings_per_s,
                stepped_crossings,
                summary: &summary,
            },
        );
    }
    let how = match stepped_crossings {
        Some(stepped) => format!("{threads} threads, {stepped} stepped"),
        None => "through the bus".to_owned(),
    };
    writeln!(
        out,
        "{} crossings in {elapsed:.2} s ({crossings_per_s:.0} crossings/s, {how}), seed {seed}",
        summary.crossings
    )?;
    print_cases(out, &summary)
}

/// One part of a sharded study, into `dir`.
#[allow(clippy::too_many_arguments)]
fn run_part(
    dir: &Path,
    shard: Shard,
    crossings: usize,
    methods: Vec<Method>,
    rule: RightOfWayRule,
    state: String,
    seed: u64,
    json: bool,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    let threads = threads();
    let started = Instant::now();
    let range = shard.range(crossings);
    let mut rows = Vec::new();
    let mut stepped = 0;
    for &method in &methods {
        let run = run_method_part(crossings, range.clone(), method, rule, seed, threads)?;
        rows.extend(run.crossings);
        stepped += run.stepped;
    }
    let elapsed = started.elapsed().as_secs_f64();
    let count = rows.len();
    create_dir(dir)?;
    let path = dir.join(shard.file_name("study"));
    write_compact_json(
        &path,
        &StudyPart::new(seed, state, crossings, methods, shard, rows),
    )?;
    let crossings_per_s = count as f64 / elapsed.max(1e-9);
    if json {
        return print_json(
            out,
            &serde_json::json!({
                "shard": shard.to_string(),
                "first_index": range.start,
                "end_index": range.end,
                "crossings": count,
                "stepped_crossings": stepped,
                "crossings_per_s": crossings_per_s,
                "threads": threads,
                "seed": seed,
                "part": path,
            }),
        );
    }
    writeln!(
        out,
        "part {shard}: crossings {}..{} of each method, {} in all, in {elapsed:.2} s ({crossings_per_s:.0} crossings/s, {threads} threads, {stepped} stepped), seed {seed}: {}",
        range.start,
        range.end,
        count,
        path.display()
    )?;
    Ok(())
}

/// The study's table, a row per case and method.
pub(crate) fn print_cases(out: &mut dyn Write, summary: &StudySummary) -> Result<(), CliError> {
    writeln!(out, "method   lane  side      crossings  collisions  uncleared  min dist  avg speed  p95 |a|  max |a|  hard braking  slowed  median decel (slowed)")?;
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
        )?;
    }
    Ok(())
}

/// `study.csv`, `summary.json` and the figures, into `dir`.
pub(crate) fn write_study(
    dir: &Path,
    crossings: &[StudyCrossing],
    summary: &StudySummary,
) -> Result<(), CliError> {
    let rows = crossings.iter().map(|c| {
        (
            vec![
                c.index.to_string(),
                c.method.as_str().to_owned(),
                c.lane.to_string(),
                c.side.as_str().to_owned(),
            ],
            &c.outcome,
        )
    });
    write_crossings(
        dir,
        "study.csv",
        &["index", "method", "lane", "side"],
        rows,
        summary,
    )?;
    crate::figures::study_figures(crossings, dir)?;
    Ok(())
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
            Err(err) => return Err(err.into()),
        }
    }
}

/// The study through the bus, method by method.
fn via_bus(
    bus: BusOptions,
    args: &LockStepArgs,
    crossings: usize,
    requested: Vec<Method>,
    rule: RightOfWayRule,
    code: StateCode,
    seed: u64,
) -> Result<Vec<StudyCrossing>, CliError> {
    let lock_step = args.lock_step()?;
    let api = args.api()?;
    let (session, info) = connect(&bus)?;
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
            let params = method_params(method)?;
            if let Some(api) = &api {
                let before = api.put_params(params.get())?;
                previous.get_or_insert(before);
                await_params(&session, &bus, &params, code)?;
            } else {
                check_controllers(&session, &bus, params.get(), code)?;
            }
            let bar = progress_bar(crossings as u64, "crossings");
            bar.set_message(format!("{} via zenoh", method.as_str()));
            let mut tick = |done: usize| bar.set_position(done as u64);
            let (results, stats) = run_study_via_bus(
                &session, &bus, lock_step, crossings, method, rule, code, seed, &mut tick,
            )?;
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
        api.put_params(&before)?;
    }
    let _ = session.close().wait();
    outcome
}
