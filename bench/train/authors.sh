#!/usr/bin/env bash
# The authors' network trained their way (`rhp-train --model authors`: their loss, dropout 0.3
# on the risk attention, three Adam optimisers at 5e-4 each clipping its own module to a global
# norm of 10), in Burn (train/examples/authors_bench.rs, Flex CPU backend by default) against
# the same network and step in PyTorch (bench/authors/: authors_net.py + authors_train.py),
# side by side in one run on the same threads: training windows/s at batch 128 and batch-1
# inference latency, highD configuration (N = 30 neighbour rows + the ego, J = 100).
#
# Both sides start from the same weights and train on the same batch: bench_train.py writes
# them (PyTorch's initialisation, generated windows) and the Burn side must reproduce PyTorch's
# loss on them (dropout off) within 1e-5 relative before it is timed; both must lower the loss
# over the timed steps.
#
# usage: bench/train/authors.sh [--threads T] [--steps S] [--rounds R] [--dataset highd|shrp2]
#                               [--device cpu|wgpu|cuda] [--epoch-windows W]
#   --rounds R: R alternating rounds (Burn, PyTorch, Burn, ...); the table shows medians.
#   --epoch-windows W: the training windows of one epoch to extrapolate to (default 7,357,000:
#   full highD at the paper's sampling, 9,954,759 windows by bench/features/paper_scale.sh,
#   times the training split's share measured at that sampling, 245,248 of 331,826).
#   BENCH_VENV (default bench/out/venv) holds PyTorch, numpy and scipy (installed from PyPI on
#   first use); CARGO_TARGET_DIR another target folder.
set -euo pipefail
cd "$(dirname "$0")/../.."
THREADS=$(nproc); STEPS=10; ROUNDS=1; DATASET=highd; DEVICE=cpu; EPOCH_WINDOWS=7357000
while [ $# -gt 0 ]; do
  case "$1" in
    --threads) THREADS=$2; shift 2;;
    --steps) STEPS=$2; shift 2;;
    --rounds) ROUNDS=$2; shift 2;;
    --dataset) DATASET=$2; shift 2;;
    --device) DEVICE=$2; shift 2;;
    --epoch-windows) EPOCH_WINDOWS=$2; shift 2;;
    *) echo "unknown argument $1" >&2; exit 2;;
  esac
done
OUT=bench/out/train; mkdir -p "$OUT"
VENV=${BENCH_VENV:-bench/out/venv}
if ! "$VENV/bin/python" -c 'import torch, scipy, numpy' 2>/dev/null; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet numpy scipy torch
fi
FEATURES=""; case "$DEVICE" in wgpu|cuda) FEATURES="--features rhp-train/$DEVICE";; esac
TARGET=${CARGO_TARGET_DIR:-target}
# A workspace build (not -p rhp-train), so that it reuses `cargo build --release --workspace`.
cargo build --release --workspace --example authors_bench $FEATURES >&2
CASE="$OUT/authors-$DATASET"
"$VENV/bin/python" bench/authors/bench_train.py write "$CASE" --dataset "$DATASET"
export RAYON_NUM_THREADS=$THREADS OMP_NUM_THREADS=$THREADS
TORCH_DEV=cpu; [ "$DEVICE" = cuda ] && TORCH_DEV=cuda
[ "$TORCH_DEV" = cuda ] && echo "note: bench_train.py runs on the CPU; the GPU row is Burn's only" >&2
RESULTS="$OUT/results-authors-$DATASET-$DEVICE.jsonl"; : > "$RESULTS"
for R in $(seq 1 "$ROUNDS"); do
  "$TARGET/release/examples/authors_bench" --dir "$CASE" --dataset "$DATASET" --steps "$STEPS" --device "$DEVICE" | tee -a "$RESULTS"
  "$VENV/bin/python" bench/authors/bench_train.py time "$CASE" --dataset "$DATASET" --steps "$STEPS" --threads "$THREADS" | tee -a "$RESULTS"
done
echo "machine: $(env -u OMP_NUM_THREADS -u OMP_THREAD_LIMIT nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), threads $THREADS, device $DEVICE, torch $("$VENV/bin/python" -c 'import torch; print(torch.__version__)'), load average $(cut -d' ' -f1-3 /proc/loadavg), $ROUNDS round(s) of $STEPS steps, commit $(git rev-parse --short HEAD)" | tee "$OUT/machine-authors-$DATASET-$DEVICE.txt"
python3 - "$RESULTS" "$DEVICE" "$EPOCH_WINDOWS" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1])]
burn, epoch_windows = "burn-" + sys.argv[2], int(sys.argv[3])
def med(impl, what, key):
    v = [r[key] for r in rows if r["impl"] == impl and r["what"] == what]
    return statistics.median(v) if v else None
n = rows[0]["neighbours"]
bt, pt = med(burn, "train", "samples_per_s"), med("pytorch", "train", "samples_per_s")
bi, pi = med(burn, "infer", "median_ms"), med("pytorch", "infer", "median_ms")
print("| model | N | Burn train (windows/s) | PyTorch train (windows/s) | ratio | Burn batch-1 (ms) | PyTorch batch-1 (ms) | loss0 Burn / PyTorch |")
print("|---|---|---|---|---|---|---|---|")
l0, lp = med(burn, "train", "loss0"), med(burn, "train", "loss0_pytorch")
print(f"| authors | {n} | {bt:.1f} | {pt:.1f} | {bt/pt:.2f} | {bi:.2f} | {pi:.2f} | {l0:.6g} / {lp:.6g} |")
print(f"one epoch of {epoch_windows:,} training windows at these rates: Burn {epoch_windows/bt/3600:.1f} h, PyTorch {epoch_windows/pt/3600:.1f} h")
bad = False
for impl in (burn, "pytorch"):
    first, last = med(impl, "train", "loss0"), med(impl, "train", "loss_last")
    if not last < first:
        print(f"{impl} did not lower the loss ({first} -> {last})", file=sys.stderr)
        bad = True
sys.exit(1 if bad else 0)
PY
