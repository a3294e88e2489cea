#!/usr/bin/env bash
# Packs what a machine needs to run posepipe, nothing else, into one folder:
#   bin/               posepipe and the five stage binaries (the launcher starts them from
#                      its own folder)
#   .posepipe/lib/     libonnxruntime.so.1.31.1 (ort load-dynamic), for the bundle's
#                      architecture
#   .posepipe/models/  the ONNX backbones and their configs (architecture-independent)
#   deploy/            the example configs and the systemd unit
# The programs find .posepipe/ above their own folder, so the bundle runs from wherever it is
# unpacked (no environment needed). Copy the whole folder to the machine.
# Usage: scripts/bundle.sh OUT [TARGET_DIR] [ORT_LIB]
#   TARGET_DIR  cargo's output folder of the build (default target/release)
#   ORT_LIB     the ONNX Runtime library to ship (default .posepipe/lib's, from deploy/setup.sh)
# STRIP names the strip of the binaries' architecture (default strip; the release profile
# keeps debug info for profiling, which the bundle drops: a tenth of the size).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
out="${1:?usage: scripts/bundle.sh OUT [TARGET_DIR] [ORT_LIB]}"
bins="${2:-$root/target/release}"
ort="${3:-${POSEPIPE_HOME:-$root/.posepipe}/lib/libonnxruntime.so.1.31.1}"
models="${POSEPIPE_HOME:-$root/.posepipe}/models"
for f in "$ort" "$models/efficientnet-lite0.onnx"; do
    [[ -f "$f" ]] || { echo "bundle: $f is missing (run deploy/setup.sh)" >&2; exit 1; }
done
rm -rf "$out"
mkdir -p "$out"/{bin,deploy} "$out"/.posepipe/{lib,models}
for b in posepipe posepipe-frame-source posepipe-classifier posepipe-worker posepipe-refiner posepipe-sink; do
    [[ -x "$bins/$b" ]] || { echo "bundle: $bins/$b is missing (build it first)" >&2; exit 1; }
    cp "$bins/$b" "$out/bin/"
    "${STRIP:-strip}" "$out/bin/$b"
done
cp "$ort" "$out/.posepipe/lib/"
cp "$models"/*.onnx "$models"/*.toml "$out/.posepipe/models/"
cp "$root"/deploy/*.toml "$root/deploy/README.md" "$out/deploy/"
cp -r "$root/deploy/systemd" "$out/deploy/"
du -sh "$out" | sed 's/^/bundle: /' >&2
