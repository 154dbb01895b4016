//! The Python client of `docs/service.md`, run as a user would: the `.proto` files through
//! protoc (grpcio-tools'), zenoh-python and protobuf from PyPI, against a running
//! controller. It must keep the command contract: the commands while it hears them, the
//! held command's fallback once its link has died.

use std::path::PathBuf;
use std::process::Command;

use crosswalk_tests::{temp_dir, RunningController};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default()
}

const EXAMPLE: &str = "docs/examples/python_client.py";

#[test]
fn the_documented_client_is_the_example_file() {
    let doc = std::fs::read_to_string(repo().join("docs/service.md")).unwrap_or_default();
    let code = std::fs::read_to_string(repo().join(EXAMPLE)).unwrap_or_default();
    assert!(!code.is_empty(), "{EXAMPLE} is missing");
    assert!(
        doc.contains(&format!("```python\n{code}```")),
        "docs/service.md's Python block is not {EXAMPLE}, verbatim"
    );
}

struct Line {
    at_ms: f64,
    source: String,
    accel_mps2: f64,
    distance_m: f64,
    speed_mps: f64,
}

/// `  720 ms  fallback  -0.60 m/s^2  d 16.85 m  v 4.49 m/s`
fn parse(line: &str) -> Option<Line> {
    let (at, rest) = line.trim().split_once(" ms  ")?;
    let (source, rest) = rest.split_at(9);
    let words: Vec<&str> = rest.split_whitespace().collect();
    Some(Line {
        at_ms: at.trim().parse().ok()?,
        source: source.trim().to_owned(),
        accel_mps2: words.first()?.parse().ok()?,
        distance_m: words.get(3)?.parse().ok()?,
        speed_mps: words.get(6)?.parse().ok()?,
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_python_client_follows_its_commands_then_their_fallback() {
    let controller = RunningController::start(&["--instance-id", "python-client"]).await;
    let generated = temp_dir("python-client");
    std::fs::create_dir_all(&generated).unwrap_or_else(|e| panic!("{e}"));
    let endpoint = controller.endpoint.clone();
    let out = tokio::task::spawn_blocking(move || {
        let protos: Vec<PathBuf> = ["perception", "command", "mode", "batch"]
            .iter()
            .map(|name| repo().join(format!("proto/crosswalk/v1/{name}.proto")))
            .collect();
        let protoc = Command::new("python3")
            .args(["-m", "grpc_tools.protoc"])
            .arg(format!("--python_out={}", generated.display()))
            .arg(format!("-I{}", repo().join("proto").display()))
            .args(&protos)
            .output()
            .expect("python3 runs");
        assert!(
            protoc.status.success(),
            "protoc (python3 with grpcio-tools: deploy/local/install-test-tools.sh):\n{}",
            String::from_utf8_lossy(&protoc.stderr)
        );
        Command::new("python3")
            .arg(repo().join(EXAMPLE))
            .arg(endpoint)
            .env("PYTHONPATH", &generated)
            .output()
            .expect("python3 runs")
    })
    .await
    .expect("the client ran");
    assert!(
        out.status.success(),
        "the Python client failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<Line> = text.lines().filter_map(parse).collect();
    assert_eq!(lines.len(), 60, "one line per step:\n{text}");

    // While it hears the controller: the yielding command, which holds the speed.
    let first_command = lines
        .iter()
        .position(|l| l.source == "command")
        .unwrap_or_else(|| panic!("never commanded:\n{text}"));
    assert!(
        first_command < 25,
        "first command at step {first_command}:\n{text}"
    );
    assert!(
        lines[first_command..26]
            .iter()
            .all(|l| l.source == "command" && l.accel_mps2 == 0.0),
        "a yielding car 20 m away holds its speed:\n{text}"
    );
    // The link dies after the step at 520 ms: the held command holds its horizon
    // (200 ms from its perception), then its fallback stops the car at the stopping
    // point. The steps' times are nominal: on a loaded machine a step takes longer than
    // its 20 ms, and the expiry comes fewer steps after the link died, never more.
    let fallback = lines
        .iter()
        .find(|l| l.source == "fallback")
        .unwrap_or_else(|| panic!("no fallback after the link died:\n{text}"));
    assert!(
        (540.0..=800.0).contains(&fallback.at_ms),
        "fallback from {} ms:\n{text}",
        fallback.at_ms
    );
    let stops_at_the_line = -fallback.speed_mps.powi(2) / (2.0 * fallback.distance_m);
    assert!(
        (fallback.accel_mps2 - stops_at_the_line).abs() < 0.05,
        "fallback {} m/s^2 where {stops_at_the_line:.2} stops at the stopping point:\n{text}",
        fallback.accel_mps2
    );
    assert!(
        lines
            .iter()
            .skip_while(|l| l.source != "fallback")
            .all(|l| l.source == "fallback"),
        "the fallback holds until it is spent:\n{text}"
    );
    controller.stop().await;
}
