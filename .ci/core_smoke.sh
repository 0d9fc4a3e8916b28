#!/usr/bin/env bash
# Smoke test of the command line in a core install (`pip install .`, no extras): no click,
# no do-mpc, no Dask, no asammdf, no fmpy. Bad input must end in one line and exit 2, a
# closed pipe must stay quiet, and the benchmark must run without its optional peer.
# Usage: .ci/core_smoke.sh [MPC_SHARE]   (default: mpc-share on the PATH)
set -uo pipefail
cli=${1:-mpc-share}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
failures=0

check() {  # check NAME EXPECTED_CODE CODE STDERR_FILE: one stderr line "error: ..."
    local name=$1 expected=$2 code=$3 err=$4 lines
    lines=$(wc -l < "$err")
    if [[ $code -ne $expected ]] || [[ $lines -ne 1 ]] || ! grep -q '^error: ' "$err"; then
        echo "FAIL $name: exit $code (expected $expected), $lines stderr line(s):" >&2
        head -n 20 "$err" >&2
        failures=$((failures + 1))
    else
        echo "ok   $name: exit $code, $(cat "$err")"
    fi
}

"$cli" simulate --track nope > "$work/out" 2> "$work/err"
check "simulate --track nope" 2 $? "$work/err"

: > "$work/empty.csv"
"$cli" inspect "$work/empty.csv" > "$work/out" 2> "$work/err"
check "inspect empty.csv" 2 $? "$work/err"

"$cli" --help 2> "$work/err" | head -1 > /dev/null
if [[ -s "$work/err" ]]; then
    echo "FAIL --help | head -1 printed on stderr:" >&2
    head -n 20 "$work/err" >&2
    failures=$((failures + 1))
else
    echo "ok   --help | head -1: nothing on stderr"
fi

if "$cli" bench --steps 400 --no-sweep > "$work/bench.txt" 2> "$work/err"; then
    skipped=$(grep '^skipped peer' "$work/bench.txt" || echo "no peer skipped")
    echo "ok   bench --steps 400 --no-sweep: exit 0; $skipped"
else
    echo "FAIL bench --steps 400 --no-sweep: exit $?" >&2
    tail -n 20 "$work/err" >&2
    failures=$((failures + 1))
fi

if [[ $failures -ne 0 ]]; then
    echo "core smoke: $failures check(s) failed" >&2
    exit 1
fi
echo "core smoke: all checks passed"
