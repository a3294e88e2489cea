#!/usr/bin/env bash
# The latency the Zenoh bridge adds per job (not a test): the demo data through the processes
# three times at a gentle source rate (RATE_HZ, default 1), RANSAC + ICP, 2 workers, each sent a job
# only once it is free (job queues of depth 1, so a hop is transit, not waiting):
# once local, twice on "another host" (a second iceoryx2 domain on this machine, bridged by
# Zenoh over localhost, plain TCP then mutual TLS; the run itself has no worker). Per run,
# per-job hops p50 / p99 (ms):
# classifier -> worker (the job), worker -> refiner (the result), and capture -> sink.
#   scripts/bench_bridge.sh [LOOPS]     (after `posepipe demo`; `cargo build --release` builds
#                                        posepipe-bridge with the rest)
set -euo pipefail
cd "$(dirname "$0")/.."
loops="${1:-3}"
rate="${RATE_HZ:-1}"
bin="${BIN_DIR:-target/release}"
[ -n "${BIN_DIR:-}" ] || cargo build -q --release
[ -f target/demo/models.ppdb ] || "$bin/posepipe" demo >/dev/null
out=target/bench-bridge
rm -rf "$out" && mkdir -p "$out"
for d in a b; do
  mkdir -p "$out/iceoryx2-$d"
  printf '[global]\nroot-path = "%s/"\nprefix = "ppbench%s_"\n' "$PWD/$out/iceoryx2-$d" "$d" > "$out/iceoryx2-$d/iceoryx2.toml"
done
config() { # name workers [remote workers]
  cat > "$out/$1.toml" <<TOML
run = "bench-bridge-$1"
[source]
dataset = "target/demo/synth"
fps = $rate.0
loops = $loops
[classifier]
model = "target/demo/classifier.json"
[coarse]
db = "target/demo/models.ppdb"
workers = $2
remote_workers = [${3:-}]
[sink]
out = "$out/$1"
[queues]
jobs = { depth = 1, policy = "block" }
TOML
}
hops() { # run dir -> "job p50 p99 | result p50 p99 | e2e p50 p99"
  "$bin/posepipe" profile "$1" | awk '
    /^classifier_out -> worker_in/ {j = $(NF-3) " " $(NF-1)}
    /^worker_out -> refiner_in/ {r = $(NF-3) " " $(NF-1)}
    /^end to end/ {e = $(NF-3) " " $(NF-1)}
    END {print j " | " r " | " e}'
}
config local 2
"$bin/posepipe" launch "$out/local.toml" > "$out/local.log" 2>&1
export_b="POSEPIPE_ICEORYX2_CONFIG=$out/iceoryx2-b/iceoryx2.toml"
export_a="POSEPIPE_ICEORYX2_CONFIG=$out/iceoryx2-a/iceoryx2.toml"
# Host A's launch and its bridge share one run token (the bridge joins that launch).
export POSEPIPE_RUN_TOKEN
POSEPIPE_RUN_TOKEN=$(od -An -N8 -tx8 /dev/urandom | tr -d ' ')
deploy/bridge-certs.sh "$out/certs" a=127.0.0.1 b=127.0.0.1 > /dev/null
tls() { # host -> the bridge's TLS flags
  echo "--tls-ca $out/certs/ca.pem --tls-cert $out/certs/$1.pem --tls-key $out/certs/$1.key"
}
bridged() { # name protocol [a-flags] [b-flags]
  config "$1" 0 "0, 1"
  local port pids=()
  port=$(python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
  # shellcheck disable=SC2086 # the flags are words
  env "$export_b" "$bin/posepipe-bridge" --config "$out/$1.toml" --side workers --workers 0,1 \
    --listen "$2/127.0.0.1:$port" ${4:-} 2> "$out/$1-bridge-workers.log" & pids+=($!)
  for id in 0 1; do
    env "$export_b" "$bin/posepipe-worker" --config "$out/$1.toml" --id $id 2> "$out/$1-worker$id.log" >/dev/null & pids+=($!)
  done
  # shellcheck disable=SC2086
  env "$export_a" "$bin/posepipe-bridge" --config "$out/$1.toml" --side host --workers 0,1 \
    --connect "$2/127.0.0.1:$port" ${3:-} 2> "$out/$1-bridge-host.log" & pids+=($!)
  env "$export_a" "$bin/posepipe" launch "$out/$1.toml" > "$out/$1.log" 2>&1
  kill -TERM "${pids[@]}" 2>/dev/null || true
  wait 2>/dev/null || true
}
bridged bridged tcp
bridged mtls tls "$(tls a)" "$(tls b)"
echo "demo data x $loops at $rate Hz, 2 workers, $(nproc) cores; hops per job in ms (p50 p99)"
printf "%-8s %-16s %-16s %s\n" run "job hop" "result hop" "capture->sink"
for r in local bridged mtls; do
  IFS='|' read -r j res e <<< "$(hops "$out/$r")"
  printf "%-8s %-16s %-16s %s\n" "$r" "$j" "$res" "$e"
  python3 -c "import json; s = json.load(open('$out/$r/summary.json')); print('         objects', s['objects'], 'lost', s['lost'], 'duplicates', s['duplicates'], 'frames/s %.2f' % s['fps'])"
done
