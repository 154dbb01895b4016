#!/usr/bin/env bash
# deploy/local/containers.sh [--bin-dir DIR] [--zenohd FILE] [--vehicles N] [--duration S] [--report FILE]
#
# The compose load test (deploy/compose/docker-compose.yml) in real containers, with
# podman, on a machine that reaches no image registry:
#   1. installs podman (Debian's, run with runc and the cgroupfs manager) and
#      podman-compose if they are missing;
#   2. makes the Debian base image with debootstrap (once; reused after) and the Zenoh
#      router's image from the zenohd that deploy/local/install-zenohd.sh installs (a
#      debug build, enough for a test's 20 vehicles; give a release build with --zenohd
#      for the compose file's 200, as the official image is);
#   3. builds crosswalk/controller and crosswalk/fleet-sim from deploy/docker/*.Dockerfile
#      with BINARIES=prebuilt: the binaries of --bin-dir (default target/release), split
#      from their debug info by deploy/docker/split-debuginfo.sh;
#   4. runs the compose file (its copy with the local router image, the ports on
#      127.0.0.1, and --vehicles and --duration given to the bench): the router with the
#      deployment's access control, then both controllers until their health checks
#      pass, then the simulator's bench;
#   5. checks what the compose file promises: both shards answer their vehicles, the
#      health checks pass, the services run as their non-root users, the router refuses
#      a rogue publisher and a client without credentials, the bench's report comes out.
# The report (--report FILE, JSON) has the bench's report, each check's finding, and each
# image's size. Exit 0 when every check passes; 1 with the failed checks on stderr.
#
# Podman 4.3 without systemd runs no health check on its own and cannot wait for one
# (`podman wait --condition=healthy` is 4.6's), so podman-compose would start the bench
# at once: the script runs the controllers' health checks on their interval itself and
# starts the bench when both pass, as `depends_on: condition: service_healthy` says.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)

# shellcheck source=deploy/local/podman-images.sh
source "$root/deploy/local/podman-images.sh"
load_test_args "$@"
work=$(mktemp -d /tmp/crosswalk-containers.XXXXXX)
podman_setup
project="crosswalk-test-$$"
compose_file="$work/docker-compose.yml"
cleanup() {
    if [ -f "$compose_file" ]; then
        podman-compose --in-pod false -p "$project" -f "$compose_file" down -v > /dev/null 2>&1 || true
    fi
    rm -rf "$work"
}
trap cleanup EXIT
echo "== $(podman --version), $(podman-compose --version 2>/dev/null | grep -i compose | head -1)"

# --- 2. and 3. the images -------------------------------------------------------------------
load_test_images
image_size() { podman image inspect --format '{{.Size}}' "$1"; }
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
router_port=$(free_port) api_a=$(free_port) api_b=$(free_port)
# The users' compose file, with what this machine needs instead: the local router image,
# the published ports on loopback only (free ones), no build (the images are built), the
# paths absolute (the copy is elsewhere), and the bench's size.
python3 - "$root/deploy/compose/docker-compose.yml" "$compose_file" "$router_image" \
    "$router_port" "$api_a" "$api_b" "$vehicles" "$duration" <<'EOF'
import os, sys, yaml
src, dst, router_image, router_port, api_a, api_b, vehicles, duration = sys.argv[1:]
base = os.path.dirname(os.path.abspath(src))
doc = yaml.safe_load(open(src))
absolute = lambda p: p if os.path.isabs(p) else os.path.normpath(os.path.join(base, p))
published = {"zenoh-router": router_port, "controller-a": api_a, "controller-b": api_b}
for name, svc in doc["services"].items():
    svc.pop("build", None)
    if name == "zenoh-router":
        svc["image"] = router_image
    if "ports" in svc:
        target = str(svc["ports"][0]).rsplit(":", 1)[1]
        svc["ports"] = [f"127.0.0.1:{published[name]}:{target}"]
    for volume in svc.get("volumes", []):
        if isinstance(volume, dict) and volume.get("type") == "bind":
            volume["source"] = absolute(volume["source"])
    if name == "fleet-sim":
        command = svc["command"]
        for flag, value in (("--vehicles", vehicles), ("--duration", duration)):
            command[command.index(flag) + 1] = value
for secret in doc.get("secrets", {}).values():
    secret["file"] = absolute(secret["file"])
# compose's `$$` is a literal `$`: the copy keeps it, podman-compose reads it the same way.
yaml.safe_dump(doc, open(dst, "w"), sort_keys=False)
EOF
compose() { podman-compose --in-pod false -p "$project" -f "$compose_file" "$@"; }
container() { echo "${project}_$1_1"; }
echo "== up: zenoh-router, controller-a, controller-b"
compose up -d zenoh-router controller-a controller-b > "$work/up.log" 2>&1 || { cat "$work/up.log" >&2; exit 1; }

# The controllers' health check, run every 5 s (the compose file's interval) until both
# pass; 120 s is three times the compose file's start period and retries, for a loaded
# host.
declare -A health=([controller-a]=starting [controller-b]=starting)
started=$SECONDS
deadline=$((SECONDS + 120))
while [ $SECONDS -lt $deadline ]; do
    for svc in controller-a controller-b; do
        if [ "${health[$svc]}" != healthy ] && podman healthcheck run "$(container "$svc")" > /dev/null 2>&1; then
            health[$svc]=healthy
            echo "   $svc healthy after $((SECONDS - started)) s"
        fi
    done
    [ "${health[controller-a]}${health[controller-b]}" = healthyhealthy ] && break
    sleep 5
done
for svc in controller-a controller-b; do
    [ "${health[$svc]}" = healthy ] || fail "$svc: its health check did not pass in 120 s ($(podman inspect --format '{{.State.Status}}' "$(container "$svc")"))"
done

echo "== bench: $vehicles vehicles at 50 Hz for $duration s"
compose up -d --no-deps fleet-sim > "$work/bench-up.log" 2>&1 || { cat "$work/bench-up.log" >&2; exit 1; }
bench_exit=$(podman wait "$(container fleet-sim)")
podman logs "$(container fleet-sim)" > "$work/bench.json" 2> "$work/bench.err" || true
[ "$bench_exit" = 0 ] || { tail -20 "$work/bench.err" >&2; fail "the bench exited with $bench_exit"; }
python3 -c 'import json, sys; json.load(open(sys.argv[1]))' "$work/bench.json" 2> /dev/null \
    || { fail "the bench printed no JSON report"; echo '{}' > "$work/bench.json"; }

# --- 5. the checks ---------------------------------------------------------------------------
metric() { curl -fsS "http://127.0.0.1:$1/metrics" | awk -v m="$2" '$1 == m { print $2 }'; }
declare -A applied
for pair in "controller-a:$api_a" "controller-b:$api_b"; do
    svc=${pair%%:*} port=${pair##*:}
    applied[$svc]=$(metric "$port" crosswalk_perceptions_applied_total || echo 0)
    [ "${applied[$svc]:-0}" -gt 0 ] || fail "$svc applied no perception of its vehicles"
done
declare -A uid_of
for svc in controller-a controller-b zenoh-router; do
    uid_of[$svc]=$(podman exec "$(container "$svc")" sh -c 'id -u' 2> /dev/null || echo "?")
done
uid_of[fleet-sim]=$(podman inspect --format '{{.Config.User}}' "$(container fleet-sim)")
for svc in controller-a controller-b; do
    [ "${uid_of[$svc]}" = 10001 ] || fail "$svc runs as uid ${uid_of[$svc]}, not the image's 10001"
done
[ "${uid_of[fleet-sim]}" = 10001:10001 ] || fail "fleet-sim runs as ${uid_of[fleet-sim]}, not 10001:10001"

# A rogue publisher: the simulator's identity putting a controller's command, which the
# router's ACL denies, beside a perception it may put (so the path is shown to work); a
# client without credentials is refused outright.
check_acl "tcp/127.0.0.1:$router_port"
fields=$(python3 - "$work/bench.json" <<EOF
import json, sys
print(json.dumps({
    "bench": json.load(open(sys.argv[1])),
    "health": {"controller-a": "${health[controller-a]}", "controller-b": "${health[controller-b]}"},
    "perceptions_applied": {"controller-a": int("${applied[controller-a]:-0}" or 0), "controller-b": int("${applied[controller-b]:-0}" or 0)},
    "users": {"controller-a": "${uid_of[controller-a]}", "controller-b": "${uid_of[controller-b]}",
              "fleet-sim": "${uid_of[fleet-sim]}", "zenoh-router": "${uid_of[zenoh-router]}"},
    "image_bytes": {"crosswalk/controller:0.1.0": $(image_size crosswalk/controller:0.1.0),
                    "crosswalk/fleet-sim:0.1.0": $(image_size crosswalk/fleet-sim:0.1.0),
                    "$router_image": $(image_size "$router_image"),
                    "$base": $(image_size "$base")},
    "debug_info_bytes": {"crosswalk-controller": $(stat -c %s "$work/ctx-controller/debug/crosswalk-controller.debug"),
                         "crosswalk-fleet-sim": $(stat -c %s "$work/ctx-fleet-sim/debug/crosswalk-fleet-sim.debug")},
}))
EOF
)
finish_report "$fields"
