#!/usr/bin/env bash
# What `cargo test --workspace` needs beyond the Rust toolchain, installed or reused:
#   - the Zenoh router, zenohd 1.10.2, for the deployment topology test
#     (deploy/local/install-zenohd.sh);
#   - from PyPI (tests/python/requirements.txt): rosbags, which checks the ROS 2 type
#     hashes and CDR against an implementation written apart from this project;
#     eclipse-zenoh, which plays a ROS 2 node on the bus; protobuf and grpcio-tools, which
#     run the documented Python client;
#   - iptables (Debian's package, where apt-get is there and we are root), whose random
#     drops the topology test puts on a controller's link.
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)

command -v python3 > /dev/null || { echo "python3 is needed for the ROS 2 tests" >&2; exit 2; }
python3 -m pip install --quiet --disable-pip-version-check --root-user-action=ignore \
    -r "$root/tests/python/requirements.txt"
python3 -c "import rosbags, zenoh, google.protobuf, grpc_tools" \
    && echo "rosbags, eclipse-zenoh, protobuf and grpcio-tools installed"
if ! command -v iptables > /dev/null && command -v apt-get > /dev/null && [ "$(id -u)" = 0 ]; then
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iptables > /dev/null \
        || { apt-get update -qq > /dev/null && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq iptables > /dev/null; }
fi
command -v iptables > /dev/null && echo "iptables $(iptables -V | cut -d' ' -f2)"
"$root/deploy/local/install-zenohd.sh"
