#!/usr/bin/env bash
# Two builds of `rhp-ingest highd` against polars' bare CSV read (examples/read_floor.rs: the
# same files under the same schemas, in parallel over recordings, nothing else), alternating
# run by run so that a shared machine's load hits each alike: medians of wall and CPU time
# (user + system), and each one's ratio to the floor.
#
#   bench/ingest/side_by_side.sh FLOOR_BIN BEFORE_BIN AFTER_BIN
#   e.g. RECORDINGS=6 MINUTES=17 RUNS=7 bench/ingest/side_by_side.sh \
#          target/release/examples/read_floor /tmp/before/rhp-ingest target/release/rhp-ingest
#
# The raw folder (generated highD, seed 1) is made by AFTER_BIN on first use and kept.
set -euo pipefail
cd "$(dirname "$0")/../.."
[ $# -eq 3 ] || { sed -n 2,11p "$0" >&2; exit 2; }
FLOOR=$1; BEFORE=$2; AFTER=$3
RECORDINGS=${RECORDINGS:-6}; MINUTES=${MINUTES:-17}; RUNS=${RUNS:-7}
OUT=${OUT:-bench/out/ingest-${RECORDINGS}x${MINUTES}}
RAW=$OUT/raw
if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  "$AFTER" synth highd --out "$RAW" --recordings "$RECORDINGS" --minutes "$MINUTES" --seed 1 >/dev/null
  touch "$RAW/.complete"
fi
raw_rows=$(( $(cat "$RAW"/*_tracks.csv | wc -l) - RECORDINGS ))
cat "$RAW"/*.csv > /dev/null   # warm the page cache
TIMES=$OUT/side_by_side.txt; : > "$TIMES"
for _ in $(seq "$RUNS"); do
  for what in floor before after; do
    rm -rf "$OUT/store"
    case $what in
      floor) cmd=("$FLOOR" "$RAW");;
      before) cmd=("$BEFORE" highd --raw "$RAW" --store "$OUT/store");;
      after) cmd=("$AFTER" highd --raw "$RAW" --store "$OUT/store");;
    esac
    /usr/bin/time -f "$what %e %U %S %M" -o "$OUT/time.txt" "${cmd[@]}" > /dev/null
    cat "$OUT/time.txt" >> "$TIMES"
  done
done
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average $(cut -d' ' -f1-3 /proc/loadavg); $raw_rows raw rows, medians of $RUNS alternating runs"
python3 - "$TIMES" <<'PY'
import statistics, sys
rows = [l.split() for l in open(sys.argv[1]) if l.strip()]
wall = {w: statistics.median(float(r[1]) for r in rows if r[0] == w) for w in ("floor", "before", "after")}
cpu = {w: statistics.median(float(r[2]) + float(r[3]) for r in rows if r[0] == w) for w in wall}
rss = {w: statistics.median(float(r[4]) for r in rows if r[0] == w) / 1024 for w in wall}
print("| what | wall s | x floor | CPU s | x floor | peak RSS MB |")
print("|---|---|---|---|---|---|")
names = {"floor": "polars' bare read (floor)", "before": "`rhp-ingest highd`, before", "after": "`rhp-ingest highd`, after"}
for w in wall:
    print(f"| {names[w]} | {wall[w]:.2f} | {wall[w] / wall['floor']:.2f} | {cpu[w]:.2f} | {cpu[w] / cpu['floor']:.2f} | {rss[w]:.0f} |")
PY
