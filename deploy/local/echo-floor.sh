#!/usr/bin/env bash
# The floor under the load figures (not in CI): the traffic of deploy/local/bench.sh
# carried by Zenoh alone, an echo where the controller would be (the zenoh_echo_floor
# example of crates/bus), RUNS runs per layout and fleet size, medians. What the services
# spend above it, in latency and in CPU per perception, is theirs; docs/performance.md
# has the figures beside bench.sh's.
#
#   deploy/local/echo-floor.sh [OUT_DIR]      (default: results/echo-floor)
#
# Environment: VEHICLES (default "1000 5000"), LAYOUTS ("batch own-keys"), RATE_HZ (50),
# DURATION_S (10), RUNS (2), TICK_US (the simulator's: 250 on own keys, 1000 through
# batch keys), FLOOR_BIN (the example's binary; default: built here, on
# Zenoh as Cargo.lock names it; deploy/local/zenoh-patch.sh builds the patched one under
# target/zenoh-patch/target). Needs python3 for the summary.
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
out=${1:-results/echo-floor}
case $out in /*) ;; *) out=$root/$out ;; esac
fleets=${VEHICLES:-1000 5000}
layouts=${LAYOUTS:-batch own-keys}
rate_hz=${RATE_HZ:-50}
duration_s=${DURATION_S:-10}
runs=${RUNS:-2}
tick=()
[ -n "${TICK_US:-}" ] && tick=(--tick-us "$TICK_US")
cd "$root"
command -v python3 > /dev/null || { echo "echo-floor.sh needs python3 for its summary" >&2; exit 2; }
for layout in $layouts; do
    case $layout in
        batch | own-keys) ;;
        *) echo "LAYOUTS: $layout is neither batch nor own-keys" >&2; exit 2 ;;
    esac
done

floor=${FLOOR_BIN:-}
if [ -z "$floor" ]; then
    cargo build --release --locked -p crosswalk-bus --example zenoh_echo_floor
    floor=${CARGO_TARGET_DIR:-$root/target}/release/examples/zenoh_echo_floor
fi
[ -x "$floor" ] || { echo "FLOOR_BIN: $floor is not an executable" >&2; exit 2; }

rm -rf "$out"
mkdir -p "$out"
# Round by round, so that a slow spell of the machine falls on every cell alike.
for run in $(seq 1 "$runs"); do
    for layout in $layouts; do
        for vehicles in $fleets; do
            echo "run $run of $runs: $vehicles vehicles, $layout, $rate_hz Hz for $duration_s s"
            "$floor" --vehicles "$vehicles" --layout "$layout" --rate-hz "$rate_hz" \
                --duration-s "$duration_s" "${tick[@]}" --json > "$out/floor-$layout-$vehicles-$run.json"
        done
    done
done

PYTHONPATH="$root/deploy/local" python3 - "$out" "$layouts" $fleets <<'EOF'
import glob, json, sys
from summary_table import cell, median
out, layouts, fleets = sys.argv[1], sys.argv[2].split(), [int(v) for v in sys.argv[3:]]
lines = [f"{'layout':>9}  {'vehicles':>8}  {'runs':>4}  {'p50 us':>8}  {'p99 us':>9}  {'joined p99':>10}  "
         f"{'missing':>9}  {'once joined':>11}  {'join s':>6}  {'echo us':>7}  {'load us':>7}  {'echo cores':>10}  {'load cores':>10}"]
for layout, vehicles in [(l, v) for l in layouts for v in fleets]:
    results = [json.load(open(p)) for p in sorted(glob.glob(f"{out}/floor-{layout}-{vehicles}-*.json"))]
    if not results:
        continue
    lines.append(f"{layout:>9}  {vehicles:>8}  {len(results):>4}  " + "  ".join([
        cell(median([r["round_trip_us"]["p50"] for r in results]), 8),
        cell(median([r["round_trip_us"]["p99"] for r in results]), 9),
        cell(median([r["round_trip_once_joined_us"]["p99"] for r in results]), 10),
        cell(median([r["missing"] for r in results]), 9),
        cell(median([r["missing_once_joined"] for r in results]), 11),
        cell(median([r["joined_after_s"] for r in results]), 6, 2),
        cell(median([r["echo_cpu_us_per_perception"] for r in results]), 7, 2),
        cell(median([r["load_cpu_us_per_perception"] for r in results]), 7, 2),
        cell(median([r["echo_cores"] for r in results]), 10, 2),
        cell(median([r["load_cores"] for r in results]), 10, 2),
    ]))
text = "\n".join(lines)
print(text)
open(f"{out}/summary.txt", "w").write(text + "\n")
EOF
