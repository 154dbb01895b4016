#!/usr/bin/env bash
# What a fleet's identities cost the Zenoh router (not in CI): for each fleet size, a
# registry with that many vehicles on their own identities (and, for comparison, the
# same fleet behind one gateway with one prefix), the router's configuration made from
# it by `crosswalk-controller acl`, and `zenohd` started with it on loopback. Measured:
#   - the configuration's size and its rules;
#   - the router's start (from exec until a session is open, the measuring script's own
#     start included) and its resident memory once up;
#   - opening a session as the registry's last vehicle (user/password, then the access
#     control's subject lookup), median of OPENS sequential opens;
#   - a vehicle's perceptions through the router to a monitor (each put checked against
#     the vehicle's grants on the way in and the monitor's on the way out), puts a
#     second over PUTS puts.
# Results in OUT_DIR/acl-scale.json and a table in OUT_DIR/summary.md.
#
#   deploy/local/acl-scale.sh [OUT_DIR]      (default: results/acl-scale)
#
# Environment: SIZES (default "0 1000 5000"), OPENS (20), PUTS (20000). Needs zenohd
# 1.10.2 (deploy/local/install-zenohd.sh) and python3 with eclipse-zenoh
# (deploy/local/install-test-tools.sh).
set -euo pipefail

out=${1:-results/acl-scale}
sizes=${SIZES:-0 1000 5000}
opens=${OPENS:-20}
puts=${PUTS:-20000}
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"

command -v zenohd > /dev/null || { echo "acl-scale.sh needs zenohd (deploy/local/install-zenohd.sh)" >&2; exit 2; }
python3 -c 'import zenoh' 2> /dev/null || { echo "acl-scale.sh needs python3 with eclipse-zenoh (deploy/local/install-test-tools.sh)" >&2; exit 2; }

# shellcheck source=common.sh
. "$root/deploy/local/common.sh"
build_release_services

mkdir -p "$out"
work=$(mktemp -d)
router_pid=
cleanup() {
    if [ -n "$router_pid" ]; then kill "$router_pid" 2>/dev/null || true; fi
    rm -rf "$work"
}
trap cleanup EXIT

results=()
for layout in vehicles gateway; do
    for size in $sizes; do
        if [ "$layout" = gateway ] && [ "$size" = 0 ]; then continue; fi
        port=$(free_port)
        fleet=$work/fleet-$layout-$size.toml
        python3 - "$layout" "$size" "$port" "$work/users" > "$fleet" <<'EOF'
import sys
layout, size, port, users = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4]
print(f'[router]\nlisten = ["tcp/127.0.0.1:{port}"]\nusers_file = "{users}"\n')
print('[[controller]]\nname = "controller"\n\n[[monitor]]\nname = "monitor"\n')
names = ["controller", "monitor"]
if layout == "vehicles":
    for i in range(size):
        print(f'[[vehicle]]\nid = "car-{i}"\n')
    names += [f"car-{i}" for i in range(size)]
else:
    print('[[gateway]]\nname = "depot"\nvehicle_prefixes = ["car-"]\n')
    names.append("depot")
with open(users, "w") as f:
    for name in names:
        f.write(f"{name}:pw-{name}-0123456789\n")
EOF
        config=$work/router-$layout-$size.json5
        "$controller" acl --fleet "$fleet" --out "$config"
        start_ns=$(date +%s%N)
        zenohd -c "$config" > "$work/zenohd-$layout-$size.log" 2>&1 &
        router_pid=$!
        if [ "$layout" = vehicles ] && [ "$size" -gt 0 ]; then last=car-$((size - 1)); user=$last; else last=car-0; user=depot; fi
        [ "$layout" = vehicles ] && [ "$size" = 0 ] && user=monitor
        result=$(python3 - "$port" "$user" "$last" "$opens" "$puts" "$start_ns" "$router_pid" <<'EOF'
import json, statistics, sys, threading, time
import zenoh
port, user, vehicle, opens, puts, start_ns, pid = sys.argv[1:8]
opens, puts, start_ns = int(opens), int(puts), int(start_ns)

def session(name):
    c = zenoh.Config()
    c.insert_json5("mode", '"client"')
    c.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("transport/auth/usrpwd/user", json.dumps(name))
    c.insert_json5("transport/auth/usrpwd/password", json.dumps(f"pw-{name}-0123456789"))
    return zenoh.open(c)

while True:
    try:
        first = session(user)
        break
    except Exception:
        time.sleep(0.02)
up_s = (time.time_ns() - start_ns) / 1e9
first.close()
rss_kb = next(int(l.split()[1]) for l in open(f"/proc/{pid}/status") if l.startswith("VmRSS"))
times = []
for _ in range(opens):
    t = time.perf_counter()
    s = session(user)
    times.append(time.perf_counter() - t)
    s.close()
if user == "monitor":
    # No vehicle in the registry: nothing may put a perception.
    print(json.dumps({"up_s": round(up_s, 3), "rss_mb": round(rss_kb / 1024, 1),
                      "open_ms_median": round(statistics.median(times) * 1e3, 2),
                      "puts_per_s": None, "delivered": 0}))
    sys.exit(0)
monitor = session("monitor")
seen = [0]
done = threading.Event()
key = f"crosswalk/v1/vehicle/{vehicle}/perception"
def count(_sample):
    seen[0] += 1
    if seen[0] == puts:
        done.set()
sub = monitor.declare_subscriber(key, count)
sender = session(user)
time.sleep(0.5)
publisher = sender.declare_publisher(key)
t = time.perf_counter()
for _ in range(puts):
    publisher.put(b"0123456789abcdef")
done.wait(60)
elapsed = time.perf_counter() - t
print(json.dumps({
    "up_s": round(up_s, 3),
    "rss_mb": round(rss_kb / 1024, 1),
    "open_ms_median": round(statistics.median(times) * 1e3, 2),
    "puts_per_s": round(seen[0] / elapsed),
    "delivered": seen[0],
}))
sender.close(); monitor.close()
EOF
        )
        kill "$router_pid"; wait "$router_pid" 2>/dev/null || true; router_pid=
        entries=$(grep -c "\"id\": " "$config" || true)
        bytes=$(wc -c < "$config")
        line="{\"layout\": \"$layout\", \"vehicles\": $size, \"config_bytes\": $bytes, \"acl_entries\": $entries, \"measured\": $result}"
        echo "$line"
        results+=("$line")
    done
done

{
    printf '[\n'
    for i in "${!results[@]}"; do
        printf '  %s%s\n' "${results[$i]}" "$([ "$i" -lt $((${#results[@]} - 1)) ] && echo ,)"
    done
    printf ']\n'
} > "$out/acl-scale.json"
python3 - "$out/acl-scale.json" > "$out/summary.md" <<'EOF'
import json, sys
rows = json.load(open(sys.argv[1]))
print("| layout | vehicles | configuration | router up after | router RSS | session open (median) | puts/s through the router |")
print("| --- | --- | --- | --- | --- | --- | --- |")
for r in rows:
    m = r["measured"]
    layout = "one identity each" if r["layout"] == "vehicles" else "one gateway, one prefix"
    rate = "" if m["puts_per_s"] is None else f"{m['puts_per_s']:,}"
    print(f"| {layout} | {r['vehicles']:,} | {r['config_bytes'] / 1e6:.2f} MB | {m['up_s']:.2f} s | {m['rss_mb']:.0f} MB | {m['open_ms_median']:.1f} ms | {rate} |")
EOF
cat "$out/summary.md"
