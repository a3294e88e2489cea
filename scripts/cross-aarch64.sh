#!/usr/bin/env bash
# Builds every posepipe binary for aarch64-unknown-linux-gnu, packs the aarch64 bundle
# (scripts/bundle.sh, with the aarch64 ONNX Runtime library from the PyPI onnxruntime wheel)
# and smoke-tests it under qemu-user: `posepipe info` on a PCD file and one `posepipe register`
# must print what the x86-64 build prints (info exactly; the pose within float tolerance).
# Needs (installed when missing, as root): Debian's gcc-aarch64-linux-gnu, libc6-dev-arm64-cross
# and qemu-user; rustup's aarch64-unknown-linux-gnu target; deploy/setup.sh run once.
# Usage: scripts/cross-aarch64.sh [OUT]   (default target/bundle-aarch64)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
out="${1:-$root/target/bundle-aarch64}"
triple=aarch64-unknown-linux-gnu
log() { echo "cross: $*" >&2; }

missing=()
for pkg in gcc-aarch64-linux-gnu libc6-dev-arm64-cross qemu-user; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
done
if ((${#missing[@]})); then
    log "apt-get install ${missing[*]}"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q "${missing[@]}" >&2
fi
rustup target list --installed | grep -qx "$triple" || rustup target add "$triple"
./deploy/setup.sh

# The aarch64 ONNX Runtime: the same release as x86-64's, from its manylinux aarch64 wheel.
ortdir="$root/.posepipe/aarch64"
lib="$ortdir/libonnxruntime.so.1.31.1"
if [[ ! -f "$lib" ]]; then
    log "ONNX Runtime 1.31.1 for aarch64 -> $lib"
    mkdir -p "$ortdir"
    "$root/.posepipe/venv/bin/python" -m pip download -q --disable-pip-version-check --no-deps \
        --only-binary=:all: --platform manylinux_2_28_aarch64 --python-version 3.11 \
        -d "$ortdir" onnxruntime==1.31.1
    "$root/.posepipe/venv/bin/python" - "$ortdir"/onnxruntime-1.31.1-*aarch64.whl "$lib" <<'PY'
import sys, zipfile
wheel, out = sys.argv[1:]
open(out, "wb").write(zipfile.ZipFile(wheel).read("onnxruntime/capi/libonnxruntime.so.1.31.1"))
PY
fi

log "cargo build --release --target $triple"
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CC_aarch64_unknown_linux_gnu=aarch64-linux-gnu-gcc
export AR_aarch64_unknown_linux_gnu=aarch64-linux-gnu-ar
# iceoryx2's bindgen reads the target's libc headers.
export BINDGEN_EXTRA_CLANG_ARGS_aarch64_unknown_linux_gnu="--sysroot=/usr/aarch64-linux-gnu"
# The embedded build leaves the Zenoh bridge out (a second host is not its use).
cargo build --release --target "$triple" --workspace --exclude posepipe-bridge --exclude posepipe-bench --bins
STRIP=aarch64-linux-gnu-strip "$root/scripts/bundle.sh" "$out" "$root/target/$triple/release" "$lib"
file "$out"/bin/* | sed 's/^/cross: /' >&2

log "smoke run under qemu-aarch64 against the x86-64 build"
cargo build --release -p posepipe-cli
data="${POSEPIPE_SHARED_DATA:-$root/../shared/data}/pcl"
qemu=(qemu-aarch64 -L /usr/aarch64-linux-gnu)
info=("info" "--json" "$data/milk.pcd" "$data/milk_cartoon_all_small_clorox.pcd")
reg=("register" "--source" "$data/milk.pcd" "--target" "$data/milk_cartoon_all_small_clorox.pcd"
    "--method" "ransac" "--seed" "0" "--json")
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
"$root/target/release/posepipe" "${info[@]}" > "$tmp/info-x86_64.json"
"${qemu[@]}" "$out/bin/posepipe" "${info[@]}" > "$tmp/info-aarch64.json"
"$root/target/release/posepipe" "${reg[@]}" > "$tmp/register-x86_64.json"
"${qemu[@]}" "$out/bin/posepipe" "${reg[@]}" > "$tmp/register-aarch64.json"
python3 - "$tmp" <<'PY'
import json, sys
d = sys.argv[1]
read = lambda n: open(f"{d}/{n}").read()
assert read("info-x86_64.json") == read("info-aarch64.json"), "info differs"
a, b = (json.loads(read(f"register-{arch}.json")) for arch in ("x86_64", "aarch64"))
for k in ("found", "best_view"):
    assert a[k] == b[k], (k, a[k], b[k])
ta, tb = a["transformation"], b["transformation"]
worst = max(abs(x - y) for ra, rb in zip(ta, tb) for x, y in zip(ra, rb))
assert worst < 1e-4, f"poses differ by {worst}"
print(f"cross: aarch64 = x86-64: info identical; register found={b['found']}, view {b['best_view']}, "
      f"inliers {a['inliers']} / {b['inliers']}, fitness {a['fitness']:.4f} / {b['fitness']:.4f}, "
      f"largest pose entry difference {worst:.2e}")
PY
