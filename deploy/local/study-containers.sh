#!/usr/bin/env bash
# deploy/local/study-containers.sh [--crossings C] [--shards N] [--out DIR] [--bin-dir DIR]
#
# The Kubernetes Indexed Job of deploy/k8s/study/study.yaml, run by podman on this machine:
# N containers of crosswalk/fleet-sim, each with JOB_COMPLETION_INDEX set as Kubernetes
# sets it, each running the Job's own arguments (read from the manifest; --crossings and
# --shards change the size), all writing their parts to one volume, and the merge Job's
# container beside them, waiting for the parts. Like the pods they run as uid 10001 with
# a read-only root filesystem and no capabilities. The merged study (study.csv,
# summary.json, the figures) is copied to --out (default ./study-containers), and the
# parts' and the whole run's speed printed as JSON.
#
# The image is built as deploy/local/containers.sh builds it, from the binary of
# --bin-dir (default target/release) without its debug info.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)

crossings=""
shards=""
out="$PWD/study-containers"
bin_dir="$root/target/release"
while [ $# -gt 0 ]; do
    case "$1" in
        --crossings) crossings=$2; shift 2 ;;
        --shards) shards=$2; shift 2 ;;
        --out) out=$2; shift 2 ;;
        --bin-dir) bin_dir=$(cd "$2" && pwd); shift 2 ;;
        -h | --help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "usage: $0 [--crossings C] [--shards N] [--out DIR] [--bin-dir DIR]" >&2; exit 2 ;;
    esac
done
case "$crossings$shards" in *[!0-9]*) echo "--crossings and --shards are whole numbers" >&2; exit 2 ;; esac

work=$(mktemp -d /tmp/crosswalk-study.XXXXXX)
# shellcheck source=deploy/local/podman-images.sh
source "$root/deploy/local/podman-images.sh"
podman_setup
image=${image_of[fleet-sim]}
volume="crosswalk-study-$$"
cleanup() {
    podman rm -f $(podman ps -aq --filter "label=crosswalk-study=$volume") > /dev/null 2>&1 || true
    podman volume rm -f "$volume" > /dev/null 2>&1 || true
    rm -rf "$work"
}
trap cleanup EXIT
base_image
service_image fleet-sim "$bin_dir"

# The two Jobs' arguments, completions and volume mount, from the manifest itself.
python3 - "$root/deploy/k8s/study/study.yaml" "$work" "$crossings" "$shards" <<'EOF'
import sys, yaml
manifest, work, crossings, shards = sys.argv[1:]
jobs = {d["metadata"]["name"]: d for d in yaml.safe_load_all(open(manifest)) if d and d["kind"] == "Job"}
parts, merge = jobs["fleet-sim-study"], jobs["fleet-sim-study-merge"]
def container(job):
    return job["spec"]["template"]["spec"]["containers"][0]
part_args = [str(a) for a in container(parts)["args"]]
merge_args = [str(a) for a in container(merge)["args"]]
completions = str(parts["spec"]["completions"])
if crossings:
    part_args[part_args.index("--crossings") + 1] = crossings
if shards:
    part_args[part_args.index("--shards") + 1] = shards
    completions = shards
mount = container(parts)["volumeMounts"][0]["mountPath"]
assert mount == container(merge)["volumeMounts"][0]["mountPath"], "the Jobs mount the claim apart"
open(f"{work}/part.args", "w").write("\n".join(part_args) + "\n")
open(f"{work}/merge.args", "w").write("\n".join(merge_args) + "\n")
open(f"{work}/completions", "w").write(completions + "\n")
open(f"{work}/mount", "w").write(mount + "\n")
EOF
mapfile -t part_args < "$work/part.args"
mapfile -t merge_args < "$work/merge.args"
completions=$(cat "$work/completions")
mount=$(cat "$work/mount")
podman volume create "$volume" > /dev/null
# As the pods' security contexts: uid 10001, read-only root, no capabilities; the
# volume owned by that user (`:U`, what fsGroup does for the claim).
pod() {
    podman run -d --label "crosswalk-study=$volume" --user 10001:10001 --read-only \
        --cap-drop ALL --security-opt no-new-privileges --no-healthcheck \
        -v "$volume:$mount:U" "$@"
}
started=$(date +%s.%N)
merge_id=$(pod "$image" "${merge_args[@]}")
part_ids=()
for ((k = 0; k < completions; k++)); do
    part_ids+=("$(pod -e "JOB_COMPLETION_INDEX=$k" "$image" "${part_args[@]}")")
done
echo "== $completions parts and the merge running ($(printf '%s ' "${part_args[@]}"))" >&2
failed=0
for ((k = 0; k < completions; k++)); do
    code=$(podman wait "${part_ids[$k]}")
    podman logs "${part_ids[$k]}" 2> /dev/null > "$work/part-$k.json" || true
    [ "$code" = 0 ] || { echo "part $k exited with $code:" >&2; podman logs "${part_ids[$k]}" >&2; failed=1; }
done
parts_done=$(date +%s.%N)
code=$(podman wait "$merge_id")
finished=$(date +%s.%N)
podman logs "$merge_id" 2> /dev/null > "$work/merge.json" || true
[ "$code" = 0 ] || { echo "the merge exited with $code:" >&2; podman logs "$merge_id" >&2; failed=1; }
[ "$failed" = 0 ] || exit 1

# The merged study, out of the volume.
merged_dir=$(python3 -c 'import sys; a = sys.argv[1:]; print(a[a.index("--out") + 1])' "${merge_args[@]}")
mkdir -p "$out"
copier=$(podman create --user 10001:10001 -v "$volume:$mount" "$image")
podman cp "$copier:$merged_dir/." "$out/" > /dev/null
podman rm -f "$copier" > /dev/null
python3 - "$work" "$completions" "$started" "$parts_done" "$finished" <<'EOF'
import json, sys
work, completions, started, parts_done, finished = sys.argv[1], int(sys.argv[2]), *map(float, sys.argv[3:])
parts = [json.load(open(f"{work}/part-{k}.json")) for k in range(completions)]
total = sum(p["crossings"] for p in parts)
print(json.dumps({
    "parts": [{"shard": p["shard"], "crossings": p["crossings"], "crossings_per_s": round(p["crossings_per_s"])} for p in parts],
    "crossings": total,
    "parts_wall_s": round(parts_done - started, 2),
    "crossings_per_s": round(total / (parts_done - started)),
    "merge_after_parts_s": round(finished - parts_done, 2),
}, indent=2))
EOF
echo "== merged study in $out" >&2
