# Sourced by deploy/local/containers.sh, kube-play.sh and study-containers.sh: podman set
# up for this machine, and the images they run. Expects `root` (the repository) and
# `work` (a scratch folder the caller removes); defines `base`, `router_image` and
# `image_of`.
#
#   podman_setup                 install podman, runc, debootstrap and podman-compose if
#                                missing; this run's containers.conf
#   base_image                   debian:bookworm-slim, made with debootstrap once
#   router_image_from ZENOHD     the Zenoh router's image from that zenohd (1.10.2)
#   service_image NAME BIN_DIR   crosswalk/NAME:0.1.0 from deploy/docker/NAME.Dockerfile,
#                                BINARIES=prebuilt, the binary of BIN_DIR without its
#                                debug info

base=docker.io/library/debian:bookworm-slim
router_image=localhost/crosswalk-local/zenoh:1.10.2
declare -A image_of=([controller]=crosswalk/controller:0.1.0 [fleet-sim]=crosswalk/fleet-sim:0.1.0)

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

podman_setup() {
    if ! { command -v podman && command -v runc && command -v debootstrap; } > /dev/null; then
        echo "== installing podman, runc and debootstrap (Debian's)" >&2
        apt_install() { as_root env DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=300 install -y -qq podman runc debootstrap > /dev/null; }
        apt_install || { as_root apt-get update -qq > /dev/null && apt_install; }
    fi
    if ! command -v podman-compose > /dev/null; then
        python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore podman-compose==1.6.0
    fi
    # This run's engine settings only, not the machine's: crun (Debian's default) refuses
    # hybrid cgroup hierarchies, and the default ulimits cannot be raised in some
    # sandboxes.
    cat > "$work/containers.conf" <<'CONF'
[containers]
default_ulimits = []
[engine]
runtime = "runc"
cgroup_manager = "cgroupfs"
events_logger = "file"
CONF
    export CONTAINERS_CONF="$work/containers.conf"
}

base_image() {
    podman image exists "$base" && return 0
    echo "== making $base with debootstrap --variant=minbase bookworm" >&2
    local rootfs="$work/rootfs"
    as_root debootstrap --variant=minbase bookworm "$rootfs" http://deb.debian.org/debian > "$work/debootstrap.log" 2>&1 \
        || { tail -20 "$work/debootstrap.log" >&2; return 1; }
    # What debian:bookworm-slim leaves out too: the downloaded packages, the package
    # lists, documentation and translations.
    as_root rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/* \
        "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/locale/* "$rootfs"/usr/share/info/*
    as_root tar -C "$rootfs" -c . | podman import - "$base" > /dev/null
    as_root rm -rf "$rootfs"
}

router_image_from() {
    local zenohd=$1
    "$zenohd" --version 2> /dev/null | grep -q "v1.10.2" || { echo "$zenohd is not zenohd 1.10.2" >&2; return 2; }
    mkdir -p "$work/ctx-zenoh"
    cp "$zenohd" "$work/ctx-zenoh/zenohd"
    echo "== building $router_image from $zenohd" >&2
    podman build --quiet --pull=never -f "$root/deploy/local/zenohd.Dockerfile" -t "$router_image" "$work/ctx-zenoh" > /dev/null
}

service_image() {
    local name=$1 bin_dir=$2
    local bin="crosswalk-$name" ctx="$work/ctx-$name"
    [ -x "$bin_dir/$bin" ] || { echo "$bin_dir/$bin: not built (cargo build --release)" >&2; return 2; }
    "$root/deploy/docker/split-debuginfo.sh" "$bin_dir/$bin" "$ctx/bin/$bin" "$ctx/debug/$bin.debug"
    echo "== building ${image_of[$name]} (BINARIES=prebuilt, from $bin_dir/$bin)" >&2
    # The docker format: OCI images have no HEALTHCHECK, and the controller's is tested.
    podman build --quiet --pull=never --format docker --build-arg BINARIES=prebuilt \
        -f "$root/deploy/docker/$name.Dockerfile" -t "${image_of[$name]}" "$ctx" > /dev/null
}

# --- what containers.sh and kube-play.sh share ---------------------------------------------
#
#   load_test_args "$@"          --bin-dir, --zenohd, --vehicles, --duration, --report
#                                (and --help: the calling script's header) into bin_dir,
#                                zenohd, vehicles, duration and report
#   load_test_images             the base, router and both service images
#   fail MESSAGE                 a failed check, kept for the report and the exit code
#   check_acl ENDPOINT           deploy/local/acl_probe.py against the router: sets acl
#   finish_report JSON           the report (the caller's fields, then the ACL and the
#                                failures) to --report and stdout; exit 1 if any failed

load_test_args() {
    bin_dir="$root/target/release"
    zenohd=""
    vehicles=200
    duration=60
    report=""
    local usage="usage: $0 [--bin-dir DIR] [--zenohd FILE] [--vehicles N] [--duration S] [--report FILE]"
    while [ $# -gt 0 ]; do
        case "$1" in
            --bin-dir) bin_dir=$(cd "$2" && pwd); shift 2 ;;
            --zenohd) zenohd=$2; shift 2 ;;
            --vehicles) vehicles=$2; shift 2 ;;
            --duration) duration=$2; shift 2 ;;
            --report) report=$2; shift 2 ;;
            -h | --help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
            *) echo "$usage" >&2; exit 2 ;;
        esac
    done
    case "$vehicles$duration" in *[!0-9]*) echo "--vehicles and --duration are whole numbers" >&2; exit 2 ;; esac
    local bin
    for bin in crosswalk-controller crosswalk-fleet-sim; do
        [ -x "$bin_dir/$bin" ] || { echo "$bin_dir/$bin: not built (cargo build --release)" >&2; exit 2; }
    done
}

load_test_images() {
    base_image
    if [ -z "$zenohd" ]; then
        "$root/deploy/local/install-zenohd.sh" > /dev/null
        zenohd="${CARGO_HOME:-$HOME/.cargo}/bin/zenohd"
    fi
    router_image_from "$zenohd"
    service_image controller "$bin_dir"
    service_image fleet-sim "$bin_dir"
    "$root/deploy/compose/make-secrets.sh" > /dev/null
}

fail() { echo "$1" >> "$work/failures"; echo "FAILED: $1" >&2; }

# A client without credentials refused, none of a rogue's commands heard, every one of
# its perceptions heard.
check_acl() {
    acl=$(timeout 120 python3 "$root/deploy/local/acl_probe.py" "$1" "$root/deploy/compose/secrets") \
        || { fail "the ACL probe could not run"; acl='{}'; return 0; }
    python3 -c '
import json, sys
a = json.loads(sys.argv[1])
sys.exit(0 if a.get("anonymous_refused") and a.get("rogue_commands_heard") == 0 and a.get("perceptions_heard") == a.get("sent") else 1)
' "$acl" || fail "the router's access control: $acl (want the anonymous client refused, none of the rogue's commands heard and all its perceptions)"
}

finish_report() {
    touch "$work/failures"
    python3 - "$1" "$acl" "$report" "$work/failures" <<'PY'
import json, os, sys
fields, acl, path, failures = sys.argv[1:]
result = json.loads(fields)
result["acl"] = json.loads(acl)
result["failures"] = open(failures).read().splitlines()
text = json.dumps(result, indent=2)
if path:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    open(path, "w").write(text + "\n")
print(text)
PY
    if [ -s "$work/failures" ]; then
        sed 's/^/FAILED: /' "$work/failures" >&2
        exit 1
    fi
    echo "== every check passed"
}
