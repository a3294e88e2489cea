#!/bin/bash
# A recording replayed at 30 Hz into a live camera run, per mode: frames published, sent,
# replaced in the camera queue, dropped at the classifier's input, processed; capture -> sink
# latency p50/p99 over the objects registered; CPU of each process over the replay. The demo's
# data and models (run `posepipe demo` first); depth proposals find the objects.
#
#   scripts/bench_camera.sh [LOOPS]     (default 10 passes of the demo's 6 test frames)
#   DATA=target/bench-sequence TARGET=12 MODES=target-tracking scripts/bench_camera.sh 1
#                                       (a continuous 30 Hz recording: the 4 x 90 sequence)
# Modes: classifier only (coarse off), the full pipeline, target mode with tracking; MODES
# picks some. DATA is the recording replayed (a BOP folder the demo's models know), TARGET the
# target's model id.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/posepipe
loops=${1:-10}
dir=$(mktemp -d)
# KEEP=1 keeps each mode's sink output (results.jsonl, summary.json) and says where.
if [ -n "${KEEP:-}" ]; then echo "output: $dir"; else trap 'rm -rf "$dir"' EXIT; fi
[ -f target/demo/models.ppdb ] || { echo "run posepipe demo first" >&2; exit 2; }
data=${DATA:-target/demo/synth}
modes=${MODES:-classifier-only full target-tracking}
# Target mode by model id: a camera source has no dataset to look names up in.
target=${TARGET:-1}

mode_config() {  # NAME COARSE_KEYS EXTRA_TOML TOP_KEYS
    cat > "$dir/$1.toml" <<TOML
run = "bench-camera-$1"
$4
[source]
format = "camera"
[detector]
kind = "depth"
[classifier]
model = "target/demo/classifier.json"
[coarse]
db = "target/demo/models.ppdb"
workers = 2
$2
[queues]
frames = { depth = 1, policy = "drop-oldest" }
[sink]
out = "$dir/$1"
$3
TOML
}
mode_config classifier-only "enabled = false" $'[refine]\nenabled = false' ""
mode_config full "" "" ""
mode_config target-tracking "" $'[track]\nenabled = true' "target = \"$target\""

printf "%-16s %9s %5s %8s %8s %9s %8s %8s  %s\n" mode published sent replaced dropped processed p50_ms p99_ms "cpu % of a core (process)"
for mode in $modes; do
    "$bin" launch "$dir/$mode.toml" > "$dir/$mode.log" 2>&1 &
    launcher=$!
    sleep 3
    declare -A start=()
    for p in $(pgrep -P "$launcher"); do start[$p]=$(awk '{print $14 + $15}' "/proc/$p/stat"); done
    t0=$(date +%s.%N)
    published=$("$bin" replay "$data" --run "bench-camera-$mode" --rate 30 \
        --loops "$loops" --wait-for-run-s 60 2>/dev/null | awk '/^replay:/ {print $2}')
    t1=$(date +%s.%N)
    hz=$(getconf CLK_TCK)
    cpu=""
    for p in "${!start[@]}"; do
        now=$(awk '{print $14 + $15}' "/proc/$p/stat" 2>/dev/null) || continue
        name=$(tr '\0' ' ' < "/proc/$p/cmdline" | awk '{sub(".*/posepipe-", "", $1); print $1 ($NF ~ /^[0-9]+$/ ? $NF : "")}')
        cpu+=$(awk -v a="${start[$p]}" -v b="$now" -v hz="$hz" -v t="$(echo "$t1 - $t0" | bc)" -v n="$name" \
            'BEGIN { printf "%.0f %s, ", (b - a) * 100 / hz / t, n }')
    done
    kill -INT "$launcher"; wait "$launcher" || true
    s="$dir/$mode/summary.json"
    "$bin" profile "$dir/$mode" --csv "$dir/$mode.csv" > /dev/null 2>&1 || true
    read -r p50 p99 < <(grep '^end to end' "$dir/$mode.csv" 2>/dev/null | cut -d, -f3 | sort -g |
        awk '{v[NR] = $1} END { if (NR == 0) { print "- -"; exit }
             i = int(0.5 * NR + 0.5); j = int(0.99 * NR + 0.5); if (i < 1) i = 1; if (j < 1) j = 1
             printf "%.0f %.0f\n", v[i], v[j] }')
    printf "%-16s %9s %5s %8s %8s %9s %8s %8s  %s\n" "$mode" "$published" \
        "$(jq .frames_sent "$s")" "$(jq '.frames_skipped_by_reason.replaced_in_camera_queue // 0' "$s")" \
        "$(jq '.frames_dropped.classifier_input_queue + (.frames_dropped.stale // 0)' "$s")" "$(jq .frames_received "$s")" \
        "$p50" "$p99" "${cpu%, }"
done
