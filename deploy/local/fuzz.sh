#!/usr/bin/env bash
# Runs every cargo-fuzz target (fuzz/) for SECONDS each (default 600), two at a time,
# each from its committed seeds plus its working corpus, and prints a line per target:
# executions, executions per second, corpus size, coverage and findings. Exits 1 if any
# target found a failing input (left in fuzz/artifacts/<target>/).
#
#   deploy/local/fuzz.sh [SECONDS]
#
# Needs cargo-fuzz (`cargo install cargo-fuzz --locked`). cargo-fuzz passes the compiler
# -Z flags, which the stable toolchain takes with RUSTC_BOOTSTRAP=1.
set -euo pipefail

root=$(cd "$(dirname "$0")/../.." && pwd)
seconds=${1:-600}
case $seconds in
'' | *[!0-9]*)
    echo "usage: $0 [SECONDS]" >&2
    exit 2
    ;;
esac
command -v cargo-fuzz >/dev/null || {
    echo "cargo-fuzz is not installed: cargo install cargo-fuzz --locked" >&2
    exit 2
}
export RUSTC_BOOTSTRAP=1
# The HTTP target opens a SQLite store per input.
if [ -d /dev/shm ] && [ -w /dev/shm ]; then
    export TMPDIR=/dev/shm
fi

cd "$root"
cargo fuzz build
targets=$(cargo fuzz list)
logs=$root/fuzz/logs
mkdir -p "$logs"

run_target() {
    local target=$1
    mkdir -p "fuzz/corpus/$target"
    # -rss_limit_mb: the HTTP target's tokio runtime and SQLite stay far below it; a
    # leak would not.
    cargo fuzz run "$target" "fuzz/corpus/$target" "fuzz/seeds/$target" -- \
        -max_total_time="$seconds" -print_final_stats=1 -rss_limit_mb=2048 \
        >"$logs/$target.log" 2>&1 || true
}

running=0
for target in $targets; do
    run_target "$target" &
    running=$((running + 1))
    if [ "$running" -ge 2 ]; then
        wait -n
        running=$((running - 1))
    fi
done
wait

failed=0
printf '%-16s %12s %10s %8s %8s %s\n' target executions exec/s corpus cov findings
for target in $targets; do
    log=$logs/$target.log
    executions=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
    rate=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
    coverage=$(grep -o 'cov: [0-9]*' "$log" | tail -1 | cut -d' ' -f2)
    corpus=$(find "fuzz/corpus/$target" -type f | wc -l)
    findings=$(find "fuzz/artifacts/$target" -type f 2>/dev/null | wc -l)
    printf '%-16s %12s %10s %8s %8s %s\n' "$target" "${executions:-?}" "${rate:-?}" \
        "$corpus" "${coverage:-?}" "$findings"
    if [ "$findings" -gt 0 ] || [ -z "$executions" ]; then
        failed=1
        echo "  $target: see $log and fuzz/artifacts/$target/" >&2
    fi
done
exit "$failed"
