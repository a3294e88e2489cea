#!/usr/bin/env bash
# Paced benchmark of the processes (not a test): the demo data replayed at source rates of
# 5, 10, 15 and 30 Hz, all objects and target mode, each run ~RUN_S seconds (default 12).
# Per run: requested and sustained frames/s, frames the source could not send at its rate
# (late), capture-to-sink p50/p99 (ms), and each process's CPU share (100% = one core).
# Tracked mode runs in one process for now (`posepipe eval --track`); through the processes
# it is refused, so it is not in this table.
#   scripts/bench_pipeline.sh [RUN_S]     (after `posepipe demo`; uses target/release)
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
echo "demo data: $frames frames a loop; target mode: $target; $(nproc) cores; $(date -u +%F)"
printf "%-6s %-7s %6s %9s %6s %8s %8s  %s\n" mode rate_hz frames sustained late p50_ms p99_ms "cpu % per process"
for mode in all target; do
  for hz in 5 10 15 30; do
    name="$mode-$hz"
    loops=$(( (hz * run_s + frames - 1) / frames ))
    cat > "$out/$name.toml" <<TOML
run = "bench-$name"
$( [ "$mode" = target ] && echo "target = \"$target\"" )
[source]
dataset = "target/demo/synth"
fps = $hz.0
loops = $loops
[classifier]
model = "target/demo/classifier.json"
[coarse]
db = "target/demo/models.ppdb"
[sink]
out = "$out/$name"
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
        cmd=$(tr '\0' ' ' < /proc/$pid/cmdline 2>/dev/null | awk '{sub(".*posepipe-", "", $1); print $1 ($4 == "--id" ? $5 : "")}')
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
print(f"{mode:<6} {hz:<7} {sent:>6} {s['fps']:>9.1f} {late:>6} {p50:>8} {p99:>8}  {shares}")
PY
  done
done
