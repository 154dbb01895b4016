#!/usr/bin/env bash
# The load figures of docs/performance.md (not in CI): `crosswalk-fleet-sim bench`
# against one controller on a loopback Zenoh bus, both release builds on this machine,
# RUNS runs per fleet size, each against a fresh controller on a fresh port. Every run's
# JSON is kept in OUT_DIR; the summary gives the median of the runs, column by column:
# the latency over the whole run and of the perceptions sent once the fleet had joined,
# the commands missing, the controller's resident memory and its CPU per perception.
#
#   deploy/local/bench.sh [OUT_DIR]      (default: results/bench)
#
# Environment: VEHICLES (default "100 1000 5000"), KEYS ("per-vehicle batch": each
# vehicle on its own keys, or the fleet through batch keys as a gateway sends; also
# "ros2", each vehicle a ROS 2 node on rmw_zenoh, and "mixed", half and half, with each
# path's latency in the summary), RATE_HZ (50), DURATION_S (10), RUNS (3), SEND_TICK_US
# (the simulator's default: 250 on own keys, 1000 through batch keys), CONTROLLER_SCHED
# and SIM_SCHED (a command each process runs under, e.g. "chrt -r 10" or "nice -n 10":
# how the two share the cores), CRITERION (1:
# first run criterion's decode + step + encode of one perception, to set beside the
# controller's CPU per perception under load; 0 skips it). Needs python3 for the summary.
set -euo pipefail

out=${1:-results/bench}
fleets=${VEHICLES:-100 1000 5000}
layouts=${KEYS:-per-vehicle batch}
rate_hz=${RATE_HZ:-50}
duration_s=${DURATION_S:-10}
runs=${RUNS:-3}
send_tick=()
[ -n "${SEND_TICK_US:-}" ] && send_tick=(--send-tick-us "$SEND_TICK_US")
read -r -a controller_sched <<< "${CONTROLLER_SCHED:-}"
read -r -a sim_sched <<< "${SIM_SCHED:-}"
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"

for keys in $layouts; do
    case $keys in
        per-vehicle | batch | ros2 | mixed) ;;
        *) echo "KEYS: $keys is none of per-vehicle, batch, ros2, mixed" >&2; exit 2 ;;
    esac
done
command -v python3 > /dev/null || { echo "bench.sh needs python3 for its summary" >&2; exit 2; }

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services

rm -rf "$out"
mkdir -p "$out"
if [ "${CRITERION:-1}" = 1 ]; then
    cargo bench --locked -p crosswalk-controller --bench law -- \
        --noplot perception_to_command/decode_step_encode > "$out/criterion.log" 2>&1
    cp "${CARGO_TARGET_DIR:-$root/target}/criterion/perception_to_command_decode_step_encode/new/estimates.json" \
        "$out/criterion-decode-step-encode.json"
fi
data=$(mktemp -d)
controller_pid=
cleanup() {
    stop_controller
    rm -rf "$data"
}
trap cleanup EXIT

for keys in $layouts; do
for vehicles in $fleets; do
    for run in $(seq 1 "$runs"); do
        endpoint=tcp/127.0.0.1:$(free_port)
        name=$keys-$vehicles-$run
        rm -rf "$data"/*
        ros2=()
        case $keys in ros2 | mixed) ros2=(--ros2 jazzy) ;; esac
        "${controller_sched[@]}" "$controller" serve \
            --listen "$endpoint" --no-multicast-scouting \
            --http off --data-dir "$data" --instance-id "bench-$name" "${ros2[@]}" \
            > "$out/controller-$name.log" 2>&1 &
        controller_pid=$!
        echo "$vehicles vehicles on $keys keys at $rate_hz Hz for $duration_s s, run $run of $runs ($endpoint)"
        if ! "${sim_sched[@]}" "$sim" bench --vehicles "$vehicles" --rate-hz "$rate_hz" --duration "$duration_s" \
            --keys "$keys" "${send_tick[@]}" \
            --connect "$endpoint" --listen tcp/127.0.0.1:0 --no-multicast-scouting \
            --json > "$out/bench-$name.json" 2> "$out/bench-$name.log"; then
            echo "  bench failed: see $out/bench-$name.log" >&2
            rm -f "$out/bench-$name.json"
        fi
        stop_controller
    done
done
done

PYTHONPATH="$root/deploy/local" python3 - "$out" "$rate_hz" "$layouts" $fleets <<'EOF'
import glob, json, statistics, sys
from summary_table import cell, median
out, rate_hz, layouts = sys.argv[1], float(sys.argv[2]), sys.argv[3].split()
fleets = [int(v) for v in sys.argv[4:]]
lines = [
    f"{'keys':>11}  {'vehicles':>8}  {'runs':>4}  {'p50 us':>9}  {'p99 us':>9}  {'max us':>9}  {'joined p50':>10}  {'joined p99':>10}  {'to p50':>8}  "
    f"{'to p99':>9}  {'back p50':>8}  {'back p99':>9}  {'raw p50':>8}  {'raw p99':>9}  "
    f"{'ratio':>5}  {'missing':>19}  {'once joined':>19}  {'join s':>6}  {'msg/s':>8}  {'RSS MB':>6}  {'CPU us':>6}  {'x crit':>6}"
]
# The controller's CPU per perception under load (its whole process over the run: the
# transport's threads, the join) beside criterion's decode + step + encode of one.
try:
    one_us = json.load(open(f"{out}/criterion-decode-step-encode.json"))["median"]["point_estimate"] / 1000
except FileNotFoundError:
    one_us = None
for keys, vehicles in [(k, v) for k in layouts for v in fleets]:
    results = [json.load(open(path)) for path in sorted(glob.glob(f"{out}/bench-{keys}-{vehicles}-*.json"))]
    if not results:
        lines.append(f"{keys:>11}  {vehicles:>8}  {0:>4}  every run failed")
        continue
    sent = vehicles * rate_hz * statistics.median(r["duration_s"] for r in results)
    missing = median([r["missing_commands"] for r in results])
    # The fleet starts in one instant; what it misses until every vehicle has had its
    # first command is the join, apart from keeping up with a fleet already joined.
    joined = [r for r in results if r["fleet_joined_after_s"] is not None]
    once_joined = median([r["missing_commands"] - r["missing_while_fleet_joins"] for r in joined])
    join_s = median([r["fleet_joined_after_s"] for r in joined])
    cpu_us = median([r.get("controller_cpu_us_per_perception") for r in results])
    lines.append(
        f"{keys:>11}  {vehicles:>8}  {len(results):>4}  "
        + "  ".join([
            cell(median([r["latency_us"]["p50"] for r in results]), 9),
            cell(median([r["latency_us"]["p99"] for r in results]), 9),
            cell(median([r["latency_us"]["max"] for r in results]), 9),
            cell(median([r["latency_once_joined_us"]["p50"] for r in results]), 10),
            cell(median([r["latency_once_joined_us"]["p99"] for r in results]), 10),
            cell(median([r["legs_us"]["to_controller"]["p50"] for r in results]), 8),
            cell(median([r["legs_us"]["to_controller"]["p99"] for r in results]), 9),
            cell(median([r["legs_us"]["from_controller"]["p50"] for r in results]), 8),
            cell(median([r["legs_us"]["from_controller"]["p99"] for r in results]), 9),
            cell(median([r["raw_rtt_us"]["p50"] for r in results]), 8),
            cell(median([r["raw_rtt_us"]["p99"] for r in results]), 9),
            cell(median([r["overhead_ratio"] for r in results]), 5, 2),
            f"{missing:>11,.0f} ({100 * missing / sent:4.1f} %)",
            f"{'never joined':>19}" if once_joined is None
            else f"{once_joined:>11,.0f} ({100 * once_joined / sent:4.1f} %)",
            cell(join_s, 6, 2),
            cell(median([r["messages_per_s"] for r in results]), 8),
            cell(median([r["controller_rss_mb"] for r in results]), 6, 1),
            cell(cpu_us, 6, 2),
            cell(None if cpu_us is None or one_us is None else cpu_us / one_us, 6, 1),
        ])
    )
# Each path of a run with more than one, side by side.
for keys, vehicles in [(k, v) for k in layouts for v in fleets]:
    results = [json.load(open(path)) for path in sorted(glob.glob(f"{out}/bench-{keys}-{vehicles}-*.json"))]
    paths = sorted({p for r in results for p in r.get("latency_by_keys_us", {})})
    if len(paths) > 1:
        for path in paths:
            p50 = median([r["latency_by_keys_us"].get(path, {}).get("p50") for r in results])
            p99 = median([r["latency_by_keys_us"].get(path, {}).get("p99") for r in results])
            lines.append(f"{keys:>11}  {vehicles:>8}  {path:>11}: p50 {cell(p50, 9)} us  p99 {cell(p99, 9)} us")
if one_us is not None:
    lines.append(f"criterion decode + step + encode of one perception: median {one_us:.3f} us; CPU us is the "
                 "controller's per perception applied under load in the same run, x crit the ratio")
text = "\n".join(lines)
print(text)
open(f"{out}/summary.txt", "w").write(text + "\n")
EOF
