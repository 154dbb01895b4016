//! The `crosswalk-fleet-sim` command line as people and scripts use it: the real binary,
//! its exit codes, its stdout and stderr, and the files it writes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{SystemTime, UNIX_EPOCH};

use serde_json::Value;

const MODE_NAMES: [&str; 5] = [
    "driving",
    "yielding",
    "hard_braking",
    "speed_up",
    "fail_safe",
];

fn sim(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_crosswalk-fleet-sim"))
        .args(args)
        .output()
        .expect("run crosswalk-fleet-sim")
}

fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// Runs a command that must succeed and returns its stdout.
fn stdout_ok(args: &[&str]) -> String {
    let out = sim(args);
    assert!(
        out.status.success(),
        "{args:?} exited with {:?}; stderr:\n{}",
        out.status.code(),
        text(&out.stderr)
    );
    text(&out.stdout)
}

/// Runs a command that must succeed and print exactly one JSON value on stdout.
fn json_ok(args: &[&str]) -> Value {
    let stdout = stdout_ok(args);
    serde_json::from_str(&stdout)
        .unwrap_or_else(|e| panic!("{args:?}: stdout is not one JSON value ({e}):\n{stdout}"))
}

/// Runs a one-crossing trial with `--json` and returns its object.
fn trial(args: &[&str]) -> Value {
    let mut full = vec!["trial"];
    full.extend_from_slice(args);
    full.push("--json");
    let value = json_ok(&full);
    assert!(
        value.is_object(),
        "{full:?}: expected an object, got {value}"
    );
    value
}

fn modes(value: &Value) -> Vec<String> {
    value["modes"]
        .as_array()
        .unwrap_or_else(|| panic!("`modes` is not an array in {value}"))
        .iter()
        .map(|m| {
            m.as_str()
                .unwrap_or_else(|| panic!("mode {m} is not a string"))
                .to_owned()
        })
        .collect()
}

fn number(value: &Value, field: &str) -> f64 {
    value[field]
        .as_f64()
        .unwrap_or_else(|| panic!("`{field}` is not a number in {value}"))
}

/// Asserts the command is refused as bad usage: exit code 2, nothing on stdout, and a
/// message on stderr containing every one of `needles`.
fn assert_usage_error(args: &[&str], needles: &[&str]) {
    let out = sim(args);
    let stderr = text(&out.stderr);
    assert_eq!(
        out.status.code(),
        Some(2),
        "{args:?} should exit 2; stderr:\n{stderr}"
    );
    assert!(
        out.stdout.is_empty(),
        "{args:?} printed on stdout:\n{}",
        text(&out.stdout)
    );
    for needle in needles {
        assert!(
            stderr.contains(needle),
            "{args:?}: stderr should mention {needle:?}:\n{stderr}"
        );
    }
}

/// A fresh directory under the system temp dir, removed on drop.
struct TempDir(PathBuf);

impl TempDir {
    fn new(label: &str) -> TempDir {
        let nanos = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let path = std::env::temp_dir().join(format!(
            "crosswalk-fleet-sim-{label}-{}-{nanos}",
            std::process::id()
        ));
        assert!(!path.exists(), "{} already exists", path.display());
        TempDir(path)
    }

    fn path(&self) -> &Path {
        &self.0
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

// ---- trial --------------------------------------------------------------------------

#[test]
fn trial_json_is_one_object_with_the_documented_fields() {
    let out = sim(&[
        "trial",
        "--profile",
        "experimental",
        "--gap",
        "4.0",
        "--decision",
        "paper",
        "--json",
    ]);
    assert!(out.status.success(), "stderr:\n{}", text(&out.stderr));
    let stdout = text(&out.stdout);
    assert_eq!(
        stdout.trim().lines().count(),
        1,
        "one JSON line expected:\n{stdout}"
    );
    let value: Value = serde_json::from_str(&stdout).expect("one JSON value");
    assert!(value.is_object());

    let modes = modes(&value);
    assert_eq!(modes.first().map(String::as_str), Some("driving"));
    for mode in &modes {
        assert!(MODE_NAMES.contains(&mode.as_str()), "unknown mode {mode:?}");
    }
    for field in [
        "min_distance_m",
        "avg_speed_mps",
        "peak_accel_mps2",
        "accepted_gap_s",
    ] {
        assert!(number(&value, field).is_finite(), "{field} is not finite");
    }
    assert!(value["collision"].is_boolean(), "collision: {value}");
    assert!(
        value["legality_violations"].is_u64(),
        "legality_violations: {value}"
    );
}

#[test]
fn trial_accepted_gap_echoes_the_gap_flag() {
    for gap in ["0.75", "2.5", "4", "9"] {
        let value = trial(&["--profile", "experimental", "--gap", gap]);
        assert_eq!(
            number(&value, "accepted_gap_s"),
            gap.parse::<f64>().unwrap(),
            "--gap {gap}"
        );
    }
}

#[test]
fn trial_experimental_paper_gap_4_yields() {
    let value = trial(&[
        "--profile",
        "experimental",
        "--gap",
        "4.0",
        "--decision",
        "paper",
    ]);
    assert_eq!(modes(&value)[1], "yielding", "{value}");
    assert_eq!(value["collision"], false);
}

#[test]
fn trial_experimental_paper_gap_1_speeds_up() {
    let value = trial(&[
        "--profile",
        "experimental",
        "--gap",
        "1.0",
        "--decision",
        "paper",
    ]);
    assert_eq!(modes(&value)[1], "speed_up", "{value}");
}

#[test]
fn trial_experimental_paper_gap_2_5_brakes_hard() {
    let value = trial(&[
        "--profile",
        "experimental",
        "--gap",
        "2.5",
        "--decision",
        "paper",
    ]);
    assert_eq!(modes(&value)[1], "hard_braking", "{value}");
    assert_eq!(value["collision"], false);
}

#[test]
fn trial_gap_longer_than_the_available_gap_keeps_driving() {
    // The simulation table leaves an 8 s gap; a pedestrian waiting 9 s never makes the
    // vehicle react.
    let value = trial(&[
        "--profile",
        "simulation",
        "--lane",
        "0",
        "--side",
        "same",
        "--gap",
        "9",
    ]);
    assert_eq!(modes(&value), ["driving"], "{value}");
    assert_eq!(value["collision"], false);
}

#[test]
fn trial_stop_state_yields_where_a_yield_state_passes_ahead() {
    // Four lanes, pedestrian from the far curb: under California's yield rule the vehicle
    // is far enough ahead to pass; DC's stop rule makes it yield and come to rest.
    let base = [
        "--profile",
        "experimental",
        "--lanes",
        "4",
        "--side",
        "opposite",
        "--gap",
        "4.0",
    ];
    let ca = trial(&base);
    let mut with_dc = base.to_vec();
    with_dc.extend_from_slice(&["--state", "DC"]);
    let dc = trial(&with_dc);

    assert_eq!(ca["state"], "CA", "CA is the default state");
    assert_eq!(dc["state"], "DC");
    assert_eq!(modes(&ca), ["driving"], "CA: {ca}");
    assert_eq!(modes(&dc)[1], "yielding", "DC: {dc}");
    assert!(dc["stop_distance_m"].is_number(), "DC should stop: {dc}");
    assert!(ca["stop_distance_m"].is_null(), "CA should not stop: {ca}");
}

#[test]
fn trial_state_code_is_case_insensitive() {
    let args = |state: &'static str| {
        [
            "--profile",
            "experimental",
            "--lanes",
            "4",
            "--side",
            "opposite",
            "--gap",
            "4.0",
            "--state",
            state,
        ]
    };
    let lower = trial(&args("dc"));
    let upper = trial(&args("DC"));
    assert_eq!(lower, upper);
}

#[test]
fn trial_defaults_come_from_the_profile() {
    let experimental = trial(&["--profile", "experimental", "--gap", "3"]);
    assert_eq!(experimental["lanes"], 2);
    assert_eq!(experimental["lane"], 0);
    assert_eq!(experimental["side"], "same");
    assert_eq!(experimental["decision"], "guarded");
    assert_eq!(experimental["state"], "CA");
    assert_eq!(number(&experimental, "plant_delay_s"), 0.5);

    let simulation = trial(&["--profile", "simulation", "--gap", "3"]);
    assert_eq!(simulation["lanes"], 4);
    assert_eq!(number(&simulation, "plant_delay_s"), 0.0);
}

#[test]
fn trial_flags_are_echoed_in_the_json() {
    let value = trial(&[
        "--profile",
        "simulation",
        "--lanes",
        "6",
        "--lane",
        "2",
        "--side",
        "opposite",
        "--gap",
        "3",
        "--plant-delay",
        "0.25",
        "--decision",
        "paper",
        "--state",
        "tx",
    ]);
    assert_eq!(value["lanes"], 6);
    assert_eq!(value["lane"], 2);
    assert_eq!(value["side"], "opposite");
    assert_eq!(value["decision"], "paper");
    assert_eq!(value["state"], "TX");
    assert_eq!(number(&value, "plant_delay_s"), 0.25);
}

#[test]
fn trial_without_json_prints_a_readable_table() {
    let stdout = stdout_ok(&[
        "trial",
        "--profile",
        "experimental",
        "--gap",
        "4.0",
        "--decision",
        "paper",
    ]);
    assert!(
        serde_json::from_str::<Value>(&stdout).is_err(),
        "not JSON:\n{stdout}"
    );
    for label in [
        "modes",
        "accepted gap",
        "min distance",
        "average speed",
        "collision",
    ] {
        assert!(stdout.contains(label), "missing {label:?}:\n{stdout}");
    }
    assert!(
        stdout.contains("driving > yielding"),
        "modes line:\n{stdout}"
    );
}

// ---- paper-trials -------------------------------------------------------------------

fn paper_trials() -> Vec<Value> {
    let value = json_ok(&["paper-trials", "--json"]);
    value
        .as_array()
        .unwrap_or_else(|| panic!("paper-trials --json is not an array: {value}"))
        .clone()
}

fn paper_trial(trials: &[Value], number: u64) -> &Value {
    trials
        .iter()
        .find(|t| t["trial"] == number)
        .unwrap_or_else(|| panic!("no trial {number}"))
}

#[test]
fn paper_trials_json_lists_six_trials_with_the_documented_fields() {
    let trials = paper_trials();
    assert_eq!(trials.len(), 6);
    let numbers: Vec<u64> = trials.iter().filter_map(|t| t["trial"].as_u64()).collect();
    assert_eq!(numbers, [1, 2, 3, 4, 5, 6]);
    for t in &trials {
        assert!(number(t, "gap_s") > 0.0, "{t}");
        assert!(
            t["side"] == "same" || t["side"] == "opposite",
            "side in {t}"
        );
        let paper_mode = t["paper_mode"].as_str().expect("paper_mode string");
        assert!(MODE_NAMES.contains(&paper_mode), "{t}");
        assert!(!modes(t).is_empty(), "{t}");
        assert!(number(t, "peak_decel_mps2").is_finite(), "{t}");
        assert!(
            t["stop_distance_m"].is_number() || t["stop_distance_m"].is_null(),
            "stop_distance_m in {t}"
        );
    }
}

#[test]
fn paper_trials_enter_the_modes_the_paper_reports() {
    for t in paper_trials() {
        let modes = modes(&t);
        assert_eq!(modes[0], "driving", "{t}");
        assert_eq!(modes[1], t["paper_mode"].as_str().unwrap(), "{t}");
    }
}

#[test]
fn paper_trial_3_slows_without_stopping() {
    let trials = paper_trials();
    let t3 = paper_trial(&trials, 3);
    assert!(t3["stop_distance_m"].is_null(), "{t3}");
}

#[test]
fn paper_trials_1_and_5_stop_within_0_3_m_of_the_stopping_point() {
    let trials = paper_trials();
    for n in [1, 5] {
        let t = paper_trial(&trials, n);
        let d = number(t, "stop_distance_m");
        assert!(d.abs() <= 0.3, "trial {n} came to rest at d = {d}");
    }
}

#[test]
fn paper_trials_without_json_prints_a_header_and_six_rows() {
    let stdout = stdout_ok(&["paper-trials"]);
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 7, "header + 6 rows:\n{stdout}");
    assert!(lines[0].contains("trial"), "header:\n{stdout}");
    assert!(lines[0].contains("paper mode"), "header:\n{stdout}");
    for (i, row) in lines[1..].iter().enumerate() {
        let first = row.split_whitespace().next().unwrap_or_default();
        assert_eq!(first, (i + 1).to_string(), "row {row:?}");
    }
}

// ---- sweep --------------------------------------------------------------------------

#[test]
fn sweep_out_writes_one_csv_row_per_crossing_and_the_summary() {
    let dir = TempDir::new("sweep");
    let out_dir = dir.path().join("nested");
    let summary = json_ok(&[
        "sweep",
        "--gap-step",
        "1",
        "--max-gap",
        "4",
        "--json",
        "--out",
        out_dir.to_str().expect("utf-8 temp path"),
    ]);

    // stdout: the per-case summary, 2 decisions x 4 cases, 4 crossings each.
    let cases = summary.as_array().expect("summary array");
    assert_eq!(cases.len(), 8, "{summary}");
    assert!(cases.iter().all(|c| c["crossings"] == 4), "{summary}");

    // sweep.csv: header + 32 rows, every row as wide as the header.
    let csv = std::fs::read_to_string(out_dir.join("sweep.csv")).expect("sweep.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(
        &header[..5],
        ["decision", "lane", "side", "accepted_gap_s", "modes"]
    );
    let gap_col = header.iter().position(|h| *h == "accepted_gap_s").unwrap();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 32, "2 decisions x 4 cases x 4 gaps:\n{csv}");
    let mut per_case: BTreeMap<(String, String, String), Vec<f64>> = BTreeMap::new();
    for row in &rows {
        assert_eq!(row.len(), header.len(), "row {row:?}");
        let gap: f64 = row[gap_col].parse().expect("gap is a number");
        per_case
            .entry((row[0].to_owned(), row[1].to_owned(), row[2].to_owned()))
            .or_default()
            .push(gap);
    }
    assert_eq!(per_case.len(), 8, "{per_case:?}");
    for (case, gaps) in &per_case {
        assert_eq!(gaps, &[1.0, 2.0, 3.0, 4.0], "{case:?}");
    }

    // summary.json: the same summary as stdout.
    let file = std::fs::read_to_string(out_dir.join("summary.json")).expect("summary.json");
    let file: Value = serde_json::from_str(&file).expect("summary.json is JSON");
    assert_eq!(file, summary);
}

#[test]
fn envelope_json_has_the_issues_fields_and_out_writes_csv_and_heat_maps() {
    let dir = TempDir::new("envelope");
    let (summary, out_dir) = coarse_envelope(&dir, &[]);
    // Gaps 0, 3, .., 12; speeds 3, 9, 15; delays 0, 0.5; six road/lane/side cases.
    assert_eq!(summary["cells"], 5 * 3 * 2 * 6, "{summary}");
    for field in [
        "contacts_in_avoidable",
        "contacts_in_unavoidable",
        "min_margin_m",
    ] {
        for profile in ["paper", "guarded"] {
            assert!(
                summary[field][profile].is_number(),
                "{field}.{profile} in {summary}"
            );
        }
    }
    assert_eq!(summary["contacts_in_avoidable"]["guarded"], 0, "{summary}");
    assert!(summary["avoidable"].as_u64().unwrap() <= 180);
    assert!(number(&summary, "seconds") > 0.0);

    let csv = std::fs::read_to_string(out_dir.join("envelope.csv")).expect("envelope.csv");
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    assert_eq!(&header[..4], ["gap_s", "lanes", "lane", "side"]);
    let rows: Vec<&str> = lines.collect();
    assert_eq!(rows.len(), 180 * 2, "a row per cell and profile");
    assert!(rows.iter().all(|r| r.split(',').count() == header.len()));
    for stem in ["envelope_paper", "envelope_guarded"] {
        for ext in ["svg", "png"] {
            let path = out_dir.join(format!("{stem}.{ext}"));
            let bytes = std::fs::metadata(&path).map_or(0, |m| m.len());
            assert!(bytes > 1000, "{} is {bytes} bytes", path.display());
        }
    }
    let file = std::fs::read_to_string(out_dir.join("summary.json")).expect("summary.json");
    let file: Value = serde_json::from_str(&file).expect("summary.json is JSON");
    assert_eq!(file["cells"], summary["cells"]);
}

#[test]
fn a_part_is_refused_where_it_cannot_be_one() {
    // Outside an Indexed Job, --shards has no index to take.
    assert_usage_error(
        &["envelope", "--shards", "4", "--out", "parts"],
        &["JOB_COMPLETION_INDEX"],
    );
    assert_usage_error(&["study", "--shards", "0", "--out", "parts"], &["--shards"]);
    assert_usage_error(&["envelope", "--shard", "4/4", "--out", "parts"], &["4/4"]);
    assert_usage_error(
        &[
            "envelope", "--shard", "0/2", "--shards", "2", "--out", "parts",
        ],
        &["--shard"],
    );
    assert_usage_error(&["envelope", "--shard", "0/2"], &["--out"]);
    assert_usage_error(
        &[
            "envelope",
            "--behaviours",
            "--shards",
            "2",
            "--out",
            "parts",
        ],
        &["JOB_COMPLETION_INDEX"],
    );
    assert_usage_error(
        &["merge", "--parts", "p", "--out", "o", "--wait-s", "-1"],
        &["--wait-s"],
    );
}

#[test]
fn envelope_refuses_steps_out_of_range() {
    assert_usage_error(&["envelope", "--gap-step", "0"], &["--gap-step"]);
    assert_usage_error(&["envelope", "--speed-step", "NaN"], &["--speed-step"]);
    assert_usage_error(&["envelope", "--delay-step", "-0.1"], &["--delay-step"]);
    assert_usage_error(&["envelope", "--decision", "pomdp"], &["--decision"]);
    assert_usage_error(&["envelope", "--state", "ZZ"], &["--state"]);
    assert_usage_error(
        &["envelope", "--behaviours", "--latency", "0.6"],
        &["--latency"],
    );
    assert_usage_error(&["envelope", "--latency", "0.1"], &["--behaviours"]);
    assert_usage_error(
        &["envelope", "--behaviours", "--perception"],
        &["--perception"],
    );
}

/// `envelope` on a coarse grid with `extra` flags, writing to a folder in `dir`: its
/// JSON, and the folder.
fn coarse_envelope(dir: &TempDir, extra: &[&str]) -> (Value, std::path::PathBuf) {
    let out_dir = dir.path().join("envelope");
    let mut args = vec![
        "envelope",
        "--gap-step",
        "3",
        "--speed-step",
        "6",
        "--delay-step",
        "0.5",
        "--json",
        "--out",
        out_dir.to_str().expect("utf-8 temp path"),
    ];
    args.extend_from_slice(extra);
    (json_ok(&args), out_dir)
}

/// A CSV's header and rows (the csv crate checks each row has the header's width).
fn csv_rows(path: &std::path::Path) -> (Vec<String>, Vec<Vec<String>>) {
    let mut reader = csv::Reader::from_path(path).expect("the table");
    let header = reader
        .headers()
        .expect("header")
        .iter()
        .map(str::to_owned)
        .collect();
    let rows = reader
        .records()
        .map(|r| r.expect("a row").iter().map(str::to_owned).collect())
        .collect();
    (header, rows)
}

#[test]
fn envelope_perception_gives_a_verdict_per_condition_and_a_folder_of_heat_maps_each() {
    let dir = TempDir::new("envelope-perception");
    let (summary, out_dir) = coarse_envelope(&dir, &["--perception"]);
    let conditions = summary["conditions"].as_array().expect("conditions");
    assert_eq!(conditions.len(), 20, "{summary}");
    assert_eq!(summary["cells_per_condition"], 180);
    let perfect = &conditions[0];
    assert_eq!(perfect["name"], "perfect");
    let guarded = perfect["runs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|r| r["decision"] == "guarded")
        .expect("guarded's run");
    assert_eq!(guarded["contacts_in_avoidable"], 0, "{guarded}");
    let (header, rows) = csv_rows(&out_dir.join("perception.csv"));
    assert_eq!(header[0], "condition");
    assert_eq!(rows.len(), 20 * 3, "a row per condition and method");
    let column = |name: &str| header.iter().position(|h| h == name).expect(name);
    let method = column("decision");
    let methods: Vec<&str> = rows.iter().take(3).map(|r| r[method].as_str()).collect();
    assert_eq!(methods, ["paper", "guarded", "pomdp"]);
    for slug in [
        "perfect",
        "latency-100-ms-told",
        "latency-100-ms-age-known",
        "dropouts-30",
    ] {
        let map = out_dir.join(slug).join("envelope_guarded.png");
        assert!(map.is_file(), "{}", map.display());
    }
}

#[test]
fn envelope_perception_runs_only_the_conditions_named() {
    let dir = TempDir::new("envelope-condition");
    let (summary, out_dir) = coarse_envelope(
        &dir,
        &[
            "--perception",
            "--condition",
            "dropouts-30",
            "--condition",
            "latency-50-ms",
        ],
    );
    let names: Vec<&str> = summary["conditions"]
        .as_array()
        .expect("conditions")
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");
    assert!(names.iter().any(|n| n.contains("50 ms")), "{names:?}");
    let (_, rows) = csv_rows(&out_dir.join("perception.csv"));
    assert_eq!(rows.len(), 2 * 3, "a row per named condition and method");
    assert!(out_dir.join("dropouts-30").is_dir());
    assert!(!out_dir.join("perfect").exists());
    assert_usage_error(
        &["envelope", "--perception", "--condition", "fog"],
        &["\"fog\"", "position-noise-0_3-m"],
    );
    assert_usage_error(&["envelope", "--condition", "perfect"], &["--perception"]);
}

#[test]
fn envelope_perception_declares_the_sensors_noise_unless_told_not_to() {
    let dir = TempDir::new("envelope-noise");
    let noisy = ["--perception", "--condition", "velocity-noise-0_5-m-s"];
    let (declared, out_dir) = coarse_envelope(&dir, &noisy);
    assert_eq!(
        declared["conditions"][0]["noise_declared"], true,
        "{declared}"
    );
    let (header, rows) = csv_rows(&out_dir.join("perception.csv"));
    let column = header.iter().position(|h| h == "noise_declared").unwrap();
    assert!(rows.iter().all(|r| r[column] == "true"), "{rows:?}");
    let undeclared_dir = TempDir::new("envelope-noise-undeclared");
    let (undeclared, _) = coarse_envelope(
        &undeclared_dir,
        &[&noisy[..], &["--undeclared-noise"]].concat(),
    );
    assert_eq!(undeclared["conditions"][0]["noise_declared"], false);
    // The filter changes what the law does with the same noisy frames.
    assert_ne!(
        declared["conditions"][0]["runs"], undeclared["conditions"][0]["runs"],
        "{declared} {undeclared}"
    );
    assert_usage_error(&["envelope", "--undeclared-noise"], &["--perception"]);
}

#[test]
fn envelope_behaviours_judges_each_erratic_pedestrian_for_the_hybrid_and_the_pomdp() {
    let dir = TempDir::new("envelope-behaviours");
    let (summary, out_dir) = coarse_envelope(&dir, &["--behaviours", "--latency", "0.1"]);
    assert_eq!(summary["latency_s"], 0.1);
    let behaviours = summary["behaviours"].as_array().expect("behaviours");
    let names: Vec<&str> = behaviours
        .iter()
        .map(|b| b["name"].as_str().unwrap())
        .collect();
    assert_eq!(names.len(), 13, "{names:?}");
    for expected in [
        "walks across",
        "hesitates 2 s at the lane",
        "stops 5 s in the lane",
        "turns back past the lane",
        "runs at 3 m/s from the lane",
        "two pedestrians, the second 2 s later",
    ] {
        assert!(names.contains(&expected), "{names:?}");
    }
    for behaviour in behaviours {
        let methods: Vec<&str> = behaviour["runs"]
            .as_array()
            .unwrap()
            .iter()
            .map(|r| r["method"].as_str().unwrap())
            .collect();
        assert_eq!(methods, ["paper", "guarded", "pomdp"], "{behaviour}");
        for run in behaviour["runs"].as_array().unwrap() {
            for field in [
                "contacts_avoidable",
                "contacts_clairvoyant_only",
                "contacts_unavoidable",
            ] {
                assert!(run[field].is_u64(), "{field} in {run}");
            }
            if run["method"] == "guarded" {
                assert_eq!(run["contacts_avoidable"], 0, "{behaviour}");
            }
        }
    }
    let (header, rows) = csv_rows(&out_dir.join("behaviours.csv"));
    assert_eq!(&header[..2], ["behaviour", "latency_s"]);
    assert_eq!(rows.len(), 13 * 3, "a row per behaviour and method");
    let map = out_dir
        .join("hesitates-2-s-at-the-lane")
        .join("envelope_guarded.svg");
    assert!(map.is_file(), "{}", map.display());
}

#[test]
fn envelope_behaviours_perceives_the_pedestrians_through_the_condition_named() {
    let dir = TempDir::new("envelope-behaviours-condition");
    let (summary, out_dir) = coarse_envelope(&dir, &["--behaviours", "--condition", "dropouts-30"]);
    assert_eq!(summary["condition"], "dropouts 30 %");
    assert_eq!(summary["latency_s"], 0.0);
    assert_eq!(
        summary["behaviours"].as_array().expect("behaviours").len(),
        13
    );
    let (_, rows) = csv_rows(&out_dir.join("behaviours.csv"));
    assert_eq!(rows.len(), 13 * 3, "a row per behaviour and method");
    // A told latency is the condition's own.
    let dir = TempDir::new("envelope-behaviours-told");
    let (summary, _) = coarse_envelope(
        &dir,
        &["--behaviours", "--condition", "latency-100-ms-told"],
    );
    assert_eq!(summary["latency_s"], 0.1);
    // Latency the controller is not told about is another experiment; so is running
    // several conditions, or a condition with neither run.
    assert_usage_error(
        &["envelope", "--behaviours", "--condition", "latency-50-ms"],
        &["told", "latency-50-ms"],
    );
    assert_usage_error(
        &[
            "envelope",
            "--behaviours",
            "--condition",
            "dropouts-10",
            "--condition",
            "dropouts-30",
        ],
        &["one --condition"],
    );
    assert_usage_error(
        &["envelope", "--condition", "dropouts-10"],
        &["--behaviours"],
    );
}

#[test]
fn sweep_without_json_prints_a_table_row_per_case() {
    let stdout = stdout_ok(&["sweep", "--gap-step", "1", "--max-gap", "4"]);
    let lines: Vec<&str> = stdout.lines().filter(|l| !l.trim().is_empty()).collect();
    assert_eq!(lines.len(), 9, "header + 8 cases:\n{stdout}");
    assert!(lines[0].contains("collisions"), "header:\n{stdout}");
}

// ---- bad arguments: exit 2, a message naming the problem, nothing on stdout ----------

const EXPERIMENTAL: [&str; 3] = ["trial", "--profile", "experimental"];

fn experimental<'a>(extra: &[&'a str]) -> Vec<&'a str> {
    let mut args: Vec<&'a str> = EXPERIMENTAL.to_vec();
    args.extend_from_slice(extra);
    args
}

#[test]
fn trial_without_gap_is_refused() {
    assert_usage_error(&EXPERIMENTAL, &["--gap"]);
}

#[test]
fn trial_negative_gap_is_refused() {
    assert_usage_error(&experimental(&["--gap", "-1"]), &["--gap", "-1"]);
}

#[test]
fn trial_nan_gap_is_refused() {
    assert_usage_error(&experimental(&["--gap", "NaN"]), &["--gap", "NaN"]);
}

#[test]
fn trial_non_numeric_gap_is_refused() {
    assert_usage_error(&experimental(&["--gap", "abc"]), &["--gap", "abc"]);
}

#[test]
fn trial_zero_lanes_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--lanes", "0"]),
        &["--lanes", "0"],
    );
}

#[test]
fn trial_lane_outside_the_road_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--lanes", "4", "--lane", "5"]),
        &["--lane 5", "4-lane"],
    );
}

#[test]
fn trial_unknown_side_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--side", "sideways"]),
        &["--side", "sideways"],
    );
}

#[test]
fn trial_unknown_decision_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--decision", "foo"]),
        &["--decision", "foo"],
    );
}

#[test]
fn trial_state_without_a_rule_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--state", "ZZ"]),
        &["--state", "ZZ"],
    );
}

#[test]
fn trial_malformed_state_code_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--state", "C1"]),
        &["--state", "C1", "two-letter"],
    );
}

#[test]
fn trial_plant_delay_out_of_range_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--plant-delay", "9"]),
        &["--plant-delay", "9"],
    );
}

#[test]
fn trial_negative_plant_delay_is_refused() {
    assert_usage_error(
        &experimental(&["--gap", "2", "--plant-delay", "-0.1"]),
        &["--plant-delay", "-0.1"],
    );
}

#[test]
fn sweep_zero_gap_step_is_refused() {
    assert_usage_error(&["sweep", "--gap-step", "0"], &["--gap-step", "0"]);
}

#[test]
fn unknown_subcommand_is_refused() {
    assert_usage_error(&["frobnicate"], &["frobnicate", "subcommand"]);
}

#[test]
fn bus_commands_refuse_bad_arguments_before_touching_the_bus() {
    // Nothing listens on these endpoints: a refusal must come from the arguments alone.
    let nowhere = ["--connect", "tcp/127.0.0.1:9", "--no-multicast-scouting"];
    let with = |args: &[&'static str]| -> Vec<&'static str> {
        args.iter().copied().chain(nowhere).collect()
    };
    for (args, needles) in [
        (with(&["run", "--vehicles", "0"]), &["--vehicles", "0"][..]),
        (with(&["run", "--rate-hz", "0"]), &["--rate-hz", "0"]),
        (with(&["run", "--duration", "-1"]), &["--duration", "-1"]),
        (with(&["run", "--state", "ZZ"]), &["--state", "ZZ"]),
        (
            with(&["bench", "--ping-rate-hz", "-5"]),
            &["--ping-rate-hz", "-5"],
        ),
        (with(&["bench", "--vehicles", "1000001"]), &["--vehicles"]),
        (
            with(&["bench", "--keys", "batch", "--send-tick-us", "0"]),
            &["--send-tick-us", "0"],
        ),
        (
            with(&["study", "--via", "zenoh", "--in-flight", "0"]),
            &["--in-flight", "0"],
        ),
        (
            with(&[
                "study",
                "--via",
                "zenoh",
                "--controller-api",
                "localhost:8080",
            ]),
            &["--controller-api", "http://"],
        ),
        (
            with(&["study", "--via", "carrier-pigeon"]),
            &["--via", "carrier-pigeon"],
        ),
        (
            vec!["run", "--connect", "nowhere"],
            &["--connect", "nowhere", "endpoint"],
        ),
        (vec!["run", "--prefix", "a/*/b"], &["--prefix", "a/*/b"]),
        (
            vec!["run", "--controller-wait-s", "-1"],
            &["--controller-wait-s"],
        ),
    ] {
        assert_usage_error(&args, needles);
    }
}

#[test]
fn without_a_controller_the_bus_commands_fail_with_a_clear_message() {
    let out = sim(&[
        "run",
        "--connect",
        "tcp/127.0.0.1:9",
        "--listen",
        "tcp/127.0.0.1:0",
        "--no-multicast-scouting",
        "--controller-wait-s",
        "0.5",
    ]);
    let stderr = text(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr:\n{stderr}");
    assert!(
        stderr.contains("no controller") && stderr.contains("crosswalk/v1/controller"),
        "{stderr}"
    );
}

#[test]
fn study_out_writes_the_papers_figures_4_and_5_beside_the_data() {
    let dir = TempDir::new("study-figures");
    let out = dir.path().to_string_lossy().into_owned();
    stdout_ok(&["study", "--crossings", "40", "--out", &out]);
    for name in [
        "study.csv",
        "summary.json",
        "fig4_study_same_side.svg",
        "fig4_study_same_side.png",
        "fig5_study_opposite_side.svg",
        "fig5_study_opposite_side.png",
    ] {
        let path = dir.path().join(name);
        let len = std::fs::metadata(&path).map_or(0, |m| m.len());
        assert!(len > 1000, "{} is {len} bytes", path.display());
    }
    let svg =
        std::fs::read_to_string(dir.path().join("fig4_study_same_side.svg")).expect("read the SVG");
    assert!(
        svg.contains("paper") && svg.contains("guarded"),
        "a legend entry per method"
    );
}

#[test]
fn paper_trials_out_writes_every_step_and_figure_7() {
    let dir = TempDir::new("trials-figure");
    let out = dir.path().to_string_lossy().into_owned();
    stdout_ok(&["paper-trials", "--out", &out]);
    let csv = std::fs::read_to_string(dir.path().join("trials.csv")).expect("trials.csv");
    let trials: std::collections::BTreeSet<&str> = csv
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').next())
        .collect();
    assert_eq!(trials.len(), 6, "{trials:?}");
    let png = std::fs::read(dir.path().join("fig7_trials.png")).expect("fig7_trials.png");
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

/// The study's table for a fixed seed, byte for byte: what the simulator writes is the
/// law's and the model's behaviour, so a change that moves code without changing them
/// must leave it as it is. A change that means to alter behaviour regenerates it
/// (`CROSSWALK_WRITE_GOLDEN=1`) and says why in its commit.
#[test]
fn the_study_table_for_a_fixed_seed_is_the_committed_one() {
    let dir = TempDir::new("golden-study");
    let out = dir.path().to_str().expect("a UTF-8 temp path").to_owned();
    stdout_ok(&["study", "--crossings", "40", "--seed", "1", "--out", &out]);
    let written = std::fs::read(dir.path().join("study.csv")).expect("study.csv written");
    let golden = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden/study-40-seed-1.csv");
    if std::env::var_os("CROSSWALK_WRITE_GOLDEN").is_some() {
        std::fs::write(&golden, &written).expect("rewrite the golden table");
    }
    let committed =
        std::fs::read(&golden).unwrap_or_else(|err| panic!("{}: {err}", golden.display()));
    assert!(
        written == committed,
        "study --crossings 40 --seed 1 wrote a study.csv other than {} (rerun with CROSSWALK_WRITE_GOLDEN=1 if the change is meant)",
        golden.display()
    );
}
