#!/usr/bin/env bash
# Benchmark of `rhp-ingest highd` at highD scale (default 60 recordings x 15 min, about 25
# million raw rows), side by side in one run with
#   - the floor: polars alone reading the same CSVs under the same schemas (examples/read_floor.rs),
#   - a pandas implementation of the same conversion (pandas_ingest.py).
# Each timing is the median of RUNS runs (pandas: one run); the CSVs are in the page cache.
#
#   bench/ingest/run.sh                      # full scale
#   RECORDINGS=6 MINUTES=5 bench/ingest/run.sh   # a quick look
set -euo pipefail
cd "$(dirname "$0")/../.."
RECORDINGS=${RECORDINGS:-60}
MINUTES=${MINUTES:-15}
RUNS=${RUNS:-3}
OUT=${OUT:-bench/out/ingest-${RECORDINGS}x${MINUTES}}
RAW=$OUT/raw

cargo build --release --workspace --bin rhp-ingest --example read_floor
TARGET=${CARGO_TARGET_DIR:-target}
BIN=$TARGET/release/rhp-ingest
FLOOR=$TARGET/release/examples/read_floor
python3 -c "import pandas, pyarrow" 2>/dev/null || python3 -m pip install --quiet pandas pyarrow

if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  $BIN synth highd --out "$RAW" --recordings "$RECORDINGS" --minutes "$MINUTES" --seed 1
  touch "$RAW/.complete"
fi
csv_bytes=$(du -cb "$RAW"/*.csv | tail -1 | cut -f1)
raw_rows=$(( $(cat "$RAW"/*_tracks.csv | wc -l) - RECORDINGS ))
cat "$RAW"/*.csv > /dev/null   # warm the page cache

median() { sort -n | awk '{a[NR]=$1} END {print a[int((NR+1)/2)]}'; }
timed() { # prints "seconds peak_rss_kb" of the command
  /usr/bin/time -f "%e %M" -o "$OUT/time.txt" "$@" > "$OUT/last.out" 2> "$OUT/last.err" || { cat "$OUT/last.err"; exit 1; }
  cat "$OUT/time.txt"
}

floor_s=(); floor_rss=(); ours_s=(); ours_rss=()
for _ in $(seq "$RUNS"); do
  read -r s m < <(timed $FLOOR "$RAW"); floor_s+=("$s"); floor_rss+=("$m")
  rm -rf "$OUT/store"
  read -r s m < <(timed $BIN highd --raw "$RAW" --store "$OUT/store" --json); ours_s+=("$s"); ours_rss+=("$m")
done
out_rows=$(python3 -c "import json,sys; print(json.load(open('$OUT/last.out'))['rows'])")
rm -rf "$OUT/pandas"
read -r pandas_s pandas_rss < <(timed python3 bench/ingest/pandas_ingest.py "$RAW" "$OUT/pandas")

f=$(printf '%s\n' "${floor_s[@]}" | median); fr=$(printf '%s\n' "${floor_rss[@]}" | median)
o=$(printf '%s\n' "${ours_s[@]}" | median); orss=$(printf '%s\n' "${ours_rss[@]}" | median)
python3 - "$raw_rows" "$out_rows" "$csv_bytes" "$f" "$fr" "$o" "$orss" "$pandas_s" "$pandas_rss" <<'PY'
import sys, os
raw_rows, out_rows, csv_bytes = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
f, fr, o, orss, p, prss = (float(x) for x in sys.argv[4:])
mb = csv_bytes / 1e6
print(f"machine: {os.cpu_count()} cores; {raw_rows} raw rows ({mb:.0f} MB of CSV) -> {out_rows} tracks rows at 5 Hz")
print("| what | wall s | raw rows/s | CSV MB/s | peak RSS MB |")
print("|---|---|---|---|---|")
for name, s, rss in [("polars read only (floor)", f, fr), ("rhp-ingest highd", o, orss), ("pandas implementation", p, prss)]:
    print(f"| {name} | {s:.1f} | {raw_rows / s / 1e6:.2f} M | {mb / s:.0f} | {rss / 1024:.0f} |")
print(f"rhp-ingest / floor = {o / f:.2f}x the floor's time; pandas / rhp-ingest = {p / o:.1f}x")
PY
