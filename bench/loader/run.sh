#!/usr/bin/env bash
# Benchmark of the streaming loader alone (train/examples/loader.rs): windows/s of a training
# epoch read as rhp-train reads it (Parquet decode of the row groups in the epoch's order on the
# reader threads, the shuffle buffer, batches of 128 assembled and moved to the device as
# tensors), with no model, at N = 8 and N = 30 neighbours.
#
# The windows are the pipeline's own: generated highD-format recordings, ingested, and
# windowed by rhp-features (--neighbours 8 and 30) into bench/out/loader/store-N<N>/ (made once
# per configuration). The loader example is built in release; the data generators in the debug
# profile that the demo uses.
#
# usage: bench/loader/run.sh [--readers K,...] [--epochs E]
#   RECORDINGS (default 3), MINUTES (default 6), STRIDE (default 1): the generated data
#   (3 x 6 minutes at stride 1: about 60,000 windows, 42,000 of them training windows).
#   --readers: decode-thread counts to measure (default: 1 and the loader's default).
# Prints a Markdown table and writes bench/out/loader/results.jsonl and machine.txt.
set -euo pipefail
cd "$(dirname "$0")/../.."
READERS=""; EPOCHS=3
while [ $# -gt 0 ]; do
  case "$1" in
    --readers) READERS=${2//,/ }; shift 2;;
    --epochs) EPOCHS=$2; shift 2;;
    -h|--help) sed -n '2,17p' "$0" | sed 's/^# \{0,1\}//'; exit 0;;
    *) echo "bench/loader/run.sh: unknown argument $1" >&2; exit 2;;
  esac
done
RECORDINGS=${RECORDINGS:-3}; MINUTES=${MINUTES:-6}; STRIDE=${STRIDE:-1}
OUT=bench/out/loader; mkdir -p "$OUT"
TARGET=${CARGO_TARGET_DIR:-target}
cargo build --quiet -p rhp-ingest -p rhp-features --bins
cargo build --quiet --release -p rhp-train --example loader
BIN=$TARGET/debug
RAW=$OUT/raw-$RECORDINGS-$MINUTES
if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  $BIN/rhp-ingest synth highd --out "$RAW" --recordings "$RECORDINGS" --minutes "$MINUTES" --seed 7 >&2
  touch "$RAW/.complete"
fi
RESULTS=$OUT/results.jsonl; : > "$RESULTS"
for N in 8 30; do
  STORE=$OUT/store-$RECORDINGS-$MINUTES-$STRIDE-N$N
  $BIN/rhp-ingest highd --raw "$RAW" --store "$STORE" >&2
  $BIN/rhp-features --store "$STORE" --datasets highD --neighbours "$N" --stride "$STRIDE" >&2
  for K in ${READERS:-1 0}; do
    "$TARGET/release/examples/loader" --store "$STORE" --epochs "$EPOCHS" --readers "$K" | tee -a "$RESULTS"
  done
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average $(cut -d' ' -f1-3 /proc/loadavg); commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown)" | tee "$OUT/machine.txt"
python3 - "$RESULTS" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print("| N | reader threads | windows per epoch | file MB | windows/s (median of epochs after the first) |")
print("|---|---|---|---|---|")
for key in sorted({(r["neighbours"], r["readers"]) for r in rows}):
    rs = [r for r in rows if (r["neighbours"], r["readers"]) == key]
    timed = rs[1:] or rs
    print(f"| {key[0]} | {key[1]} | {rs[0]['windows']} | {rs[0]['file_bytes'] / 1e6:.0f} | {statistics.median(r['windows_per_s'] for r in timed):,.0f} |")
PY
