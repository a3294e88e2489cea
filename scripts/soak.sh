#!/usr/bin/env bash
# Soak: the processes loop the demo data at full rate for MINUTES (default 30), a worker is
# killed (-9) every 30 s, and at the end the source is stopped so the run drains. Reports
# each process's RSS after the warm-up and at the end, frames and objects accounted, lost
# and duplicates; fails on a lost object, a duplicate, or RSS growth over 5% in a process
# that lived the whole run (workers are restarted by design; their RSS is shown).
#   scripts/soak.sh [MINUTES]        (after `posepipe demo` has written target/demo)
set -euo pipefail
cd "$(dirname "$0")/.."
minutes="${1:-30}"
bin=target/release
[ -x "$bin/posepipe" ] || cargo build --release
[ -f target/demo/models.ppdb ] || "$bin/posepipe" demo >/dev/null
out=target/soak
rm -rf "$out" && mkdir -p "$out"
cfg="$out/soak.toml"
cat > "$cfg" <<TOML
run = "soak"
[source]
dataset = "target/demo/synth"
loops = 0
[classifier]
model = "target/demo/classifier.json"
[coarse]
db = "target/demo/models.ppdb"
[sink]
out = "$out"
TOML
"$bin/posepipe" launch "$cfg" > "$out/launch.log" 2>&1 &
launcher=$!
pid_of() { pgrep -f "posepipe-$1 --config $cfg" | head -1; }
rss_kb() { awk '/^VmRSS/ {print $2}' "/proc/$1/status" 2>/dev/null || echo 0; }
until [ -s "$out/results.jsonl" ]; do sleep 1; kill -0 $launcher || { cat "$out/launch.log"; exit 1; }; done
total=$((minutes * 60))
warmup=$(( total / 4 < 120 ? total / 4 : 120 ))
sleep "$warmup"
declare -A start
for p in frame-source classifier refiner sink; do start[$p]=$(rss_kb "$(pid_of $p)"); done
elapsed=$warmup kills=0
while [ $elapsed -lt $total ]; do
  step=$(( total - elapsed < 30 ? total - elapsed : 30 ))
  sleep "$step"; elapsed=$((elapsed + step))
  [ $elapsed -ge $total ] && break
  w=$(pgrep -f "posepipe-worker --config $cfg --id $((kills % 2))" | head -1 || true)
  [ -n "$w" ] && kill -9 "$w" && kills=$((kills + 1))
done
declare -A end
for p in frame-source classifier refiner sink; do end[$p]=$(rss_kb "$(pid_of $p)"); done
workers=$(for id in 0 1; do w=$(pgrep -f "posepipe-worker --config $cfg --id $id" | head -1); echo "worker $id $(rss_kb "$w") kB"; done)
# Stop the source: it sends its stream end, the sink drains the rest and the run ends.
kill -TERM "$(pid_of frame-source)"
wait $launcher || true
echo "soak: $minutes min, $kills workers killed, RSS after ${warmup}s warm-up -> end:"
fail=0
for p in frame-source classifier refiner sink; do
  s=${start[$p]} e=${end[$p]}
  g=$(awk -v s="$s" -v e="$e" 'BEGIN { printf "%+.1f", s > 0 ? 100 * (e - s) / s : 0 }')
  printf "  %-13s %8s kB -> %8s kB  (%s%%)\n" "$p" "$s" "$e" "$g"
  awk -v g="$g" 'BEGIN { exit !(g > 5) }' && fail=1
done
echo "$workers" | sed 's/^/  /'
python3 - "$out/summary.json" <<'PY' || fail=1
import json, sys
s = json.load(open(sys.argv[1]))
keys = ["frames_sent", "frames_received", "objects", "lost", "duplicates", "late_results"]
print("  " + ", ".join(f"{k} {s.get(k)}" for k in keys))
print("  outcomes", s["outcomes"], "refused", s.get("refused_messages", {}))
d = s["frames_dropped"]
ok = s["lost"] == 0 and s["duplicates"] == 0 and d.get("unaccounted") == 0
sys.exit(0 if ok else 1)
PY
[ $fail -eq 0 ] && echo "soak passed" || { echo "soak FAILED" >&2; exit 1; }
