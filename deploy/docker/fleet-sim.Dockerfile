# syntax=docker/dockerfile:1
#
# The fleet simulator (load generator and study driver). Build from the repository root:
#
#   docker build -f deploy/docker/fleet-sim.Dockerfile -t crosswalk/fleet-sim:0.1.0 .
#
# tests/tests/suite/deploy_manifests.rs checks the commands given to this image against
# the real command-line parser; deploy/local/containers.sh (run by the test suite) builds
# the image and runs it.

# Where the binary comes from: `builder` (the default) compiles it in the Rust image;
# `prebuilt` takes it, already split from its debug info, from the build context's bin/
# and debug/ folders: for a machine that has built it and cannot pull the Rust image
# (deploy/local/containers.sh builds the images that way, with a context of those two
# folders only).
ARG BINARIES=builder

FROM rust:1.95-bookworm AS builder
WORKDIR /src
# protoc comes vendored with the protoc-bin-vendored crate and SQLite is bundled by
# rusqlite, so the builder needs nothing beyond the Rust image.
COPY . .
# The target directory is a cache mount, not a layer: copy the binary out in this step,
# without its debug info (kept apart, in the debuginfo stage).
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,target=/src/target,sharing=locked \
    cargo build --release --locked -p crosswalk-fleet-sim \
    && deploy/docker/split-debuginfo.sh target/release/crosswalk-fleet-sim \
        /usr/local/bin/crosswalk-fleet-sim /usr/local/lib/debug/crosswalk-fleet-sim.debug

FROM scratch AS prebuilt
COPY bin/crosswalk-fleet-sim /usr/local/bin/crosswalk-fleet-sim
COPY debug/crosswalk-fleet-sim.debug /usr/local/lib/debug/crosswalk-fleet-sim.debug

FROM ${BINARIES} AS binaries

# The debug info, which the image does not carry: `docker build --target debuginfo
# --output type=local,dest=debug ...` writes crosswalk-fleet-sim.debug into debug/.
FROM scratch AS debuginfo
COPY --from=binaries /usr/local/lib/debug/ /

FROM debian:bookworm-slim AS runtime
# The same fixed uid/gid (10001) as the controller image.
RUN groupadd --system --gid 10001 crosswalk \
    && useradd --system --uid 10001 --gid 10001 --no-create-home \
        --home-dir /var/lib/crosswalk --shell /usr/sbin/nologin crosswalk \
    && install -d -o 10001 -g 10001 -m 0750 /var/lib/crosswalk
COPY --from=binaries /usr/local/bin/crosswalk-fleet-sim /usr/local/bin/crosswalk-fleet-sim
USER 10001:10001
# `study --out`, `envelope --out` and the like write here.
WORKDIR /var/lib/crosswalk
# No health check: the simulator runs to completion (a bench, a study) and serves
# nothing, no HTTP and no port, so there is nothing to probe. Its exit code is the
# result: compose's --exit-code-from and a Kubernetes Job read it.
HEALTHCHECK NONE
ENTRYPOINT ["crosswalk-fleet-sim"]
CMD ["--help"]
