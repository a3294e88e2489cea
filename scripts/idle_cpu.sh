#!/bin/bash
# Each stage's CPU between frames of an idle launched run: a source at one frame every 20 s
# (the demo data: run `posepipe demo` first), two workers, sampled from /proc over 12 s
# between the first and the second frame. Prints "percent-of-a-core process" per stage.
#
#   scripts/idle_cpu.sh [POSEPIPE_BINARY]   (default target/release/posepipe)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/release/posepipe}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
cat > "$dir/idle.toml" <<TOML
run = "idle-cpu"
[source]
dataset = "target/demo/synth"
split = "test"
fps = 0.05
[classifier]
model = "target/demo/classifier.json"
[coarse]
db = "target/demo/models.ppdb"
workers = 2
[sink]
out = "$dir/out"
TOML
"$bin" launch "$dir/idle.toml" > "$dir/launch.log" 2>&1 &
launcher=$!
# The stages start and handle the first frame within 8 s; the second comes at 20 s.
sleep 8
declare -A start
for p in $(pgrep -P "$launcher"); do
    start[$p]=$(awk '{print $14 + $15}' "/proc/$p/stat")
done
sleep 12
hz=$(getconf CLK_TCK)
for p in "${!start[@]}"; do
    now=$(awk '{print $14 + $15}' "/proc/$p/stat" 2>/dev/null) || continue
    name=$(tr '\0' ' ' < "/proc/$p/cmdline" | awk '{print $1, $NF}')
    awk -v a="${start[$p]}" -v b="$now" -v hz="$hz" -v n="$name" \
        'BEGIN { printf "%5.2f%% %s\n", (b - a) * 100 / hz / 12, n }'
done | sort -k2
kill -INT "$launcher"
wait "$launcher" || true
