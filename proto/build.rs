//! Compiles `crosswalk/v1/*.proto` with prost-build, using the `protoc` binary
//! shipped in the `protoc-bin-vendored` crate (no system protoc needed).

use std::path::PathBuf;

const PROTO_ROOT: &str = "crosswalk/v1";
const PROTOS: &[&str] = &[
    "crosswalk/v1/perception.proto",
    "crosswalk/v1/command.proto",
    "crosswalk/v1/mode.proto",
    "crosswalk/v1/batch.proto",
];

fn main() -> Result<(), Box<dyn std::error::Error>> {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed={PROTO_ROOT}");
    for proto in PROTOS {
        println!("cargo:rerun-if-changed={proto}");
    }

    let protoc = protoc_bin_vendored::protoc_bin_path()
        .map_err(|e| format!("no vendored protoc for this platform: {e}"))?;

    let mut includes = vec![PathBuf::from(".")];
    // Well-known types (google/protobuf/*.proto), should a message ever need them.
    if let Ok(wkt) = protoc_bin_vendored::include_path() {
        includes.push(wkt);
    }

    let mut config = prost_build::Config::new();
    // Same effect as setting PROTOC, without mutating the build script's environment.
    config.protoc_executable(protoc);
    config.compile_protos(PROTOS, &includes)?;
    Ok(())
}
