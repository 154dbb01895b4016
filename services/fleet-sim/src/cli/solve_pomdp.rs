//! `solve-pomdp`: the POMDP's value iteration for the simulation table, timed.

use std::io::Write;

use clap::Args;
use serde::Serialize;

use crosswalk_law::policy::pomdp::{
    bellman_residual, model_for, solve, PedestrianRates, ACTION_COUNT,
};
use crosswalk_law::DecisionProfile;

use super::{print_json, usage, CliError};

#[derive(Debug, Args)]
pub(crate) struct SolvePomdpArgs {
    #[arg(long, default_value_t = 5)]
    repeat: u32,
    #[arg(long)]
    json: bool,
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

pub(crate) fn run(args: SolvePomdpArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let repeat = args.repeat;
    if repeat == 0 || repeat > 1000 {
        return Err(usage(format!(
            "--repeat must be between 1 and 1000, got {repeat}"
        )));
    }
    let params = crate::study::study_params(DecisionProfile::default())?;
    let rates = PedestrianRates::shipped()?;
    let model = model_for(&params, &rates)?;
    let mut times_ms = Vec::new();
    let mut last = None;
    for _ in 0..repeat {
        let started = std::time::Instant::now();
        let table = solve(&model)?;
        times_ms.push(started.elapsed().as_secs_f64() * 1e3);
        last = Some(table);
    }
    let Some(table) = last else {
        return Err(usage("nothing solved"));
    };
    let mut sorted = times_ms.clone();
    sorted.sort_by(f64::total_cmp);
    let report = SolveReport {
        model_key: format!("{:016x}", model.key()),
        states: model.state_count(),
        actions: ACTION_COUNT,
        sweeps: table.iterations(),
        residual: table.residual(),
        bellman_residual: bellman_residual(&table),
        median_ms: sorted[sorted.len() / 2],
        min_ms: sorted[0],
        max_ms: sorted[sorted.len() - 1],
        times_ms,
    };
    if args.json {
        return print_json(out, &report);
    }
    writeln!(
        out,
        "{} states x {} actions, {} sweeps to residual {:.2e} (Bellman residual of Q {:.2e})",
        report.states, report.actions, report.sweeps, report.residual, report.bellman_residual
    )?;
    writeln!(
        out,
        "solve time over {repeat} runs: median {:.1} ms, min {:.1} ms, max {:.1} ms (model {})",
        report.median_ms, report.min_ms, report.max_ms, report.model_key
    )?;
    Ok(())
}
