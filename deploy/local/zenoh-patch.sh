#!/usr/bin/env bash
# Zenoh as released against Zenoh with the patches of deploy/zenoh-patch/ (not in CI):
# the declaration cost in Zenoh alone (the zenoh_declare_scaling example of crates/bus)
# and the services' own-key bench (deploy/local/bench.sh, KEYS=per-vehicle), the two
# builds in turn, ROUNDS rounds, medians. docs/performance.md has the figures and what
# each patch changes.
#
#   deploy/local/zenoh-patch.sh [OUT_DIR]     (default: results/zenoh-patch)
#
# The patched build lives in WORK_DIR (default target/zenoh-patch): a copy of the
# tracked files of this checkout, whose .cargo/config.toml points the zenoh crate at a
# patched copy of the version Cargo.lock names, so that this checkout's own build and
# lock file are left as they are. Environment: VEHICLES (default "1000 5000"),
# KEYS_DECLARED (5000), RATE_HZ (50), DURATION_S (10), ROUNDS (2). Needs python3, git,
# and patch.
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
out=${1:-results/zenoh-patch}
case $out in /*) ;; *) out=$root/$out ;; esac
work=${WORK_DIR:-$root/target/zenoh-patch}
fleets=${VEHICLES:-1000 5000}
keys_declared=${KEYS_DECLARED:-5000}
rounds=${ROUNDS:-2}
cd "$root"
for tool in python3 git patch; do
    command -v "$tool" > /dev/null || { echo "zenoh-patch.sh needs $tool" >&2; exit 2; }
done

# The zenoh crate's source as Cargo fetched it for Cargo.lock's version.
zenoh_src=$(cargo metadata --locked --format-version 1 | python3 -c '
import json, os, sys
packages = [p for p in json.load(sys.stdin)["packages"] if p["name"] == "zenoh"]
assert len(packages) == 1, "expected one zenoh package in Cargo.lock"
print(os.path.dirname(packages[0]["manifest_path"]))')
echo "zenoh: $zenoh_src"

rm -rf "$work/zenoh" "$work/ws"
mkdir -p "$work/ws"
cp -r "$zenoh_src" "$work/zenoh"
for p in "$root"/deploy/zenoh-patch/*.patch; do
    patch --quiet -d "$work/zenoh" -p1 < "$p"
done
git ls-files -z | tar --null -T - -cf - | tar -xf - -C "$work/ws"
mkdir -p "$work/ws/.cargo"
cat > "$work/ws/.cargo/config.toml" <<EOF
[patch.crates-io]
zenoh = { path = "$work/zenoh" }
EOF

# Each tree builds into its own target directory, whatever CARGO_TARGET_DIR says, so
# that neither build overwrites the other's binaries.
released_target=${CARGO_TARGET_DIR:-$root/target}
patched_target=$work/target
build() {
    # The patched copy's first build records the path source in its own Cargo.lock;
    # bench.sh's --locked builds then find it as it is.
    (cd "$1" && export CARGO_TARGET_DIR=$2 \
        && cargo build --release -p crosswalk-bus --example zenoh_declare_scaling --example zenoh_echo_floor \
        && cargo build --release -p crosswalk-controller -p crosswalk-fleet-sim)
}
build "$root" "$released_target"
build "$work/ws" "$patched_target"

rm -rf "$out"
mkdir -p "$out"
for round in $(seq 1 "$rounds"); do
    for variant in released patched; do
        tree=$root target=$released_target
        [ "$variant" = patched ] && tree=$work/ws target=$patched_target
        echo "round $round of $rounds: zenoh $variant"
        "$target/release/examples/zenoh_declare_scaling" \
            --keys "$keys_declared" --json > "$out/declare-$variant-$round.json"
        CARGO_TARGET_DIR=$target VEHICLES=$fleets KEYS=per-vehicle RUNS=1 CRITERION=0 \
            "$tree/deploy/local/bench.sh" "$out/bench-$variant-$round" > "$out/bench-$variant-$round.log"
    done
done

PYTHONPATH="$root/deploy/local" python3 - "$out" "$rounds" $fleets <<'EOF'
import glob, json, sys
from summary_table import cell, median
out, rounds, fleets = sys.argv[1], int(sys.argv[2]), [int(v) for v in sys.argv[3:]]
print(f"{'zenoh':>8}  {'what':>26}  {'runs':>4}  {'join s':>6}  {'p99 us':>9}  {'joined p99':>10}  {'missing once joined':>19}")
for variant in ["released", "patched"]:
    declared = [json.load(open(p)) for p in sorted(glob.glob(f"{out}/declare-{variant}-*.json"))]
    if declared:
        keys = declared[0]["keys"]
        print(f"{variant:>8}  {f'{keys} publishers, alone':>26}  {len(declared):>4}  "
              f"{cell(median([d['total_s'] for d in declared]), 6, 2)}  "
              + "  per thousand, ms: "
              + " ".join(f"{median([d['per_thousand_ms'][k] for d in declared]):.0f}"
                         for k in range(len(declared[0]["per_thousand_ms"]))))
    for vehicles in fleets:
        runs = [json.load(open(p)) for p in sorted(glob.glob(f"{out}/bench-{variant}-*/bench-per-vehicle-{vehicles}-1.json"))]
        if not runs:
            print(f"{variant:>8}  {f'{vehicles} vehicles, own keys':>26}  {0:>4}  every run failed")
            continue
        joined = [r for r in runs if r["fleet_joined_after_s"] is not None]
        once = median([r["missing_commands"] - r["missing_while_fleet_joins"] for r in joined])
        print(f"{variant:>8}  {f'{vehicles} vehicles, own keys':>26}  {len(runs):>4}  "
              f"{cell(median([r['fleet_joined_after_s'] for r in joined]), 6, 2)}  "
              f"{cell(median([r['latency_us']['p99'] for r in runs]), 9)}  "
              f"{cell(median([r['latency_once_joined_us']['p99'] for r in joined]), 10)}  "
              + (f"{'never joined':>19}" if once is None else f"{once:>19,.0f}"))
EOF
