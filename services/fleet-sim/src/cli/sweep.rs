//! `sweep`: accepted gaps from one step to `--max-gap` in the paper's four cases.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use crosswalk_law::ControllerParams;

use super::{check_seconds, print_json, rule_for, CliError, ProfilesArg};
use crate::output::write_crossings;
use crate::sweep::{gap_grid, summarise, sweep, SweepRow};

#[derive(Debug, Args)]
pub(crate) struct SweepArgs {
    #[arg(long, value_enum, default_value = "both")]
    decision: ProfilesArg,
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
}

pub(crate) fn run(args: SweepArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let rule = rule_for(&args.state)?;
    let gap_step = check_seconds("--gap-step", args.gap_step, 0.01, 10.0)?;
    let max_gap = check_seconds("--max-gap", args.max_gap, gap_step, 60.0)?;
    let gaps = gap_grid(gap_step, max_gap);
    let mut rows: Vec<SweepRow> = Vec::new();
    for &decision in args.decision.profiles() {
        rows.extend(sweep(decision, rule, &gaps)?);
    }
    let summaries = summarise(&rows, ControllerParams::SIMULATION.comfort_accel_mps2);
    if let Some(dir) = &args.out {
        let table = rows.iter().map(|r| {
            (
                vec![
                    r.decision.as_str().to_owned(),
                    r.lane.to_string(),
                    r.side.as_str().to_owned(),
                ],
                &r.outcome,
            )
        });
        write_crossings(
            dir,
            "sweep.csv",
            &["decision", "lane", "side"],
            table,
            &summaries,
        )?;
    }
    if args.json {
        return print_json(out, &summaries);
    }
    writeln!(
        out,
        "decision  lane  side      crossings  collisions  min dist  mean speed  max |a|  hard-brake  >a_cmf  illegal (+speed_up)"
    )?;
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
        )?;
    }
    if let Some(dir) = &args.out {
        writeln!(
            out,
            "wrote {0}/sweep.csv and {0}/summary.json",
            dir.display()
        )?;
    }
    Ok(())
}
