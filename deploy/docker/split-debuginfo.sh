#!/bin/sh
# split-debuginfo.sh BINARY STRIPPED DEBUG
#
# Copies BINARY to STRIPPED without its DWARF debug info, and writes that info to DEBUG,
# which STRIPPED names (.gnu_debuglink, with a checksum): the image ships the small
# binary, and a crash's addresses are read later with `gdb` or `addr2line -e DEBUG`.
# The symbol table stays in STRIPPED, so a panic's backtrace names its functions even
# without DEBUG. Used by the Dockerfiles' build stage and by deploy/local/containers.sh.
set -eu
[ $# -eq 3 ] || { echo "usage: $0 BINARY STRIPPED DEBUG" >&2; exit 2; }
binary=$1 stripped=$2 debug=$3
mkdir -p "$(dirname "$stripped")" "$(dirname "$debug")"
objcopy --only-keep-debug "$binary" "$debug"
objcopy --strip-debug --add-gnu-debuglink="$debug" "$binary" "$stripped"
chmod 0755 "$stripped"
chmod 0644 "$debug"
