#!/usr/bin/env bash
# Enrollment against the annotations: every object of a synthetic BOP set (seed SEED, default
# 0; 36 train views per object, 3 test scenes) enrolled from its train images alone
# (`posepipe enroll --gt-align`: no pose but the first frame's, no mask), its crops into a
# classifier, then `posepipe eval` on the test scenes with that database and classifier beside
# the database and classifier built from the annotations. Prints each object's enrollment time,
# then both evaluations' instance accuracy and pose recalls. Benchmark, not a test.
set -euo pipefail
cd "$(dirname "$0")/.."
seed="${SEED:-0}"
out="target/bench-enroll"
pp=target/release/posepipe
cargo build -q --release -p posepipe-cli
rm -rf "$out"
mkdir -p "$out"
$pp synth --out "$out/data" --seed "$seed" --train-views 36 --test-scenes 3 --frames-per-scene 2 >/dev/null
$pp build-db --dataset "$out/data" --out "$out/annotated.ppdb" >/dev/null
$pp train-classifier --dataset "$out/data" --out "$out/annotated.json" >/dev/null
for scene in "$out"/data/train/*/; do
    id=$((10#$(basename "$scene")))
    t0=$(date +%s.%N)
    line=$($pp enroll --dataset "$out/data" --object "$id" --name "obj$id" --gt-align \
        --db "$out/enrolled.ppdb" --classifier "$out/enrolled.json" | grep '^enroll:')
    echo "$(printf '%5.1f s' "$(echo "$(date +%s.%N) - $t0" | bc -l)")  ${line%%; sectors*}"
done
for which in annotated enrolled; do
    $pp eval --dataset "$out/data" --db "$out/$which.ppdb" --classifier "$out/$which.json" \
        --out "$out/eval-$which" | grep -E "instance accuracy|pose recall" | sed "s/^ */$which: /"
done
