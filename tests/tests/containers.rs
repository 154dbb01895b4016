//! The compose load test in real containers: deploy/local/containers.sh builds the
//! images from the repository's Dockerfiles (with the binaries this `cargo test` built)
//! and runs deploy/compose/docker-compose.yml under podman, the router with the
//! deployment's access control, two controller shards and the simulator's bench. This
//! test holds the script's report to what the compose file promises, then plays the
//! Kubernetes manifests with `podman kube play` (deploy/local/kube-play.sh) and runs the
//! sharded study's Jobs (deploy/local/study-containers.sh) in the same images.

use std::path::Path;
use std::process::Command;

use serde_json::Value;

/// 20 vehicles (10 a shard) at 50 Hz for 10 s: 5,000 perceptions a shard.
const VEHICLES: u64 = 20;
const DURATION_S: u64 = 10;

#[test]
fn the_compose_load_test_runs_in_containers_and_keeps_the_compose_files_promises() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace");
    let bin_dir = crosswalk_tests::workspace_bin("crosswalk-controller")
        .parent()
        .expect("the binaries' folder")
        .to_path_buf();
    crosswalk_tests::workspace_bin("crosswalk-fleet-sim");
    let dir = crosswalk_tests::temp_dir("containers");
    let report_path = dir.join("report.json");
    let out = Command::new(root.join("deploy/local/containers.sh"))
        .arg("--bin-dir")
        .arg(&bin_dir)
        .args(["--vehicles", &VEHICLES.to_string()])
        .args(["--duration", &DURATION_S.to_string()])
        .arg("--report")
        .arg(&report_path)
        .output()
        .expect("deploy/local/containers.sh runs");
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "containers.sh failed:\n{log}");
    let text = std::fs::read_to_string(&report_path)
        .unwrap_or_else(|e| panic!("{}: {e}\n{log}", report_path.display()));
    let report: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));

    // Both shards healthy, each answering its own half of the fleet.
    let per_shard = VEHICLES / 2 * 50 * DURATION_S;
    for shard in ["controller-a", "controller-b"] {
        assert_eq!(report["health"][shard], "healthy", "{report}");
        let applied = report["perceptions_applied"][shard].as_u64().unwrap_or(0);
        // Half is room for a loaded machine: a shard that serves its vehicles applies
        // nearly all of them, one that does not applies none.
        assert!(
            applied >= per_shard / 2 && applied <= per_shard + per_shard / 10,
            "{shard} applied {applied} perceptions of its {per_shard}: {report}"
        );
        assert_eq!(report["users"][shard], "10001", "{report}");
    }
    assert_eq!(report["users"]["fleet-sim"], "10001:10001", "{report}");
    // The router refused a client without credentials and the rogue's commands, and let
    // the same session's perceptions through.
    let acl = &report["acl"];
    assert_eq!(acl["anonymous_refused"], true, "{report}");
    assert_eq!(acl["rogue_commands_heard"], 0, "{report}");
    assert_eq!(acl["perceptions_heard"], acl["sent"], "{report}");
    // The bench's report came out, for the whole fleet.
    let bench = &report["bench"];
    assert_eq!(bench["vehicles"], VEHICLES, "{report}");
    let commands = VEHICLES * 50 * DURATION_S;
    let missing = bench["missing_commands"]
        .as_u64()
        .expect("missing_commands");
    assert!(
        missing * 10 <= commands,
        "{missing} of {commands} commands missing: {report}"
    );
    // The images ship the binaries without their debug info, which is kept apart.
    for image in ["crosswalk/controller:0.1.0", "crosswalk/fleet-sim:0.1.0"] {
        assert!(
            report["image_bytes"][image].as_u64().unwrap_or(0) > 0,
            "{report}"
        );
    }
    assert_eq!(report["failures"], serde_json::json!([]), "{report}");

    // The Kubernetes manifests, played by podman: the same promises from the cluster's
    // side (readiness probes, the pods' runAsUser, the Services' names on the network).
    let kube_path = dir.join("kube.json");
    let out = Command::new(root.join("deploy/local/kube-play.sh"))
        .arg("--bin-dir")
        .arg(&bin_dir)
        .args(["--vehicles", &VEHICLES.to_string()])
        .args(["--duration", &DURATION_S.to_string()])
        .arg("--report")
        .arg(&kube_path)
        .output()
        .expect("deploy/local/kube-play.sh runs");
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "kube-play.sh failed:\n{log}");
    let text = std::fs::read_to_string(&kube_path)
        .unwrap_or_else(|e| panic!("{}: {e}\n{log}", kube_path.display()));
    let kube: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"));
    for pod in ["zenoh-router", "controller-a", "controller-b"] {
        assert_eq!(kube["readiness"][pod], "ready", "{kube}");
        assert_eq!(kube["users"][pod], "10001", "{kube}");
    }
    for shard in ["controller-a", "controller-b"] {
        let applied = kube["perceptions_applied"][shard].as_u64().unwrap_or(0);
        assert!(
            applied >= per_shard / 2 && applied <= per_shard + per_shard / 10,
            "{shard} applied {applied} perceptions of its {per_shard}: {kube}"
        );
    }
    assert_eq!(kube["acl"]["anonymous_refused"], true, "{kube}");
    assert_eq!(kube["acl"]["rogue_commands_heard"], 0, "{kube}");
    assert_eq!(
        kube["acl"]["perceptions_heard"], kube["acl"]["sent"],
        "{kube}"
    );
    assert_eq!(kube["bench"]["vehicles"], VEHICLES, "{kube}");
    let missing = kube["bench"]["missing_commands"]
        .as_u64()
        .expect("missing_commands");
    assert!(
        missing * 10 <= commands,
        "{missing} of {commands} commands missing: {kube}"
    );
    assert_eq!(kube["failures"], serde_json::json!([]), "{kube}");

    // The sharded study's Jobs (deploy/k8s/study/study.yaml) as containers: three parts
    // and the merge waiting beside them, on one volume. What comes out is the single
    // in-process run's study, byte for byte.
    let merged = dir.join("merged");
    let out = Command::new(root.join("deploy/local/study-containers.sh"))
        .args(["--crossings", "200", "--shards", "3", "--out"])
        .arg(&merged)
        .arg("--bin-dir")
        .arg(&bin_dir)
        .output()
        .expect("deploy/local/study-containers.sh runs");
    let log = format!(
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "study-containers.sh failed:\n{log}");
    let speed: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}: {log}"));
    assert_eq!(speed["crossings"], 600, "{speed}");
    assert_eq!(speed["parts"].as_array().map(Vec::len), Some(3), "{speed}");
    let single = dir.join("single");
    let status = Command::new(crosswalk_tests::workspace_bin("crosswalk-fleet-sim"))
        .args([
            "study",
            "--crossings",
            "200",
            "--seed",
            "1",
            "--state",
            "CA",
            "--out",
        ])
        .arg(&single)
        .stdout(std::process::Stdio::null())
        .status()
        .expect("the single run");
    assert!(status.success());
    for file in ["study.csv", "summary.json"] {
        let want = std::fs::read(single.join(file)).expect("the single run's file");
        let got = std::fs::read(merged.join(file)).unwrap_or_else(|e| panic!("{file}: {e}\n{log}"));
        assert!(
            got == want,
            "{file} from the containers differs from the single run's"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
