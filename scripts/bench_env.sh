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

# pin THREADS CMD...: runs CMD on the last THREADS cores. Open3D's pip wheel runs parts of its
# work (ICP among them) on TBB threads that OMP_NUM_THREADS does not limit: with
# OMP_NUM_THREADS=1 its frame ICP used 1.8 cores. Pinning gives both sides the same cores.
# The last ones, because core 0 of this VM runs slower (interrupts): FPFH on the milk model
# took 43 ms there against 23 ms on core 1.
pin() {
  local t="$1"
  shift
  if [ "$t" -gt "$(nproc)" ]; then
    echo "pin: $t threads asked, $(nproc) cores here" >&2
    return 1
  fi
  local n
  n="$(nproc)"
  taskset -c "$((n - t))-$((n - 1))" "$@"
}
