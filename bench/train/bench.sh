#!/usr/bin/env bash
# Training throughput (windows/s, batch 128) and batch-1 inference latency of the highD
# configuration (D = 64, 1 + 1 layers, J = 100, c = 6, N = 8 and N = 30), for rhp-train (Burn)
# and for a PyTorch implementation of the same architecture (bench/train/torch_rhp.py), in one
# run on the same machine and thread count. On the CPU, Burn's default Flex backend and its
# deprecated NdArray backend are both measured, from the same initial weights, and their losses
# on the same fixed batch are compared (they must agree within f32 rounding). `--tch` adds Burn's
# LibTorch backend (cargo feature `tch`) beside them, from the same weights and with the same check.
#
# usage: bench/train/bench.sh [--threads T] [--steps S] [--rounds R] [--device cpu|wgpu|cuda|tch-cuda]
#                             [--no-ndarray] [--tch]
#   --rounds R: R alternating rounds of every measurement (Burn, PyTorch, Burn, ...); the table
#   shows medians over the rounds, so that a shared machine's load hits every side alike.
#   BENCH_VENV (default bench/out/venv) holds PyTorch (installed from PyPI on first use).
#   The Burn GPU backends need the cargo feature of the same name (added automatically).
#   --tch (CPU) and --device tch-cuda build with `--features tch` against the PyTorch 2.9.0 (what
#   tch 0.22 expects) of TCH_VENV (default bench/out/venv-torch29, installed from PyPI on first
#   use): LIBTORCH_USE_PYTORCH=1 with that python first on PATH at build time, and its torch/lib
#   on LD_LIBRARY_PATH at run time (torch-sys sets no rpath on the binary).
#   Every Burn backend must also lower the loss over the timed steps (loss_last < loss0).
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS=$(nproc); STEPS=20; ROUNDS=1; DEVICE=cpu; NDARRAY=1; TCH=0
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) THREADS=$2; shift 2;;
    --steps) STEPS=$2; shift 2;;
    --rounds) ROUNDS=$2; shift 2;;
    --device) DEVICE=$2; shift 2;;
    --no-ndarray) NDARRAY=0; shift;;
    --tch) TCH=1; shift;;
    *) echo "unknown argument $1" >&2; exit 2;;
  esac
done
OUT=bench/out/train; mkdir -p "$OUT"
VENV=${BENCH_VENV:-bench/out/venv}
if [ ! -x "$VENV/bin/python" ]; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet numpy torch
fi
FEATURES=""; BACKENDS="$DEVICE"
case "$DEVICE" in
  wgpu|cuda) FEATURES="$DEVICE";;
  tch-cuda) FEATURES="tch"; TCH=1;;
  cpu) if [ "$NDARRAY" = 1 ]; then FEATURES="ndarray"; BACKENDS="cpu ndarray"; fi
       if [ "$TCH" = 1 ]; then FEATURES="${FEATURES:+$FEATURES }tch"; BACKENDS="$BACKENDS tch"; fi;;
esac
if [ "$TCH" = 1 ]; then
  TCH_VENV=${TCH_VENV:-bench/out/venv-torch29}
  if [ ! -x "$TCH_VENV/bin/python" ]; then
    python3 -m venv "$TCH_VENV"
    "$TCH_VENV/bin/pip" install --quiet numpy torch==2.9.0
  fi
  TCH_VENV=$(cd "$TCH_VENV" && pwd)
  # Build-time: torch-sys asks this python where libtorch is. Run-time: only the Burn bench
  # gets this torch/lib (the PyTorch reference of BENCH_VENV must load its own).
  BUILD_ENV=(LIBTORCH_USE_PYTORCH=1 "PATH=$TCH_VENV/bin:$PATH")
  TORCH_LIB=$("$TCH_VENV/bin/python" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')
  RUN_ENV=("LD_LIBRARY_PATH=$TORCH_LIB${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}")
else
  BUILD_ENV=(); RUN_ENV=()
fi
TARGET=${CARGO_TARGET_DIR:-target}
env "${BUILD_ENV[@]}" cargo build --release --workspace --example bench ${FEATURES:+--features "$(echo "$FEATURES" | sed 's/[^,]*/rhp-train\/&/g')"} >&2
export RAYON_NUM_THREADS=$THREADS OMP_NUM_THREADS=$THREADS
TORCH_DEV=cpu; case "$DEVICE" in cuda|tch-cuda) TORCH_DEV=cuda;; esac
RESULTS="$OUT/results-$DEVICE.jsonl"; : > "$RESULTS"
for R in $(seq 1 "$ROUNDS"); do
  for N in 8 30; do
    for B in $BACKENDS; do
      env "${RUN_ENV[@]}" "$TARGET/release/examples/bench" --neighbours $N --steps "$STEPS" --device "$B" | tee -a "$RESULTS"
    done
    "$VENV/bin/python" bench/train/torch_rhp.py --neighbours $N --steps "$STEPS" --threads "$THREADS" --device "$TORCH_DEV" | tee -a "$RESULTS"
  done
done
echo "machine: $(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), threads $THREADS, device $DEVICE, load average $(cut -d' ' -f1-3 /proc/loadavg), $ROUNDS round(s) of $STEPS steps" | tee "$OUT/machine-$DEVICE.txt"
python3 - "$RESULTS" "$DEVICE" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
burn = "burn-" + sys.argv[2]
def med(impl, what, n, key):
    v = [r[key] for r in rows if r["impl"] == impl and r["what"] == what and r["neighbours"] == n]
    return statistics.median(v) if v else None
extra = {"burn-ndarray": "Burn NdArray", "burn-tch": "Burn LibTorch"}
impls = [burn] + [i for i in extra if any(r["impl"] == i for r in rows)]
name = {**extra, burn: "Burn " + {"cpu": "Flex", "tch-cuda": "LibTorch CUDA"}.get(sys.argv[2], sys.argv[2])}
print("| N | backend | Burn train (windows/s) | PyTorch train (windows/s) | ratio | Burn batch-1 (ms) | PyTorch batch-1 (ms) | loss0 |")
print("|---|---|---|---|---|---|---|---|")
bad = False
for n in (8, 30):
    pt, pi = med("pytorch", "train", n, "samples_per_s"), med("pytorch", "infer", n, "median_ms")
    ref = med(burn, "train", n, "loss0")
    for impl in impls:
        bt, bi = med(impl, "train", n, "samples_per_s"), med(impl, "infer", n, "median_ms")
        l0 = med(impl, "train", n, "loss0")
        print(f"| {n} | {name[impl]} | {bt:.1f} | {pt:.1f} | {bt/pt:.2f} | {bi:.2f} | {pi:.2f} | {l0:.6f} |")
        if abs(l0 - ref) > 1e-4 * max(1.0, abs(ref)):
            print(f"loss0 of {impl} ({l0}) differs from {burn} ({ref}) at N = {n}", file=sys.stderr)
            bad = True
        last = med(impl, "train", n, "loss_last")
        if last is not None and not last < l0:
            print(f"{impl} did not lower the loss at N = {n} ({l0} -> {last})", file=sys.stderr)
            bad = True
sys.exit(1 if bad else 0)
PY
