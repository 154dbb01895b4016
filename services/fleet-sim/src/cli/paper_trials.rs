//! `paper-trials`: the six trials of the paper's experimental table, and Fig. 7.

use std::io::Write;
use std::path::{Path, PathBuf};

use clap::Args;

use super::{print_json, CliError};
use crate::output::{modes_text, write_table_and_summary};
use crate::paper_trials::{replay_all, PaperTrialResult};
use crate::scenario::Side;
use crate::trial::TraceSample;

#[derive(Debug, Args)]
pub(crate) struct PaperTrialsArgs {
    /// Write trials.csv (every step of every trial), summary.json and the paper's
    /// Fig. 7 here.
    #[arg(long)]
    out: Option<PathBuf>,
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: PaperTrialsArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let results = replay_all();
    if let Some(dir) = &args.out {
        write_trials(dir, &results)?;
    }
    if args.json {
        return print_json(out, &results);
    }
    writeln!(
        out,
        "trial  gap_s  side      paper mode    entered       peak decel  came to rest (d)  modes"
    )?;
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
        )?;
    }
    Ok(())
}

const TRIALS_HEADER: [&str; 8] = [
    "trial",
    "time_s",
    "distance_to_stop_m",
    "speed_mps",
    "commanded_accel_mps2",
    "actual_accel_mps2",
    "mode",
    "pedestrian_lateral_position_m",
];

fn write_trials(dir: &Path, results: &[PaperTrialResult]) -> Result<(), CliError> {
    let rows = results.iter().flat_map(|r| {
        r.trace.iter().map(|t| {
            vec![
                r.trial.to_string(),
                format!("{:.2}", t.time_s),
                format!("{:.4}", t.distance_to_stop_m),
                format!("{:.4}", t.speed_mps),
                format!("{:.4}", t.commanded_accel_mps2),
                format!("{:.4}", t.actual_accel_mps2),
                t.mode.as_str().to_owned(),
                format!("{:.4}", t.pedestrian_lateral_position_m),
            ]
        })
    });
    write_table_and_summary(dir, "trials.csv", &TRIALS_HEADER, rows, results)?;
    let labelled: Vec<(String, Vec<TraceSample>)> = results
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
    crate::figures::trials_figure(&labelled, dir)?;
    Ok(())
}
