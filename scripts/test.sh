#!/usr/bin/env bash
# The README's test command. Every phase shares one build, the release profile that the
# README's `cargo build --release` makes, so after that build only the test harnesses compile:
#   setup         deploy/setup.sh                   (models, ONNX Runtime; instant when done)
#   build         cargo build --release --features posepipe-cli/rerun
#                                                   (a no-op after the README's build)
#   test-build    cargo test --release --no-run     the test harnesses, on the same build
#   test          cargo test --release              every unit, integration and doc test,
#                                                   the Zenoh bridge's two-domain test included
# (Measured and dropped: setup beside the build, which starved it, 40 s later than after it;
# two test binaries at a time, no faster: the cross-process tests keep both cores busy.)
# It prints how long each phase and each test binary took, then one closing line
# `tests: N passed, N failed`. Extra arguments go to the test binaries (after `--`).
set -euo pipefail
cd "$(dirname "$0")/.."
logs="$(mktemp -d)"
trap 'rm -rf "$logs"' EXIT
declare -a phases=()

# phase NAME COMMAND...: runs it with its output shown and kept, records the seconds taken.
phase() {
    local name=$1
    shift
    local t0 t1 rc=0
    t0=$(date +%s.%N)
    "$@" 2>&1 | tee "$logs/$name.log" || rc=${PIPESTATUS[0]}
    t1=$(date +%s.%N)
    phases+=("$(printf '%-13s %7.1f s' "$name" "$(echo "$t1 - $t0" | bc -l)")")
    if [[ $rc -ne 0 ]]; then
        summary
        echo "test.sh: phase '$name' failed (exit $rc)" >&2
        exit "$rc"
    fi
}

# Per phase, then per test binary: its tests and the seconds its run took (from cargo's
# `Running ...` / `test result:` lines).
summary() {
    echo
    echo "== phases"
    printf '%s\n' "${phases[@]}"
    echo "== test binaries (tests, seconds)"
    local passed=0 failed=0
    for f in "$logs"/test.log; do
        [[ -f $f ]] || continue
        awk '
            /^ *Running / {
                bin = $NF; sub(/\)$/, "", bin); sub(/.*\//, "", bin); sub(/-[0-9a-f]+$/, "", bin)
                name = ($2 == "unittests" ? $3 : $2) " (" bin ")"; next
            }
            /^ *Doc-tests / { name = "doc " $2; next }
            /^test result:/ {
                n = $4; sub(";", "", n); fl = $6; sub(";", "", fl)
                t = $NF; sub("s$", "", t)
                printf "%-58s %4d %7.2f s\n", name, n + fl, t
            }' "$f"
        passed=$((passed + $(awk '/^test result:/ {s += $4} END {print s + 0}' "$f")))
        failed=$((failed + $(awk '/^test result:/ {s += $6} END {print s + 0}' "$f")))
    done
    echo "tests: $passed passed, $failed failed"
}

phase setup ./deploy/setup.sh
# The README's build, Rerun included; the tests add posepipe-viewer's own (a member outside the
# default ones, so a build without the feature never compiles it).
features=(--features posepipe-cli/rerun)
tested=(--workspace --exclude posepipe-bench "${features[@]}")
phase build cargo build --release "${features[@]}"
phase test-build cargo test --release "${tested[@]}" --no-run
phase test cargo test --release "${tested[@]}" -- "$@"
summary
