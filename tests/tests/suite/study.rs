//! The in-process Monte Carlo study: deterministic for a seed whatever the threads,
//! and the guarded profile meets no pedestrian.

use crosswalk_fleet_sim::paper_trials::experiment_rule;
use crosswalk_fleet_sim::study::{
    crossing_setup, method_params, run_method, run_method_part, run_study, summarise, Method,
};
use crosswalk_fleet_sim::trial::{run_trial_with, TrialOutcome};
use crosswalk_law::policy::pomdp::{PedestrianRates, QmdpPolicy};
use crosswalk_law::policy::HybridLaw;
use crosswalk_law::DecisionProfile;

fn outcomes(seed: u64, threads: usize) -> String {
    let crossings = run_study(
        200,
        DecisionProfile::Guarded,
        experiment_rule(),
        seed,
        threads,
    )
    .unwrap();
    serde_json::to_string(&crossings).unwrap()
}

#[test]
fn same_seed_same_crossings_whatever_the_thread_count() {
    assert_eq!(outcomes(7, 1), outcomes(7, 2));
    assert_eq!(outcomes(7, 2), outcomes(7, 5));
    assert_ne!(outcomes(7, 2), outcomes(8, 2));
}

#[test]
fn the_study_covers_the_four_cases_and_guarded_meets_no_pedestrian() {
    let crossings = run_study(800, DecisionProfile::Guarded, experiment_rule(), 3, 2).unwrap();
    assert_eq!(crossings.len(), 800);
    assert!(crossings.iter().all(|c| c.outcome.accepted_gap_s >= 0.1));
    let cases = summarise(&crossings);
    assert_eq!(cases.len(), 4);
    for case in &cases {
        assert_eq!(case.crossings, 200);
        assert_eq!(case.collisions, 0, "{case:?}");
        assert!(case.peak_accel_mps2_p95 <= 9.0);
        assert!((0.0..=1.0).contains(&case.hard_braking_share));
    }
    // Opposite-side pedestrians never force a hard brake under California's yield rule.
    assert!(cases
        .iter()
        .filter(|c| c.side == crosswalk_fleet_sim::scenario::Side::Opposite)
        .all(|c| c.hard_braking_share == 0.0));
}

/// The study shares each case's approach between its crossings; every crossing it
/// reports is still the one its set-up gives when run alone from the start.
#[test]
fn each_study_crossing_is_its_set_up_run_alone() {
    let rule = experiment_rule();
    for method in Method::ALL {
        let params = method_params(method).unwrap();
        let study = run_method(60, method, rule, 11, 2).unwrap();
        assert_eq!(study.len(), 60);
        let pomdp = (method == Method::Pomdp)
            .then(|| QmdpPolicy::solve(&params, &PedestrianRates::shipped().unwrap()).unwrap());
        for crossing in &study {
            let (_, _, config) = crossing_setup(&params, rule, 11, crossing.index);
            let alone = match &pomdp {
                Some(policy) => run_trial_with(&config, policy),
                None => run_trial_with(&config, &HybridLaw),
            };
            assert_eq!(
                crossing.outcome, alone,
                "{method:?} crossing {}",
                crossing.index
            );
        }
    }
}

/// A study steps each distinct crossing of a case once; the crossings that took a
/// stepped one's outcome are still each their own set-up run alone.
#[test]
fn crossings_that_share_an_outcome_are_each_their_own_run_alone() {
    let rule = experiment_rule();
    for method in [Method::Paper, Method::Pomdp] {
        let params = method_params(method).unwrap();
        let run = run_method_part(4_000, 0..4_000, method, rule, 5, 2).unwrap();
        assert_eq!(run.crossings.len(), 4_000);
        assert!(
            run.stepped < 2_000,
            "{method:?}: {} stepped of 4,000",
            run.stepped
        );
        let pomdp = (method == Method::Pomdp)
            .then(|| QmdpPolicy::solve(&params, &PedestrianRates::shipped().unwrap()).unwrap());
        // Crossings of a case with the same outcome but for the gap: the second and
        // later of each took the first's.
        let mut first_with = std::collections::HashMap::new();
        let mut checked = 0;
        for crossing in &run.crossings {
            let without_gap = serde_json::to_string(&TrialOutcome {
                accepted_gap_s: 0.0,
                ..crossing.outcome.clone()
            })
            .unwrap();
            let case = (crossing.lane.clone(), crossing.side, without_gap);
            let Some(&first) = first_with.get(&case) else {
                first_with.insert(case, crossing.index);
                continue;
            };
            if checked == 30 {
                continue;
            }
            checked += 1;
            for index in [first, crossing.index] {
                let (_, _, config) = crossing_setup(&params, rule, 5, index);
                let alone = match &pomdp {
                    Some(policy) => run_trial_with(&config, policy),
                    None => run_trial_with(&config, &HybridLaw),
                };
                assert_eq!(
                    run.crossings[index].outcome, alone,
                    "{method:?} crossing {index}"
                );
            }
        }
        assert_eq!(checked, 30, "{method:?}");
    }
}

/// Every file under `dir`, by its path relative to it.
fn files_under(dir: &std::path::Path) -> std::collections::BTreeMap<String, Vec<u8>> {
    let mut files = std::collections::BTreeMap::new();
    let mut pending = vec![dir.to_path_buf()];
    while let Some(at) = pending.pop() {
        for entry in std::fs::read_dir(&at).unwrap_or_else(|e| panic!("{}: {e}", at.display())) {
            let path = entry.unwrap_or_else(|e| panic!("{e}")).path();
            if path.is_dir() {
                pending.push(path);
            } else {
                let name = path.strip_prefix(dir).unwrap().display().to_string();
                files.insert(name, std::fs::read(&path).unwrap());
            }
        }
    }
    files
}

fn simulator(args: &[&str]) -> std::process::Child {
    simulator_with(args, &[])
}

fn simulator_with(args: &[&str], env: &[(&str, &str)]) -> std::process::Child {
    std::process::Command::new(crosswalk_tests::workspace_bin("crosswalk-fleet-sim"))
        .args(args)
        .envs(env.iter().copied())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("crosswalk-fleet-sim {args:?}: {e}"))
}

fn finished(child: std::process::Child, what: &str) -> (bool, String) {
    let out = child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// What a Kubernetes Indexed Job does: N processes each run their part of the same
/// seeded study, and `merge` joins them. The tables, the summary and the figures are
/// the single run's, byte for byte, with every method (the POMDP's too).
#[test]
fn a_study_run_in_parts_by_separate_processes_merges_to_the_single_run_byte_for_byte() {
    let root = crosswalk_tests::temp_dir("study-shards");
    let (single, parts, merged) = (root.join("single"), root.join("parts"), root.join("merged"));
    let (single_s, parts_s) = (single.display().to_string(), parts.display().to_string());
    let common = [
        "study",
        "--crossings",
        "203",
        "--seed",
        "5",
        "--state",
        "NY",
    ];
    let whole = simulator(&[&common[..], &["--out", &single_s]].concat());
    // The last part reports as JSON.
    let shards: Vec<(String, std::process::Child)> = (0..3)
        .map(|k| {
            let shard = format!("{k}/3");
            let mut argv = [&common[..], &["--shard", &shard, "--out", &parts_s]].concat();
            if k == 2 {
                argv.push("--json");
            }
            let child = simulator(&argv);
            (shard, child)
        })
        .collect();
    let (ok, text) = finished(whole, "the single run");
    assert!(ok, "the single run: {text}");
    for (shard, child) in shards {
        let (ok, text) = finished(child, &shard);
        assert!(ok, "part {shard}: {text}");
        if shard == "2/3" {
            let report: serde_json::Value =
                serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
            // Crossings 135..203 of each of the three methods.
            assert_eq!(report["first_index"], 135, "{report}");
            assert_eq!(report["end_index"], 203, "{report}");
            assert_eq!(report["crossings"], 3 * 68, "{report}");
        } else {
            assert!(text.starts_with(&format!("part {shard}: ")), "{text}");
        }
    }
    let merge = |out: &std::path::Path| {
        let out = out.display().to_string();
        finished(
            simulator(&["merge", "--parts", &parts_s, "--out", &out]),
            &out,
        )
    };
    let (ok, text) = merge(&merged);
    assert!(ok, "merge: {text}");
    assert!(text.starts_with("609 crossings from 3 parts"), "{text}");

    let single_files = files_under(&single);
    let merged_files = files_under(&merged);
    assert!(single_files.contains_key("study.csv") && single_files.contains_key("summary.json"));
    assert_eq!(
        single_files.keys().collect::<Vec<_>>(),
        merged_files.keys().collect::<Vec<_>>(),
        "the same files"
    );
    for (name, bytes) in &single_files {
        assert!(
            merged_files[name] == *bytes,
            "{name} differs from the single run's"
        );
    }

    // A part missing, or one from another study, is refused by name, and nothing merged.
    let part = parts.join("study-part-00001-of-00003.json");
    let kept = std::fs::read(&part).unwrap();
    std::fs::remove_file(&part).unwrap();
    let (ok, text) = merge(&root.join("incomplete"));
    assert!(!ok && text.contains("part 1/3 is missing"), "{text}");
    assert!(!root.join("incomplete").exists());
    let other = String::from_utf8(kept)
        .unwrap()
        .replacen("\"seed\":5", "\"seed\":6", 1);
    std::fs::write(&part, other).unwrap();
    let (ok, text) = merge(&root.join("mixed"));
    assert!(
        !ok && text.contains("its seed is 6, the other parts' 5"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&root);
}

/// The envelope in parts: each process runs its range of the grid's cells, and the
/// merge writes the single run's envelope.csv, summary.json and heat maps, byte for
/// byte. Parts of another grid are refused.
#[test]
fn an_envelope_run_in_parts_by_separate_processes_merges_to_the_single_run_byte_for_byte() {
    let root = crosswalk_tests::temp_dir("envelope-shards");
    let (single, parts, merged) = (root.join("single"), root.join("parts"), root.join("merged"));
    let (single_s, parts_s) = (single.display().to_string(), parts.display().to_string());
    // 9 gaps x 5 speeds x 3 delays x 6 roads: 810 cells, split unevenly in 4.
    let grid = [
        "envelope",
        "--gap-step",
        "1.5",
        "--speed-step",
        "3",
        "--delay-step",
        "0.25",
        "--state",
        "TX",
    ];
    let whole = simulator(&[&grid[..], &["--out", &single_s]].concat());
    // As in an Indexed Job: the last part takes its index from JOB_COMPLETION_INDEX, and
    // the merge, started with the parts, waits for them.
    let shards: Vec<(String, std::process::Child)> = (0..4)
        .map(|k| {
            let shard = format!("{k}/4");
            let child = if k == 3 {
                let argv = [&grid[..], &["--shards", "4", "--out", &parts_s, "--json"]].concat();
                simulator_with(&argv, &[("JOB_COMPLETION_INDEX", "3")])
            } else {
                let argv = [&grid[..], &["--shard", &shard, "--out", &parts_s, "--json"]].concat();
                simulator(&argv)
            };
            (shard, child)
        })
        .collect();
    let merged_s = merged.display().to_string();
    let waiting = simulator(&[
        "merge", "--parts", &parts_s, "--out", &merged_s, "--wait-s", "600",
    ]);
    let (ok, text) = finished(whole, "the single run");
    assert!(ok, "the single run: {text}");
    let mut covered = 0;
    for (shard, child) in shards {
        let (ok, text) = finished(child, &shard);
        assert!(ok, "part {shard}: {text}");
        let report: serde_json::Value =
            serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
        assert_eq!(report["first_index"], covered, "{report}");
        covered = report["end_index"].as_u64().unwrap();
    }
    assert_eq!(covered, 810);
    let (ok, text) = finished(waiting, "the waiting merge");
    assert!(ok, "merge: {text}");
    assert!(text.starts_with("810 cells ("), "{text}");
    let single_files = files_under(&single);
    assert!(
        single_files.contains_key("envelope.csv")
            && single_files.contains_key("summary.json")
            && single_files.contains_key("envelope_guarded.png"),
        "{:?}",
        single_files.keys()
    );
    assert_eq!(
        single_files.keys().collect::<Vec<_>>(),
        files_under(&merged).keys().collect::<Vec<_>>()
    );
    for (name, bytes) in files_under(&merged) {
        assert!(single_files[&name] == bytes, "{name} differs");
    }

    let merge = |out: &std::path::Path| {
        let out = out.display().to_string();
        finished(
            simulator(&["merge", "--parts", &parts_s, "--out", &out]),
            &out,
        )
    };
    // A part of a finer grid among them is refused by name.
    let finer = simulator(
        &[
            &["envelope", "--gap-step", "3", "--speed-step", "3"][..],
            &["--delay-step", "0.25", "--state", "TX", "--shard", "1/4"],
            &["--out", &root.join("finer").display().to_string()],
        ]
        .concat(),
    );
    let (ok, text) = finished(finer, "the finer grid's part");
    assert!(ok, "{text}");
    std::fs::rename(
        root.join("finer/envelope-part-00001-of-00004.json"),
        parts.join("envelope-part-00001-of-00004.json"),
    )
    .unwrap();
    let (ok, text) = merge(&root.join("mixed"));
    assert!(
        !ok && text.contains("envelope-part-00001-of-00004.json: its grid is"),
        "{text}"
    );
    assert!(!root.join("mixed").exists());
    let _ = std::fs::remove_dir_all(&root);
}

/// The perception envelope in parts: each condition's cells split between processes,
/// each cell's sensor noise seeded by its place in the whole grid, so the merged
/// perception.csv, summary.json and every condition's heat maps are the single run's.
#[test]
fn a_perception_envelope_run_in_parts_merges_to_the_single_run_byte_for_byte() {
    let root = crosswalk_tests::temp_dir("perception-shards");
    let (single, parts, merged) = (root.join("single"), root.join("parts"), root.join("merged"));
    let (single_s, parts_s, merged_s) = (
        single.display().to_string(),
        parts.display().to_string(),
        merged.display().to_string(),
    );
    // 3 gaps x 3 speeds x 2 delays x 6 roads: 108 cells, under a noisy condition (3
    // seeds a cell) and dropouts, with both profiles and the POMDP.
    let grid = [
        "envelope",
        "--perception",
        "--condition",
        "position-noise-0_3-m",
        "--condition",
        "dropouts-30",
        "--gap-step",
        "6",
        "--speed-step",
        "6",
        "--delay-step",
        "0.5",
    ];
    let whole = simulator(&[&grid[..], &["--out", &single_s]].concat());
    let shards: Vec<(String, std::process::Child)> = (0..2)
        .map(|k| {
            let shard = format!("{k}/2");
            let argv = [&grid[..], &["--shard", &shard, "--out", &parts_s]].concat();
            let child = simulator(&argv);
            (shard, child)
        })
        .collect();
    let (ok, text) = finished(whole, "the single run");
    assert!(ok, "the single run: {text}");
    for (shard, child) in shards {
        let (ok, text) = finished(child, &shard);
        assert!(ok, "part {shard}: {text}");
    }
    let (ok, text) = finished(
        simulator(&["merge", "--parts", &parts_s, "--out", &merged_s]),
        "merge",
    );
    assert!(ok, "merge: {text}");
    assert!(text.starts_with("2 conditions x 108 cells"), "{text}");
    let single_files = files_under(&single);
    assert!(
        single_files.contains_key("perception.csv")
            && single_files.contains_key("dropouts-30/envelope_guarded.png"),
        "{:?}",
        single_files.keys()
    );
    let merged_files = files_under(&merged);
    assert_eq!(
        single_files.keys().collect::<Vec<_>>(),
        merged_files.keys().collect::<Vec<_>>()
    );
    for (name, bytes) in &merged_files {
        assert!(single_files[name] == *bytes, "{name} differs");
    }
    let _ = std::fs::remove_dir_all(&root);
}

/// The NumPy peer the study's speed is measured against (deploy/local/study_numpy.py)
/// steps the same model: on the study's own draws its crossings are the study's, but for
/// the few whose gap the CSV's four decimals move across a step's offer.
#[test]
fn the_numpy_peer_of_the_benchmark_computes_the_studys_crossings() {
    let root = crosswalk_tests::temp_dir("study-numpy");
    let study = root.join("study");
    let (ok, text) = finished(
        simulator(&[
            "study",
            "--decision",
            "paper",
            "--crossings",
            "600",
            "--seed",
            "3",
            "--out",
            &study.display().to_string(),
        ]),
        "study",
    );
    assert!(ok, "{text}");
    let repo = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let python = |args: &[&std::ffi::OsStr]| {
        let child = std::process::Command::new("python3")
            .args(args)
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("python3 runs");
        let (ok, text) = finished(child, "python3");
        assert!(
            !text.contains("No module named 'numpy'"),
            "numpy is not installed (deploy/local/install-test-tools.sh): {text}"
        );
        (ok, text)
    };
    let csv = study.join("study.csv");
    let peer = root.join("numpy.csv");
    let (ok, text) = python(&[
        repo.join("deploy/local/study_numpy.py").as_os_str(),
        "--from".as_ref(),
        csv.as_os_str(),
        "--out".as_ref(),
        peer.as_os_str(),
    ]);
    assert!(ok, "the peer: {text}");
    let (ok, text) = python(&[
        repo.join("deploy/local/study_numpy_compare.py").as_os_str(),
        csv.as_os_str(),
        peer.as_os_str(),
        "--json".as_ref(),
    ]);
    assert!(ok, "the peer's crossings are not the study's: {text}");
    let agreement: serde_json::Value = serde_json::from_str(&text).expect("the comparison's JSON");
    assert_eq!(agreement["crossings"], 600);
    assert_eq!(agreement["exact"]["collision"]["agree"], 600, "{text}");
    assert!(
        agreement["identical_rows"]["share"].as_f64().unwrap() >= 0.98,
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&root);
}
