#!/usr/bin/env bash
# The soak (not in CI): one controller and the fleet simulator's live closed loop on a
# loopback Zenoh bus, VEHICLES vehicles driving endless crossings for DURATION_S seconds
# in the controller's default (`guarded`) profile. The controller's resident memory is
# sampled every SAMPLE_S seconds. At the end the script checks what a soak is for:
#   - memory flat: the median of the last tenth of the samples is within 5 % (and at
#     least 8 MB) of the median of the samples from 20 % to 30 % of the run, after the
#     fleet has joined and the caches have filled;
#   - no missing commands once joined: once every vehicle has had its first command,
#     every perception answered before its next step (the join before that, a fleet
#     that appears in one instant, is reported, not judged);
#   - no avoidable contact: none that one of the safety envelope's escapes could have
#     avoided from the instant the pedestrian stepped off (docs/spec.md, section 5.4);
#     unavoidable ones are reported.
# It exits 1 if any fails, 0 if all hold.
#
#   deploy/local/soak.sh [OUT_DIR]      (default: results/soak)
#
# Environment: VEHICLES (default 1000), RATE_HZ (50), DURATION_S (600), SEED (1),
# SAMPLE_S (10), KEYS (per-vehicle, or batch: the fleet through batch keys, as a
# gateway sends). Needs python3 for the verdict.
set -euo pipefail

out=${1:-results/soak}
vehicles=${VEHICLES:-1000}
rate_hz=${RATE_HZ:-50}
duration_s=${DURATION_S:-600}
seed=${SEED:-1}
sample_s=${SAMPLE_S:-10}
keys=${KEYS:-per-vehicle}
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"

command -v python3 > /dev/null || { echo "soak.sh needs python3 for its verdict" >&2; exit 2; }

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services

endpoint=tcp/127.0.0.1:$(free_port)

rm -rf "$out"
mkdir -p "$out"
data=$(mktemp -d)
controller_pid=
sampler_pid=
cleanup() {
    if [ -n "$sampler_pid" ]; then
        kill "$sampler_pid" 2>/dev/null || true
    fi
    stop_controller
    rm -rf "$data"
}
trap cleanup EXIT

"$controller" serve \
    --listen "$endpoint" --no-multicast-scouting \
    --http off --data-dir "$data" \
    --instance-id soak --log-format json \
    > "$out/controller.log" 2>&1 &
controller_pid=$!
echo "controller pid $controller_pid on $endpoint; $vehicles vehicles on $keys keys at $rate_hz Hz for $duration_s s"

# Resident memory, kB, every SAMPLE_S seconds, from the kernel's own count.
echo "elapsed_s,rss_kb" > "$out/rss.csv"
(
    start=$(date +%s)
    while kill -0 "$controller_pid" 2>/dev/null; do
        rss=$(awk '/^VmRSS:/ {print $2}' "/proc/$controller_pid/status" 2>/dev/null || true)
        [ -n "$rss" ] && echo "$(( $(date +%s) - start )),$rss" >> "$out/rss.csv"
        sleep "$sample_s"
    done
) &
sampler_pid=$!

"$sim" run --vehicles "$vehicles" --rate-hz "$rate_hz" --duration "$duration_s" \
    --seed "$seed" --keys "$keys" --json --events "$out/vehicle_events.jsonl" \
    --connect "$endpoint" --listen tcp/127.0.0.1:0 --no-multicast-scouting \
    --controller-wait-s 30 > "$out/run.json"

python3 - "$out" <<'EOF'
import csv, json, statistics, sys
out = sys.argv[1]
run = json.load(open(f"{out}/run.json"))
rss = [(int(r["elapsed_s"]), int(r["rss_kb"])) for r in csv.DictReader(open(f"{out}/rss.csv"))]
if len(rss) < 10:
    sys.exit(f"only {len(rss)} memory samples: run longer than 10 sample periods")
n = len(rss)
early = statistics.median(kb for _, kb in rss[n * 2 // 10 : max(n * 3 // 10, n * 2 // 10 + 1)])
late = statistics.median(kb for _, kb in rss[n - max(n // 10, 1) :])
allowed = max(0.05 * early, 8 * 1024)
joining = run["missing_while_fleet_joins"]
joined_after = run["fleet_joined_after_s"]
steady = run["missing_commands"] - joining
checks = [
    ("memory flat", late - early <= allowed,
     f"{early / 1024:.1f} MB at 20-30 % of the run, {late / 1024:.1f} MB in the last tenth "
     f"(peak {max(kb for _, kb in rss) / 1024:.1f} MB; allowed growth {allowed / 1024:.1f} MB)"),
    ("no missing commands once joined", joined_after is not None and steady == 0,
     f"{steady} of {run['perceptions_sent']} perceptions unanswered by the next step after the whole fleet "
     f"had its first command ({run['late_commands']} late commands, {run['command_expiries']} command expiries, {run['vehicle_fail_safe_entries']} vehicle FAIL_SAFE entries)"
     + ("" if joined_after is not None else "; some vehicle never got a command")),
    ("no avoidable contact", run["contacts_avoidable"] == 0,
     f"{run['contacts_avoidable']} avoidable and {run['contacts_unavoidable']} unavoidable contacts "
     f"in {run['crossings']} crossings, closest {run['min_distance_m']:.2f} m"),
]
lines = [
    f"{run['vehicles']} vehicles at {run['rate_hz']} Hz for {run['duration_s']:.0f} s: "
    f"{run['crossings']} crossings, {run['messages_per_s']:.0f} messages/s, "
    f"latency p50 {run['latency_us']['p50']} us, p99 {run['latency_us']['p99']} us, max {run['latency_us']['max']} us",
]
for name, ok, detail in checks:
    lines.append(f"{'PASS' if ok else 'FAIL'}  {name}: {detail}")
# The join is reported, not judged: a fleet that appears in one instant waits for the
# controller to declare its keys, a cost of the start and not of the soak's steady state.
lines.append(
    f"INFO  join: the last vehicle's first command came "
    + (f"{joined_after:.2f} s" if joined_after is not None else "never")
    + f" after the start; {joining} steps without a command until then"
)
text = "\n".join(lines)
print(text)
open(f"{out}/summary.txt", "w").write(text + "\n")
sys.exit(0 if all(ok for _, ok, _ in checks) else 1)
EOF
