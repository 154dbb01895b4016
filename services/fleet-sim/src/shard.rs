//! Seeded work split over machines: `study --shard K/N` and `envelope --shard K/N` run
//! part K of N of the same run, each part a contiguous range of its indices (a study's
//! crossings of every method, an envelope's cells), and `merge` joins the parts into
//! what the single run produces, in its order. Each crossing draws from its own seeded
//! stream (see [`crate::study`]) and each cell runs alone, so a part's results are the
//! same whichever part, machine or thread runs them, and the merged tables equal the
//! single run's byte for byte.
//!
//! A part is JSON with every number as it was computed (serde_json writes the
//! shortest text that reads back to the same `f64`, and [`exact_f64`] keeps the
//! infinities JSON has no number for): the tables are formatted at fixed precision, so
//! they could not be summarised again exactly.

use std::fmt;
use std::ops::Range;
use std::path::{Path, PathBuf};

use crosswalk_law::DecisionProfile;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::contact::EscapeMargins;
use crate::envelope::{Cell, CellResult, CellVerdict, EnvelopeGrid, GridSteps, ProfileRun};
use crate::erratic::{erratic_behaviours, placed_cells, Judged};
use crate::study::{Method, StudyCrossing};

/// The `format` of a study part this simulator writes and reads.
pub const STUDY_PART_FORMAT: &str = "crosswalk-study-part/1";

/// The `format` of an envelope part this simulator writes and reads.
pub const ENVELOPE_PART_FORMAT: &str = "crosswalk-envelope-part/1";

/// The `format` of a perception envelope's part (`envelope --perception --shard`).
pub const PERCEPTION_PART_FORMAT: &str = "crosswalk-perception-part/1";

/// The `format` of a behaviour envelope's part (`envelope --behaviours --shard`).
pub const BEHAVIOURS_PART_FORMAT: &str = "crosswalk-behaviours-part/1";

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

    /// The shard a part's file gives, if it is one of [`Shard::parse`]'s.
    pub fn checked(self) -> Result<Shard, String> {
        Shard::parse(&self.to_string())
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

/// A kind of part: what `merge` reads it as.
pub trait Part: DeserializeOwned {
    /// The file names' prefix: `study` for `study-part-K-of-N.json`.
    const KIND: &'static str;
    /// The `format` this simulator writes and reads.
    const FORMAT: &'static str;
    fn format(&self) -> &str;
    fn shard(&self) -> Shard;
}

/// A part kind: its file names' prefix and its `format`, and the two fields every
/// part has.
macro_rules! part {
    ($part:ty, $kind:literal, $format:expr) => {
        impl Part for $part {
            const KIND: &'static str = $kind;
            const FORMAT: &'static str = $format;
            fn format(&self) -> &str {
                &self.format
            }
            fn shard(&self) -> Shard {
                self.shard
            }
        }
    };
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

part!(StudyPart, "study", STUDY_PART_FORMAT);

/// One cell's verdict in an envelope part: its cell is the grid's, by its index.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PartCell {
    pub escapes: EscapeMargins,
    pub runs: Vec<ProfileRun>,
}

/// What one part of an envelope (the perfect sensor's dense grid) ran.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EnvelopePart {
    pub format: String,
    pub state: String,
    pub steps: GridSteps,
    /// The profiles each cell ran, in order.
    pub decisions: Vec<DecisionProfile>,
    /// Cells in the whole grid.
    pub cells: usize,
    pub shard: Shard,
    /// The part's cells, in the grid's order.
    pub results: Vec<PartCell>,
}

impl EnvelopePart {
    pub fn new(
        state: String,
        steps: GridSteps,
        decisions: Vec<DecisionProfile>,
        cells: usize,
        shard: Shard,
        results: &[CellResult],
    ) -> EnvelopePart {
        EnvelopePart {
            format: ENVELOPE_PART_FORMAT.into(),
            state,
            steps,
            decisions,
            cells,
            shard,
            results: results
                .iter()
                .map(|r| PartCell {
                    escapes: r.escapes,
                    runs: r.runs.clone(),
                })
                .collect(),
        }
    }
}

part!(EnvelopePart, "envelope", ENVELOPE_PART_FORMAT);

/// What one part of the perception envelope (`envelope --perception`) ran: each
/// condition's verdicts of the part's cells.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PerceptionPart {
    pub format: String,
    pub state: String,
    pub steps: GridSteps,
    /// The methods each cell ran, in order.
    pub methods: Vec<Method>,
    /// The conditions, by their folder's name, in the order they ran.
    pub conditions: Vec<String>,
    /// The sensors' noise was left out of the controller's parameters.
    pub undeclared_noise: bool,
    /// Cells in the whole grid.
    pub cells: usize,
    pub shard: Shard,
    /// Per condition, the part's cells in the grid's order.
    pub verdicts: Vec<Vec<CellVerdict>>,
}

part!(PerceptionPart, "perception", PERCEPTION_PART_FORMAT);

/// What one part of the behaviour envelope (`envelope --behaviours`) ran: per
/// behaviour, the judged crossings of the part's cells that have a place for it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct BehavioursPart {
    pub format: String,
    pub state: String,
    pub steps: GridSteps,
    pub methods: Vec<Method>,
    /// The perception condition the pedestrians were perceived through, by its
    /// folder's name, if one was named.
    pub condition: Option<String>,
    #[serde(with = "exact_f64")]
    pub latency_s: f64,
    pub undeclared_noise: bool,
    /// Cells in the whole grid.
    pub cells: usize,
    pub shard: Shard,
    /// Per behaviour, per placed cell of the part in the grid's order, per method.
    pub judged: Vec<Vec<Vec<Judged>>>,
}

part!(BehavioursPart, "behaviours", BEHAVIOURS_PART_FORMAT);

/// Why parts could not be merged; each names the file or the part at fault.
#[derive(Debug, thiserror::Error)]
pub enum MergeError {
    #[error("{}: {source}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}: not a {kind} part: {source}", path.display())]
    Parse {
        path: PathBuf,
        kind: &'static str,
        #[source]
        source: serde_json::Error,
    },
    #[error("{}: format {found:?}, this simulator reads {expected:?}", path.display())]
    Format {
        path: PathBuf,
        found: String,
        expected: &'static str,
    },
    #[error("no parts (study-part-*.json, envelope-part-*.json, perception-part-*.json or behaviours-part-*.json) in {}", .0.display())]
    NoParts(PathBuf),
    #[error("{} holds parts of more than one kind of run (study, envelope, perception, behaviours): give each its own directory", .0.display())]
    Mixed(PathBuf),
    #[error("{}: its {what} is {found}, the other parts' {expected}", path.display())]
    Disagree {
        path: PathBuf,
        what: &'static str,
        found: String,
        expected: String,
    },
    #[error("{}: {reason}", path.display())]
    Invalid { path: PathBuf, reason: String },
    #[error("part {0} is there twice")]
    Duplicate(Shard),
    #[error("part {index}/{count} is missing")]
    Missing { index: usize, count: usize },
    #[error("{}: its rows are not its part's crossings {}..{} of each method", path.display(), range.start, range.end)]
    Rows { path: PathBuf, range: Range<usize> },
    #[error("{}: its results are not its part's cells {}..{}, each with every profile (or method) and condition", path.display(), range.start, range.end)]
    Cells { path: PathBuf, range: Range<usize> },
}

/// The kind of part in `dir`: a study's, an envelope's or a perception envelope's,
/// never more than one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PartKind {
    Study,
    Envelope,
    Perception,
    Behaviours,
}

fn part_paths(dir: &Path, kind: &str) -> Result<Vec<PathBuf>, MergeError> {
    let prefix = format!("{kind}-part-");
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        // No folder yet holds no parts yet: a waiting merge waits for it too.
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(source) => {
            return Err(MergeError::Read {
                path: dir.to_path_buf(),
                source,
            })
        }
    };
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|e| e.path()))
        .filter(|path| {
            path.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with(&prefix) && n.ends_with(".json"))
        })
        .collect();
    paths.sort();
    Ok(paths)
}

/// Which kind of parts `dir` holds.
pub fn part_kind(dir: &Path) -> Result<PartKind, MergeError> {
    let mut found = Vec::new();
    for (kind, prefix) in [
        (PartKind::Study, StudyPart::KIND),
        (PartKind::Envelope, EnvelopePart::KIND),
        (PartKind::Perception, PerceptionPart::KIND),
        (PartKind::Behaviours, BehavioursPart::KIND),
    ] {
        if !part_paths(dir, prefix)?.is_empty() {
            found.push(kind);
        }
    }
    match found.as_slice() {
        [kind] => Ok(*kind),
        [] => Err(MergeError::NoParts(dir.to_path_buf())),
        _ => Err(MergeError::Mixed(dir.to_path_buf())),
    }
}

/// Reads every part of kind `P` in `dir` (`<kind>-part-*.json`).
pub fn read_parts<P: Part>(dir: &Path) -> Result<Vec<(PathBuf, P)>, MergeError> {
    let paths = part_paths(dir, P::KIND)?;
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
            let part: P = serde_json::from_str(&text).map_err(|source| MergeError::Parse {
                path: path.clone(),
                kind: P::KIND,
                source,
            })?;
            if part.format() != P::FORMAT {
                return Err(MergeError::Format {
                    found: part.format().to_owned(),
                    path,
                    expected: P::FORMAT,
                });
            }
            if let Err(reason) = part.shard().checked() {
                return Err(MergeError::Invalid { path, reason });
            }
            Ok((path, part))
        })
        .collect()
}

/// The parts by index, once each, every one of `count` there.
fn in_order<P: Part>(parts: Vec<P>, count: usize) -> Result<Vec<P>, MergeError> {
    let mut by_index: Vec<Option<P>> = (0..count).map(|_| None).collect();
    for part in parts {
        let slot = &mut by_index[part.shard().index];
        if slot.is_some() {
            return Err(MergeError::Duplicate(part.shard()));
        }
        *slot = Some(part);
    }
    by_index
        .into_iter()
        .enumerate()
        .map(|(index, part)| part.ok_or(MergeError::Missing { index, count }))
        .collect()
}

/// `found` unless it differs from the first part's `expected`.
fn agree<T: PartialEq + fmt::Debug>(
    path: &Path,
    what: &'static str,
    found: &T,
    expected: &T,
) -> Result<(), MergeError> {
    if found == expected {
        return Ok(());
    }
    Err(MergeError::Disagree {
        path: path.to_path_buf(),
        what,
        found: format!("{found:?}"),
        expected: format!("{expected:?}"),
    })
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
    let mut checked = Vec::with_capacity(parts.len());
    for (path, part) in parts {
        agree(&path, "seed", &part.seed, &seed)?;
        agree(&path, "state", &part.state, &state)?;
        agree(&path, "number of crossings", &part.crossings, &crossings)?;
        agree(&path, "list of methods", &part.methods, &methods)?;
        agree(&path, "number of parts", &part.shard.count, &count)?;
        let range = part.shard.range(crossings);
        let expected = methods
            .iter()
            .flat_map(|&m| range.clone().map(move |i| (m, i)));
        if !part.rows.iter().map(|r| (r.method, r.index)).eq(expected) {
            return Err(MergeError::Rows { path, range });
        }
        checked.push(part);
    }
    let parts = in_order(checked, count)?;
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

/// What an envelope's parts must agree on with its first: the state, the grid and its
/// size, the number of parts.
struct GridAgreement {
    state: String,
    steps: GridSteps,
    grid: EnvelopeGrid,
    cells: Vec<Cell>,
    count: usize,
}

impl GridAgreement {
    fn of(path: &Path, state: &str, steps: GridSteps, count: usize) -> Result<Self, MergeError> {
        let grid = EnvelopeGrid::checked(steps).map_err(|reason| MergeError::Invalid {
            path: path.to_path_buf(),
            reason,
        })?;
        Ok(GridAgreement {
            state: state.to_owned(),
            steps,
            cells: grid.cells(),
            grid,
            count,
        })
    }

    /// The part's range of the grid's cells, once its state, grid, size and number of
    /// parts agree with the first's.
    fn range_of(
        &self,
        path: &Path,
        state: &str,
        steps: GridSteps,
        cells: usize,
        shard: Shard,
    ) -> Result<Range<usize>, MergeError> {
        agree(path, "state", &state, &self.state.as_str())?;
        agree(path, "grid", &steps, &self.steps)?;
        agree(path, "number of parts", &shard.count, &self.count)?;
        agree(path, "number of cells", &cells, &self.cells.len())?;
        Ok(shard.range(cells))
    }
}

/// The merged envelope: its state, grid, profiles, and every cell's verdict in the
/// single run's order.
#[derive(Debug, Clone)]
pub struct MergedEnvelope {
    pub state: String,
    pub steps: GridSteps,
    pub grid: EnvelopeGrid,
    pub decisions: Vec<DecisionProfile>,
    pub results: Vec<CellResult>,
}

/// Joins the parts of one envelope: they must agree on everything but their shard, be
/// every part of their count once, and each hold exactly its range of the grid's cells,
/// each cell with every profile.
pub fn merge_envelope(parts: Vec<(PathBuf, EnvelopePart)>) -> Result<MergedEnvelope, MergeError> {
    let Some((first_path, first)) = parts.first() else {
        return Err(MergeError::NoParts(PathBuf::new()));
    };
    let decisions = first.decisions.clone();
    let agreed = GridAgreement::of(first_path, &first.state, first.steps, first.shard.count)?;
    let mut checked = Vec::with_capacity(parts.len());
    for (path, part) in parts {
        let range = agreed.range_of(&path, &part.state, part.steps, part.cells, part.shard)?;
        agree(&path, "list of profiles", &part.decisions, &decisions)?;
        let every_profile = |c: &PartCell| {
            c.runs
                .iter()
                .map(|r| r.decision)
                .eq(decisions.iter().copied())
        };
        if part.results.len() != range.len() || !part.results.iter().all(every_profile) {
            return Err(MergeError::Cells { path, range });
        }
        checked.push(part);
    }
    let parts = in_order(checked, agreed.count)?;
    let results = parts
        .into_iter()
        .flat_map(|part| part.results)
        .zip(agreed.cells)
        .map(|(verdict, cell)| CellResult {
            cell,
            avoidable: verdict.escapes.avoidable(),
            escapes: verdict.escapes,
            runs: verdict.runs,
        })
        .collect();
    Ok(MergedEnvelope {
        state: agreed.state,
        steps: agreed.steps,
        grid: agreed.grid,
        decisions,
        results,
    })
}

/// The merged perception envelope: its state, grid, methods, conditions (by folder
/// name), and each condition's verdicts of every cell in the grid's order.
#[derive(Debug, Clone)]
pub struct MergedPerception {
    pub state: String,
    pub grid: EnvelopeGrid,
    pub methods: Vec<Method>,
    pub conditions: Vec<String>,
    pub undeclared_noise: bool,
    pub verdicts: Vec<Vec<CellVerdict>>,
}

/// Joins the parts of one perception envelope, as [`merge_envelope`] joins a plain one.
pub fn merge_perception(
    parts: Vec<(PathBuf, PerceptionPart)>,
) -> Result<MergedPerception, MergeError> {
    let Some((first_path, first)) = parts.first() else {
        return Err(MergeError::NoParts(PathBuf::new()));
    };
    let (methods, conditions, undeclared_noise) = (
        first.methods.clone(),
        first.conditions.clone(),
        first.undeclared_noise,
    );
    let agreed = GridAgreement::of(first_path, &first.state, first.steps, first.shard.count)?;
    let mut checked = Vec::with_capacity(parts.len());
    for (path, part) in parts {
        let range = agreed.range_of(&path, &part.state, part.steps, part.cells, part.shard)?;
        agree(&path, "list of methods", &part.methods, &methods)?;
        agree(&path, "list of conditions", &part.conditions, &conditions)?;
        agree(
            &path,
            "undeclared noise",
            &part.undeclared_noise,
            &undeclared_noise,
        )?;
        let whole = part.verdicts.len() == conditions.len()
            && part.verdicts.iter().all(|condition| {
                condition.len() == range.len()
                    && condition.iter().all(|v| v.runs.len() == methods.len())
            });
        if !whole {
            return Err(MergeError::Cells { path, range });
        }
        checked.push(part);
    }
    let parts = in_order(checked, agreed.count)?;
    let mut verdicts: Vec<Vec<CellVerdict>> = conditions.iter().map(|_| Vec::new()).collect();
    for part in parts {
        for (all, mine) in verdicts.iter_mut().zip(part.verdicts) {
            all.extend(mine);
        }
    }
    Ok(MergedPerception {
        state: agreed.state,
        grid: agreed.grid,
        methods,
        conditions,
        undeclared_noise,
        verdicts,
    })
}

/// The merged behaviour envelope: what its parts agree on, and per behaviour the judged
/// crossings of every placed cell in the grid's order.
#[derive(Debug, Clone)]
pub struct MergedBehaviours {
    pub state: String,
    pub grid: EnvelopeGrid,
    pub methods: Vec<Method>,
    pub condition: Option<String>,
    pub latency_s: f64,
    pub undeclared_noise: bool,
    pub judged: Vec<Vec<Vec<Judged>>>,
}

/// Joins the parts of one behaviour envelope, as [`merge_envelope`] joins a plain one.
pub fn merge_behaviours(
    parts: Vec<(PathBuf, BehavioursPart)>,
) -> Result<MergedBehaviours, MergeError> {
    let Some((first_path, first)) = parts.first() else {
        return Err(MergeError::NoParts(PathBuf::new()));
    };
    let (methods, condition, latency_s, undeclared_noise) = (
        first.methods.clone(),
        first.condition.clone(),
        first.latency_s,
        first.undeclared_noise,
    );
    let agreed = GridAgreement::of(first_path, &first.state, first.steps, first.shard.count)?;
    let behaviours = erratic_behaviours();
    let mut checked = Vec::with_capacity(parts.len());
    for (path, part) in parts {
        let range = agreed.range_of(&path, &part.state, part.steps, part.cells, part.shard)?;
        agree(&path, "list of methods", &part.methods, &methods)?;
        agree(&path, "condition", &part.condition, &condition)?;
        agree(
            &path,
            "latency",
            &part.latency_s.to_bits(),
            &latency_s.to_bits(),
        )?;
        agree(
            &path,
            "undeclared noise",
            &part.undeclared_noise,
            &undeclared_noise,
        )?;
        let whole = part.judged.len() == behaviours.len()
            && part
                .judged
                .iter()
                .zip(&behaviours)
                .all(|(judged, erratic)| {
                    let placed = placed_cells(&agreed.cells, erratic)
                        .iter()
                        .filter(|(index, _)| range.contains(index))
                        .count();
                    judged.len() == placed && judged.iter().all(|j| j.len() == methods.len())
                });
        if !whole {
            return Err(MergeError::Cells { path, range });
        }
        checked.push(part);
    }
    let parts = in_order(checked, agreed.count)?;
    let mut judged: Vec<Vec<Vec<Judged>>> = behaviours.iter().map(|_| Vec::new()).collect();
    for part in parts {
        for (all, mine) in judged.iter_mut().zip(part.judged) {
            all.extend(mine);
        }
    }
    Ok(MergedBehaviours {
        state: agreed.state,
        grid: agreed.grid,
        methods,
        condition,
        latency_s,
        undeclared_noise,
        judged,
    })
}

/// An `f64` as JSON keeps it, the infinities (a margin when the pedestrian never steps
/// off ahead) and NaN as the strings `"inf"`, `"-inf"` and `"NaN"`: serde_json would
/// write `null` and could not read it back.
pub mod exact_f64 {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(value: &f64, serializer: S) -> Result<S::Ok, S::Error> {
        if value.is_finite() {
            serializer.serialize_f64(*value)
        } else if value.is_nan() {
            serializer.serialize_str("NaN")
        } else if *value > 0.0 {
            serializer.serialize_str("inf")
        } else {
            serializer.serialize_str("-inf")
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Exact {
        Number(f64),
        Text(String),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(deserializer: D) -> Result<f64, D::Error> {
        match Exact::deserialize(deserializer)? {
            Exact::Number(value) => Ok(value),
            Exact::Text(text) => match text.as_str() {
                "inf" => Ok(f64::INFINITY),
                "-inf" => Ok(f64::NEG_INFINITY),
                "NaN" => Ok(f64::NAN),
                _ => Err(serde::de::Error::custom(format!(
                    "{text:?} is not a number (nor \"inf\", \"-inf\", \"NaN\")"
                ))),
            },
        }
    }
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
    fn a_parts_numbers_read_back_exactly_the_infinities_too() {
        let margins = EscapeMargins {
            brake_m: f64::INFINITY,
            hold_m: 0.1 + 0.2,
            throttle_m: f64::NEG_INFINITY,
        };
        let text = serde_json::to_string(&margins).unwrap();
        assert_eq!(
            text,
            r#"{"brake_m":"inf","hold_m":0.30000000000000004,"throttle_m":"-inf"}"#
        );
        let back: EscapeMargins = serde_json::from_str(&text).unwrap();
        assert_eq!(back, margins);
        assert!(serde_json::from_str::<EscapeMargins>(
            r#"{"brake_m":"lots","hold_m":1,"throttle_m":1}"#
        )
        .is_err());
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
