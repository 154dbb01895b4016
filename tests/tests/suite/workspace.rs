//! The workspace's own promises about itself: crates by role (the law and the simulator
//! never pull in the service's web server or database), and a build profile that leaves
//! build-time crates unoptimised.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

fn workspace_file(rel: &str) -> toml::Table {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel);
    let text =
        std::fs::read_to_string(&path).unwrap_or_else(|err| panic!("{}: {err}", path.display()));
    text.parse()
        .unwrap_or_else(|err| panic!("{}: {err}", path.display()))
}

/// Every package the lock file says `root` depends on, directly or not. The lock file
/// merges every feature and kind of dependency, so this is a superset of what a build
/// of `root` compiles: what is absent here is absent from every build of it.
fn dependency_closure(root: &str) -> BTreeSet<String> {
    let lock = workspace_file("Cargo.lock");
    let packages = lock["package"].as_array().expect("Cargo.lock: [[package]]");
    let mut edges: BTreeMap<String, Vec<String>> = BTreeMap::new();
    for package in packages {
        let name = package["name"].as_str().expect("a package has a name");
        let deps: Vec<String> = package
            .get("dependencies")
            .and_then(|d| d.as_array())
            .map(|deps| {
                deps.iter()
                    // "name version" when two versions are locked.
                    .filter_map(|d| d.as_str()?.split(' ').next().map(str::to_owned))
                    .collect()
            })
            .unwrap_or_default();
        edges.entry(name.to_owned()).or_default().extend(deps);
    }
    assert!(edges.contains_key(root), "Cargo.lock has no package {root}");
    let mut seen = BTreeSet::new();
    let mut todo = vec![root.to_owned()];
    while let Some(name) = todo.pop() {
        if seen.insert(name.clone()) {
            todo.extend(edges.get(&name).into_iter().flatten().cloned());
        }
    }
    seen
}

#[test]
fn the_law_and_the_simulator_do_not_depend_on_the_service() {
    let service_only = ["crosswalk-controller", "axum", "rusqlite", "libsqlite3-sys"];
    let simulator = dependency_closure("crosswalk-fleet-sim");
    for name in service_only {
        assert!(
            !simulator.contains(name),
            "crosswalk-fleet-sim depends on {name}"
        );
    }
    assert!(simulator.contains("crosswalk-law") && simulator.contains("crosswalk-bus"));
    let law = dependency_closure("crosswalk-law");
    for name in service_only
        .iter()
        .chain(&["zenoh", "tokio", "crosswalk-proto"])
    {
        assert!(!law.contains(*name), "crosswalk-law depends on {name}");
    }
}

#[test]
fn no_profile_optimises_every_package() {
    // A `"*"` entry's opt-level would outrank `build-override` and optimise every proc
    // macro and build script, which costs more build time than they ever run.
    let manifest = workspace_file("Cargo.toml");
    let profiles = manifest["profile"]
        .as_table()
        .expect("Cargo.toml: [profile]");
    for (name, profile) in profiles {
        let every = profile
            .get("package")
            .and_then(|p| p.get("*"))
            .and_then(|p| p.as_table());
        if let Some(every) = every {
            assert!(
                !every.contains_key("opt-level"),
                "[profile.{name}.package.\"*\"] sets opt-level: set it in [profile.{name}] instead (docs/development.md)"
            );
        }
    }
    assert_eq!(
        profiles["test"]["opt-level"].as_integer(),
        Some(2),
        "the suite replays thousands of crossings: the test profile is optimised"
    );
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap_or_else(|e| panic!("{}: {e}", to.display()));
    for entry in std::fs::read_dir(from).unwrap_or_else(|e| panic!("{}: {e}", from.display())) {
        let entry = entry.unwrap_or_else(|e| panic!("{}: {e}", from.display()));
        let target = to.join(entry.file_name());
        if entry.path().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target)
                .unwrap_or_else(|e| panic!("{}: {e}", entry.path().display()));
        }
    }
}

/// deploy/zenoh-patch/ is measured against the Zenoh the services link: its patches
/// must apply, in order and without fuzz, to the source of the zenoh crate Cargo.lock
/// names, or the figures of docs/performance.md could not be made again.
#[test]
fn the_zenoh_patches_apply_to_the_zenoh_the_lock_file_names() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = std::process::Command::new(cargo)
        .args([
            "metadata",
            "--locked",
            "--format-version",
            "1",
            "--manifest-path",
        ])
        .arg(root.join("Cargo.toml"))
        .output()
        .unwrap_or_else(|e| panic!("cargo metadata: {e}"));
    assert!(
        out.status.success(),
        "cargo metadata: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let metadata: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("cargo metadata: {e}"));
    let zenoh: Vec<&serde_json::Value> = metadata["packages"]
        .as_array()
        .expect("packages")
        .iter()
        .filter(|p| p["name"] == "zenoh")
        .collect();
    assert_eq!(zenoh.len(), 1, "one zenoh in the lock file");
    let manifest = Path::new(zenoh[0]["manifest_path"].as_str().expect("manifest_path"));
    let source = manifest.parent().expect("the crate's directory");

    let copy = crosswalk_tests::temp_dir("zenoh-patch");
    copy_tree(&source.join("src"), &copy.join("src"));
    let mut patches: Vec<_> = std::fs::read_dir(root.join("deploy/zenoh-patch"))
        .expect("deploy/zenoh-patch")
        .map(|e| e.expect("an entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "patch"))
        .collect();
    patches.sort();
    assert!(patches.len() >= 2, "{patches:?}");
    for patch in &patches {
        let input =
            std::fs::File::open(patch).unwrap_or_else(|e| panic!("{}: {e}", patch.display()));
        let out = std::process::Command::new("patch")
            .args(["--batch", "--fuzz=0", "-p1", "-d"])
            .arg(&copy)
            .stdin(input)
            .output()
            .unwrap_or_else(|e| panic!("patch (Debian's package patch): {e}"));
        let said = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success() && !said.contains("offset"),
            "{} does not apply cleanly to {}:\n{said}{}",
            patch.display(),
            source.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let routing = std::fs::read_to_string(copy.join("src/net/routing/dispatcher/resource.rs"))
        .expect("resource.rs");
    assert!(
        routing.contains("wild_children"),
        "0001 changed resource.rs"
    );
    let session = std::fs::read_to_string(copy.join("src/api/session.rs")).expect("session.rs");
    assert!(
        session.contains("local_resource_ids"),
        "0002 changed session.rs"
    );
    let _ = std::fs::remove_dir_all(&copy);
}
