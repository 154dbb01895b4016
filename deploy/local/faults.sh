#!/usr/bin/env bash
# What each network fault on a controller's link costs the fleet (not in CI; needs root).
# The deployment's topology in network namespaces, as tests/tests/netns_topology.rs
# builds it: the router (deploy/zenoh/router.json5, with users and passwords made for
# the run), one controller shard in its own namespace, the fleet simulator in another,
# each linked to the router by a veth pair. For each fault in FAULTS, fresh topologies
# and `crosswalk-fleet-sim run`s: after the fleet has joined, the fault is put on the
# controller's end of its link CYCLES times, once every PERIOD_S seconds, and lifted
# each time.
#
#   none       nothing (the baseline the others are measured against)
#   loss-5     5 % of packets dropped both ways by netfilter, for 4 s
#   loss-20    20 % dropped, for 4 s
#   cap        a tbf bandwidth cap of 48 kbit/s (below the commands' traffic), for 4 s
#   down       the link down, for 500 ms
#   blackhole  every packet dropped both ways, for 12 s: longer than Zenoh's lease
#              (10 s), so the controller's transport is closed and opened again
#   latency    every packet held 20 +/- 10 ms each way by netfilter's queue
#              (tests/python/delay_queue.py), for 4 s
#
# For each fault it reports the fleet's mean speed and what the fault cost against
# `none`, the share of vehicle steps driven without a valid command (on a fallback or
# the vehicle's own brake), the crossings and contacts (avoidable or not, judged from
# the step-off; totals over the runs), the commands that expired, how long after each
# lift every vehicle whose commands had lapsed was commanded again (median and slowest
# of the cycles; "stalled" counts the vehicles not commanded again before the next
# cycle), and the longest any vehicle went without a valid command. A summary table
# goes to stdout and to OUT_DIR/summary.md, each run's report, events and logs to
# OUT_DIR/<fault>-<run>/. Runs of one fault with the same seed still differ (the loop
# runs in real time, and a vehicle that brakes a step earlier meets a pedestrian who
# decides otherwise), so each fault runs REPEAT times, with seeds SEED, SEED+1, ...,
# and the table gives medians and the mean speed's range.
#
#   deploy/local/faults.sh [OUT_DIR]      (default: results/faults)
#
# Environment: FAULTS (default "none loss-5 loss-20 cap down blackhole latency"), REPEAT (3),
# CYCLES (4), PERIOD_S (10; stretched to 8 s more than the fault lasts), VEHICLES (64),
# RATE_HZ (20), SEED (1), CONGESTION (the namespaces' TCP congestion
# control, default cubic, or reno where the host allows no other; `bbr` shows BBR's
# policer mode, deploy/README.md). Needs ip, iptables, tc, python3 (with netfilterqueue
# for the latency fault) and zenohd 1.10.2 (deploy/local/install-test-tools.sh installs
# them).
set -euo pipefail

out=${1:-results/faults}
faults=${FAULTS:-none loss-5 loss-20 cap down blackhole latency}
repeat=${REPEAT:-3}
cycles=${CYCLES:-4}
period_s=${PERIOD_S:-10}
vehicles=${VEHICLES:-64}
rate_hz=${RATE_HZ:-20}
seed=${SEED:-1}
congestion=${CONGESTION:-cubic}
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"

for tool in ip iptables tc python3; do
    command -v "$tool" > /dev/null || {
        echo "faults.sh needs $tool (deploy/local/install-test-tools.sh)" >&2
        exit 2
    }
done
[ "$(id -u)" = 0 ] || { echo "faults.sh makes network namespaces: run it as root" >&2; exit 2; }
case " $faults " in
    *" latency "*)
        python3 -c "import netfilterqueue" 2> /dev/null || {
            echo "the latency fault needs python3's netfilterqueue (deploy/local/install-test-tools.sh)" >&2
            exit 2
        }
        ;;
esac
zenohd=${ZENOHD:-$(command -v zenohd || echo "$HOME/.cargo/bin/zenohd")}
"$zenohd" --version 2>/dev/null | grep -q "v1.10.2" || {
    echo "faults.sh needs zenohd 1.10.2 (deploy/local/install-zenohd.sh)" >&2
    exit 2
}
for fault in $faults; do
    case $fault in
        none | loss-5 | loss-20 | cap | down | blackhole | latency) ;;
        *) echo "unknown fault $fault (none, loss-5, loss-20, cap, down, blackhole, latency)" >&2; exit 2 ;;
    esac
done
[ "$cycles" -ge 1 ] && [ "$repeat" -ge 1 ] && [ "$period_s" -ge 9 ] || {
    echo "CYCLES and REPEAT must be at least 1, PERIOD_S at least 9" >&2
    exit 2
}

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services

rm -rf "$out"
mkdir -p "$out"
tag=cwf$(($$ % 100000))
# Clear of the test's own address ranges (10.150.0.0 to 10.249.0.0).
net=10.149
router_ns=${tag}r controller_ns=${tag}a sim_ns=${tag}s
device=${tag}ar

teardown() {
    for ns in "$router_ns" "$controller_ns" "$sim_ns"; do
        ip netns pids "$ns" 2> /dev/null | xargs -r kill 2> /dev/null || true
    done
    sleep 0.5
    for ns in "$router_ns" "$controller_ns" "$sim_ns"; do
        ip netns pids "$ns" 2> /dev/null | xargs -r kill -9 2> /dev/null || true
        ip netns del "$ns" 2> /dev/null || true
    done
}
trap teardown EXIT

# The router's namespace and a host linked to it over 10.149.<link>.0/24.
setup() {
    ip netns add "$router_ns"
    ip -n "$router_ns" link set lo up
    for host in a:1 s:3; do
        local name=${host%:*} link=${host#*:}
        ip netns add "$tag$name"
        ip -n "$tag$name" link set lo up
        ip link add "${tag}r$name" netns "$router_ns" type veth peer name "$tag${name}r" netns "$tag$name"
        ip -n "$router_ns" addr add "$net.$link.1/24" dev "${tag}r$name"
        ip -n "$router_ns" link set "${tag}r$name" up
        ip -n "$tag$name" addr add "$net.$link.2/24" dev "$tag${name}r"
        ip -n "$tag$name" link set "$tag${name}r" up
    done
    used=$congestion
    for ns in "$router_ns" "$controller_ns" "$sim_ns"; do
        if ! ip netns exec "$ns" sysctl -q -w "net.ipv4.tcp_congestion_control=$congestion" 2> /dev/null; then
            [ "$congestion" = cubic ] || { echo "this host does not allow $congestion in a namespace" >&2; exit 2; }
            ip netns exec "$ns" sysctl -q -w net.ipv4.tcp_congestion_control=reno
            used=reno
        fi
    done
}

in_controller_ns() { ip netns exec "$controller_ns" "$@"; }

apply() {
    case $1 in
        loss-5 | loss-20)
            local p=0.05
            [ "$1" = loss-20 ] && p=0.2
            in_controller_ns iptables -A INPUT -i "$device" -m statistic --mode random --probability $p -j DROP
            in_controller_ns iptables -A OUTPUT -o "$device" -m statistic --mode random --probability $p -j DROP
            ;;
        cap) in_controller_ns tc qdisc add dev "$device" root tbf rate 48kbit burst 2kb latency 100ms ;;
        down) ip -n "$controller_ns" link set "$device" down ;;
        blackhole)
            in_controller_ns iptables -A INPUT -i "$device" -j DROP
            in_controller_ns iptables -A OUTPUT -o "$device" -j DROP
            ;;
        latency)
            in_controller_ns iptables -A INPUT -i "$device" -j NFQUEUE --queue-num 7 --queue-bypass
            in_controller_ns iptables -A OUTPUT -o "$device" -j NFQUEUE --queue-num 7 --queue-bypass
            ;;
    esac
}

lift() {
    case $1 in
        loss-5 | loss-20 | blackhole | latency) in_controller_ns iptables -F INPUT; in_controller_ns iptables -F OUTPUT ;;
        cap) in_controller_ns tc qdisc del dev "$device" root ;;
        down) ip -n "$controller_ns" link set "$device" up ;;
    esac
}

lasts() {
    case $1 in
        down) echo 0.5 ;;
        blackhole) echo 12 ;;
        *) echo 4 ;;
    esac
}

password() { od -An -N16 -tx1 /dev/urandom | tr -d ' \n'; }

# A fault's period leaves 8 s after its lift: a transport the lease closed takes a
# retry period and its declarations to carry commands again.
period_of() { python3 -c "print(max($period_s, $(lasts "$1") + 8))"; }

join_s=8
for fault in $faults; do
  period=$(period_of "$fault")
  duration_s=$(python3 -c "print(int($join_s + $cycles * $period + 2))")
  for run in $(seq "$repeat"); do
    dir=$out/$fault-$run
    mkdir -p "$dir"
    setup
    printf 'controller:%s\nsimulator:%s\n' "$(password)" "$(password)" > "$dir/users"
    chmod 600 "$dir/users"
    sed -n 's/^controller://p' "$dir/users" > "$dir/controller.password"
    sed -n 's/^simulator://p' "$dir/users" > "$dir/simulator.password"
    ip netns exec "$router_ns" "$zenohd" -c "$root/deploy/zenoh/router.json5" \
        "--cfg=transport/auth/usrpwd/dictionary_file:\"$dir/users\"" \
        '--cfg=listen/endpoints:["tcp/[::]:7447"]' > "$dir/router.log" 2>&1 &
    sleep 1
    in_controller_ns "$controller" serve \
        --zenoh-config "$root/deploy/zenoh/client.json5" --connect "tcp/$net.1.1:7447" \
        --zenoh-user controller --zenoh-password-file "$dir/controller.password" \
        --vehicles 'a-$*' --instance-id shard-a --stale-after-ms 200 --command-horizon-ms 200 \
        --http off --data-dir "$dir/data" > "$dir/controller.log" 2>&1 &
    if [ "$fault" = latency ]; then
        in_controller_ns python3 "$root/tests/python/delay_queue.py" --queue 7 \
            --delay-ms 20 --jitter-ms 10 --seed "$((seed + run - 1))" > "$dir/delay.log" 2>&1 &
        for _ in $(seq 100); do grep -q ready "$dir/delay.log" && break; sleep 0.1; done
        grep -q ready "$dir/delay.log" || { echo "delay_queue.py did not start: $dir/delay.log" >&2; exit 1; }
    fi
    sleep 2
    ip netns exec "$sim_ns" "$sim" run \
        --zenoh-config "$root/deploy/zenoh/client.json5" --connect "tcp/$net.3.1:7447" \
        --zenoh-user simulator --zenoh-password-file "$dir/simulator.password" \
        --vehicles "$vehicles" --rate-hz "$rate_hz" --duration "$duration_s" --seed "$((seed + run - 1))" \
        --id-prefix a- --command-timeout-ms 200 --events "$dir/events.jsonl" --json \
        > "$dir/report.json" 2> "$dir/sim.log" &
    sim_pid=$!
    sleep "$join_s"
    : > "$dir/windows"
    for _ in $(seq "$cycles"); do
        from=$(date +%s%N)
        apply "$fault"
        sleep "$(lasts "$fault")"
        lift "$fault"
        echo "$from $(date +%s%N)" >> "$dir/windows"
        sleep "$(python3 -c "print($period - $(lasts "$fault"))")"
    done
    if ! wait "$sim_pid"; then
        echo "the simulator failed under $fault: $dir/sim.log" >&2
        tail -5 "$dir/sim.log" >&2
        exit 1
    fi
    teardown
    echo "$fault, run $run of $repeat: done" >&2
  done
done

python3 - "$out" "$used" "$repeat" $faults <<'PY' | tee "$out/summary.md"
import json, statistics, sys

out, congestion, repeat, faults = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4:]


def one_run(d):
    report = json.load(open(f"{d}/report.json"))
    events = [json.loads(line) for line in open(f"{d}/events.jsonl")]
    windows = [tuple(map(int, line.split())) for line in open(f"{d}/windows")]
    recoveries, stalled = [], 0
    for i, (start, end) in enumerate(windows):
        until = windows[i + 1][0] if i + 1 < len(windows) else float("inf")
        lapsed = {e["vehicle_id"] for e in events
                  if e["event"] == "expired" and start <= e["wall_ns"] < end}
        slowest = 0.0
        for vehicle in lapsed:
            back = [e["wall_ns"] for e in events if e["event"] == "commanded"
                    and e["vehicle_id"] == vehicle and e["wall_ns"] > start]
            if not back or min(back) >= until:
                stalled += 1
                continue
            slowest = max(slowest, (min(back) - end) / 1e6)
        if lapsed:
            recoveries.append(slowest)
    longest = max([e["expired_ms"] for e in events if e["event"] == "commanded"], default=0.0)
    steps = report["perceptions_sent"]
    uncommanded = (report["fallback_steps"] + report["vehicle_fail_safe_steps"]) / steps if steps else 0.0
    return report, recoveries, stalled, longest, uncommanded


median = statistics.median
rows = {f: [one_run(f"{out}/{f}-{r}") for r in range(1, repeat + 1)] for f in faults}
base = median(run[0]["mean_speed_mps"] for run in rows["none"]) if "none" in rows else None
vehicles = rows[faults[0]][0][0]["vehicles"]
print(f"congestion control {congestion}; {vehicles} vehicles; {repeat} runs per fault, medians\n")
print("| fault | mean speed (range) | cost | steps uncommanded | crossings | contacts (avoidable) "
      "| expiries | recovery (slowest) | stalled | longest without a command |")
print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
for fault, runs in rows.items():
    speeds = [r[0]["mean_speed_mps"] for r in runs]
    speed = median(speeds)
    cost = "" if base is None or fault == "none" else f"{100 * (1 - speed / base):.1f} %"
    recoveries = [x for r in runs for x in r[1]]
    recovery = "" if not recoveries else f"{median(recoveries):.0f} ms ({max(recoveries):.0f} ms)"
    collisions = sum(r[0]["collisions"] for r in runs)
    avoidable = sum(r[0]["contacts_avoidable"] for r in runs)
    print(f"| {fault} | {speed:.2f} m/s ({min(speeds):.2f} to {max(speeds):.2f}) | {cost} "
          f"| {100 * median(r[4] for r in runs):.2f} % "
          f"| {median(r[0]['crossings'] for r in runs):.0f} | {collisions} ({avoidable}) "
          f"| {median(r[0]['command_expiries'] for r in runs):.0f} | {recovery} "
          f"| {sum(r[2] for r in runs)} | {max(r[3] for r in runs) / 1000:.1f} s |")
PY
