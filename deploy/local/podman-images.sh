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
