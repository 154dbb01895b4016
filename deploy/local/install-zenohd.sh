#!/usr/bin/env bash
# Installs the Zenoh router (zenohd 1.10.2, the version the services' zenoh crate speaks) into
# ~/.cargo/bin, the one place the netns topology test and the README look for it. Reuses a
# zenohd of that version already on PATH or in ~/.cargo/bin, so a second run costs nothing.
set -euo pipefail

want="1.10.2"
cargo_bin="${CARGO_HOME:-$HOME/.cargo}/bin"

has_wanted_version() {
    local candidate="$1"
    [ -x "$candidate" ] && "$candidate" --version 2>/dev/null | grep -q "v${want}"
}

for candidate in "${ZENOHD:-}" "$(command -v zenohd 2>/dev/null || true)" "$cargo_bin/zenohd"; do
    if [ -n "$candidate" ] && has_wanted_version "$candidate"; then
        echo "zenohd ${want} already installed: $candidate"
        exit 0
    fi
done

echo "installing zenohd ${want} with cargo (a few minutes on 2 cores)"
# A debug build without debug info: the router only carries a test's few hundred messages a
# second, and it builds in a fraction of a release build's time. Only the links and the
# authentication the deployment's router.json5 uses (TCP, TLS, user and password): the
# QUIC, WebSocket, UDP, Unix-socket, compression and public-key parts would only lengthen
# the build.
CARGO_PROFILE_DEV_DEBUG=0 cargo install zenohd --version "$want" --locked --debug \
    --no-default-features --features zenoh/auth_usrpwd,zenoh/transport_tcp,zenoh/transport_tls \
    --root "${CARGO_HOME:-$HOME/.cargo}"
has_wanted_version "$cargo_bin/zenohd"
echo "zenohd ${want} installed: $cargo_bin/zenohd"
