//! `fit-pedestrian`: the POMDP's pedestrian chain, fitted to this simulator's pedestrian.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use super::{print_json, rule_for, usage, CliError};
use crate::fit::{fit_pedestrian_rates, FitConfig};
use crate::output::{create_dir, OutputError};

#[derive(Debug, Args)]
pub(crate) struct FitPedestrianArgs {
    /// Write the rates here (JSON), e.g. crates/law/data/pedestrian_rates.json.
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
}

pub(crate) fn run(args: FitPedestrianArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let rule = rule_for(&args.state)?;
    let per_case = args.pedestrians_per_case;
    if per_case == 0 || per_case > 1_000_000 {
        return Err(usage(format!(
            "--pedestrians-per-case must be between 1 and 1000000, got {per_case}"
        )));
    }
    let state = args.state.to_ascii_uppercase();
    let config = FitConfig {
        pedestrians_per_case: per_case,
        seed: args.seed,
        rule,
        state_code: state.clone(),
        step_s: 0.5,
        command: format!(
            "crosswalk-fleet-sim fit-pedestrian --pedestrians-per-case {per_case} --seed {} --state {state}",
            args.seed
        ),
    };
    let rates = fit_pedestrian_rates(&config)?;
    if let Some(path) = &args.out {
        // The file ends in a newline, as the committed one does.
        let mut text = serde_json::to_string_pretty(&rates)?;
        text.push('\n');
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            create_dir(dir)?;
        }
        std::fs::write(path, text).map_err(|source| OutputError::Io {
            path: path.clone(),
            source,
        })?;
    }
    if args.json {
        return print_json(out, &rates);
    }
    writeln!(
        out,
        "onset  P(c: false -> true) = {:.5} per {} s ({} of {} steps)",
        rates.onset.probability, rates.step_s, rates.onset.transitions, rates.onset.exposure_steps
    )?;
    writeln!(
        out,
        "exit   P(c: true -> false) = {:.5} per {} s ({} of {} steps)",
        rates.exit.probability, rates.step_s, rates.exit.transitions, rates.exit.exposure_steps
    )?;
    if let Some(path) = &args.out {
        writeln!(out, "wrote {}", path.display())?;
    }
    Ok(())
}
