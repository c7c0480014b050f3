#!/usr/bin/env bash
# Benchmark of the streaming loader alone (train/examples/loader.rs): windows/s of a training
# epoch read as rhp-train reads it (Parquet decode of the row groups in the epoch's order on the
# reader threads, the shuffle buffer of 8192, batches of 128 assembled and moved to the device
# as tensors), with no model, at N = 8 and N = 30 neighbours.
#
# The windows are generated (rhp_train::synthetic: x, y, vx, vy and the validity flag of each
# present step, the 16 other step features zero, a random number of neighbours present) and
# encoded as rhp-features encodes windows (zstd level 1, plain encoding, 2048 rows per row
# group), once per (N, rows) in bench/out/loader/.
#
# usage: bench/loader/run.sh [--rows R] [--readers K,...] [--epochs E]
#   --rows: windows generated per N (default 60000; 70 % of them are training windows)
#   --readers: decode-thread counts to measure (default: 1 and the loader's default, 0)
#   BUILD=release (default) or BUILD=dev-opt: the dev profile with parquet, arrow and zstd at
#   opt-level 3 (rhp-train and burn-flex are at opt-level 2 in dev), which rebuilds far less.
# Prints a Markdown table and writes bench/out/loader/results.jsonl and machine.txt.
set -euo pipefail
cd "$(dirname "$0")/../.."
ROWS=60000; READERS="1 0"; EPOCHS=3
while [ $# -gt 0 ]; do
  case "$1" in
    --rows) ROWS=$2; shift 2;;
    --readers) READERS=${2//,/ }; shift 2;;
    --epochs) EPOCHS=$2; shift 2;;
    -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0;;
    *) echo "bench/loader/run.sh: unknown argument $1" >&2; exit 2;;
  esac
done
OUT=bench/out/loader; mkdir -p "$OUT"
TARGET=${CARGO_TARGET_DIR:-target}
case "${BUILD:-release}" in
  release) cargo build --quiet --release --workspace --example loader; BIN=$TARGET/release/examples/loader;;
  dev-opt)
    OPT=()
    for p in parquet arrow-array arrow-buffer arrow-data arrow-schema arrow-select zstd zstd-safe zstd-sys; do
      OPT+=(--config "profile.dev.package.$p.opt-level=3")
    done
    cargo build --quiet "${OPT[@]}" --workspace --example loader; BIN=$TARGET/debug/examples/loader;;
  *) echo "bench/loader/run.sh: BUILD is release or dev-opt" >&2; exit 2;;
esac
RESULTS=$OUT/results.jsonl; : > "$RESULTS"
for N in 8 30; do
  STORE=$OUT/store-N$N-$ROWS
  if [ ! -f "$STORE/.complete" ]; then
    rm -rf "$STORE"
    "$BIN" --store "$STORE" --generate "$ROWS" --neighbours "$N" --epochs 0
    touch "$STORE/.complete"
  fi
  for K in $READERS; do
    "$BIN" --store "$STORE" --epochs "$EPOCHS" --readers "$K" | tee -a "$RESULTS"
  done
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average $(cut -d' ' -f1-3 /proc/loadavg); build ${BUILD:-release}; commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)" | tee "$OUT/machine.txt"
python3 - "$RESULTS" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print("| N | decode threads | training windows per epoch | file MB | windows/s (median over epochs after the first) |")
print("|---|---|---|---|---|")
for key in sorted({(r["neighbours"], r["readers"]) for r in rows}):
    rs = [r for r in rows if (r["neighbours"], r["readers"]) == key]
    timed = rs[1:] or rs
    print(f"| {key[0]} | {key[1]} | {rs[0]['windows']} | {rs[0]['file_bytes'] / 1e6:.0f} | {statistics.median(r['windows_per_s'] for r in timed):,.0f} |")
PY
