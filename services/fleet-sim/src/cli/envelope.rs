//! `envelope`: where physics lets the vehicle avoid contact on a dense grid, and what
//! each decision profile does there (SPEC section 5.4).

use std::io::Write;
use std::path::{Path, PathBuf};

use clap::Args;
use serde::Serialize;

use super::{check_seconds, print_json, rule_for, threads, usage, CliError, ProfilesArg};
use crate::envelope::{run_envelope, summarise, CellResult, EnvelopeGrid, EnvelopeSummary};
use crate::output::write_table_and_summary;
use crate::scenario::lane_name;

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
    /// Write envelope.csv, summary.json and the heat maps here.
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

/// `envelope --json`: the verdict first, then how long the grid took.
#[derive(Serialize)]
struct EnvelopeJson<'a> {
    #[serde(flatten)]
    verdict: &'a EnvelopeSummary,
    seconds: f64,
    cells_per_s: f64,
    threads: usize,
    state: String,
    grid: &'a EnvelopeGrid,
}

pub(crate) fn run(args: EnvelopeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let rule = rule_for(&args.state)?;
    let gap_step = check_seconds("--gap-step", args.gap_step, 0.01, 12.0)?;
    let delay_step = check_seconds("--delay-step", args.delay_step, 0.01, 0.5)?;
    let speed_step = args.speed_step;
    if !(speed_step.is_finite() && (0.1..=12.0).contains(&speed_step)) {
        return Err(usage(format!(
            "--speed-step must be a speed in [0.1, 12] m/s, got {speed_step}"
        )));
    }
    let decisions = args.decision.profiles();
    let grid = EnvelopeGrid::new(gap_step, speed_step, delay_step);
    let cells = grid.cells();
    let threads = threads();
    let started = std::time::Instant::now();
    let results = run_envelope(&cells, decisions, rule, threads)?;
    let seconds = started.elapsed().as_secs_f64();
    let verdict = summarise(&results, decisions);
    let summary = EnvelopeJson {
        verdict: &verdict,
        seconds,
        cells_per_s: results.len() as f64 / seconds.max(1e-9),
        threads,
        state: args.state.to_uppercase(),
        grid: &grid,
    };
    if let Some(dir) = &args.out {
        write_envelope(dir, &results, &summary)?;
    }
    if args.json {
        return print_json(out, &summary);
    }
    write_text(out, &summary)?;
    if let Some(dir) = &args.out {
        writeln!(
            out,
            "wrote {0}/envelope.csv, {0}/summary.json and the heat maps",
            dir.display()
        )?;
    }
    Ok(())
}

fn write_text(out: &mut dyn Write, s: &EnvelopeJson<'_>) -> Result<(), CliError> {
    let v = s.verdict;
    writeln!(
        out,
        "{} cells ({} avoidable) in {:.1} s on {} threads ({:.0} cells/s), state {}",
        v.cells, v.avoidable, s.seconds, s.threads, s.cells_per_s, s.state
    )?;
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
        writeln!(
            out,
            "  {} contact: gap {:.2} s, {} lanes, lane {}, {} side, {:.1} m/s, delay {:.2} s ({} would have kept {:.2} m)",
            c.decision.as_str(),
            c.cell.gap_s,
            c.cell.lanes,
            lane_name(c.cell.lane),
            c.cell.side.as_str(),
            c.cell.speed_limit_mps,
            c.cell.delay_s,
            c.best_escape.as_str(),
            c.best_escape_margin_m
        )?;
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
    summary: &EnvelopeJson<'_>,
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
