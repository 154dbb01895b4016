# Sourced by the scripts beside it (paper-over-zenoh.sh, soak.sh, bench.sh, faults.sh,
# join-surge.sh): the release build of both services, a free loopback port, and stopping
# the controller they start.
# Expects `root` set to the repository root.

# Builds both services in release and sets `controller` and `sim` to their binaries.
build_release_services() {
    cargo build --release --locked -p crosswalk-controller -p crosswalk-fleet-sim
    local target=${CARGO_TARGET_DIR:-$root/target}
    controller=$target/release/crosswalk-controller
    sim=$target/release/crosswalk-fleet-sim
}

# A TCP port on 127.0.0.1 that nothing answers on now.
free_port() {
    local port
    for _ in $(seq 1 100); do
        port=$((20000 + RANDOM % 40000))
        if ! (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; then
            echo "$port"
            return
        fi
    done
    echo "no free port on 127.0.0.1" >&2
    exit 1
}

# Stops the controller whose pid is in `controller_pid`, if any, and waits for it.
stop_controller() {
    if [ -n "${controller_pid:-}" ]; then
        kill "$controller_pid" 2>/dev/null || true
        wait "$controller_pid" 2>/dev/null || true
        controller_pid=
    fi
}
