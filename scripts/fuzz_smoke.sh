#!/usr/bin/env bash
# Runs every cargo-fuzz target for SECONDS each (default 60) on its seed corpus, under a
# 1 GB RSS and single-allocation limit, and fails naming the target and the crash input if
# any target crashes, aborts, or allocates past the limit. Not a test: a routine check
# (a crash input becomes a regression test beside the parser it broke).
#   scripts/fuzz_smoke.sh [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:-60}"
command -v cargo-fuzz >/dev/null || { echo "cargo-fuzz missing: cargo install cargo-fuzz" >&2; exit 2; }
# cargo-fuzz needs nightly flags: the nightly toolchain if installed, else stable unlocked.
if rustup toolchain list 2>/dev/null | grep -q '^nightly'; then
  fuzz() { (cd fuzz && cargo +nightly fuzz "$@"); }
else
  fuzz() { (cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz "$@"); }
fi
[ -d fuzz/corpus/pcd ] || scripts/fuzz_seed.sh
fuzz build -O
failed=()
for t in $(fuzz list); do
  mkdir -p "fuzz/corpus/$t"
  echo "== $t: ${secs}s"
  if ! fuzz run -O "$t" "corpus/$t" -- -max_total_time="$secs" -rss_limit_mb=1024 -malloc_limit_mb=1024 \
      -print_final_stats=1 2>"fuzz/$t.log"; then
    failed+=("$t")
    echo "   CRASH: $(grep -o 'artifacts/[^ ]*' "fuzz/$t.log" | tail -1) (log fuzz/$t.log)"
  else
    echo "   ok: $(grep -o 'stat::number_of_executed_units: *[0-9]*' "fuzz/$t.log" | grep -o '[0-9]*$') runs"
  fi
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "crashed: ${failed[*]}" >&2
  exit 1
fi
echo "all fuzz targets ran ${secs}s without a crash"
