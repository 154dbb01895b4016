//! The files the simulator writes: CSV tables (through the `csv` crate, which quotes a
//! field when it must) and pretty-printed JSON summaries.
//!
//! Numbers are formatted here, at a fixed precision per column, so that a table is the
//! same bytes for the same run on any machine and diffs show only what changed.

use std::path::{Path, PathBuf};

use serde::Serialize;

use crosswalk_law::Mode;

use crate::trial::TrialOutcome;

/// A file that could not be written; each variant names it.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: {source}", path.display())]
    Csv {
        path: PathBuf,
        #[source]
        source: csv::Error,
    },
    #[error("{}: {source}", path.display())]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
}

/// Creates `dir` and its parents.
pub fn create_dir(dir: &Path) -> Result<(), OutputError> {
    std::fs::create_dir_all(dir).map_err(|source| OutputError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

/// Writes a CSV table: `header`, then one record per row.
pub fn write_csv<R, F>(path: &Path, header: &[&str], rows: R) -> Result<(), OutputError>
where
    R: IntoIterator<Item = Vec<F>>,
    F: AsRef<[u8]>,
{
    let failed = |source: csv::Error| OutputError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut writer = csv::Writer::from_path(path).map_err(failed)?;
    writer.write_record(header).map_err(failed)?;
    for row in rows {
        writer.write_record(&row).map_err(failed)?;
    }
    writer.flush().map_err(|source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `value` as pretty-printed JSON.
pub fn write_json(path: &Path, value: &(impl Serialize + ?Sized)) -> Result<(), OutputError> {
    let text = serde_json::to_string_pretty(value).map_err(|source| OutputError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    std::fs::write(path, text).map_err(|source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `value` as JSON on one line: for machine-read files too large to be read by
/// eye (the parts of a run). The file appears whole or not at all: it is written under
/// a hidden name beside it and renamed, so a reader polling the folder (a `merge
/// --wait-s` on a shared volume) never reads half of one.
pub fn write_compact_json(
    path: &Path,
    value: &(impl Serialize + ?Sized),
) -> Result<(), OutputError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let partial = path.with_file_name(format!(".{name}.partial"));
    let io = |source| OutputError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::create(&partial).map_err(io)?;
    let mut writer = std::io::BufWriter::new(file);
    serde_json::to_writer(&mut writer, value).map_err(|source| OutputError::Json {
        path: path.to_path_buf(),
        source,
    })?;
    let file = writer.into_inner().map_err(|e| io(e.into_error()))?;
    file.sync_all().map_err(io)?;
    std::fs::rename(&partial, path).map_err(io)
}

/// Writes `<csv_name>` and `summary.json` into `dir`, creating it.
pub fn write_table_and_summary<R, F>(
    dir: &Path,
    csv_name: &str,
    header: &[&str],
    rows: R,
    summary: &(impl Serialize + ?Sized),
) -> Result<(), OutputError>
where
    R: IntoIterator<Item = Vec<F>>,
    F: AsRef<[u8]>,
{
    create_dir(dir)?;
    write_csv(&dir.join(csv_name), header, rows)?;
    write_json(&dir.join("summary.json"), summary)
}

/// The modes a crossing went through, in order: `driving > yielding > driving`.
pub fn modes_text(modes: &[Mode]) -> String {
    modes
        .iter()
        .map(|m| m.as_str())
        .collect::<Vec<_>>()
        .join(" > ")
}

/// The columns every per-crossing table shares, after its own leading ones.
pub const OUTCOME_COLUMNS: [&str; 11] = [
    "accepted_gap_s",
    "modes",
    "min_distance_m",
    "avg_speed_mps",
    "peak_accel_mps2",
    "collision",
    "legality_violations",
    "legality_violations_speed_up",
    "stop_distance_m",
    "peak_decel_mps2",
    "min_speed_mps",
];

/// A crossing's [`OUTCOME_COLUMNS`]; `stop_distance_m` is empty for a vehicle that never
/// came to rest.
pub fn outcome_fields(o: &TrialOutcome) -> [String; 11] {
    [
        format!("{:.4}", o.accepted_gap_s),
        modes_text(&o.modes).replace(" > ", ">"),
        format!("{:.4}", o.min_distance_m),
        format!("{:.4}", o.avg_speed_mps),
        format!("{:.4}", o.peak_accel_mps2),
        o.collision.to_string(),
        o.legality_violations.to_string(),
        o.legality_violations_speed_up.to_string(),
        o.stop_distance_m
            .map_or(String::new(), |d| format!("{d:.4}")),
        format!("{:.4}", o.peak_decel_mps2),
        format!("{:.4}", o.min_speed_mps),
    ]
}

/// Writes a per-crossing table: each row's `leading` fields, then its outcome's, and
/// `summary.json`.
pub fn write_crossings<'a>(
    dir: &Path,
    csv_name: &str,
    leading_header: &[&str],
    rows: impl IntoIterator<Item = (Vec<String>, &'a TrialOutcome)>,
    summary: &(impl Serialize + ?Sized),
) -> Result<(), OutputError> {
    let header: Vec<&str> = leading_header
        .iter()
        .copied()
        .chain(OUTCOME_COLUMNS)
        .collect();
    let rows = rows.into_iter().map(|(mut leading, outcome)| {
        leading.extend(outcome_fields(outcome));
        leading
    });
    write_table_and_summary(dir, csv_name, &header, rows, summary)
}

/// A name as a file name: lower-case letters and digits, `.` as `_`, anything else one
/// `-` (`latency 100 ms, told` is `latency-100-ms-told`).
pub fn slug(name: &str) -> String {
    let mut slug = String::new();
    for c in name.chars() {
        if c.is_ascii_alphanumeric() {
            slug.push(c.to_ascii_lowercase());
        } else if c == '.' {
            slug.push('_');
        } else if !slug.ends_with('-') && !slug.is_empty() {
            slug.push('-');
        }
    }
    slug.trim_end_matches('-').to_owned()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_table_is_quoted_only_where_a_field_needs_it() {
        let dir = std::env::temp_dir().join(format!("crosswalk-output-{}", std::process::id()));
        create_dir(&dir).unwrap();
        let path = dir.join("t.csv");
        write_csv(
            &path,
            &["name", "value"],
            [
                vec!["plain".to_owned(), "1.5000".to_owned()],
                vec!["a,b".to_owned(), String::new()],
            ],
        )
        .unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_dir_all(&dir).ok();
        assert_eq!(text, "name,value\nplain,1.5000\n\"a,b\",\n");
    }

    #[test]
    fn modes_are_named_in_order() {
        assert_eq!(
            modes_text(&[Mode::Driving, Mode::Yielding, Mode::Driving]),
            "driving > yielding > driving"
        );
    }
}
