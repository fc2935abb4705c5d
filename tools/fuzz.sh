#!/usr/bin/env bash
# Fuzz every reader (tests/it/fuzz.rs) for MINUTES minutes per target, in both build profiles:
# dev (the README's: hmdkit's own code with overflow checks and debug assertions) and release
# (no checks: arithmetic wraps silently, so only crashes that survive it show). Figures go to
# target/fuzz-report-<profile>.jsonl (cases, seconds, crashes per target); crashing cases are
# kept in target/fuzz-crashes/<target>/. Two targets run at a time.
#
# Usage: tools/fuzz.sh MINUTES [dev|release]   (both profiles when the second is left out)
set -euo pipefail
minutes=${1:?usage: tools/fuzz.sh MINUTES [dev|release]}
profiles=${2:-dev release}
cd "$(dirname "$0")/.."
status=0
for profile in $profiles; do
    report="$PWD/target/fuzz-report-$profile.jsonl"
    mkdir -p target
    rm -f "$report"
    flag=()
    [ "$profile" = release ] && flag=(--release)
    echo "== $profile profile, $minutes min per target"
    HMDKIT_FUZZ_SECONDS=$((minutes * 60)) HMDKIT_FUZZ_REPORT="$report" \
        cargo test "${flag[@]}" --test it -- --test-threads=2 --skip planted fuzz::fuzz_ || status=1
    cat "$report"
done
exit $status
