//! `merge`: joins the parts of a sharded study (`study --shard K/N`) into the tables,
//! summary and figures the single run writes.

use std::io::Write;
use std::path::PathBuf;

use clap::Args;

use super::study::{print_cases, write_study, StudySummary};
use super::{print_json, CliError};
use crate::shard::{merge_study, read_study_parts};

#[derive(Debug, Args)]
pub(crate) struct MergeArgs {
    /// The directory holding every part (study-part-K-of-N.json).
    #[arg(long)]
    parts: PathBuf,
    /// Write study.csv, summary.json and the figures here (may be --parts itself).
    #[arg(long)]
    out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
}

pub(crate) fn run(args: MergeArgs, out: &mut dyn Write) -> Result<(), CliError> {
    let parts = read_study_parts(&args.parts)?;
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
