//! `trial`: one crossing, printed or as JSON.

use std::io::Write;

use clap::{Args, ValueEnum};
use serde::Serialize;

use crosswalk_law::{ControllerParams, DecisionProfile};

use super::{check_seconds, rule_for, usage, CliError, DecisionArg};
use crate::output::modes_text;
use crate::scenario::{Profile, Side};
use crate::trial::{run_trial, TrialConfig, TrialOutcome};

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

#[derive(Debug, Args)]
pub(crate) struct TrialArgs {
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
    // Numeric flags take negative values so the range checks in `run`, not the parser
    // ("unexpected argument '-1'"), report them.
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
    outcome: &'a TrialOutcome,
}

pub(crate) fn run(args: TrialArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let profile = match args.profile {
        ProfileArg::Simulation => Profile::Simulation,
        ProfileArg::Experimental => Profile::Experimental,
    };
    let side = match args.side {
        SideArg::Same => Side::Same,
        SideArg::Opposite => Side::Opposite,
    };
    let rule = rule_for(&args.state)?;
    let gap = check_seconds("--gap", args.gap, 0.01, 60.0)?;
    let plant_delay = check_seconds(
        "--plant-delay",
        args.plant_delay.unwrap_or(profile.plant_delay_s()),
        0.0,
        2.0,
    )?;
    let mut road = profile.road();
    if let Some(lanes) = args.lanes {
        road.lanes = lanes;
        road.check()
            .map_err(|_| usage(format!("--lanes must be in 1..=16, got {lanes}")))?;
    }
    let lane = args.lane;
    if lane >= road.ego_direction_lanes() {
        return Err(usage(format!(
            "--lane {lane}: the ego's direction has lanes 0..{} on a {}-lane road",
            road.ego_direction_lanes() - 1,
            road.lanes
        )));
    }
    let params = ControllerParams {
        decision: args.decision.into(),
        ..profile.params()
    }
    .validate()
    .map_err(|e| usage(e.to_string()))?;
    let mut config = TrialConfig::new(params, rule, road, lane, side, gap);
    config.plant_delay_s = plant_delay;
    let outcome = run_trial(&config);
    if args.json {
        let record = TrialJson {
            profile: profile.as_str(),
            decision: params.decision,
            state: args.state.to_ascii_uppercase(),
            lanes: road.lanes,
            lane,
            side,
            plant_delay_s: plant_delay,
            outcome: &outcome,
        };
        writeln!(out, "{}", serde_json::to_string(&record)?)?;
        return Ok(());
    }
    let stop = outcome
        .stop_distance_m
        .map_or("never".to_owned(), |d| format!("{d:.2} m"));
    writeln!(out, "modes               {}", modes_text(&outcome.modes))?;
    writeln!(out, "accepted gap        {:.2} s", outcome.accepted_gap_s)?;
    writeln!(out, "min distance        {:.2} m", outcome.min_distance_m)?;
    writeln!(out, "average speed       {:.2} m/s", outcome.avg_speed_mps)?;
    writeln!(
        out,
        "peak |accel|        {:.2} m/s^2",
        outcome.peak_accel_mps2
    )?;
    writeln!(out, "came to rest at d = {stop}")?;
    writeln!(out, "collision           {}", outcome.collision)?;
    writeln!(
        out,
        "legality violations {} (+{} in speed_up)",
        outcome.legality_violations, outcome.legality_violations_speed_up
    )?;
    Ok(())
}
