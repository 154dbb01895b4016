#!/usr/bin/env bash
# The main job: the controller service and the fleet simulator as two processes on a
# loopback Zenoh bus. The simulator runs the paper's Monte Carlo study through the
# controller in lock-step (the hybrid with both decision profiles, then the POMDP
# baseline, each set through the operator API), then replays the paper's six trials
# and the gap sweep, checks the safety envelope (every contact physics lets the vehicle
# avoid, on a dense grid), and leaves the figures and a summary in one folder.
#
#   deploy/local/paper-over-zenoh.sh [OUT_DIR]      (default: results/paper)
#
# Environment: CROSSINGS (per method, default 750 as in the paper), SEED (default 1).
set -euo pipefail

out=${1:-results/paper}
crossings=${CROSSINGS:-750}
seed=${SEED:-1}
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services

# Two free loopback ports, one for Zenoh and one for the operator API.
zenoh_port=$(free_port)
http_port=$(free_port)
while [ "$http_port" = "$zenoh_port" ]; do http_port=$(free_port); done
endpoint=tcp/127.0.0.1:$zenoh_port
token=$(od -An -N16 -tx1 /dev/urandom | tr -d ' \n')

rm -rf "$out"
mkdir -p "$out"
data=$(mktemp -d)
controller_pid=
cleanup() {
    stop_controller
    rm -rf "$data"
}
trap cleanup EXIT

# The law on the perception clock: the simulation's time, so the study through the bus
# equals the in-process one crossing for crossing whatever the machine's load. The
# lock-step study waits for every answer, so on a busy machine a vehicle may wait
# seconds for its turn (the study's loop fetching lost commands one by one) and a
# decision may lag; either delays the study and endangers no one. So the stale limit is
# the longest the controller takes, and the lag budget the same: no vehicle is judged
# stale or refused for the machine's load.
CROSSWALK_API_TOKENS="main-job:$token" "$controller" serve \
    --listen "$endpoint" --no-multicast-scouting \
    --law-clock perception --stale-after-ms 60000 --decision-lag-budget-ms 60000 --forget-after-s 120 \
    --http "127.0.0.1:$http_port" --data-dir "$data" \
    --instance-id paper-main-job --log-format json \
    > "$out/controller.log" 2>&1 &
controller_pid=$!

bus=(--connect "$endpoint" --listen tcp/127.0.0.1:0 --no-multicast-scouting --controller-wait-s 30)
echo "controller pid $controller_pid on $endpoint, operator API on 127.0.0.1:$http_port"

CROSSWALK_API_TOKEN=$token "$sim" study --via zenoh "${bus[@]}" \
    --controller-api "http://127.0.0.1:$http_port" \
    --crossings "$crossings" --seed "$seed" --out "$out/study" | tee "$out/summary.txt"
echo >> "$out/summary.txt"
"$sim" paper-trials --out "$out/trials" | tee -a "$out/summary.txt"
echo >> "$out/summary.txt"
"$sim" sweep --gap-step 0.05 --out "$out/sweep" | tee -a "$out/summary.txt"
echo >> "$out/summary.txt"
"$sim" envelope --out "$out/envelope" | tee -a "$out/summary.txt"

echo
echo "wrote $out:"
echo "  summary.txt                     the tables above"
echo "  study/   study.csv summary.json fig4_study_same_side.{svg,png} fig5_study_opposite_side.{svg,png}"
echo "  trials/  trials.csv summary.json fig7_trials.{svg,png}"
echo "  sweep/   sweep.csv summary.json"
echo "  envelope/ envelope.csv summary.json envelope_paper.{svg,png} envelope_guarded.{svg,png}"
echo "  controller.log                  the controller's log (JSON lines)"
