#!/usr/bin/env bash
# Benchmark of `rhp-ingest highd` + `rhp-features` at highD scale (default 60 recordings x 15 min,
# about 25 million raw rows), and in the same run `rhp-features` beside a numpy / pandas
# implementation of the same per-step risk and windowing (numpy_features.py) on a subset of
# SUBSET recordings (the numpy run also checks its risk values and window counts against ours).
#
#   bench/features/run.sh                               # full scale
#   RECORDINGS=4 MINUTES=5 SUBSET=1 bench/features/run.sh   # a quick look
set -euo pipefail
cd "$(dirname "$0")/../.."
RECORDINGS=${RECORDINGS:-60}
MINUTES=${MINUTES:-15}
SUBSET=${SUBSET:-2}
OUT=${OUT:-bench/out/features-${RECORDINGS}x${MINUTES}}
RAW=${RAW:-bench/out/ingest-${RECORDINGS}x${MINUTES}/raw}
mkdir -p "$OUT"

cargo build --release -p rhp-ingest --bin rhp-ingest -p rhp-features --bin rhp-features
TARGET=${CARGO_TARGET_DIR:-target}
INGEST=$TARGET/release/rhp-ingest
FEATURES=$TARGET/release/rhp-features
python3 -c "import numpy, pandas, pyarrow" 2>/dev/null || python3 -m pip install --quiet numpy pandas pyarrow

if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  mkdir -p "$RAW"
  $INGEST synth highd --out "$RAW" --recordings "$RECORDINGS" --minutes "$MINUTES" --seed 1
  touch "$RAW/.complete"
fi
raw_rows=$(( $(cat "$RAW"/*_tracks.csv | wc -l) - RECORDINGS ))
cat "$RAW"/*.csv > /dev/null   # warm the page cache

timed() { # prints "seconds peak_rss_kb" of the command; its stdout goes to $OUT/last.out
  /usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$@" > "$OUT/last.out" 2> "$OUT/last.err" || { cat "$OUT/last.err"; exit 1; }
  cat "$OUT/time.txt"
}
json() { python3 -c "import json,sys; d=json.load(open('$OUT/last.out')); print($1)"; }

rm -rf "$OUT/store"
read -r ingest_s ingest_rss < <(timed $INGEST highd --raw "$RAW" --store "$OUT/store" --json)
tracks_rows=$(json "d['rows']")
read -r feat_s feat_rss < <(timed $FEATURES --store "$OUT/store" --datasets highD --json)
windows=$(json "sum(s['rows'] for s in d['windows'])")
win_bytes=$(du -cb "$OUT"/store/windows/highD/*.parquet | tail -1 | cut -f1)
risk_bytes=$(du -cb "$OUT"/store/risk/highD/*.parquet | tail -1 | cut -f1)

# The same subset through both implementations.
rm -rf "$OUT/sub" "$OUT/numpy"
mkdir -p "$OUT/sub/tracks/highD"
ls "$OUT"/store/tracks/highD/*.parquet | head -n "$SUBSET" | xargs -I{} cp {} "$OUT/sub/tracks/highD/"
read -r sub_s sub_rss < <(timed $FEATURES --store "$OUT/sub" --datasets highD --json)
sub_windows=$(json "sum(s['rows'] for s in d['windows'])")
read -r np_s np_rss < <(timed python3 bench/features/numpy_features.py "$OUT/sub/tracks/highD" "$OUT/numpy" --check "$OUT/sub/risk/highD")
check=$(grep "max relative difference" "$OUT/last.err" || true)

python3 - "$raw_rows" "$tracks_rows" "$ingest_s" "$ingest_rss" "$feat_s" "$feat_rss" "$windows" "$win_bytes" "$risk_bytes" \
  "$SUBSET" "$sub_windows" "$sub_s" "$sub_rss" "$np_s" "$np_rss" "$check" <<'PY'
import os, sys
a = sys.argv[1:]
raw_rows, tracks_rows = int(a[0]), int(a[1])
ingest_s, ingest_rss, feat_s, feat_rss = float(a[2]), float(a[3]), float(a[4]), float(a[5])
windows, win_bytes, risk_bytes = int(a[6]), int(a[7]), int(a[8])
subset, sub_windows, sub_s, sub_rss, np_s, np_rss = int(a[9]), int(a[10]), float(a[11]), float(a[12]), float(a[13]), float(a[14])
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
print(f"machine: {os.cpu_count()} cores ({cpu}); {raw_rows} raw rows -> {tracks_rows} tracks rows at 5 Hz -> {windows} windows")
print("| what | wall s | windows/s | bytes/window | peak RSS MB |")
print("|---|---|---|---|---|")
print(f"| rhp-ingest highd | {ingest_s:.1f} | | | {ingest_rss/1024:.0f} |")
print(f"| rhp-features (risk + windows) | {feat_s:.1f} | {windows/feat_s:.0f} | {win_bytes/max(windows,1):.0f} | {feat_rss/1024:.0f} |")
print(f"| ingest + features | {ingest_s+feat_s:.1f} | | | {max(ingest_rss, feat_rss)/1024:.0f} |")
print(f"| rhp-features, {subset} recordings | {sub_s:.2f} | {sub_windows/sub_s:.0f} | | {sub_rss/1024:.0f} |")
print(f"| numpy / pandas, same {subset} recordings | {np_s:.1f} | {sub_windows/np_s:.0f} | | {np_rss/1024:.0f} |")
print(f"speed-up over numpy / pandas: {np_s/sub_s:.1f}x; risk files {risk_bytes/1e6:.0f} MB, windows files {win_bytes/1e6:.0f} MB")
print(a[15])
PY
