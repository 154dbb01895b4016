#!/usr/bin/env bash
# Generates the Zenoh passwords for the compose (and Kubernetes) deployment:
#
#   deploy/compose/make-secrets.sh [--force]
#
# writes, under deploy/compose/secrets/ (git-ignored, never committed), a password for
# each identity of the fleet registry (deploy/zenoh/fleet.toml):
#   zenoh-controller-password   the controllers' (user `controller`)
#   zenoh-monitor-password      the monitor's, which reads everything and puts nothing
#   zenoh-simulator-password    the fleet simulator's (a gateway)
#   zenoh-car-1-password, zenoh-car-2-password
#                               the registry's example vehicles, each its own
#   zenoh-users                 the router's dictionary: one `user:password` a line
# Adding an identity to the registry means adding it to `users` below.
#
# Existing secrets are kept (so running containers and a Kubernetes Secret made from them
# stay valid) unless --force is given, which replaces them all together.
set -euo pipefail

force=false
case "${1:-}" in
    "") ;;
    --force) force=true ;;
    -h | --help)
        sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'
        exit 0
        ;;
    *)
        echo "usage: $0 [--force]" >&2
        exit 2
        ;;
esac

dir=$(cd "$(dirname "$0")" && pwd)/secrets
users=(controller monitor simulator car-1 car-2)
files=("$dir/zenoh-users")
for user in "${users[@]}"; do
    files+=("$dir/zenoh-$user-password")
done

if ! $force; then
    existing=()
    for file in "${files[@]}"; do
        if [ -e "$file" ]; then existing+=("$file"); fi
    done
    if [ "${#existing[@]}" -eq "${#files[@]}" ]; then
        echo "secrets already in $dir (kept; --force replaces them)"
        exit 0
    fi
    if [ "${#existing[@]}" -gt 0 ]; then
        printf 'some secrets exist and some do not; not overwriting:\n' >&2
        printf '  %s\n' "${existing[@]}" >&2
        echo "remove them or run with --force to replace all of them" >&2
        exit 1
    fi
fi

# The directory is the host's protection (0700). The files are 0644 because compose
# bind-mounts a secret file as it is on the host, and the controller and simulator run
# as uid 10001 in their containers, not as the user who ran this script.
umask 077
mkdir -p "$dir"
chmod 0700 "$dir"

password() {
    # 32 characters of [A-Za-z0-9] from /dev/urandom: no `:` (the dictionary's separator)
    # and nothing a shell or YAML would mangle.
    local pw=
    while [ "${#pw}" -lt 32 ]; do
        pw+=$(head -c 48 /dev/urandom | base64 | tr -d '/+=\n')
    done
    printf '%s' "${pw:0:32}"
}

tmp=$(mktemp -d "$dir/.new.XXXXXX")
trap 'rm -rf "$tmp"' EXIT
: >"$tmp/zenoh-users"
for user in "${users[@]}"; do
    pw=$(password)
    printf '%s' "$pw" >"$tmp/zenoh-$user-password"
    printf '%s:%s\n' "$user" "$pw" >>"$tmp/zenoh-users"
done
chmod 0644 "$tmp"/*
# Move the whole set into place only once it is complete.
for file in "${files[@]}"; do
    mv -f "$tmp/$(basename "$file")" "$file"
done
echo "wrote ${#files[@]} secrets to $dir"
