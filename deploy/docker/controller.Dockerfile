# syntax=docker/dockerfile:1
#
# The crosswalk controller service. Build from the repository root:
#
#   docker build -f deploy/docker/controller.Dockerfile -t crosswalk/controller:0.1.0 .
#
# (deploy/compose/docker-compose.yml does the same.) tests/tests/suite/deploy_manifests.rs
# checks the image's command, port and health check against the real command-line parser;
# deploy/local/containers.sh (run by the test suite) builds the image and runs it.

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
# The cache mounts keep the registry and the build between image builds; the target
# directory is a cache, not a layer, so the binary is copied out in the same step.
RUN --mount=type=cache,target=/usr/local/cargo/registry,sharing=locked \
    --mount=type=cache,target=/src/target,sharing=locked \
    cargo build --release --locked -p crosswalk-controller \
    && deploy/docker/split-debuginfo.sh target/release/crosswalk-controller \
        /usr/local/bin/crosswalk-controller /usr/local/lib/debug/crosswalk-controller.debug

FROM scratch AS prebuilt
COPY bin/crosswalk-controller /usr/local/bin/crosswalk-controller
COPY debug/crosswalk-controller.debug /usr/local/lib/debug/crosswalk-controller.debug

FROM ${BINARIES} AS binaries

# The debug info, which the image does not carry: `docker build --target debuginfo
# --output type=local,dest=debug ...` writes crosswalk-controller.debug into debug/.
FROM scratch AS debuginfo
COPY --from=binaries /usr/local/lib/debug/ /

FROM debian:bookworm-slim AS runtime
# A fixed uid/gid (10001) so Kubernetes' runAsUser and file ownership agree with the image.
RUN groupadd --system --gid 10001 crosswalk \
    && useradd --system --uid 10001 --gid 10001 --no-create-home \
        --home-dir /var/lib/crosswalk --shell /usr/sbin/nologin crosswalk \
    && install -d -o 10001 -g 10001 -m 0750 /var/lib/crosswalk
COPY --from=binaries /usr/local/bin/crosswalk-controller /usr/local/bin/crosswalk-controller
USER 10001:10001
# The rules, parameters and audit log (SQLite) and the cached POMDP table live here:
# mount a volume on it to keep them across restarts.
WORKDIR /var/lib/crosswalk
# The operator HTTP API (/healthz, /readyz, /metrics, /v1/...).
EXPOSE 8080
# The binary checks itself: `healthcheck` is an HTTP GET that exits 0 on 200 only, so
# the image needs no curl. /healthz is liveness; orchestrators that route traffic use
# /readyz (503 until the service is on the bus).
HEALTHCHECK --interval=10s --timeout=3s --start-period=10s --retries=3 \
    CMD ["crosswalk-controller", "healthcheck", "--url", "http://127.0.0.1:8080/healthz"]
ENTRYPOINT ["crosswalk-controller"]
CMD ["serve", "--http", "0.0.0.0:8080", "--data-dir", "/var/lib/crosswalk", "--log-format", "json"]
