#!/usr/bin/env bash
# One target, FGR + ICP, end to end on one core (not a test): `posepipe eval --target` in one
# process pinned to CPU 0 (`taskset -c 0`, stages on one thread), frames over the run's wall
# time (`fps_end_to_end`: PNG decoding, stage 1, stages 2-3, all on that core), untracked, on
# the demo's sequence and on the 4 x 90 hand-held one. Stage 1 both ways: every box of every
# frame (`reclassify_every_n_frames = 0`) and the default (labels kept: a new box classified at
# once, then one box a frame, the one classified longest ago). Per run: frames/s, the target's objects and ADD(-S).
#   scripts/bench_one_target.sh        (after `posepipe demo`; uses target/release)
#   CLASSIFIER=other.json scripts/bench_one_target.sh   # stage 1 (default: the demo's)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release
[ -x "$bin/posepipe" ] || cargo build --release
[ -f target/demo/models.ppdb ] || "$bin/posepipe" demo >/dev/null
seq=target/bench-sequence
[ -f "$seq/object_names.json" ] || "$bin/posepipe" synth --out "$seq" --train-views 0 --test-scenes 4 \
  --frames-per-scene 90 --sequence >/dev/null
out=target/bench-one-target
rm -rf "$out" && mkdir -p "$out"
printf '[track]\nreclassify_every_n_frames = 0\n' > "$out/every-box.toml"
printf '[track]\n' > "$out/default.toml"
# A sequence's target: the instance annotated in the most frames.
most_seen() {
  python3 - "$1" <<'PY'
import json, sys, collections, glob
c = collections.Counter(o["obj_id"] for f in sorted(glob.glob(sys.argv[1] + "/test/*/scene_gt.json"))
                        for v in json.load(open(f)).values() for o in v)
print(c.most_common(1)[0][0])
PY
}
echo "one core (taskset -c 0) of $(nproc); $(date -u +%F)"
printf "%-28s %-8s %-9s %9s %8s %8s\n" data protocol stage1 frames/s objects "ADD(-S)"
for data in target/demo/synth-sequence "$seq"; do
  tgt=$(most_seen "$data")
  for protocol in paper posepipe; do
    for stage1 in every-box default; do
      name="$(basename "$data")-$protocol-$stage1"
      taskset -c 0 "$bin/posepipe" eval --dataset "$data" --db target/demo/models.ppdb \
        --classifier "${CLASSIFIER:-target/demo/classifier.json}" --config "$out/$stage1.toml" \
        --protocol "$protocol" --stage-threads 1 --method fgr --target "$tgt" \
        --out "$out/$name" >"$out/$name.log" 2>&1
      python3 - "$out/$name/metrics.json" "$data" "$protocol" "$stage1" <<'PY'
import json, sys
m = json.load(open(sys.argv[1])); t = m.get("target") or {}
print("%-28s %-8s %-9s %9.1f %8s %8.3f" % (sys.argv[2].split("/")[-1] + " (target %s)" % t.get("obj_id"),
      sys.argv[3], sys.argv[4], m["fps_end_to_end"], t.get("objects"), t.get("add_recall", 0.0)))
PY
    done
  done
done
