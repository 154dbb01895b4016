//! The compose load test in real containers: deploy/local/containers.sh builds the
//! images from the repository's Dockerfiles (with the binaries this `cargo test` built)
//! and runs deploy/compose/docker-compose.yml under podman, the router with the
//! deployment's access control, two controller shards and the simulator's bench. This
//! test holds the script's report to what the compose file promises, then plays the
//! Kubernetes manifests with `podman kube play` (deploy/local/kube-play.sh) and runs the
//! sharded study's Jobs (deploy/local/study-containers.sh) in the same images.

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// 20 vehicles (10 a shard) at 50 Hz for 10 s: 5,000 perceptions a shard.
const VEHICLES: u64 = 20;
const DURATION_S: u64 = 10;

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the workspace")
}

/// Runs `deploy/local/<script>` with `args`; its stdout, after checking it succeeded.
fn run_script(script: &str, args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(root().join("deploy/local").join(script))
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("deploy/local/{script}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "{script} failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// A load-test script (containers.sh, kube-play.sh) on the test's fleet: its report.
fn load_test(script: &str, bin_dir: &Path, report: &Path) -> Value {
    let (vehicles, duration) = (VEHICLES.to_string(), DURATION_S.to_string());
    let args: [&std::ffi::OsStr; 8] = [
        "--bin-dir".as_ref(),
        bin_dir.as_os_str(),
        "--vehicles".as_ref(),
        vehicles.as_ref(),
        "--duration".as_ref(),
        duration.as_ref(),
        "--report".as_ref(),
        report.as_os_str(),
    ];
    let log = run_script(script, &args);
    let text = std::fs::read_to_string(report)
        .unwrap_or_else(|e| panic!("{}: {e}\n{log}", report.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// What both deployments promise: each shard answers its own half of the fleet as uid
/// 10001; the router refuses a client without credentials and the rogue's commands and
/// lets the same session's perceptions through; the bench reports on the whole fleet.
fn holds_the_deployments_promises(report: &Value) {
    let per_shard = VEHICLES / 2 * 50 * DURATION_S;
    for shard in ["controller-a", "controller-b"] {
        let applied = report["perceptions_applied"][shard].as_u64().unwrap_or(0);
        // Half is room for a loaded machine: a shard that serves its vehicles applies
        // nearly all of them, one that does not applies none.
        assert!(
            applied >= per_shard / 2 && applied <= per_shard + per_shard / 10,
            "{shard} applied {applied} perceptions of its {per_shard}: {report}"
        );
        assert_eq!(report["users"][shard], "10001", "{report}");
    }
    let acl = &report["acl"];
    assert_eq!(acl["anonymous_refused"], true, "{report}");
    assert_eq!(acl["rogue_commands_heard"], 0, "{report}");
    assert_eq!(acl["perceptions_heard"], acl["sent"], "{report}");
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
    assert_eq!(report["failures"], serde_json::json!([]), "{report}");
}

#[test]
fn the_deployment_runs_in_containers_and_keeps_the_compose_files_and_the_manifests_promises() {
    let bin_dir: PathBuf = crosswalk_tests::workspace_bin("crosswalk-controller")
        .parent()
        .expect("the binaries' folder")
        .to_path_buf();
    crosswalk_tests::workspace_bin("crosswalk-fleet-sim");
    let dir = crosswalk_tests::temp_dir("containers");

    let compose = load_test("containers.sh", &bin_dir, &dir.join("compose.json"));
    holds_the_deployments_promises(&compose);
    for shard in ["controller-a", "controller-b"] {
        assert_eq!(compose["health"][shard], "healthy", "{compose}");
    }
    assert_eq!(compose["users"]["fleet-sim"], "10001:10001", "{compose}");
    // The images ship the binaries without their debug info, which is kept apart.
    for (image, binary) in [
        ("crosswalk/controller:0.1.0", "crosswalk-controller"),
        ("crosswalk/fleet-sim:0.1.0", "crosswalk-fleet-sim"),
    ] {
        assert!(
            compose["image_bytes"][image].as_u64().unwrap_or(0) > 0,
            "{compose}"
        );
        assert!(
            compose["debug_info_bytes"][binary].as_u64().unwrap_or(0) > 0,
            "{compose}"
        );
    }

    // The Kubernetes manifests, played by podman: the same promises from the cluster's
    // side (readiness probes, the pods' runAsUser, the Services' names on the network).
    let kube = load_test("kube-play.sh", &bin_dir, &dir.join("kube.json"));
    holds_the_deployments_promises(&kube);
    for pod in ["zenoh-router", "controller-a", "controller-b"] {
        assert_eq!(kube["readiness"][pod], "ready", "{kube}");
    }
    assert_eq!(kube["users"]["zenoh-router"], "10001", "{kube}");

    // The sharded study's Jobs (deploy/k8s/study/study.yaml) as containers: three parts
    // and the merge waiting beside them, on one volume. What comes out is the single
    // in-process run's study, byte for byte.
    let merged = dir.join("merged");
    let stdout = run_script(
        "study-containers.sh",
        &[
            "--crossings".as_ref(),
            "200".as_ref(),
            "--shards".as_ref(),
            "3".as_ref(),
            "--out".as_ref(),
            merged.as_os_str(),
            "--bin-dir".as_ref(),
            bin_dir.as_os_str(),
        ],
    );
    let speed: Value = serde_json::from_str(&stdout).unwrap_or_else(|e| panic!("{e}: {stdout}"));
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
        let got = std::fs::read(merged.join(file)).unwrap_or_else(|e| panic!("{file}: {e}"));
        assert!(
            got == want,
            "{file} from the containers differs from the single run's"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
