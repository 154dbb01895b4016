//! The fuzz targets without libFuzzer: the committed seeds (`fuzz/seeds/`) and every input
//! a fuzzer ever failed on (`fuzz/regressions/`) go through the targets' bodies on every
//! test run, so a fixed crash stays fixed.

use std::path::{Path, PathBuf};

use crosswalk_fuzz_targets::{seeds, TARGETS};

fn fuzz_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../fuzz")
}

fn files_in(dir: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return Vec::new();
    };
    let mut files: Vec<PathBuf> = entries
        .filter_map(|entry| entry.ok().map(|entry| entry.path()))
        .filter(|path| path.is_file() && !path.ends_with("README.md"))
        .collect();
    files.sort();
    files
}

/// The seed files are what `crosswalk_fuzz_targets::seeds()` builds, so they follow the
/// input formats as those change. `CROSSWALK_WRITE_FUZZ_SEEDS=1` rewrites them.
#[test]
fn the_committed_seeds_are_the_seed_builders_output() {
    let rewrite = std::env::var_os("CROSSWALK_WRITE_FUZZ_SEEDS").is_some();
    for (target, name, bytes) in seeds() {
        let path = fuzz_dir().join("seeds").join(target).join(&name);
        if rewrite {
            std::fs::create_dir_all(path.parent().expect("a seed has a directory"))
                .expect("create the seed directory");
            std::fs::write(&path, &bytes).expect("write the seed");
        }
        let committed = std::fs::read(&path).unwrap_or_else(|err| {
            panic!(
                "{}: {err} (rerun with CROSSWALK_WRITE_FUZZ_SEEDS=1)",
                path.display()
            )
        });
        assert!(
            committed == bytes,
            "{} is not what crosswalk_fuzz_targets::seeds() builds (rerun with CROSSWALK_WRITE_FUZZ_SEEDS=1)",
            path.display()
        );
    }
}

#[test]
fn every_target_has_a_cargo_fuzz_binary_and_seeds() {
    let manifest = std::fs::read_to_string(fuzz_dir().join("Cargo.toml")).expect("fuzz/Cargo.toml");
    for (name, _) in TARGETS {
        let source = fuzz_dir().join("fuzz_targets").join(format!("{name}.rs"));
        let text = std::fs::read_to_string(&source)
            .unwrap_or_else(|err| panic!("{}: {err}", source.display()));
        assert!(
            text.contains(&format!("crosswalk_fuzz_targets::{name}(")),
            "{} does not call its body",
            source.display()
        );
        assert!(
            manifest.contains(&format!("name = \"{name}\"")),
            "fuzz/Cargo.toml has no binary {name}"
        );
        assert!(
            !files_in(&fuzz_dir().join("seeds").join(name)).is_empty(),
            "{name} has no seeds"
        );
    }
}

#[test]
fn every_seed_and_regression_input_passes_its_target() {
    let mut replayed = 0;
    for (name, target) in TARGETS {
        for kind in ["seeds", "regressions"] {
            for path in files_in(&fuzz_dir().join(kind).join(name)) {
                let bytes = std::fs::read(&path).expect("read a fuzz input");
                let outcome = std::panic::catch_unwind(|| target(&bytes));
                assert!(outcome.is_ok(), "{} fails {name}", path.display());
                replayed += 1;
            }
        }
    }
    assert!(replayed >= TARGETS.len(), "only {replayed} inputs replayed");
}
