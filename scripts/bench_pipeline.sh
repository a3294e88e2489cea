#!/usr/bin/env bash
# Paced benchmark of the processes (not a test) at source rates of 5, 10, 15 and 30 Hz, each
# run ~RUN_S seconds (default 12): per frame on the demo data (all objects, and target mode),
# and tracked on a 30 Hz hand-held sequence (4 scenes x 90 frames, `posepipe synth
# --sequence`; all objects, and target mode), so per-frame and tracked compare side by side.
# Per run: requested and sustained frames/s, frames the source could not send at its rate
# (late), capture-to-sink p50/p99 (ms), and each process's CPU share (100% = one core).
#   scripts/bench_pipeline.sh [RUN_S]     (after `posepipe demo`; uses target/release)
#   MODES="track track-target" scripts/bench_pipeline.sh 12    # some of the modes only
#   OVERLOAD=newest scripts/bench_pipeline.sh 12                 # source.overload (default: block)
#   RECLASSIFY_EVERY=0 MODES=target scripts/bench_pipeline.sh  # track.reclassify_every_n_frames
#   CLASSIFIER=other.json scripts/bench_pipeline.sh              # stage 1 (default: the demo's)
# Mode one-target (in the default list): one target end to end on one core in one process,
# scripts/bench_one_target.sh, run after the paced modes.
set -euo pipefail
cd "$(dirname "$0")/.."
run_s="${1:-12}"
bin=target/release
[ -x "$bin/posepipe" ] || cargo build --release
[ -f target/demo/models.ppdb ] || "$bin/posepipe" demo >/dev/null
out=target/bench-pipeline
rm -rf "$out" && mkdir -p "$out"
frames=$(find target/demo/synth/test -path '*/rgb/*.png' | wc -l)
target=$(python3 -c "import json; print(sorted(json.load(open('target/demo/synth/object_names.json')).values())[0])")
seq=target/bench-sequence
[ -f "$seq/object_names.json" ] || "$bin/posepipe" synth --out "$seq" --train-views 0 --test-scenes 4 \
  --frames-per-scene 90 --sequence >/dev/null
seq_frames=$(find "$seq/test" -path '*/rgb/*.png' | wc -l)
# The sequence's target: the instance annotated in the most frames.
seq_target=$(python3 - "$seq" <<'PY'
import json, sys, collections, glob
c = collections.Counter(o["obj_id"] for f in glob.glob(sys.argv[1] + "/test/*/scene_gt.json")
                        for v in json.load(open(f)).values() for o in v)
print(c.most_common(1)[0][0])
PY
)
echo "demo data: $frames frames a loop; target mode: $target; sequence: $seq_frames frames, target $seq_target; $(nproc) cores; $(date -u +%F)"
printf "%-12s %-7s %6s %9s %6s %8s %8s  %s\n" mode rate_hz frames sustained late p50_ms p99_ms "cpu % per process"
modes="${MODES:-all target track track-target one-target}"
for mode in $modes; do
  # one-target is not paced through the processes: scripts/bench_one_target.sh, after the loop.
  [ "$mode" = one-target ] && continue
  for hz in 5 10 15 30; do
    name="$mode-$hz"
    case $mode in
      track*) data=$seq; n=$seq_frames; tgt=$seq_target; track=true ;;
      *) data=target/demo/synth; n=$frames; tgt=$target; track=false ;;
    esac
    loops=$(( (hz * run_s + n - 1) / n ))
    # A long sequence is cut to ~RUN_S seconds.
    max=$(( hz * run_s > n * loops ? n * loops : hz * run_s ))
    cat > "$out/$name.toml" <<TOML
run = "bench-$name"
$( [[ "$mode" = *target ]] && echo "target = \"$tgt\"" )
[source]
dataset = "$data"
fps = $hz.0
$( [ -n "${OVERLOAD:-}" ] && echo "overload = \"$OVERLOAD\"" )
loops = $loops
max_frames = $max
[classifier]
model = "${CLASSIFIER:-target/demo/classifier.json}"
[coarse]
db = "target/demo/models.ppdb"
[sink]
out = "$out/$name"
[track]
enabled = $track
$( [ -n "${RECLASSIFY_EVERY:-}" ] && echo "reclassify_every_n_frames = $RECLASSIFY_EVERY" )
TOML
    "$bin/posepipe" launch "$out/$name.toml" > "$out/$name.log" 2>&1 &
    launcher=$!
    declare -A cpu=()
    tick=$(getconf CLK_TCK)
    start=$(date +%s.%N)
    # The last CPU time seen of each stage process (they exit at the end of the run).
    while kill -0 $launcher 2>/dev/null; do
      for pid in $(pgrep -f "posepipe-.* --config $out/$name.toml" || true); do
        stat=$(cat /proc/$pid/stat 2>/dev/null) || continue
        # A stage may exit between pgrep and here.
        cmd=$({ tr '\0' ' ' < /proc/$pid/cmdline; } 2>/dev/null | awk '{sub(".*posepipe-", "", $1); print $1 ($4 == "--id" ? $5 : "")}') || continue
        [ -n "$cmd" ] || continue
        cpu[$cmd]=$(echo "$stat" | awk '{print $14 + $15}')
      done
      sleep 0.25
    done
    wait $launcher || { echo "$name failed: see $out/$name.log" >&2; continue; }
    wall=$(echo "$(date +%s.%N) - $start" | bc)
    shares=$(for k in "${!cpu[@]}"; do printf "%s %.0f  " "$k" "$(echo "100 * ${cpu[$k]} / $tick / $wall" | bc -l)"; done)
    python3 - "$out/$name" "$mode" "$hz" "$shares" <<'PY'
import json, sys, subprocess
d, mode, hz, shares = sys.argv[1:]
s = json.load(open(f"{d}/summary.json"))
sent = s["frames_sent"] or 0
# Late: the run took longer than the source's schedule (frames could not leave on time).
late = max(0, round(sent - s["fps"] * sent / float(hz))) if s["fps"] < float(hz) * 0.98 else 0
rows = subprocess.run(["target/release/posepipe", "profile", d], capture_output=True, text=True).stdout
e2e = next(l for l in rows.splitlines() if l.startswith("end to end")).split()
p50, p99 = e2e[-4], e2e[-2]
print(f"{mode:<12} {hz:<7} {sent:>6} {s['fps']:>9.1f} {late:>6} {p50:>8} {p99:>8}  {shares}")
PY
  done
done
if [[ " $modes " == *" one-target "* ]]; then
  echo
  scripts/bench_one_target.sh
fi
