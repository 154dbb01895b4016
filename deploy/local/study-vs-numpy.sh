#!/usr/bin/env bash
# The study's speed against its NumPy peer (docs/performance.md; not in CI): the paper
# profile's study in-process, and deploy/local/study_numpy.py stepping the same
# crossings (the same draws, read from the study's CSV) vectorised over crossings in
# NumPy, both on one core; then the hybrid profiles and the whole default study (all
# three methods) on one core and on every core. RUNS rounds of every run, medians. The
# peer's CSV is compared with the study's crossing by crossing first: a peer that
# computes another model is no measure.
#
#   deploy/local/study-vs-numpy.sh [OUT_DIR]      (default: results/study-vs-numpy)
#
# Environment: CROSSINGS (per method, default 20000), RUNS (3), CORE (the one core, 0).
# Needs python3 with numpy (tests/python/requirements.txt) and taskset.
set -euo pipefail

out=${1:-results/study-vs-numpy}
crossings=${CROSSINGS:-20000}
runs=${RUNS:-3}
core=${CORE:-0}
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"

command -v taskset > /dev/null || { echo "study-vs-numpy.sh needs taskset (util-linux)" >&2; exit 2; }
python3 -c "import numpy" 2> /dev/null || { echo "study-vs-numpy.sh needs numpy: pip install -r tests/python/requirements.txt" >&2; exit 2; }

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services

rm -rf "$out"
mkdir -p "$out"
one_core=(taskset -c "$core")

"$sim" study --crossings "$crossings" --decision paper --out "$out/paper" > /dev/null
python3 deploy/local/study_numpy.py --from "$out/paper/study.csv" --out "$out/numpy.csv" > /dev/null
if ! python3 deploy/local/study_numpy_compare.py "$out/paper/study.csv" "$out/numpy.csv" --json \
    > "$out/agreement.json"; then
    echo "the NumPy peer's crossings are not the study's: see $out/agreement.json" >&2
    exit 1
fi

# Each round runs every command once, so a machine whose speed drifts (a virtual
# machine's busy host) slows them alike; each command prints JSON with crossings_per_s.
run() {
    local name=$1 i=$2
    shift 2
    echo "$name, round $i of $runs" >&2
    "$@" > "$out/$name-$i.json"
}
for i in $(seq 1 "$runs"); do
    run numpy-one-core "$i" "${one_core[@]}" python3 deploy/local/study_numpy.py \
        --from "$out/paper/study.csv" --out "$out/numpy.csv" --json
    run paper-one-core "$i" "${one_core[@]}" "$sim" study --crossings "$crossings" --decision paper --json
    run guarded-one-core "$i" "${one_core[@]}" "$sim" study --crossings "$crossings" --decision guarded --json
    run paper "$i" "$sim" study --crossings "$crossings" --decision paper --json
    run guarded "$i" "$sim" study --crossings "$crossings" --decision guarded --json
    run default-study "$i" "$sim" study --json
    run default-study-one-core "$i" "${one_core[@]}" "$sim" study --json
done

python3 - "$out" "$crossings" <<'EOF'
import glob, json, statistics, sys
out, crossings = sys.argv[1], int(sys.argv[2])
def runs(name):
    return [json.load(open(p)) for p in sorted(glob.glob(f"{out}/{name}-[0-9]*.json"))]
def median(name, field):
    return statistics.median(r[field] for r in runs(name))
agreement = json.load(open(f"{out}/agreement.json"))
numpy = median("numpy-one-core", "crossings_per_s")
rows = [
    ("numpy-one-core", "the NumPy peer, paper profile, one core"),
    ("paper-one-core", "study --decision paper, one core"),
    ("guarded-one-core", "study --decision guarded, one core"),
    ("paper", "study --decision paper, every core"),
    ("guarded", "study --decision guarded, every core"),
    ("default-study", "study (750 crossings x 3 methods), every core"),
    ("default-study-one-core", "study (750 crossings x 3 methods), one core"),
]
summary = {"crossings_per_method": crossings, "agreement": agreement, "runs": {}}
print(f"{'run':<50} {'crossings/s':>12} {'x NumPy':>8} {'stepped':>8}")
for name, label in rows:
    rate = median(name, "crossings_per_s")
    stepped = [r.get("stepped_crossings") for r in runs(name)]
    stepped = stepped[0] if stepped[0] is not None else ""
    summary["runs"][name] = {"crossings_per_s": rate, "stepped_crossings": stepped or None}
    print(f"{label:<50} {rate:>12,.0f} {rate / numpy:>8.1f} {stepped!s:>8}")
modes = agreement["exact"]["modes"]["agree"]
print(f"the peer's CSV against the study's: modes agree on {modes:,} of {agreement['crossings']:,} crossings, "
      f"every column on {agreement['identical_rows']['agree']:,}")
json.dump(summary, open(f"{out}/summary.json", "w"), indent=2)
EOF
