#!/usr/bin/env bash
# A join surge (not in CI): one controller serving a fleet on its own keys, and a second
# fleet that joins it at once, SURGE_AFTER_S seconds later, each fleet from its own
# `crosswalk-fleet-sim bench` on the same loopback bus and the same machine. What it
# shows is what a controller past its capacity does to the vehicles it already serves:
# their latency, their missing commands and their contacts, beside what the newcomers
# got (refusals, when they joined). Both reports' JSON are kept in OUT_DIR, and the
# summary prints a line per fleet.
#
#   deploy/local/join-surge.sh [OUT_DIR]      (default: results/join-surge)
#
# Environment: SERVED (default 800 vehicles), JOINING (800), SURGE_AFTER_S (7),
# DURATION_S (20, the served fleet's run; the joining fleet runs to its end), RATE_HZ
# (50), CONTROLLER (a controller binary to measure in place of this tree's release
# build, e.g. an older commit's). Needs python3 for the summary.
set -euo pipefail

out=${1:-results/join-surge}
served=${SERVED:-800}
joining=${JOINING:-800}
surge_after_s=${SURGE_AFTER_S:-7}
duration_s=${DURATION_S:-20}
rate_hz=${RATE_HZ:-50}
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
command -v python3 > /dev/null || { echo "join-surge.sh needs python3 for its summary" >&2; exit 2; }
if [ "$surge_after_s" -ge "$duration_s" ]; then
    echo "SURGE_AFTER_S must be below DURATION_S" >&2
    exit 2
fi

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services
controller=${CONTROLLER:-$controller}

rm -rf "$out"
mkdir -p "$out"
data=$(mktemp -d)
controller_pid=
served_pid=
cleanup() {
    if [ -n "$served_pid" ]; then
        kill "$served_pid" 2>/dev/null || true
    fi
    stop_controller
    rm -rf "$data"
}
trap cleanup EXIT

endpoint=tcp/127.0.0.1:$(free_port)
"$controller" serve --listen "$endpoint" --no-multicast-scouting \
    --http off --data-dir "$data" --instance-id join-surge \
    > "$out/controller.log" 2>&1 &
controller_pid=$!
bench() {
    local name=$1 vehicles=$2 seconds=$3
    "$sim" bench --vehicles "$vehicles" --rate-hz "$rate_hz" --duration "$seconds" \
        --keys per-vehicle --id-prefix "$name-" \
        --connect "$endpoint" --listen tcp/127.0.0.1:0 --no-multicast-scouting \
        --json > "$out/$name.json" 2> "$out/$name.log"
}
echo "$served vehicles served on $endpoint; $joining more join after $surge_after_s s"
bench served "$served" "$duration_s" &
served_pid=$!
sleep "$surge_after_s"
bench joining "$joining" "$((duration_s - surge_after_s))" || echo "  the joining fleet's bench failed: see $out/joining.log" >&2
wait "$served_pid" || echo "  the served fleet's bench failed: see $out/served.log" >&2
served_pid=

python3 - "$out" "$rate_hz" <<'EOF'
import json, sys
out, rate_hz = sys.argv[1], float(sys.argv[2])
for name in ("served", "joining"):
    try:
        r = json.load(open(f"{out}/{name}.json"))
    except (OSError, ValueError) as err:
        print(f"{name:>8}: no report ({err})")
        continue
    sent = r["vehicles"] * rate_hz * r["duration_s"]
    joined = r["fleet_joined_after_s"]
    once = r["missing_commands"] - r["missing_while_fleet_joins"] if joined is not None else None
    decisions = r.get("controller_decisions") or {}
    print(
        f"{name:>8}: {r['vehicles']} vehicles, p50 {r['latency_us']['p50']:.0f} us, "
        f"p99 {r['latency_us']['p99']:.0f} us, missing {100 * r['missing_commands'] / sent:.1f} %, "
        + ("never joined" if joined is None else f"joined after {joined:.2f} s, {once} missing once joined")
        + f", {r['collisions']} collisions ({r['contacts_avoidable']} avoidable), {r['refusals']} refusals"
        + (f"; controller: {decisions['refused']} refused, waited p99 <= {decisions['age_p99_le_us']} us"
           if decisions else "")
    )
EOF
