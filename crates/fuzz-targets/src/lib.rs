//! The fuzz targets' bodies. Each function takes arbitrary bytes, feeds them to one of
//! the service's input paths the way the service does, and panics when a promise the
//! service makes about that path breaks: no panic of its own, no non-finite or
//! out-of-limit command, no 5xx or undocumented status, no acknowledged write lost.
//!
//! They live here, not in `fuzz/`, so that the workspace's tests replay the committed
//! seeds and every input a fuzzer ever crashed (`fuzz/seeds/`, `fuzz/regressions/`)
//! through the same code on every `cargo test`, without libFuzzer. `fuzz/` (a cargo-fuzz
//! crate outside the workspace) only wraps them.
//!
//! The HTTP target writes a SQLite store in a fresh directory under the system temp
//! directory per input (copied from one template per process, which stays); point
//! `TMPDIR` at a tmpfs when fuzzing it for long.

mod checks;
mod config_loaders;
mod http_write;
mod input;
mod law_step;
mod perception;
mod ros2_perception;
mod rule_table;
mod seeds;

pub use config_loaders::config_loaders;
pub use http_write::http_write;
pub use law_step::law_step;
pub use perception::perception;
pub use ros2_perception::ros2_perception;
pub use rule_table::rule_table;
pub use seeds::seeds;

/// A fuzz target's body.
pub type Target = fn(&[u8]);

/// The fuzz targets, by the name of their file in `fuzz/fuzz_targets/`.
pub const TARGETS: [(&str, Target); 6] = [
    ("perception", perception),
    ("law_step", law_step),
    ("http_write", http_write),
    ("rule_table", rule_table),
    ("config_loaders", config_loaders),
    ("ros2_perception", ros2_perception),
];
