#!/usr/bin/env bash
# Clustering benchmark: rhp-cluster (release build) against scikit-learn's KMeans on the same
# sample, exported once by rhp-cluster, with the same k, initialisations, tolerance and cap.
#
#   bench/cluster/run.sh                 # 1,000,000 training windows, k = 100, 4 inits
#   TRAIN=100000 bench/cluster/run.sh    # a reduced size
#   LINFA_TRAIN=20000 bench/cluster/run.sh   # also linfa-clustering's k-means at that size
#
# Needs python3 with numpy and scikit-learn (pip install scikit-learn).
set -euo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
TRAIN=${TRAIN:-1000000}          # training windows wanted (the store holds ~TRAIN / 0.7 windows)
K=${K:-100}
INITS=${INITS:-4}
SEED=${SEED:-0}
LINFA_TRAIN=${LINFA_TRAIN:-0}    # > 0: also run --engine linfa on a sample of this size
WORK=${WORK:-$ROOT/bench/out/cluster}   # generated store, exports, logs (git-ignored)
PROFILE=${PROFILE:-release}      # or dev: the dev profile (rhp-cluster, linfa, ndarray at opt-level 2)
SKLEARN=${SKLEARN:-1}            # 0: rhp-cluster only (export kept for a separate scikit-learn run)
THREADS=$(nproc)

cd "$ROOT"
mkdir -p "$WORK"
if [ "$PROFILE" = release ]; then
  export CARGO_TARGET_DIR=${CARGO_TARGET_DIR:-/work/target-release}
  cargo build --release -q --workspace --bin rhp-cluster --example synth_windows
  OUTDIR=$CARGO_TARGET_DIR/release
else
  cargo build -q --workspace --bin rhp-cluster --example synth_windows
  OUTDIR=${CARGO_TARGET_DIR:-$ROOT/target}/debug
fi
BIN=$OUTDIR/rhp-cluster
GEN=$OUTDIR/examples/synth_windows
ROWS=$(( TRAIN * 10 / 7 + 1000 ))
STORE=$WORK/store-$ROWS
if [ ! -d "$STORE/windows/highD" ]; then
  "$GEN" "$STORE" "$ROWS" 10 1
fi
echo "profile: $PROFILE; machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)"

# One rhp-cluster run per size: the same sample is exported for scikit-learn.
run_rhp() { # engine max_windows name
  rm -rf "$STORE/intentions"
  /usr/bin/time -f "peak_rss_kb %M" "$BIN" --store "$STORE" --k "$K" --inits "$INITS" --seed "$SEED" \
    --max-windows "$2" --engine "$1" --name "$3" --export "$WORK/$3.npy" --threads "$THREADS" \
    2> "$WORK/$3.log" > /dev/null
  cat "$WORK/$3.log" >&2
}
report() { # name npy
  local line kmeans_s inertia sk
  line=$(grep 'rhp-cluster: ' "$WORK/$1.log")
  kmeans_s=$(sed -E 's/.* in ([0-9.]+) s, .*/\1/' <<< "$line")
  inertia=$(sed -E 's/.*inertia ([0-9.e+-]+) m\^2.*/\1/' <<< "$line")
  rss=$(grep peak_rss_kb "$WORK/$1.log" | awk '{print $2}')
  if [ "$SKLEARN" = 0 ]; then
    echo "| $1 | | $K | $INITS | $kmeans_s | - | - | $inertia | - | - | $(( rss / 1024 )) |"
    return
  fi
  sk=$(OMP_NUM_THREADS=$THREADS python3 "$ROOT/bench/cluster/sklearn_kmeans.py" "$WORK/$1.npy" \
       --k "$K" --inits "$INITS" --seed "$SEED")
  echo "sklearn: $1: $sk" >&2
  python3 - "$1" "$kmeans_s" "$inertia" "$rss" "$sk" <<'PY'
import json, sys
name, t, inertia, rss, sk = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), int(sys.argv[4]), json.loads(sys.argv[5])
print(f"| {name} | {sk['n']} | {sk['k']} | {sk['inits']} | {t:.2f} | {sk['fit_s']:.2f} | {sk['fit_s'] / t:.2f}x "
      f"| {inertia:.6e} | {sk['inertia64']:.6e} | {100 * (inertia / sk['inertia64'] - 1):+.3f} % | {rss / 1024:.0f} |")
PY
}
HEADER="| run | windows | k | inits | rhp k-means s | sklearn fit s | speed-up | rhp inertia m^2 | sklearn inertia m^2 | rhp vs sklearn | rhp peak RSS MiB |
|---|---|---|---|---|---|---|---|---|---|---|"
ROWS_OUT=()
run_rhp fast "$TRAIN" "fast-$TRAIN"
ROWS_OUT+=("$(report "fast-$TRAIN")")
if [ "$LINFA_TRAIN" -gt 0 ]; then
  run_rhp linfa "$LINFA_TRAIN" "linfa-$LINFA_TRAIN"
  ROWS_OUT+=("$(report "linfa-$LINFA_TRAIN")")
  run_rhp fast "$LINFA_TRAIN" "fast-$LINFA_TRAIN"
  ROWS_OUT+=("$(report "fast-$LINFA_TRAIN")")
fi
echo "$HEADER"
printf '%s\n' "${ROWS_OUT[@]}"
