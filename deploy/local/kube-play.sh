#!/usr/bin/env bash
# deploy/local/kube-play.sh [--bin-dir DIR] [--zenohd FILE] [--vehicles N] [--duration S] [--report FILE]
#
# The Kubernetes deployment (deploy/kustomization.yaml: the router, both controller
# shards, the bench Job) played by podman's `podman kube play`, with the same images and
# checks as deploy/local/containers.sh. What podman 4.3 plays as written: the
# Deployments, their security contexts, init containers, ConfigMap volumes and the
# ConfigMaps themselves (made here from deploy/zenoh/ as the kustomization's
# configMapGenerator makes them). What it does not, and what stands in:
#   - a Service: each Deployment's pod joins the network under its Service's name
#     (`--network NET:alias=NAME`), so `tcp/zenoh-router:7447` and
#     `http://controller-a:8080` resolve as in a cluster;
#   - a Job: the bench Job's pod template is played as a Pod, which is what a Job runs;
#   - a Secret volume (4.3 crashes on one): a folder holding exactly the volume's items,
#     made from deploy/compose/make-secrets.sh's files, mounted where the Secret would be;
#   - probes: podman runs none without systemd, so the script asks each readinessProbe's
#     URL or port itself until it answers, as the kubelet would;
#   - containerPort: podman 4.3 publishes each on the host, which a cluster does not
#     (the two controllers' 8080 would collide); the copy leaves them out, and the pods
#     are reached at their addresses on the network.
# Then it checks that both controllers are ready and apply their own vehicles'
# perceptions, run as uid 10001, that the router refuses an anonymous client and a
# rogue publisher, and that the bench's report comes out; --report FILE gets the JSON.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)

# shellcheck source=deploy/local/podman-images.sh
source "$root/deploy/local/podman-images.sh"
load_test_args "$@"
work=$(mktemp -d /tmp/crosswalk-kube.XXXXXX)
podman_setup
net="crosswalk-kube-$$"
cleanup() {
    for file in "$work"/play-*.yaml; do
        [ -f "$file" ] && podman kube down "$file" > /dev/null 2>&1
    done
    podman network rm -f "$net" > /dev/null 2>&1 || true
    rm -rf "$work"
}
trap cleanup EXIT
echo "== $(podman --version): podman kube play"

load_test_images

# One file per workload, in the order they start, each with the ConfigMaps it mounts;
# plays.tsv: file, the Service name its pod joins the network as (or -), the pod's name,
# and its readiness probe (http PORT PATH, tcp PORT, or -).
python3 - "$root" "$work" "$router_image" "$vehicles" "$duration" <<'EOF'
import base64, os, sys, yaml
root, work, router_image, vehicles, duration = sys.argv[1:]
deploy = os.path.join(root, "deploy")
kustomization = yaml.safe_load(open(os.path.join(deploy, "kustomization.yaml")))
config_maps = {}
for generator in kustomization.get("configMapGenerator", []):
    data = {}
    for entry in generator["files"]:
        key, _, path = entry.partition("=") if "=" in entry else (os.path.basename(entry), "", entry)
        data[key] = open(os.path.join(deploy, path)).read()
    config_maps[generator["name"]] = {"apiVersion": "v1", "kind": "ConfigMap",
                                      "metadata": {"name": generator["name"]}, "data": data}
docs = [d for r in kustomization["resources"] for d in yaml.safe_load_all(open(os.path.join(deploy, r))) if d]
services = [d for d in docs if d["kind"] == "Service"]
secrets = os.path.join(deploy, "compose", "secrets")
plays = []

def service_for(labels):
    for s in services:
        if all(labels.get(k) == v for k, v in s["spec"]["selector"].items()):
            return s["metadata"]["name"]
    return "-"

def probe(container):
    p = container.get("readinessProbe") or {}
    if "httpGet" in p:
        return f"http {p['httpGet']['port']} {p['httpGet']['path']}"
    if "tcpSocket" in p:
        return f"tcp {p['tcpSocket']['port']}"
    return "-"

for doc in docs:
    kind, name = doc["kind"], doc["metadata"]["name"]
    if kind not in ("Deployment", "Job"):
        continue
    template = doc["spec"]["template"]
    spec = template["spec"]
    for c in spec.get("initContainers", []) + spec["containers"]:
        if c["image"].startswith("eclipse/zenoh:"):
            c["image"] = router_image
        # Podman 4.3 publishes every containerPort on the host, which a cluster does
        # not (and two pods' 8080 would collide): the pods are reached on the network.
        c.pop("ports", None)
        if kind == "Job" and c["name"] == "fleet-sim":
            args = c["args"]
            for flag, value in (("--vehicles", vehicles), ("--duration", duration)):
                args[args.index(flag) + 1] = value
    mounted = []
    for volume in spec.get("volumes", []):
        if "secret" in volume:
            secret = volume.pop("secret")
            folder = os.path.join(work, f"secret-{name}-{volume['name']}")
            os.makedirs(folder, exist_ok=True)
            for item in secret["items"]:
                with open(os.path.join(folder, item["path"]), "w") as f:
                    f.write(open(os.path.join(secrets, item["key"])).read())
            volume["hostPath"] = {"path": folder, "type": "Directory"}
        if "configMap" in volume:
            mounted.append(config_maps[volume["configMap"]["name"]])
    if kind == "Job":
        workload = {"apiVersion": "v1", "kind": "Pod",
                    "metadata": {"name": name, "labels": template["metadata"].get("labels", {})},
                    "spec": spec}
        pod = name
    else:
        workload = {k: v for k, v in doc.items()}
        workload["metadata"] = {k: v for k, v in doc["metadata"].items() if k != "namespace"}
        pod = f"{name}-pod-0"
    path = os.path.join(work, f"play-{len(plays)}-{name}.yaml")
    yaml.safe_dump_all(mounted + [workload], open(path, "w"), sort_keys=False)
    plays.append((path, service_for(template["metadata"].get("labels", {})), pod, kind,
                  probe(spec["containers"][0])))
with open(os.path.join(work, "plays.tsv"), "w") as f:
    for play in plays:
        f.write("\t".join(play) + "\n")
EOF
podman network create "$net" > /dev/null

pod_ip() { podman inspect --format "{{(index .NetworkSettings.Networks \"$net\").IPAddress}}" "$(podman pod inspect --format '{{.InfraContainerID}}' "$1")"; }
# A readiness probe, asked from the host until it answers or 120 s pass.
ready() {
    local pod=$1 kind=$2 port=$3 path=${4:-} ip deadline=$((SECONDS + 120))
    ip=$(pod_ip "$pod")
    while [ $SECONDS -lt $deadline ]; do
        case "$kind" in
            http) curl -fsS -o /dev/null --max-time 3 "http://$ip:$port$path" 2> /dev/null && return 0 ;;
            tcp) (exec 3<> "/dev/tcp/$ip/$port") 2> /dev/null && return 0 ;;
        esac
        sleep 2
    done
    return 1
}
declare -A readiness
bench_pod=""
while IFS=$'\t' read -r file service pod kind probe; do
    network="$net"
    [ "$service" != - ] && network="$net:alias=$service"
    echo "== kube play $(basename "$file") (pod $pod, Service ${service})"
    podman kube play --network "$network" "$file" > "$work/play.log" 2>&1 \
        || { cat "$work/play.log" >&2; fail "podman kube play $(basename "$file") failed"; continue; }
    if [ "$kind" = Job ]; then
        bench_pod=$pod
        continue
    fi
    if [ "$probe" != - ]; then
        # shellcheck disable=SC2086
        if ready "$pod" $probe; then readiness[$pod]=ready; else readiness[$pod]=unready; fail "$pod: its readiness probe ($probe) did not pass in 120 s"; fi
    fi
done < "$work/plays.tsv"

[ -n "$bench_pod" ] || { fail "no Job to run"; }
bench="$work/bench.json"
echo '{}' > "$bench"
if [ -n "$bench_pod" ]; then
    echo "== bench: $vehicles vehicles at 50 Hz for $duration s"
    # The Job's own deadline (activeDeadlineSeconds: 600) bounds it as in a cluster.
    code=$(timeout 600 podman wait "$bench_pod-fleet-sim" || echo "no exit in 600 s")
    podman logs "$bench_pod-fleet-sim" > "$bench" 2> "$work/bench.err" || true
    [ "$code" = 0 ] || { tail -20 "$work/bench.err" >&2; fail "the bench exited with $code"; }
    python3 -c 'import json, sys; json.load(open(sys.argv[1]))' "$bench" 2> /dev/null \
        || { fail "the bench printed no JSON report"; echo '{}' > "$bench"; }
fi

declare -A applied uid_of
for shard in controller-a controller-b; do
    pod="$shard-pod-0"
    applied[$shard]=$(curl -fsS "http://$(pod_ip "$pod"):8080/metrics" | awk '$1 == "crosswalk_perceptions_applied_total" { print $2 }' || true)
    [ "${applied[$shard]:-0}" -gt 0 ] || fail "$shard applied no perception of its vehicles"
    uid_of[$shard]=$(podman exec "$pod-controller" id -u 2> /dev/null || echo "?")
    [ "${uid_of[$shard]}" = 10001 ] || fail "$shard runs as uid ${uid_of[$shard]}, not the pod's runAsUser 10001"
done
uid_of[zenoh-router]=$(podman exec zenoh-router-pod-0-zenohd sh -c 'id -u' 2> /dev/null || echo "?")
[ "${uid_of[zenoh-router]}" = 10001 ] || fail "the router runs as uid ${uid_of[zenoh-router]}, not the pod's runAsUser 10001"
check_acl "tcp/$(pod_ip zenoh-router-pod-0):7447"
fields=$(python3 - "$bench" <<EOF
import json, sys
print(json.dumps({
    "bench": json.load(open(sys.argv[1])),
    "readiness": {"controller-a": "${readiness[controller-a-pod-0]:-}", "controller-b": "${readiness[controller-b-pod-0]:-}",
                  "zenoh-router": "${readiness[zenoh-router-pod-0]:-}"},
    "perceptions_applied": {"controller-a": int("${applied[controller-a]:-0}" or 0), "controller-b": int("${applied[controller-b]:-0}" or 0)},
    "users": {"controller-a": "${uid_of[controller-a]}", "controller-b": "${uid_of[controller-b]}", "zenoh-router": "${uid_of[zenoh-router]}"},
}))
EOF
)
finish_report "$fields"
