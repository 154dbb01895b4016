//! `merge`: joins the parts of a sharded study (`study --shard K/N`) or envelope
//! (`envelope --shard K/N`) into the tables, summary and figures the single run writes.

use std::io::Write;
use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::Args;

use super::study::{print_cases, write_study, StudySummary};
use super::{check_seconds, envelope, print_json, CliError};
use crate::shard::{
    merge_behaviours, merge_envelope, merge_perception, merge_study, part_kind, read_parts,
    BehavioursPart, EnvelopePart, MergeError, PartKind, PerceptionPart, StudyPart,
};

#[derive(Debug, Args)]
pub(crate) struct MergeArgs {
    /// The directory holding every part (study-part-K-of-N.json or
    /// envelope-part-K-of-N.json, one run's parts only).
    #[arg(long)]
    parts: PathBuf,
    /// Write the single run's files here (may be --parts itself).
    #[arg(long)]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    /// Wait up to this long for parts still missing (the parts' pods writing them into
    /// a shared volume as they finish), s; 0 merges what is there now.
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    wait_s: f64,
}

/// How often a waiting merge looks at the parts again.
const POLL: Duration = Duration::from_secs(2);

pub(crate) fn run(args: MergeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let wait_s = check_seconds("--wait-s", args.wait_s, 0.0, 7.0 * 86_400.0)?;
    let deadline = Instant::now() + Duration::from_secs_f64(wait_s);
    let mut told = false;
    loop {
        match merge(&args, out) {
            Err(CliError::Merge(e @ (MergeError::Missing { .. } | MergeError::NoParts(_))))
                if Instant::now() < deadline =>
            {
                if !told {
                    eprintln!("merge: {e}; waiting up to {wait_s} s for the parts");
                    told = true;
                }
                std::thread::sleep(POLL.min(deadline - Instant::now()));
            }
            done => return done,
        }
    }
}

fn merge(args: &MergeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    match part_kind(&args.parts)? {
        PartKind::Study => merge_studies(args, out),
        PartKind::Envelope => {
            let parts = read_parts::<EnvelopePart>(&args.parts)?;
            let count = parts.len();
            let merged = merge_envelope(parts)?;
            envelope::write_merged(&args.out, &merged, count, args.json, out)
        }
        PartKind::Perception => {
            let parts = read_parts::<PerceptionPart>(&args.parts)?;
            let count = parts.len();
            let merged = merge_perception(parts)?;
            envelope::write_merged_perception(&args.out, merged, count, args.json, out)
        }
        PartKind::Behaviours => {
            let parts = read_parts::<BehavioursPart>(&args.parts)?;
            let count = parts.len();
            let merged = merge_behaviours(parts)?;
            envelope::write_merged_behaviours(&args.out, merged, count, args.json, out)
        }
    }
}

fn merge_studies(args: &MergeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let parts = read_parts::<StudyPart>(&args.parts)?;
    let count = parts.len();
    let merged = merge_study(parts)?;
    let summary = StudySummary::in_process(&merged.rows, merged.seed);
    write_study(&args.out, &merged.rows, &summary)?;
    if args.json {
        return print_json(out, &summary);
    }
    writeln!(
        out,
        "{} crossings from {count} parts ({} methods, {} crossings each, {}), seed {}: {}",
        merged.rows.len(),
        merged.methods.len(),
        merged.crossings,
        merged.state,
        merged.seed,
        args.out.display()
    )?;
    print_cases(out, &summary)
}
