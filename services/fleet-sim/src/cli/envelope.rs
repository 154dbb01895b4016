//! `envelope`: where physics lets the vehicle avoid contact on a dense grid, and what
//! each decision profile does there (SPEC section 5.4).

use std::io::Write;
use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;

use super::{
    check_seconds, print_json, rule_for, threads, usage, CliError, ProfilesArg, ShardArgs,
};
use crate::envelope::{
    perception_conditions, run_envelope, run_perception_envelope, run_perception_part, summarise,
    summarise_condition, Cell, CellResult, Condition, ConditionSummary, EnvelopeGrid,
    EnvelopeSummary, GridSteps,
};
use crate::erratic::{
    erratic_behaviours, run_erratic_envelope, run_erratic_part, summarise_behaviour,
    BehaviourSummary,
};
use crate::output::write_table_and_summary;
use crate::output::{create_dir, write_compact_json};
use crate::perception::Sensor;
use crate::scenario::lane_name;
use crate::shard::{
    BehavioursPart, EnvelopePart, MergedBehaviours, MergedEnvelope, MergedPerception, Part,
    PerceptionPart, Shard, BEHAVIOURS_PART_FORMAT, PERCEPTION_PART_FORMAT,
};
use crate::study::Method;

#[derive(Debug, Args)]
pub(crate) struct EnvelopeArgs {
    #[arg(long, value_enum, default_value = "both")]
    decision: ProfilesArg,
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
    /// Run the grid under each imperfect-perception condition (latency, noise,
    /// dropouts, a pedestrian seen late, all together) instead of the perfect sensor
    /// alone: one verdict per condition (SPEC section 5.7).
    #[arg(long)]
    perception: bool,
    /// Run the grid with each erratic pedestrian (hesitates at the lane, stops in it,
    /// turns back, runs) as well as the paper's walker, the POMDP beside the hybrid
    /// profiles, contacts judged from her last change of behaviour (SPEC section 5.8).
    #[arg(long, conflicts_with = "perception")]
    behaviours: bool,
    /// With --behaviours: the perception's latency, s (the controller is told it, on
    /// top of the actuation delay).
    #[arg(
        long,
        default_value_t = 0.0,
        requires = "behaviours",
        allow_negative_numbers = true
    )]
    latency: f64,
    /// With --perception: run only this condition, named as its folder of heat maps is
    /// (`position-noise-0_3-m`); repeat it for several. With --behaviours: perceive the
    /// pedestrians through this one condition's sensor.
    #[arg(long = "condition", value_name = "NAME", conflicts_with = "latency")]
    conditions: Vec<String>,
    /// With --perception or --behaviours: leave the sensor's noise undeclared in the
    /// controller's parameters, so the law takes each frame as it comes rather than
    /// filtering the tracks (SPEC section 5.10).
    #[arg(long)]
    undeclared_noise: bool,
    /// Write envelope.csv, summary.json and the heat maps here (with --perception:
    /// perception.csv and summary.json).
    #[arg(long)]
    out: Option<PathBuf>,
    /// A part of the perfect sensor's grid (cells K*M/N up to (K+1)*M/N), written to
    /// --out as envelope-part-K-of-N.json.
    #[command(flatten)]
    shard: ShardArgs,
    #[arg(long)]
    json: bool,
}

/// The envelope's `summary.json`: the verdict, the state and the grid. Nothing in it
/// depends on the machine, so the same grid gives the same bytes, in one run or merged
/// from parts.
#[derive(Serialize)]
pub(crate) struct EnvelopeFile<'a> {
    #[serde(flatten)]
    verdict: &'a EnvelopeSummary,
    state: String,
    grid: &'a EnvelopeGrid,
}

/// `envelope --json`: the summary, then how long the grid took.
#[derive(Serialize)]
struct EnvelopeJson<'a> {
    #[serde(flatten)]
    file: EnvelopeFile<'a>,
    seconds: f64,
    cells_per_s: f64,
    threads: usize,
}

pub(crate) fn run(args: EnvelopeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let rule = rule_for(&args.state)?;
    let steps = GridSteps {
        gap_step_s: args.gap_step,
        speed_step_mps: args.speed_step,
        delay_step_s: args.delay_step,
    };
    let grid = EnvelopeGrid::checked(steps).map_err(usage)?;
    let decisions = args.decision.profiles();
    let cells = grid.cells();
    let threads = threads();
    let shard = args.shard.shard()?;
    if shard.is_some() && args.out.is_none() {
        return Err(usage("--shard needs --out, where the part's file goes"));
    }
    if args.perception {
        return run_perception(&args, steps, &grid, &cells, rule, threads, shard, out);
    }
    if args.behaviours {
        let latency_s = check_seconds("--latency", args.latency, 0.0, 0.5)?;
        let (condition, mut sensor) = behaviours_sensor(&args.conditions, latency_s)?;
        sensor.noise_declared &= !args.undeclared_noise;
        let chosen = Behaviours {
            condition,
            sensor,
            latency_s,
        };
        return run_behaviours(
            &args, steps, &grid, &cells, rule, chosen, threads, shard, out,
        );
    }
    if !args.conditions.is_empty() {
        return Err(usage("--condition needs --perception or --behaviours"));
    }
    if args.undeclared_noise {
        return Err(usage(
            "--undeclared-noise needs --perception or --behaviours",
        ));
    }
    let state = args.state.to_uppercase();
    let started = std::time::Instant::now();
    if let (Some(shard), Some(dir)) = (shard, &args.out) {
        let range = shard.range(cells.len());
        let results = run_envelope(&cells[range.clone()], decisions, rule, threads)?;
        let seconds = started.elapsed().as_secs_f64();
        let part = EnvelopePart::new(
            state,
            steps,
            decisions.to_vec(),
            cells.len(),
            shard,
            &results,
        );
        let done = PartDone {
            shard,
            range,
            cells: cells.len(),
            seconds,
            threads,
        };
        return done.write(dir, EnvelopePart::KIND, &part, args.json, out);
    }
    let results = run_envelope(&cells, decisions, rule, threads)?;
    let seconds = started.elapsed().as_secs_f64();
    let verdict = summarise(&results, decisions);
    let file = EnvelopeFile {
        verdict: &verdict,
        state,
        grid: &grid,
    };
    if let Some(dir) = &args.out {
        write_envelope(dir, &results, &file)?;
    }
    let cells_per_s = results.len() as f64 / seconds.max(1e-9);
    let head = format!(
        "{} cells ({} avoidable) in {seconds:.1} s on {threads} threads ({cells_per_s:.0} cells/s), state {}",
        verdict.cells, verdict.avoidable, file.state
    );
    if args.json {
        return print_json(
            out,
            &EnvelopeJson {
                file,
                seconds,
                cells_per_s,
                threads,
            },
        );
    }
    writeln!(out, "{head}")?;
    write_verdict(out, &verdict)?;
    if let Some(dir) = &args.out {
        writeln!(
            out,
            "wrote {0}/envelope.csv, {0}/summary.json and the heat maps",
            dir.display()
        )?;
    }
    Ok(())
}

/// `merge` of envelope parts: the single run's envelope.csv, summary.json and heat maps
/// into `dir`, and its verdict.
pub(crate) fn write_merged(
    dir: &Path,
    merged: &MergedEnvelope,
    parts: usize,
    json: bool,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    rule_for(&merged.state)?;
    let verdict = summarise(&merged.results, &merged.decisions);
    let file = EnvelopeFile {
        verdict: &verdict,
        state: merged.state.clone(),
        grid: &merged.grid,
    };
    write_envelope(dir, &merged.results, &file)?;
    if json {
        return print_json(out, &file);
    }
    writeln!(
        out,
        "{} cells ({} avoidable) from {parts} parts, state {}: {}",
        verdict.cells,
        verdict.avoidable,
        file.state,
        dir.display()
    )?;
    write_verdict(out, &verdict)
}

/// A part of the grid, run: where it goes and how it is reported.
struct PartDone {
    shard: Shard,
    range: std::ops::Range<usize>,
    /// Cells in the whole grid.
    cells: usize,
    seconds: f64,
    threads: usize,
}

impl PartDone {
    /// Writes `part` to `dir` as `<kind>-part-K-of-N.json` and reports it.
    fn write(
        &self,
        dir: &Path,
        kind: &str,
        part: &impl Serialize,
        json: bool,
        out: &mut dyn Write,
    ) -> Result<(), CliError> {
        create_dir(dir)?;
        let path = dir.join(self.shard.file_name(kind));
        write_compact_json(&path, part)?;
        let done = self.range.len();
        let cells_per_s = done as f64 / self.seconds.max(1e-9);
        if json {
            return print_json(
                out,
                &serde_json::json!({
                    "shard": self.shard.to_string(),
                    "first_index": self.range.start,
                    "end_index": self.range.end,
                    "cells": done,
                    "cells_per_s": cells_per_s,
                    "seconds": self.seconds,
                    "threads": self.threads,
                    "part": path,
                }),
            );
        }
        writeln!(
            out,
            "part {}: cells {}..{} of {}, in {:.2} s ({cells_per_s:.0} cells/s, {} threads): {}",
            self.shard,
            self.range.start,
            self.range.end,
            self.cells,
            self.seconds,
            self.threads,
            path.display()
        )?;
        Ok(())
    }
}

fn write_verdict(out: &mut dyn Write, v: &EnvelopeSummary) -> Result<(), CliError> {
    writeln!(
        out,
        "decision  contacts where avoidable  contacts where unavoidable  closest where avoidable"
    )?;
    for (name, avoidable) in &v.contacts_in_avoidable {
        writeln!(
            out,
            "{:<8}  {:>24}  {:>26}  {:>21.3} m",
            name,
            avoidable,
            v.contacts_in_unavoidable.get(name).copied().unwrap_or(0),
            v.min_margin_m.get(name).copied().unwrap_or(f64::NAN)
        )?;
    }
    for c in &v.avoidable_contacts {
        writeln!(out, "  {c}")?;
    }
    Ok(())
}

const ENVELOPE_HEADER: [&str; 14] = [
    "gap_s",
    "lanes",
    "lane",
    "side",
    "speed_limit_mps",
    "delay_s",
    "avoidable",
    "brake_margin_m",
    "hold_margin_m",
    "throttle_margin_m",
    "decision",
    "min_distance_m",
    "contact",
    "peak_accel_mps2",
];

fn write_envelope(
    dir: &Path,
    results: &[CellResult],
    summary: &EnvelopeFile<'_>,
) -> Result<(), CliError> {
    let rows = results.iter().flat_map(|r| {
        let c = &r.cell;
        r.runs.iter().map(move |run| {
            vec![
                format!("{:.2}", c.gap_s),
                c.lanes.to_string(),
                lane_name(c.lane),
                c.side.as_str().to_owned(),
                format!("{:.2}", c.speed_limit_mps),
                format!("{:.2}", c.delay_s),
                r.avoidable.to_string(),
                format!("{:.4}", r.escapes.brake_m),
                format!("{:.4}", r.escapes.hold_m),
                format!("{:.4}", r.escapes.throttle_m),
                run.decision.as_str().to_owned(),
                format!("{:.4}", run.min_distance_m),
                run.contact.to_string(),
                format!("{:.4}", run.peak_accel_mps2),
            ]
        })
    });
    write_table_and_summary(dir, "envelope.csv", &ENVELOPE_HEADER, rows, summary)?;
    crate::figures::envelope_figures(results, dir)?;
    Ok(())
}

/// The perception envelope's `summary.json`: one verdict per condition, then the run's
/// size; nothing that depends on the machine.
#[derive(Serialize)]
struct PerceptionFile<'a> {
    conditions: &'a [ConditionSummary],
    cells_per_condition: usize,
    crossings: usize,
    state: String,
    grid: &'a EnvelopeGrid,
}

/// `envelope --perception --json`: the summary, then how long it took.
#[derive(Serialize)]
struct PerceptionJson<'a> {
    #[serde(flatten)]
    file: PerceptionFile<'a>,
    seconds: f64,
    threads: usize,
}

/// The conditions `--condition` names (all without it), with the sensors' noise left
/// undeclared if asked.
fn conditions_for(names: &[String], undeclared_noise: bool) -> Result<Vec<Condition>, CliError> {
    let mut conditions = chosen_conditions(names)?;
    for condition in &mut conditions {
        condition.sensor.noise_declared &= !undeclared_noise;
    }
    Ok(conditions)
}

#[allow(clippy::too_many_arguments)]
fn run_perception(
    args: &EnvelopeArgs,
    steps: GridSteps,
    grid: &EnvelopeGrid,
    cells: &[Cell],
    rule: crosswalk_law::RightOfWayRule,
    threads: usize,
    shard: Option<Shard>,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    let methods = with_pomdp(args.decision.profiles());
    let conditions = conditions_for(&args.conditions, args.undeclared_noise)?;
    let state = args.state.to_uppercase();
    let started = std::time::Instant::now();
    if let (Some(shard), Some(dir)) = (shard, &args.out) {
        let range = shard.range(cells.len());
        let verdicts =
            run_perception_part(cells, range.clone(), &methods, rule, &conditions, threads)?;
        let part = PerceptionPart {
            format: PERCEPTION_PART_FORMAT.into(),
            state,
            steps,
            methods,
            conditions: conditions.iter().map(Condition::slug).collect(),
            undeclared_noise: args.undeclared_noise,
            cells: cells.len(),
            shard,
            verdicts,
        };
        let done = PartDone {
            shard,
            range,
            cells: cells.len(),
            seconds: started.elapsed().as_secs_f64(),
            threads,
        };
        return done.write(dir, PerceptionPart::KIND, &part, args.json, out);
    }
    let verdicts = run_perception_envelope(cells, &methods, rule, &conditions, threads)?;
    let seconds = started.elapsed().as_secs_f64();
    let file = perception_file(&verdicts, &methods, cells.len(), state, grid);
    if let Some(dir) = &args.out {
        write_perception(dir, &verdicts, &file)?;
    }
    let head = format!(
        "{} conditions x {} cells, {} crossings in {seconds:.1} s on {threads} threads, state {}",
        verdicts.len(),
        cells.len(),
        file.crossings,
        file.state
    );
    if args.json {
        return print_json(
            out,
            &PerceptionJson {
                file,
                seconds,
                threads,
            },
        );
    }
    writeln!(out, "{head}")?;
    print_conditions(out, &verdicts)?;
    if let Some(dir) = &args.out {
        writeln!(
            out,
            "wrote {0}/perception.csv, {0}/summary.json and a folder of heat maps per condition",
            dir.display()
        )?;
    }
    Ok(())
}

fn perception_file<'a>(
    verdicts: &'a [ConditionSummary],
    methods: &[Method],
    cells: usize,
    state: String,
    grid: &'a EnvelopeGrid,
) -> PerceptionFile<'a> {
    PerceptionFile {
        conditions: verdicts,
        cells_per_condition: cells,
        crossings: verdicts
            .iter()
            .map(|v| v.condition.seeds as usize * cells * methods.len())
            .sum(),
        state,
        grid,
    }
}

/// `merge` of perception parts: the single run's perception.csv, summary.json and heat
/// maps into `dir`, and its verdicts.
pub(crate) fn write_merged_perception(
    dir: &Path,
    merged: MergedPerception,
    parts: usize,
    json: bool,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    rule_for(&merged.state)?;
    let conditions = conditions_for(&merged.conditions, merged.undeclared_noise)?;
    let cells = merged.grid.cells();
    let verdicts: Vec<ConditionSummary> = conditions
        .iter()
        .zip(&merged.verdicts)
        .map(|(condition, verdicts)| {
            summarise_condition(&cells, &merged.methods, condition, verdicts)
        })
        .collect();
    let file = perception_file(
        &verdicts,
        &merged.methods,
        cells.len(),
        merged.state.clone(),
        &merged.grid,
    );
    write_perception(dir, &verdicts, &file)?;
    if json {
        return print_json(out, &file);
    }
    writeln!(
        out,
        "{} conditions x {} cells, {} crossings from {parts} parts, state {}: {}",
        verdicts.len(),
        cells.len(),
        file.crossings,
        file.state,
        dir.display()
    )?;
    print_conditions(out, &verdicts)
}

fn write_perception(
    dir: &Path,
    verdicts: &[ConditionSummary],
    file: &PerceptionFile<'_>,
) -> Result<(), CliError> {
    let rows = verdicts.iter().flat_map(|v| {
        v.runs.iter().map(move |run| {
            let s = &v.condition.sensor;
            vec![
                v.condition.name.clone(),
                format!("{:.3}", s.latency_s),
                v.condition.latency_told.to_string(),
                s.age_known.to_string(),
                s.noise_declared.to_string(),
                format!("{:.2}", s.position_sigma_m),
                format!("{:.2}", s.velocity_sigma_mps),
                format!("{:.2}", s.dropout),
                s.seen_within_m.map_or(String::new(), |m| format!("{m:.2}")),
                v.condition.seeds.to_string(),
                v.cells.to_string(),
                v.avoidable.to_string(),
                run.decision.as_str().to_owned(),
                run.contacts_in_avoidable.to_string(),
                run.contacts_in_unavoidable.to_string(),
                format!("{:.4}", run.min_margin_m),
                format!("{:.4}", run.mean_speed_mps),
            ]
        })
    });
    write_table_and_summary(dir, "perception.csv", &PERCEPTION_HEADER, rows, file)?;
    for verdict in verdicts {
        let condition_dir = dir.join(verdict.condition.slug());
        crate::figures::envelope_figures(&verdict.cell_results, &condition_dir)?;
    }
    Ok(())
}

fn print_conditions(out: &mut dyn Write, verdicts: &[ConditionSummary]) -> Result<(), CliError> {
    writeln!(
        out,
        "{:<34}  {:>9}  {:<8}  {:>19}  {:>21}  {:>16}  {:>10}",
        "condition",
        "avoidable",
        "decision",
        "contacts avoidable",
        "contacts unavoidable",
        "closest avoid.",
        "mean speed"
    )?;
    for v in verdicts {
        for run in &v.runs {
            writeln!(
                out,
                "{:<34}  {:>9}  {:<8}  {:>19}  {:>21}  {:>14.3} m  {:>6.3} m/s",
                v.condition.name,
                v.avoidable,
                run.decision.as_str(),
                run.contacts_in_avoidable,
                run.contacts_in_unavoidable,
                run.min_margin_m,
                run.mean_speed_mps
            )?;
        }
    }
    for v in verdicts {
        for run in &v.runs {
            for c in run.avoidable_contacts.iter().take(3) {
                writeln!(out, "  {}, {c}", v.condition.name)?;
            }
        }
    }
    Ok(())
}

/// The perception conditions named by `--condition`, in the order they are run; all of
/// them if none is named.
fn chosen_conditions(names: &[String]) -> Result<Vec<Condition>, CliError> {
    let all = perception_conditions();
    if names.is_empty() {
        return Ok(all);
    }
    if let Some(unknown) = names
        .iter()
        .find(|name| !all.iter().any(|c| &c.slug() == *name))
    {
        let known: Vec<String> = all.iter().map(Condition::slug).collect();
        return Err(usage(format!(
            "--condition {unknown:?} is not a perception condition; they are: {}",
            known.join(", ")
        )));
    }
    Ok(all
        .into_iter()
        .filter(|c| names.contains(&c.slug()))
        .collect())
}

const PERCEPTION_HEADER: [&str; 17] = [
    "condition",
    "latency_s",
    "latency_told",
    "age_known",
    "noise_declared",
    "position_sigma_m",
    "velocity_sigma_mps",
    "dropout",
    "seen_within_m",
    "seeds",
    "cells",
    "avoidable",
    "decision",
    "contacts_in_avoidable",
    "contacts_in_unavoidable",
    "min_margin_m",
    "mean_speed_mps",
];

/// The hybrid profiles asked for, and the POMDP beside them.
fn with_pomdp(profiles: &[crosswalk_law::DecisionProfile]) -> Vec<Method> {
    let mut methods: Vec<Method> = profiles.iter().map(|&d| d.into()).collect();
    methods.push(Method::Pomdp);
    methods
}

/// The behaviour envelope's `summary.json`: one verdict per behaviour, then the run's
/// size; nothing that depends on the machine.
#[derive(Serialize)]
struct BehavioursFile<'a> {
    behaviours: &'a [BehaviourSummary],
    /// The perception condition the pedestrians were perceived through, if one was named.
    #[serde(skip_serializing_if = "Option::is_none")]
    condition: Option<&'a str>,
    latency_s: f64,
    /// The controller's parameters declared the sensor's noise (SPEC section 5.10).
    noise_declared: bool,
    crossings: usize,
    state: String,
    grid: &'a EnvelopeGrid,
}

/// `envelope --behaviours --json`: the summary, then how long it took.
#[derive(Serialize)]
struct BehavioursJson<'a> {
    #[serde(flatten)]
    file: BehavioursFile<'a>,
    seconds: f64,
    threads: usize,
}

/// What the behaviour envelope perceives through: a condition's sensor (by name), or a
/// perfect one with a latency.
struct Behaviours {
    condition: Option<String>,
    sensor: Sensor,
    latency_s: f64,
}

/// The sensor `--behaviours` perceives through: the one `--condition` named, or a perfect
/// one `latency_s` late. The behaviour envelope tells the controller the latency on top
/// of the actuation delay, so a condition whose latency it is not told (or is given as
/// the perception's age) would be another experiment: refused.
fn behaviours_sensor(
    names: &[String],
    latency_s: f64,
) -> Result<(Option<String>, Sensor), CliError> {
    if names.is_empty() {
        let sensor = Sensor {
            latency_s,
            ..Sensor::PERFECT
        };
        return Ok((None, sensor));
    }
    match chosen_conditions(names)?.as_slice() {
        [condition] => {
            if condition.sensor.latency_s > 0.0 && !condition.latency_told {
                return Err(usage(format!(
                    "--behaviours tells the controller the perception's latency: name a \
                     \"told\" condition rather than {:?}, or give --latency",
                    condition.slug()
                )));
            }
            Ok((Some(condition.name.clone()), condition.sensor))
        }
        _ => Err(usage("--behaviours runs under one --condition at a time")),
    }
}

#[allow(clippy::too_many_arguments)]
fn run_behaviours(
    args: &EnvelopeArgs,
    steps: GridSteps,
    grid: &EnvelopeGrid,
    cells: &[Cell],
    rule: crosswalk_law::RightOfWayRule,
    chosen: Behaviours,
    threads: usize,
    shard: Option<Shard>,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    let methods = with_pomdp(args.decision.profiles());
    let behaviours = erratic_behaviours();
    let state = args.state.to_uppercase();
    let started = std::time::Instant::now();
    if let (Some(shard), Some(dir)) = (shard, &args.out) {
        let range = shard.range(cells.len());
        let judged = run_erratic_part(
            cells,
            range.clone(),
            &methods,
            rule,
            &behaviours,
            chosen.sensor,
            threads,
        )?;
        let part = BehavioursPart {
            format: BEHAVIOURS_PART_FORMAT.into(),
            state,
            steps,
            methods,
            condition: args.conditions.first().cloned(),
            latency_s: chosen.latency_s,
            undeclared_noise: args.undeclared_noise,
            cells: cells.len(),
            shard,
            judged,
        };
        let done = PartDone {
            shard,
            range,
            cells: cells.len(),
            seconds: started.elapsed().as_secs_f64(),
            threads,
        };
        return done.write(dir, BehavioursPart::KIND, &part, args.json, out);
    }
    let verdicts =
        run_erratic_envelope(cells, &methods, rule, &behaviours, chosen.sensor, threads)?;
    let seconds = started.elapsed().as_secs_f64();
    let file = behaviours_file(&verdicts, &methods, &chosen, state, grid);
    if let Some(dir) = &args.out {
        write_behaviours(dir, &verdicts, &file)?;
    }
    let head = format!(
        "{} behaviours, {} crossings in {seconds:.1} s on {threads} threads, {}, state {}",
        verdicts.len(),
        file.crossings,
        perceived(&chosen),
        file.state
    );
    if args.json {
        return print_json(
            out,
            &BehavioursJson {
                file,
                seconds,
                threads,
            },
        );
    }
    writeln!(out, "{head}")?;
    print_behaviours(out, &verdicts)?;
    if let Some(dir) = &args.out {
        writeln!(
            out,
            "wrote {0}/behaviours.csv, {0}/summary.json and a folder of heat maps per behaviour",
            dir.display()
        )?;
    }
    Ok(())
}

fn perceived(chosen: &Behaviours) -> String {
    match &chosen.condition {
        Some(name) => format!("perceived through \"{name}\""),
        None => format!("latency {:.0} ms", chosen.latency_s * 1e3),
    }
}

fn behaviours_file<'a>(
    verdicts: &'a [BehaviourSummary],
    methods: &[Method],
    chosen: &'a Behaviours,
    state: String,
    grid: &'a EnvelopeGrid,
) -> BehavioursFile<'a> {
    BehavioursFile {
        behaviours: verdicts,
        condition: chosen.condition.as_deref(),
        latency_s: chosen.sensor.latency_s,
        noise_declared: chosen.sensor.noise_declared,
        crossings: verdicts.iter().map(|v| v.cells * methods.len()).sum(),
        state,
        grid,
    }
}

/// `merge` of behaviour parts: the single run's behaviours.csv, summary.json and heat
/// maps into `dir`, and its verdicts.
pub(crate) fn write_merged_behaviours(
    dir: &Path,
    merged: MergedBehaviours,
    parts: usize,
    json: bool,
    out: &mut dyn Write,
) -> Result<(), CliError> {
    rule_for(&merged.state)?;
    let names: Vec<String> = merged.condition.iter().cloned().collect();
    let (condition, mut sensor) = behaviours_sensor(&names, merged.latency_s)?;
    sensor.noise_declared &= !merged.undeclared_noise;
    let chosen = Behaviours {
        condition,
        sensor,
        latency_s: merged.latency_s,
    };
    let cells = merged.grid.cells();
    let verdicts: Vec<BehaviourSummary> = erratic_behaviours()
        .iter()
        .zip(&merged.judged)
        .map(|(erratic, judged)| summarise_behaviour(&cells, &merged.methods, erratic, judged))
        .collect();
    let file = behaviours_file(
        &verdicts,
        &merged.methods,
        &chosen,
        merged.state.clone(),
        &merged.grid,
    );
    write_behaviours(dir, &verdicts, &file)?;
    if json {
        return print_json(out, &file);
    }
    writeln!(
        out,
        "{} behaviours, {} crossings from {parts} parts, {}, state {}: {}",
        verdicts.len(),
        file.crossings,
        perceived(&chosen),
        file.state,
        dir.display()
    )?;
    print_behaviours(out, &verdicts)
}

fn write_behaviours(
    dir: &Path,
    verdicts: &[BehaviourSummary],
    file: &BehavioursFile<'_>,
) -> Result<(), CliError> {
    let latency_s = file.latency_s;
    let rows = verdicts.iter().flat_map(|v| {
        v.runs.iter().map(move |run| {
            vec![
                v.name.clone(),
                format!("{latency_s:.3}"),
                v.cells.to_string(),
                run.method.as_str().to_owned(),
                run.contacts_avoidable.to_string(),
                run.contacts_clairvoyant_only.to_string(),
                run.contacts_unavoidable.to_string(),
                format!("{:.4}", run.min_margin_m),
                format!("{:.4}", run.mean_speed_mps),
            ]
        })
    });
    write_table_and_summary(dir, "behaviours.csv", &BEHAVIOURS_HEADER, rows, file)?;
    for verdict in verdicts {
        let slug = crate::output::slug(&verdict.name);
        crate::figures::envelope_figures(&verdict.cell_results, &dir.join(slug))?;
    }
    Ok(())
}

fn print_behaviours(out: &mut dyn Write, verdicts: &[BehaviourSummary]) -> Result<(), CliError> {
    writeln!(
        out,
        "{:<40}  {:>5}  {:<8}  {:>9}  {:>16}  {:>11}  {:>14}  {:>10}",
        "behaviour",
        "cells",
        "method",
        "avoidable",
        "clairvoyant only",
        "unavoidable",
        "closest",
        "mean speed"
    )?;
    for v in verdicts {
        for run in &v.runs {
            writeln!(
                out,
                "{:<40}  {:>5}  {:<8}  {:>9}  {:>16}  {:>11}  {:>12.3} m  {:>6.3} m/s",
                v.name,
                v.cells,
                run.method.as_str(),
                run.contacts_avoidable,
                run.contacts_clairvoyant_only,
                run.contacts_unavoidable,
                run.min_margin_m,
                run.mean_speed_mps
            )?;
        }
    }
    for v in verdicts {
        for run in &v.runs {
            for c in run.avoidable_contacts.iter().take(3) {
                writeln!(out, "  {}, {c}", v.name)?;
            }
        }
    }
    Ok(())
}

const BEHAVIOURS_HEADER: [&str; 9] = [
    "behaviour",
    "latency_s",
    "cells",
    "method",
    "contacts_avoidable",
    "contacts_clairvoyant_only",
    "contacts_unavoidable",
    "min_margin_m",
    "mean_speed_mps",
];
