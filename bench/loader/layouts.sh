#!/usr/bin/env bash
# The loader at the paper's sampling, dense and keys side by side: windows/s of a training epoch
# (train/examples/loader.rs: the row groups in the epoch's order on the reader threads, the
# shuffle buffer of 8192, batches of 128 moved to the device as tensors, no model) from the
# windows of generated highD recordings cut by `rhp-features --preset paper` (anchors on every
# 25 Hz frame, the authors' N = 30 slots) and stored `--layout dense` or `--layout keys` (the
# tensors assembled from the risk files while streaming, rhp_windows::assemble).
#
# usage: bench/loader/layouts.sh [--recordings R] [--minutes M] [--epochs E] [--readers K,...]
#   --recordings, --minutes: the generated highD data (default 2 recordings of 15 minutes)
#   --epochs: epochs streamed per store (default 3; the first is not counted)
#   --readers: decode-thread counts (default: 1 and the loader's default, 0)
# Release build; each loader run under /usr/bin/time for its peak RSS. Prints a Markdown table;
# writes bench/out/loader-layouts/results.jsonl and machine.txt (the stores stay there for a
# rerun).
set -euo pipefail
cd "$(dirname "$0")/../.."
R=2; M=15; EPOCHS=3; READERS="1 0"
while [ $# -gt 0 ]; do
  case "$1" in
    --recordings) R=$2; shift 2;;
    --minutes) M=$2; shift 2;;
    --epochs) EPOCHS=$2; shift 2;;
    --readers) READERS=${2//,/ }; shift 2;;
    -h|--help) sed -n '2,15p' "$0" | sed 's/^# \{0,1\}//'; exit 0;;
    *) echo "bench/loader/layouts.sh: unknown argument $1" >&2; exit 2;;
  esac
done
TARGET=${CARGO_TARGET_DIR:-target}
cargo build --quiet --release --workspace --bin rhp-ingest --bin rhp-features --example loader
B=$TARGET/release
OUT=bench/out/loader-layouts; mkdir -p "$OUT"
RAW=$OUT/raw-$R-$M
if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  "$B/rhp-ingest" synth highd --out "$RAW" --recordings "$R" --minutes "$M" --seed 7 >> "$OUT/build.log" 2>&1
  touch "$RAW/.complete"
fi
RESULTS=$OUT/results.jsonl; : > "$RESULTS"
for L in dense keys; do
  S=$OUT/store-$L-$R-$M
  if [ ! -f "$S/.complete" ]; then
    rm -rf "$S"
    "$B/rhp-ingest" highd --raw "$RAW" --store "$S" --hz 25 >> "$OUT/build.log" 2>&1
    "$B/rhp-features" --store "$S" --datasets highD --preset paper --layout "$L" >> "$OUT/build.log" 2>&1
    touch "$S/.complete"
  fi
  for K in $READERS; do
    /usr/bin/time -f '%M' -o "$OUT/rss.txt" "$B/examples/loader" --store "$S" --epochs "$EPOCHS" --readers "$K" > "$OUT/run.jsonl"
    rss=$(tail -1 "$OUT/rss.txt")
    sed "s/^{/{\"layout\": \"$L\", \"windows_bytes\": $(du -sb "$S/windows" | cut -f1), \"peak_rss_kb\": $rss, /" "$OUT/run.jsonl" | tee -a "$RESULTS"
  done
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average $(cut -d' ' -f1-3 /proc/loadavg); release build; commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown); $R generated highD recordings of $M min, --preset paper" | tee "$OUT/machine.txt"
python3 - "$RESULTS" <<'PY'
import json, statistics, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
print("| layout | N | decode threads | training windows per epoch | windows folder MB | row groups | windows/s (median over epochs after the first) | peak RSS MB |")
print("|---|---|---|---|---|---|---|---|")
for key in sorted({(r["layout"], r["readers"]) for r in rows}):
    rs = [r for r in rows if (r["layout"], r["readers"]) == key]
    timed = rs[1:] or rs
    print(f"| {key[0]} | {rs[0]['neighbours']} | {key[1]} | {rs[0]['windows']:,} | {rs[0]['windows_bytes'] / 1e6:.1f} | {rs[0]['row_groups']} | {statistics.median(r['windows_per_s'] for r in timed):,.0f} | {rs[0]['peak_rss_kb'] / 1024:.0f} |")
PY
