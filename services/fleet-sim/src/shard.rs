//! Seeded work split over machines: `study --shard K/N` runs part K of N of the same
//! study, each part a contiguous range of crossing indices of every method, and
//! `merge` joins the parts into the rows the single run produces, in its order. Each
//! crossing draws from its own seeded stream (see [`crate::study`]), so a crossing is
//! the same whichever part, machine or thread runs it, and the merged tables equal the
//! single run's byte for byte.
//!
//! A part is JSON with every number as it was computed (serde_json writes the
//! shortest text that reads back to the same `f64`): the tables are formatted at fixed
//! precision, so they could not be summarised again exactly.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::study::{Method, StudyCrossing};

/// The `format` of a study part this simulator writes and reads.
pub const STUDY_PART_FORMAT: &str = "crosswalk-study-part/1";

/// The most parts a run may be split into.
pub const MAX_SHARDS: usize = 100_000;

/// Part `index` of `count` (0-based, as a Kubernetes Indexed Job numbers its pods).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    /// Parses `K/N`, with `0 <= K < N <= MAX_SHARDS`.
    pub fn parse(text: &str) -> Result<Shard, String> {
        let (k, n) = text
            .split_once('/')
            .ok_or_else(|| format!("{text:?}: give the part as K/N, like 0/4"))?;
        let number = |part: &str| {
            part.trim()
                .parse::<usize>()
                .map_err(|_| format!("{text:?}: {part:?} is not a whole number"))
        };
        let shard = Shard {
            index: number(k)?,
            count: number(n)?,
        };
        if shard.count == 0 || shard.count > MAX_SHARDS {
            return Err(format!(
                "{text:?}: the number of parts must be in 1..={MAX_SHARDS}"
            ));
        }
        if shard.index >= shard.count {
            return Err(format!(
                "{text:?}: parts are numbered 0 to {}",
                shard.count - 1
            ));
        }
        Ok(shard)
    }

    /// This part's indices of `0..total`: contiguous, in order, and together with the
    /// other parts' exactly `0..total`.
    pub fn range(self, total: usize) -> Range<usize> {
        let at = |k: usize| (total as u128 * k as u128 / self.count as u128) as usize;
        at(self.index)..at(self.index + 1)
    }

    /// The part's file name: numbered so that a directory lists the parts in order.
    pub fn file_name(self, kind: &str) -> String {
        format!("{kind}-part-{:05}-of-{:05}.json", self.index, self.count)
    }
}

impl fmt::Display for Shard {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

/// What one part of a study ran, and everything the merge checks the parts agree on.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StudyPart {
    pub format: String,
    pub seed: u64,
    /// The jurisdiction whose shipped rule the crossings ran under.
    pub state: String,
    /// Crossings per method in the whole study.
    pub crossings: usize,
    /// The methods, in the order the single run runs them.
    pub methods: Vec<Method>,
    pub shard: Shard,
    pub rows: Vec<StudyCrossing>,
}

impl StudyPart {
    pub fn new(
        seed: u64,
        state: String,
        crossings: usize,
        methods: Vec<Method>,
        shard: Shard,
        rows: Vec<StudyCrossing>,
    ) -> StudyPart {
        StudyPart {
            format: STUDY_PART_FORMAT.into(),
            seed,
            state,
            crossings,
            methods,
            shard,
            rows,
        }
    }
}

/// Why parts could not be merged; each names the file or the part at fault.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a study part: {source}", path.display())]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error("{}: format {found:?}, this simulator reads {STUDY_PART_FORMAT:?}", path.display())]
    Format { path: PathBuf, found: String },
    #[error("no study parts (study-part-*.json) in {}", .0.display())]
    NoParts(PathBuf),
    #[error("{}: its {what} is {found}, the other parts' {expected}", path.display())]
    Disagree {
        path: PathBuf,
        what: &'static str,
        found: String,
        expected: String,
    },
    #[error("part {0} is there twice")]
    Duplicate(Shard),
    #[error("part {index}/{count} is missing")]
    Missing { index: usize, count: usize },
    #[error("{}: its rows are not its part's crossings {}..{} of each method", path.display(), range.start, range.end)]
    Rows { path: PathBuf, range: Range<usize> },
}

/// The merged study: its seed, state, crossings per method and methods, and every
/// crossing in the single run's order.
#[derive(Debug, Clone)]
pub struct MergedStudy {
    pub seed: u64,
    pub state: String,
    pub crossings: usize,
    pub methods: Vec<Method>,
    pub rows: Vec<StudyCrossing>,
}

/// Reads every `study-part-*.json` in `dir`.
pub fn read_study_parts(dir: &Path) -> Result<Vec<(PathBuf, StudyPart)>, MergeError> {
    let read_error = |source| MergeError::Read {
        path: dir.to_path_buf(),
        source,
    };
    let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(read_error)?
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| {
            path.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("study-part-") && n.ends_with(".json"))
        })
        .collect();
    paths.sort();
    if paths.is_empty() {
        return Err(MergeError::NoParts(dir.to_path_buf()));
    }
    paths
        .into_iter()
        .map(|path| {
            let text = std::fs::read_to_string(&path).map_err(|source| MergeError::Read {
                path: path.clone(),
                source,
            })?;
            let part: StudyPart =
                serde_json::from_str(&text).map_err(|source| MergeError::Parse {
                    path: path.clone(),
                    source,
                })?;
            if part.format != STUDY_PART_FORMAT {
                return Err(MergeError::Format {
                    path,
                    found: part.format,
                });
            }
            Ok((path, part))
        })
        .collect()
}

/// Joins the parts of one study: they must agree on everything but their shard, be
/// every part of their count once, and each hold exactly its range of every method.
pub fn merge_study(parts: Vec<(PathBuf, StudyPart)>) -> Result<MergedStudy, MergeError> {
    let Some((_, first)) = parts.first() else {
        return Err(MergeError::NoParts(PathBuf::new()));
    };
    let (seed, state, crossings, methods, count) = (
        first.seed,
        first.state.clone(),
        first.crossings,
        first.methods.clone(),
        first.shard.count,
    );
    let mut by_index: Vec<Option<(PathBuf, StudyPart)>> = (0..count).map(|_| None).collect();
    for (path, part) in parts {
        let disagree = |what, found: String, expected: String| MergeError::Disagree {
            path: path.clone(),
            what,
            found,
            expected,
        };
        if part.seed != seed {
            return Err(disagree("seed", part.seed.to_string(), seed.to_string()));
        }
        if part.state != state {
            return Err(disagree("state", part.state.clone(), state.clone()));
        }
        if part.crossings != crossings {
            return Err(disagree(
                "number of crossings",
                part.crossings.to_string(),
                crossings.to_string(),
            ));
        }
        if part.methods != methods {
            return Err(disagree(
                "list of methods",
                format!("{:?}", part.methods),
                format!("{methods:?}"),
            ));
        }
        if part.shard.count != count {
            return Err(disagree(
                "number of parts",
                part.shard.count.to_string(),
                count.to_string(),
            ));
        }
        let range = part.shard.range(crossings);
        let expected = methods
            .iter()
            .flat_map(|&m| range.clone().map(move |i| (m, i)));
        if !part.rows.iter().map(|r| (r.method, r.index)).eq(expected) {
            return Err(MergeError::Rows { path, range });
        }
        let slot = &mut by_index[part.shard.index];
        if slot.is_some() {
            return Err(MergeError::Duplicate(part.shard));
        }
        *slot = Some((path, part));
    }
    let parts: Vec<StudyPart> = by_index
        .into_iter()
        .enumerate()
        .map(|(index, part)| {
            part.map(|(_, p)| p)
                .ok_or(MergeError::Missing { index, count })
        })
        .collect::<Result<_, _>>()?;
    // The single run's order: method by method, each in index order.
    let mut rows = Vec::with_capacity(crossings * methods.len());
    for &method in &methods {
        for part in &parts {
            rows.extend(part.rows.iter().filter(|r| r.method == method).cloned());
        }
    }
    Ok(MergedStudy {
        seed,
        state,
        crossings,
        methods,
        rows,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_parts_cover_every_index_once_in_order() {
        for total in [0, 1, 7, 750, 20_001] {
            for count in [1, 2, 3, 8, 13] {
                let covered: Vec<usize> = (0..count)
                    .flat_map(|index| Shard { index, count }.range(total))
                    .collect();
                assert_eq!(
                    covered,
                    (0..total).collect::<Vec<_>>(),
                    "{total} in {count}"
                );
            }
        }
    }

    #[test]
    fn a_part_is_written_k_over_n_and_refused_otherwise() {
        assert_eq!(Shard::parse("3/8"), Ok(Shard { index: 3, count: 8 }));
        for bad in ["8/8", "1/0", "3", "a/4", "-1/4", "0/100001", ""] {
            assert!(Shard::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(
            Shard { index: 3, count: 8 }.file_name("study"),
            "study-part-00003-of-00008.json"
        );
    }
}
