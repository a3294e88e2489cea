#!/usr/bin/env bash
# Stage-1 logistic regression: posepipe (Rust L-BFGS) vs scikit-learn's LogisticRegression on
# the same CNN features and the same C, same run. Cases: the synthetic BOP set (train split ->
# test split) and the real UW RGB-D Object crops (one view per instance held out).
# Target: held-out accuracy within 1 point of scikit-learn's. Needs deploy/setup.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
venv="${POSEPIPE_BENCH_VENV:-target/bench-venv}"
[[ -x "$venv/bin/python" ]] || python3 -m venv "$venv"
"$venv/bin/python" -c "import sklearn" 2>/dev/null || "$venv/bin/pip" install -q scikit-learn==1.8.0 numpy
data="${POSEPIPE_SHARED_DATA:-../shared/data}"
c="${C:-1.0}"
cargo build -q --release -p posepipe-cli
pp=target/release/posepipe
out=target/bench/logreg
mkdir -p "$out"
[[ -d "$out/synth" ]] || $pp synth --out "$out/synth" --train-views 36 --test-scenes 4 >/dev/null
$pp features --dataset "$out/synth" --split train --out "$out/synth_train" >/dev/null
$pp features --dataset "$out/synth" --split test --out "$out/synth_test" >/dev/null
$pp features --dataset "$data/uw/rgbd-cropped-dataset" --out "$out/uw" >/dev/null
rust_synth=$($pp train-classifier --features "$out/synth_train" --test-features "$out/synth_test" \
    --c "$c" --out "$out/synth.clf.json" | grep "^test accuracy")
rust_uw=$($pp train-classifier --features "$out/uw" --holdout-per-label 1 --c "$c" \
    --out "$out/uw.clf.json" | grep "^held-out accuracy")
"$venv/bin/python" - "$out" "$c" "$rust_synth" "$rust_uw" <<'PY'
import json, sys
import numpy as np
from sklearn.linear_model import LogisticRegression
from sklearn.preprocessing import StandardScaler
out, c, rust_synth, rust_uw = sys.argv[1], float(sys.argv[2]), sys.argv[3], sys.argv[4]

def load(prefix):
    meta = json.load(open(prefix + ".json"))
    x = np.fromfile(prefix + ".f32", dtype="<f4").reshape(len(meta["labels"]), meta["dim"])
    return x, np.array(meta["labels"])

def holdout(x, y, n=1):  # the last n rows of every label, as posepipe's --holdout-per-label
    test = np.zeros(len(y), bool)
    for label in np.unique(y):
        test[np.where(y == label)[0][-n:]] = True
    return x[~test], y[~test], x[test], y[test]

def sk(xtr, ytr, xte, yte):
    scaler = StandardScaler().fit(xtr)
    clf = LogisticRegression(C=c, max_iter=10000, tol=1e-8).fit(scaler.transform(xtr), ytr)
    return 100.0 * (clf.predict(scaler.transform(xte)) == yte).mean(), len(yte)

def pct(line):
    return float(line.split("=")[1].strip().rstrip("%"))

xtr, ytr = load(f"{out}/synth_train")
xte, yte = load(f"{out}/synth_test")
rows = [("synth train -> test", sk(xtr, ytr, xte, yte), pct(rust_synth))]
rows.append(("UW Object, 1 view held out", sk(*holdout(*load(f"{out}/uw"))), pct(rust_uw)))
print(f"C = {c}")
print(f"{'case':28} {'n':>4} {'posepipe %':>10} {'sklearn %':>9} {'diff':>6}")
for name, (acc, n), ours in rows:
    print(f"{name:28} {n:4d} {ours:10.1f} {acc:9.1f} {ours - acc:6.1f}")
PY
