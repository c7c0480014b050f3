#!/usr/bin/env bash
# Training throughput (windows/s, batch 128) and batch-1 inference latency of the highD
# configuration (D = 64, 1 + 1 layers, J = 100, c = 6, N = 8 and N = 30), for rhp-train (Burn)
# and for a PyTorch implementation of the same architecture (bench/train/torch_rhp.py), in one
# run on the same machine and thread count.
#
# usage: bench/train/bench.sh [--threads T] [--steps S] [--device cpu|wgpu|cuda]
#   BENCH_VENV (default bench/out/venv) holds PyTorch (installed from PyPI on first use).
#   The Burn GPU backends need the cargo feature of the same name (added automatically).
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS=$(nproc); STEPS=20; DEVICE=cpu
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) THREADS=$2; shift 2;;
    --steps) STEPS=$2; shift 2;;
    --device) DEVICE=$2; shift 2;;
    *) echo "unknown argument $1" >&2; exit 2;;
  esac
done
OUT=bench/out/train; mkdir -p "$OUT"
VENV=${BENCH_VENV:-bench/out/venv}
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet numpy torch
fi
FEATURES=""
case "$DEVICE" in wgpu|cuda) FEATURES="--features $DEVICE";; esac
cargo build --release -p rhp-train --example bench $FEATURES >&2
export RAYON_NUM_THREADS=$THREADS OMP_NUM_THREADS=$THREADS
TORCH_DEV=cpu; [ "$DEVICE" = cuda ] && TORCH_DEV=cuda
RESULTS="$OUT/results-$DEVICE.jsonl"; : > "$RESULTS"
for N in 8 30; do
  target/release/examples/bench --neighbours $N --steps "$STEPS" --device "$DEVICE" | tee -a "$RESULTS"
  "$VENV/bin/python" bench/train/torch_rhp.py --neighbours $N --steps "$STEPS" --threads "$THREADS" --device "$TORCH_DEV" | tee -a "$RESULTS"
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), threads $THREADS, device $DEVICE" | tee "$OUT/machine-$DEVICE.txt"
python3 - "$RESULTS" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
get = lambda i, w, n: next(r for r in rows if r["impl"].startswith(i) and r["what"] == w and r["neighbours"] == n)
print("| N | Burn train (windows/s) | PyTorch train (windows/s) | ratio | Burn batch-1 (ms) | PyTorch batch-1 (ms) |")
print("|---|---|---|---|---|---|")
for n in (8, 30):
    bt, pt = get("burn", "train", n), get("pytorch", "train", n)
    bi, pi = get("burn", "infer", n), get("pytorch", "infer", n)
    print(f"| {n} | {bt['samples_per_s']:.0f} | {pt['samples_per_s']:.0f} | {bt['samples_per_s']/pt['samples_per_s']:.2f} | {bi['median_ms']:.2f} | {pi['median_ms']:.2f} |")
PY
