# Sourced by the comparison scripts: a private venv with the reference libraries (benchmarks
# only; never a dependency of posepipe itself).
venv="${POSEPIPE_BENCH_VENV:-target/bench-venv}"
if ! "$venv/bin/python" -c "import open3d, small_gicp" 2>/dev/null; then
  if ! ldconfig -p | grep -q libusb-1.0; then
    (apt-get update -q && apt-get install -y -q libusb-1.0-0 libgomp1) >/dev/null
  fi
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q open3d-cpu==0.20.0 small_gicp numpy
fi
PY="$venv/bin/python"
export PY
