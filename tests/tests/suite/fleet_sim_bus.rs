//! The fleet simulator against a real controller on a loopback bus: the study in
//! lock-step through the bus equals the study in-process, crossing for crossing; a live
//! fleet crosses without collision and every perception is answered.

use std::path::Path;

use crosswalk_tests::{temp_dir, RunningController, TOKEN};
use serde_json::Value;

/// The simulator's command line in this process (it blocks, so off the runtime).
async fn sim(args: Vec<String>) -> (i32, String) {
    tokio::task::spawn_blocking(move || {
        let mut out = Vec::new();
        let mut argv = vec!["crosswalk-fleet-sim".to_owned()];
        argv.extend(args);
        let code = crosswalk_fleet_sim::cli::run_with(argv, &mut out);
        (code, String::from_utf8_lossy(&out).into_owned())
    })
    .await
    .unwrap_or_else(|e| panic!("simulator thread: {e}"))
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

fn bus_args(controller: &RunningController) -> Vec<String> {
    args(&[
        "--connect",
        &controller.endpoint,
        "--listen",
        "tcp/127.0.0.1:0",
        "--no-multicast-scouting",
    ])
}

/// The controller's `/metrics`.
async fn metrics_text(controller: &RunningController) -> String {
    reqwest::get(format!("http://{}/metrics", controller.http))
        .await
        .unwrap_or_else(|e| panic!("GET: {e}"))
        .text()
        .await
        .unwrap_or_else(|e| panic!("text: {e}"))
}

/// One sample's value in a `/metrics` text (`name` with its labels, as rendered).
fn metric(text: &str, name: &str) -> f64 {
    text.lines()
        .find_map(|line| line.strip_prefix(name)?.strip_prefix(' '))
        .and_then(|value| value.parse().ok())
        .unwrap_or_else(|| panic!("{name} in {text}"))
}

fn read(path: &Path) -> String {
    std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_study_through_the_bus_equals_the_study_in_process_crossing_for_crossing() {
    let controller = RunningController::start(&[
        "--instance-id",
        "study-bus",
        "--law-clock",
        "perception",
        "--stale-after-ms",
        "30000",
    ])
    .await;
    let via_bus = temp_dir("study-bus");
    let in_process = temp_dir("study-in-process");
    let api = format!("http://{}", controller.http);
    let mut bus = args(&[
        "study",
        "--via",
        "zenoh",
        "--crossings",
        "40",
        "--seed",
        "11",
        "--controller-api",
        &api,
        "--api-token",
        TOKEN,
        "--json",
        "--out",
        &via_bus.to_string_lossy(),
    ]);
    bus.extend(bus_args(&controller));
    let (code, bus_json) = sim(bus).await;
    assert_eq!(code, 0, "{bus_json}");
    let (code, local_json) = sim(args(&[
        "study",
        "--crossings",
        "40",
        "--seed",
        "11",
        "--json",
        "--out",
        &in_process.to_string_lossy(),
    ]))
    .await;
    assert_eq!(code, 0, "{local_json}");

    let bus_csv = read(&via_bus.join("study.csv"));
    assert_eq!(
        bus_csv.lines().count(),
        1 + 3 * 40,
        "the three methods, every crossing"
    );
    assert_eq!(bus_csv, read(&in_process.join("study.csv")));
    let bus_summary: Value = serde_json::from_str(&bus_json).unwrap_or_else(|e| panic!("{e}"));
    let local_summary: Value = serde_json::from_str(&local_json).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(bus_summary["via"], "zenoh");
    assert_eq!(bus_summary["cases"], local_summary["cases"]);

    // The study set each method's parameters through the operator API, then put the
    // operator's back.
    let params: Value = reqwest::get(format!("{api}/v1/params"))
        .await
        .unwrap_or_else(|e| panic!("GET: {e}"))
        .json()
        .await
        .unwrap_or_else(|e| panic!("json: {e}"));
    assert_eq!(params["decision"], "guarded");
    let audit = reqwest::Client::new()
        .get(format!("{api}/v1/audit"))
        .bearer_auth(TOKEN)
        .send()
        .await
        .unwrap_or_else(|e| panic!("GET: {e}"))
        .text()
        .await
        .unwrap_or_else(|e| panic!("text: {e}"));
    assert!(audit.contains("paper"), "{audit}");
    assert!(audit.contains("pomdp"), "{audit}");
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bus_study_refuses_a_controller_that_would_not_reproduce_it() {
    // On its own clock the law sees the bus's timing, not the simulation's.
    let controller = RunningController::start(&["--instance-id", "local-clock-study"]).await;
    let mut study = args(&["study", "--via", "zenoh", "--crossings", "4"]);
    study.extend(bus_args(&controller));
    let (code, out) = sim(study).await;
    assert_eq!(code, 1, "{out}");
    assert!(out.is_empty(), "{out}");
    controller.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_fleet_crosses_without_collision_and_every_perception_is_answered() {
    live_fleet_on("per-vehicle").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_fleet_through_one_batch_key_is_served_as_well() {
    live_fleet_on("batch").await;
}

/// Six vehicles for 12 s, on their own keys or through one batch source: the same
/// promises either way.
async fn live_fleet_on(keys: &str) {
    let controller = RunningController::start(&[
        "--instance-id",
        &format!("live-{keys}"),
        "--stale-after-ms",
        "30000",
    ])
    .await;
    let mut run = args(&[
        "run",
        "--vehicles",
        "6",
        "--rate-hz",
        "50",
        "--duration",
        "12",
        "--keys",
        keys,
        "--json",
    ]);
    run.extend(bus_args(&controller));
    let (code, out) = sim(run).await;
    assert_eq!(code, 0, "{out}");
    let report: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    let number = |field: &str| {
        report[field]
            .as_f64()
            .unwrap_or_else(|| panic!("{field} in {report}"))
    };
    assert!(number("crossings") >= 1.0, "{report}");
    assert_eq!(number("collisions"), 0.0, "{report}");
    assert_eq!(
        number("contacts_avoidable") + number("contacts_unavoidable"),
        number("collisions"),
        "{report}"
    );
    assert_eq!(number("legality_violations"), 0.0, "{report}");
    assert!(number("min_distance_m") > 0.0, "{report}");
    // Each vehicle's last perception may still be on its way when the run stops.
    let unanswered = number("perceptions_sent") - number("commands_received");
    assert!(
        (0.0..=6.0).contains(&unanswered),
        "{unanswered} perceptions unanswered: {report}"
    );
    assert!(number("perceptions_sent") >= 6.0 * 50.0 * 10.0, "{report}");
    // A miss while the fleet joins is a miss too, counted apart; six vehicles join at
    // once, well inside the run.
    assert!(
        number("missing_while_fleet_joins") <= number("missing_commands"),
        "{report}"
    );
    let joined_after_s = number("fleet_joined_after_s");
    assert!((0.0..10.0).contains(&joined_after_s), "{report}");
    let latency = &report["latency_us"];
    assert!(latency["p50"].as_f64().unwrap_or(0.0) > 0.0, "{report}");
    assert!(
        latency["p99"].as_f64().unwrap_or(0.0) <= latency["max"].as_f64().unwrap_or(0.0),
        "{report}"
    );
    // Once joined: the perceptions sent after the last vehicle's first command, some of
    // the run's (the join took under 10 s of its 12).
    let once_joined = &report["latency_once_joined_us"];
    let samples = latency["samples"].as_f64().unwrap_or(0.0);
    let joined_samples = once_joined["samples"].as_f64().unwrap_or(0.0);
    assert!(
        joined_samples > 0.0 && joined_samples <= samples,
        "{report}"
    );
    assert!(
        once_joined["max"].as_f64().unwrap_or(f64::MAX) <= latency["max"].as_f64().unwrap_or(0.0),
        "{report}"
    );
    // One machine, one clock: every timed command splits into its two legs, and a
    // typical leg is shorter than the slowest whole trip.
    let whole_max = latency["max"].as_f64().unwrap_or(0.0);
    for leg in ["to_controller", "from_controller"] {
        let leg = &report["legs_us"][leg];
        assert_eq!(leg["samples"], latency["samples"], "{report}");
        let p50 = leg["p50"].as_f64().unwrap_or(-1.0);
        assert!((0.0..=whole_max).contains(&p50), "{report}");
    }

    // The vehicles signed off at the end: the controller no longer commands them.
    let metrics = metrics_text(&controller).await;
    assert!(
        metrics.contains("crosswalk_vehicles_signed_off_total 6"),
        "{metrics}"
    );
    assert!(metrics.contains("crosswalk_vehicles 0"), "{metrics}");
    // Every perception on a vehicle's own key was decided, or replaced by a newer one
    // (or the sign-off) before its turn, or went stale waiting: none is lost uncounted.
    // A light load refuses nobody.
    let decided = metric(&metrics, "crosswalk_perception_age_seconds_count");
    let accounted = decided
        + metric(&metrics, "crosswalk_perceptions_coalesced_total")
        + metric(&metrics, "crosswalk_perceptions_stale_total")
        + if keys == "per-vehicle" { 6.0 } else { 0.0 };
    if keys == "per-vehicle" {
        assert_eq!(
            accounted,
            metric(&metrics, "crosswalk_perceptions_received_total"),
            "{metrics}"
        );
        assert!(decided >= number("perceptions_sent") * 0.9, "{metrics}");
    } else {
        assert_eq!(accounted, 0.0, "a batch is decided as it comes: {metrics}");
    }
    assert_eq!(metric(&metrics, "crosswalk_vehicles_refused_total"), 0.0);
    assert_eq!(metric(&metrics, "crosswalk_overloaded"), 0.0);
    controller.stop().await;
}

/// Half the fleet as ROS 2 nodes on rmw_zenoh, half on its own protobuf keys, against one
/// controller serving both: every vehicle is answered the way it spoke, and the run
/// reports each path's latency apart.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_live_fleet_half_on_ros_2_is_served_on_both_paths() {
    let controller = RunningController::start(&[
        "--instance-id",
        "live-mixed",
        "--stale-after-ms",
        "30000",
        "--ros2",
        "jazzy",
    ])
    .await;
    let mut run = args(&[
        "run",
        "--vehicles",
        "6",
        "--rate-hz",
        "50",
        "--duration",
        "8",
        "--keys",
        "mixed",
        "--json",
    ]);
    run.extend(bus_args(&controller));
    let (code, out) = sim(run).await;
    assert_eq!(code, 0, "{out}");
    let report: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert_eq!(report["collisions"], 0, "{report}");
    let sent = report["perceptions_sent"].as_f64().unwrap_or(0.0);
    let received = report["commands_received"].as_f64().unwrap_or(0.0);
    assert!(sent >= 6.0 * 50.0 * 6.0, "{report}");
    assert!((0.0..=6.0).contains(&(sent - received)), "{report}");
    for keys in ["per-vehicle", "ros2"] {
        let path = &report["latency_by_keys_us"][keys];
        let samples = path["samples"].as_f64().unwrap_or(0.0);
        assert!(samples >= 3.0 * 50.0 * 6.0, "{keys}: {report}");
        assert!(
            path["p50"].as_f64().unwrap_or(0.0) > 0.0,
            "{keys}: {report}"
        );
    }
    assert!(
        report["fleet_joined_after_s"].as_f64().is_some(),
        "{report}"
    );
    // The protobuf half signed off; the ROS 2 half, which has no sign-off, is still
    // known until it has been silent for the forget timeout.
    let metrics = metrics_text(&controller).await;
    assert!(
        metrics.contains("crosswalk_vehicles_signed_off_total 3"),
        "{metrics}"
    );
    assert!(metrics.contains("crosswalk_vehicles 3"), "{metrics}");
    controller.stop().await;
}

/// The command contract on a real bus: when the controller goes away, every vehicle's
/// command expires about a horizon after its last one, and the vehicle goes on to the
/// command's fallback rather than guess.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fleet_whose_controller_stops_follows_the_fallbacks_it_was_given() {
    const HORIZON_MS: u64 = 300;
    let controller = RunningController::start(&[
        "--instance-id",
        "live-contract",
        "--stale-after-ms",
        "30000",
        "--command-horizon-ms",
        &HORIZON_MS.to_string(),
    ])
    .await;
    let dir = temp_dir("contract-events");
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let events = dir.join("events.jsonl");
    let mut run = args(&[
        "run",
        "--vehicles",
        "6",
        "--rate-hz",
        "50",
        "--duration",
        "9",
        "--events",
        &events.display().to_string(),
        "--json",
    ]);
    run.extend(bus_args(&controller));
    let simulator = tokio::spawn(sim(run));
    // Long enough for six vehicles to join even on a loaded machine.
    tokio::time::sleep(std::time::Duration::from_secs(5)).await;
    let stopped_wall_ns = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64);
    controller.stop().await;
    let (code, out) = simulator
        .await
        .unwrap_or_else(|e| panic!("simulator task: {e}"));
    assert_eq!(code, 0, "{out}");
    let report: Value = serde_json::from_str(&out).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(
        report["fleet_joined_after_s"].as_f64().is_some(),
        "the fleet never joined: {report}"
    );
    assert!(
        report["fallback_steps"].as_u64().unwrap_or(0) > 0,
        "{report}"
    );

    let lines: Vec<Value> = read(&events)
        .lines()
        .map(|line| serde_json::from_str(line).unwrap_or_else(|e| panic!("{e}: {line}")))
        .collect();
    let started = lines
        .iter()
        .find(|e| e["event"] == "started")
        .unwrap_or_else(|| panic!("no started event"));
    let ids: Vec<&str> = started["vehicle_ids"]
        .as_array()
        .map(|ids| ids.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    assert_eq!(ids.len(), 6);
    for id in ids {
        let expired = lines
            .iter()
            .filter(|e| e["event"] == "expired" && e["vehicle_id"] == id)
            .find(|e| e["wall_ns"].as_u64().unwrap_or(0) > stopped_wall_ns)
            .unwrap_or_else(|| {
                panic!("{id}'s commands never expired after the controller stopped")
            });
        assert_eq!(expired["then"], "fallback", "{expired}");
        // Its last command was valid for the horizon from its perception; the vehicle
        // notices at its next step. Slack for a loaded machine.
        let silent_ms = expired["silent_ms"].as_f64().unwrap_or(f64::NAN);
        assert!(
            (0.0..=HORIZON_MS as f64 + 1000.0).contains(&silent_ms),
            "{id}: {expired}"
        );
        let after_ms = (expired["wall_ns"].as_u64().unwrap_or(0) - stopped_wall_ns) as f64 * 1e-6;
        assert!(
            after_ms <= HORIZON_MS as f64 + 1000.0,
            "{id}: {after_ms} ms, {expired}"
        );
    }
}
