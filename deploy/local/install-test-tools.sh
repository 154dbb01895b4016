#!/usr/bin/env bash
# What `cargo test --workspace` needs beyond the Rust toolchain, installed or reused:
#   - the Zenoh router, zenohd 1.10.2, for the deployment topology test
#     (deploy/local/install-zenohd.sh);
#   - from PyPI (tests/python/requirements.txt): rosbags, which checks the ROS 2 type
#     hashes and CDR against an implementation written apart from this project;
#     eclipse-zenoh, which plays a ROS 2 node on the bus; protobuf and grpcio-tools, which
#     run the documented Python client; schemathesis, which fuzzes the operator API
#     against its OpenAPI document; numpy, for the study's NumPy peer;
#   - iptables (Debian's package, where apt-get is there and we are root), whose random
#     drops the topology test puts on a controller's link;
#   - NetfilterQueue from PyPI, built on Debian's libnetfilter-queue-dev, with which
#     tests/python/delay_queue.py gives that link latency and jitter;
#   - Chromium and ChromeDriver (Debian's chromium and chromium-driver), in which the
#     console's browser test (tests/tests/console_browser.rs) runs;
#   - podman, runc and debootstrap (Debian's), with which deploy/local/containers.sh
#     builds the images and runs the compose file for tests/tests/containers.rs;
#   - patch (Debian's), with which a test applies deploy/zenoh-patch/ to Zenoh's source.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)

command -v python3 > /dev/null || { echo "python3 is needed for the ROS 2 tests" >&2; exit 2; }
python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore \
    -r "$root/tests/python/requirements.txt"
python3 -c "import rosbags, zenoh, google.protobuf, grpc_tools, schemathesis" \
    && echo "rosbags, eclipse-zenoh, protobuf, grpcio-tools and schemathesis installed"
# Without it the network-fault test says so and passes without running, so a machine
# whose package mirror cannot be reached still runs everything else.
if ! command -v iptables > /dev/null && command -v apt-get > /dev/null && [ "$(id -u)" = 0 ]; then
    install_iptables() { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iptables > /dev/null; }
    install_iptables || { apt-get update -qq > /dev/null && install_iptables; } \
        || echo "iptables could not be installed: the network-fault test will not run" >&2
fi
if command -v iptables > /dev/null; then echo "iptables $(iptables -V | cut -d' ' -f2)"; fi
if ! command -v patch > /dev/null && command -v apt-get > /dev/null && [ "$(id -u)" = 0 ]; then
    install_patch() { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq patch > /dev/null; }
    install_patch || { apt-get update -qq > /dev/null && install_patch; } \
        || echo "patch could not be installed: the Zenoh patches' test will fail" >&2
fi
# Likewise: without it the fault test runs without its latency fault, and says so.
if ! python3 -c "import netfilterqueue" 2> /dev/null; then
    if [ ! -e /usr/include/libnetfilter_queue/libnetfilter_queue.h ] \
        && command -v apt-get > /dev/null && [ "$(id -u)" = 0 ]; then
        install_nfq() { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libnetfilter-queue-dev > /dev/null 2>&1; }
        install_nfq || { apt-get update -qq > /dev/null && install_nfq; } || true
    fi
    python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore \
        NetfilterQueue==1.1.0 \
        || echo "NetfilterQueue could not be installed: the fault test will run without latency" >&2
fi
if python3 -c "import netfilterqueue" 2> /dev/null; then echo "NetfilterQueue installed"; fi
# The browser test fails without them: the console is only shown to work in a browser.
if ! { command -v chromium && command -v chromedriver; } > /dev/null; then
    if command -v apt-get > /dev/null && [ "$(id -u)" = 0 ]; then
        install_chromium() { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium chromium-driver > /dev/null 2>&1; }
        install_chromium || { apt-get update -qq > /dev/null && install_chromium; } \
            || { echo "chromium and chromium-driver could not be installed" >&2; exit 1; }
    else
        echo "install chromium and chromedriver (Debian: apt-get install chromium chromium-driver)" >&2
        exit 1
    fi
fi
chromedriver --version
# The containers test fails without them: the images are only shown to work by running.
if ! { command -v podman && command -v runc && command -v debootstrap; } > /dev/null; then
    if command -v apt-get > /dev/null && [ "$(id -u)" = 0 ]; then
        install_podman() { DEBIAN_FRONTEND=noninteractive apt-get install -y -qq podman runc debootstrap > /dev/null 2>&1; }
        install_podman || { apt-get update -qq > /dev/null && install_podman; } \
            || { echo "podman, runc and debootstrap could not be installed" >&2; exit 1; }
    else
        echo "install podman, runc and debootstrap (Debian: apt-get install podman runc debootstrap)" >&2
        exit 1
    fi
fi
podman --version
"$root/deploy/local/install-zenohd.sh"
