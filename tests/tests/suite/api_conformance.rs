//! schemathesis, an OpenAPI fuzzer written apart from this project, against a real
//! controller with a live fleet: every operation of `/openapi.json` with `--checks all`
//! (no 5xx, statuses, bodies, headers and content types as documented, schema-valid
//! requests accepted, schema-violating ones refused, authentication not ignored), then
//! the stateful phase along the document's links (`GET /v1/vehicles` to one vehicle,
//! `GET /v1/rules` to a rule, its override and a conditional write with the `ETag`
//! read). Any failure or warning fails the test; the two refusals of schema-valid
//! requests that are correct are recognised in `tests/python/schemathesis_hooks.py`.

use std::path::PathBuf;
use std::process::Command;
use std::time::Duration;

use crosswalk_tests::{peer, perception, send, temp_dir, RunningController, TOKEN};

const VEHICLES: [&str; 3] = ["conformance-1", "conformance-2", "conformance-3"];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn schemathesis_finds_nothing_the_document_does_not_promise() {
    let controller = RunningController::start(&["--instance-id", "conformance"]).await;
    let session = peer(&[controller.endpoint.as_str()]).await;
    // The fleet keeps publishing while the fuzzer runs, so its vehicles stay listed.
    let fleet = tokio::spawn(async move {
        for sequence in 1.. {
            for vehicle in VEHICLES {
                send(&session, &perception(vehicle, sequence, 40.0, 4.0, &[])).await;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    let base = format!("http://{}", controller.http);
    let client = reqwest::Client::new();
    let mut listed = 0;
    for _ in 0..200 {
        let body: serde_json::Value = match client.get(format!("{base}/v1/vehicles")).send().await {
            Ok(reply) => reply.json().await.unwrap_or_default(),
            Err(_) => serde_json::Value::Null,
        };
        listed = body["vehicles"].as_array().map_or(0, Vec::len);
        if listed == VEHICLES.len() {
            break;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    assert_eq!(listed, VEHICLES.len(), "the fleet never joined");

    let reports = temp_dir("schemathesis");
    std::fs::create_dir_all(&reports).unwrap_or_else(|e| panic!("{e}"));
    let out = tokio::task::spawn_blocking(move || {
        let python = repo().join("tests/python");
        Command::new("python3")
            // schemathesis keeps a cache in its working directory.
            .current_dir(&reports)
            .args(["-m", "schemathesis.cli"])
            .arg("--no-color")
            .arg("--config-file")
            .arg(python.join("schemathesis.toml"))
            .arg("run")
            .arg(format!("{base}/openapi.json"))
            .args(["--checks", "all", "--seed", "1", "--max-examples", "50"])
            .args(["--workers", "1", "--generation-database", "none"])
            .args(["--header", &format!("Authorization: Bearer {TOKEN}")])
            .arg("--report-dir")
            .arg(&reports)
            .env("SCHEMATHESIS_HOOKS", python.join("schemathesis_hooks.py"))
            // The hooks read the writes back.
            .env("CROSSWALK_API_BASE", &base)
            .env("CROSSWALK_API_TOKEN", TOKEN)
            .output()
            .expect("python3 runs")
    })
    .await
    .expect("schemathesis ran");
    fleet.abort();
    controller.stop().await;
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !stderr.contains("No module named schemathesis"),
        "schemathesis is not installed (deploy/local/install-test-tools.sh): {stderr}"
    );
    assert!(
        out.status.success(),
        "schemathesis found something ({}):\n{stdout}\n{stderr}",
        out.status
    );
    println!("{stdout}");
    // The stateful phase went along the links and every link it took resolved: the
    // vehicles' and the rules' lists name their items where the document says.
    let links = stdout
        .lines()
        .find_map(|line| line.trim().strip_prefix("API Links:"))
        .unwrap_or_else(|| panic!("no stateful phase:\n{stdout}"));
    let covered: usize = links
        .split_whitespace()
        .next()
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(covered > 0, "no link was followed ({links}):\n{stdout}");
    for trouble in ["Missing test data", "Failed to extract data"] {
        assert!(!stdout.contains(trouble), "{trouble}:\n{stdout}");
    }
}
