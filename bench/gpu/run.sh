#!/usr/bin/env bash
# The GPU benchmark in one command, for a machine with an NVIDIA GPU and a fresh clone.
# Run `bench/gpu/run.sh --help` for what it needs and what it produces.
set -euo pipefail
cd "$(dirname "$0")/../.."

usage() {
  cat <<'EOF'
usage: bench/gpu/run.sh [--steps S] [--latency-runs R] [--check] [--help]

Measures, on this machine's first NVIDIA GPU, for rhp-train's highD configuration (D = 64,
1 encoder + 1 decoder layer, J = 100 intentions, c = 6 modes, 21 step features) at N = 8 and
N = 30 neighbours:
  - training throughput (windows/s of an optimisation step at batch 128: forward, loss,
    backward, Adam with gradient clipping), over S steps (default 20) after 3 warm-up steps;
  - batch-1 inference latency (median and p90 of R runs, default 50, after 5 warm-up runs);
for four implementations:
  - Burn CUDA       (rhp-train --device cuda:   Burn's native CUDA backend, CubeCL)
  - Burn wgpu       (rhp-train --device wgpu:   Burn's wgpu backend, here on Vulkan)
  - LibTorch CUDA   (rhp-train --device tch-cuda: Burn's LibTorch backend on CUDA)
  - PyTorch CUDA    (bench/train/torch_rhp.py: the same architecture and sizes in PyTorch)
The three Burn backends start from the same weights (drawn on Flex, seed 0, then loaded) and
their loss on the same fixed batch (loss0) must agree within 1e-3 relative, and each must
lower the loss over the timed steps, or the script exits 1. PyTorch's model has its own seeded
initialisation of the same sizes (its speed does not depend on the weights' values).
Then the authors' network trained their way (bench/train/authors.sh's measurement, N = 30):
Burn CUDA (train/examples/authors_bench.rs) against PyTorch CUDA (bench/authors/bench_train.py)
from the same weights and batch, Burn's first loss checked against PyTorch's within 1e-4.

What it needs (checked first; exit 2 with a message when something is missing):
  - an NVIDIA GPU with its driver: `nvidia-smi` and libcuda.so.1 (nothing else of CUDA:
    Burn's CUDA backend loads the driver at run time, PyPI's torch brings its own CUDA libraries);
  - a Vulkan loader and the NVIDIA Vulkan driver for Burn wgpu (libvulkan.so.1; the NVIDIA
    driver packages install its ICD);
  - Rust (cargo, 1.95 or newer), a C++ compiler, python3 with venv and pip, and access to
    crates.io and PyPI (about 3 GB: torch==2.9.0 with its CUDA libraries, and the LLVM of
    pipelines/setup-cuda.sh); sudo/apt only where libzstd-dev or g++ are missing;
  - about 10 GB of free disk (the release build of the three backends and the venv).

What it does:
  1. pipelines/setup-cuda.sh (the LLVM that Burn's cuda feature builds against, from PyPI);
  2. a venv bench/out/venv-torch29 with numpy and torch==2.9.0 (the libtorch that Burn's tch
     backend binds, and the PyTorch reference);
  3. one release build of rhp-train's bench with `--features cuda,tch,wgpu`
     (CARGO_TARGET_DIR is honoured);
  4. the measurements, alternating implementations per N.

What it produces:
  - bench/out/gpu/results.jsonl: one JSON line per measurement (train / infer, per
    implementation and N);
  - bench/out/gpu/machine.txt: the GPU's name, driver and memory, the CPU, the commit, the
    elapsed time;
  - bench/out/gpu/table.md, also printed: a Markdown table (N, implementation, training
    windows/s, batch-1 median and p90 ms, loss0) under the machine line.
It aims to finish within 10 minutes on a machine with 16 cores (most of it is the first build
and the torch download); the elapsed time is printed.

Options:
  --steps S          timed training steps per measurement (default 20)
  --latency-runs R   timed batch-1 runs (default 50)
  --check            only check the requirements above (exit 0 when met, 2 otherwise)
  --help             this text
Exit codes: 0 done, 1 a build or a check of the results failed, 2 missing requirement or bad usage.
EOF
}

STEPS=20; RUNS=50; CHECK_ONLY=0
while [ $# -gt 0 ]; do
  case "$1" in
    --steps) STEPS=${2:?--steps needs a value}; shift 2;;
    --latency-runs) RUNS=${2:?--latency-runs needs a value}; shift 2;;
    --check) CHECK_ONLY=1; shift;;
    -h|--help) usage; exit 0;;
    *) echo "bench/gpu/run.sh: unknown argument $1 (see --help)" >&2; exit 2;;
  esac
done
case "$STEPS$RUNS" in *[!0-9]*) echo "bench/gpu/run.sh: --steps and --latency-runs take integers" >&2; exit 2;; esac

missing() { echo "bench/gpu/run.sh: $*" >&2; echo "bench/gpu/run.sh: see --help for what this benchmark needs" >&2; exit 2; }

# Requirements, before any download or build.
command -v nvidia-smi >/dev/null 2>&1 || missing "no NVIDIA driver on this machine (nvidia-smi not found): this benchmark needs an NVIDIA GPU"
GPU=$(nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader 2>/dev/null | head -1) || true
[ -n "$GPU" ] || missing "nvidia-smi finds no GPU ($(nvidia-smi -L 2>&1 | head -1))"
ldconfig -p 2>/dev/null | grep -q 'libcuda\.so\.1' || [ -e /usr/lib/x86_64-linux-gnu/libcuda.so.1 ] \
  || missing "libcuda.so.1 (the NVIDIA driver's CUDA library) is not on the library path"
ldconfig -p 2>/dev/null | grep -q 'libvulkan\.so\.1' || missing "no Vulkan loader (libvulkan.so.1; Debian/Ubuntu: apt-get install libvulkan1) for Burn wgpu"
command -v cargo >/dev/null 2>&1 || missing "cargo not found (install Rust 1.95 or newer: https://rustup.rs)"
command -v python3 >/dev/null 2>&1 || missing "python3 not found"
python3 -c 'import venv, ensurepip' >/dev/null 2>&1 || missing "python3 lacks venv/ensurepip (Debian/Ubuntu: apt-get install python3-venv)"
if [ "$CHECK_ONLY" = 1 ]; then
  echo "bench/gpu/run.sh: requirements met (GPU: $GPU)"
  exit 0
fi

START=$(date +%s)
OUT=bench/out/gpu; mkdir -p "$OUT"
elapsed() { echo "$(( $(date +%s) - START )) s"; }

echo "== setup (LLVM for Burn CUDA, torch 2.9.0 venv) [$(elapsed)]" >&2
pipelines/setup-cuda.sh
VENV=${TCH_VENV:-bench/out/venv-torch29}
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c 'import torch, numpy' >/dev/null 2>&1; then
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install --quiet numpy torch==2.9.0
fi
"$VENV/bin/python" -c 'import scipy' >/dev/null 2>&1 || "$VENV/bin/pip" install --quiet scipy
VENV=$(cd "$VENV" && pwd)
TORCH_LIB=$("$VENV/bin/python" -c 'import os, torch; print(os.path.join(os.path.dirname(torch.__file__), "lib"))')
"$VENV/bin/python" -c 'import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)' \
  || missing "PyTorch sees no CUDA device (torch $("$VENV/bin/python" -c 'import torch; print(torch.__version__)'))"

echo "== build (release, --features cuda,tch,wgpu) [$(elapsed)]" >&2
TARGET=${CARGO_TARGET_DIR:-target}
LIBTORCH_USE_PYTORCH=1 PATH="$VENV/bin:$PATH" \
  cargo build --release --workspace --example bench --example authors_bench --features rhp-train/cuda,rhp-train/tch,rhp-train/wgpu >&2
BENCH="$TARGET/release/examples/bench"

echo "== measure [$(elapsed)]" >&2
RESULTS="$OUT/results.jsonl"; : > "$RESULTS"
for N in 8 30; do
  for DEV in cuda wgpu tch-cuda; do
    LD_LIBRARY_PATH="$TORCH_LIB${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}" \
      "$BENCH" --neighbours "$N" --steps "$STEPS" --latency-runs "$RUNS" --device "$DEV" | tee -a "$RESULTS"
  done
  "$VENV/bin/python" bench/train/torch_rhp.py --neighbours "$N" --steps "$STEPS" \
    --latency-runs "$RUNS" --device cuda | tee -a "$RESULTS"
done
# The authors' network trained their way (bench/train/authors.sh on the CPU), N = 30: the same
# weights and batch on both sides (written by bench_train.py; Burn checks PyTorch's first loss).
CASE="$OUT/authors-highd"
"$VENV/bin/python" bench/authors/bench_train.py write "$CASE"
"$TARGET/release/examples/authors_bench" --dir "$CASE" --steps "$STEPS" --latency-runs "$RUNS" --device cuda | tee -a "$RESULTS"
"$VENV/bin/python" bench/authors/bench_train.py time "$CASE" --steps "$STEPS" --latency-runs "$RUNS" --device cuda | tee -a "$RESULTS"

CPU=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs)
COMMIT=$(git rev-parse --short HEAD 2>/dev/null || echo unknown)
echo "GPU: $GPU; CPU: $CPU ($(nproc) cores); commit $COMMIT; $STEPS steps, $RUNS latency runs; elapsed $(elapsed)" | tee "$OUT/machine.txt"
python3 - "$RESULTS" "$OUT/table.md" "$(cat "$OUT/machine.txt")" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
names = {"burn-cuda": "Burn CUDA", "burn-wgpu": "Burn wgpu", "burn-tch-cuda": "LibTorch CUDA", "pytorch": "PyTorch CUDA"}
def get(impl, what, n, model):
    return next((r for r in rows if r["impl"] == impl and r["what"] == what and r["neighbours"] == n and r.get("model", "rhp") == model), None)
out = [sys.argv[3], "", "| model | N | implementation | train (windows/s) | batch-1 median (ms) | batch-1 p90 (ms) | loss0 |", "|---|---|---|---|---|---|---|"]
bad = []
cases = [("rhp", n, impl, name) for n in (8, 30) for impl, name in names.items()]
cases += [("authors", 30, impl, names[impl]) for impl in ("burn-cuda", "pytorch")]
for model, n, impl, name in cases:
    ref = get("burn-cuda", "train", n, model)
    t, i = get(impl, "train", n, model), get(impl, "infer", n, model)
    if t is None or i is None:
        bad.append(f"{name} ({model}) at N = {n}: no measurement")
        continue
    l0 = t.get("loss0")
    out.append(f"| {model} | {n} | {name} | {t['samples_per_s']:.0f} | {i['median_ms']:.2f} | {i['p90_ms']:.2f} | {'' if l0 is None else f'{l0:.6f}'} |")
    if l0 is not None and ref is not None and abs(l0 - ref["loss0"]) > 1e-3 * max(1.0, abs(ref["loss0"])):
        bad.append(f"{name} ({model}) at N = {n}: loss0 {l0} differs from Burn CUDA's {ref['loss0']}")
    if l0 is not None and not t["loss_last"] < l0:
        bad.append(f"{name} ({model}) at N = {n}: the loss did not decrease ({l0} -> {t['loss_last']})")
text = "\n".join(out)
open(sys.argv[2], "w").write(text + "\n")
print(text)
for b in bad:
    print("bench/gpu/run.sh: " + b, file=sys.stderr)
sys.exit(1 if bad else 0)
PY
