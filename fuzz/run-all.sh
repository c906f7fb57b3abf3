#!/usr/bin/env bash
# Runs every fuzz target for SECONDS each (default 60), starting from the committed seeds.
# Needs the nightly toolchain and cargo-fuzz (`cargo install cargo-fuzz`).
# Crashes land in fuzz/artifacts/<target>/; add each as a regression test.
# Exits non-zero when no target is listed or any target's run fails (a crash, a timeout, a
# build error), after running the others.
set -euo pipefail
cd "$(dirname "$0")"
secs="${1:-60}"
targets="$(cargo +nightly fuzz list)"
if [ -z "$targets" ]; then
    echo "fuzz/run-all.sh: cargo fuzz list names no target" >&2
    exit 1
fi
failed=()
for target in $targets; do
    mkdir -p "corpus/$target"
    if [ -d "seeds/$target" ]; then
        cp -n "seeds/$target"/* "corpus/$target/" 2>/dev/null || true
    fi
    echo "=== $target (${secs}s)"
    log="$(mktemp)"
    status=0
    cargo +nightly fuzz run "$target" "corpus/$target" -- -max_total_time="$secs" -rss_limit_mb=4096 -timeout=30 \
        > "$log" 2>&1 || status=$?
    grep -E '^(Done|SUMMARY)|panicked at|artifact_prefix|deadly signal' "$log" || true
    if [ "$status" -ne 0 ]; then
        echo "    FAILED with status $status (last lines below)"
        tail -20 "$log"
        failed+=("$target")
    fi
    rm -f "$log"
    echo "    corpus: $(ls "corpus/$target" | wc -l) inputs"
done
if [ ${#failed[@]} -gt 0 ]; then
    echo "fuzz/run-all.sh: failed: ${failed[*]}" >&2
    exit 1
fi
