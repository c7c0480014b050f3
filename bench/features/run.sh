#!/usr/bin/env bash
# Benchmark of `rhp-ingest highd` + `rhp-features` at highD scale (default 60 recordings x 15 min,
# about 21 million raw rows), and in the same run `rhp-features` beside a numpy / pandas
# implementation of the same per-step risk and windowing (numpy_features.py) on a subset of
# SUBSET recordings (the numpy run also checks its risk values and window counts against ours).
# The subset runs alternate between the implementations, RUNS times each; medians are printed.
#
#   CARGO_TARGET_DIR=/work/target-release bench/features/run.sh          # full scale
#   RECORDINGS=4 MINUTES=5 SUBSET=1 RUNS=1 bench/features/run.sh         # a quick look
#   BASELINE=path/to/old/rhp-features bench/features/run.sh              # also an older build on
#       the subset, with its store compared value by value with this build's (compare_stores.py)
#   INGEST_BIN=... FEATURES_BIN=... bench/features/run.sh                # prebuilt binaries
#
# Needs python3 with numpy, pandas and pyarrow (installed when missing).
set -euo pipefail
cd "$(dirname "$0")/../.."
RECORDINGS=${RECORDINGS:-60}
MINUTES=${MINUTES:-15}
SUBSET=${SUBSET:-2}
RUNS=${RUNS:-3}             # runs of each implementation on the subset (medians reported)
FULL_RUNS=${FULL_RUNS:-1}   # runs of ingest + features at full scale (medians reported)
BASELINE=${BASELINE:-}      # optional older rhp-features binary, run on the subset too
OUT=${OUT:-bench/out/features-${RECORDINGS}x${MINUTES}}
RAW=${RAW:-bench/out/ingest-${RECORDINGS}x${MINUTES}/raw}
mkdir -p "$OUT"

TARGET=${CARGO_TARGET_DIR:-target}
INGEST=${INGEST_BIN:-$TARGET/release/rhp-ingest}        # INGEST_BIN / FEATURES_BIN: prebuilt
FEATURES=${FEATURES_BIN:-$TARGET/release/rhp-features}  # binaries (then nothing is built)
if [ -z "${INGEST_BIN:-}" ] || [ -z "${FEATURES_BIN:-}" ]; then
  cargo build --release -q --workspace --bin rhp-ingest --bin rhp-features
fi
python3 -c "import numpy, pandas, pyarrow" 2>/dev/null || python3 -m pip install --quiet numpy pandas pyarrow

if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  mkdir -p "$RAW"
  $INGEST synth highd --out "$RAW" --recordings "$RECORDINGS" --minutes "$MINUTES" --seed 1
  touch "$RAW/.complete"
fi
raw_rows=$(( $(cat "$RAW"/*_tracks.csv | wc -l) - RECORDINGS ))
cat "$RAW"/*.csv > /dev/null   # warm the page cache

timed() { # prints "seconds peak_rss_kb cpu_seconds" (user + system) of the command; its
  # stdout goes to $OUT/last.out. CPU seconds are reported beside wall time because on a shared
  # machine the wall time mostly measures the other load.
  /usr/bin/time -f "%e %M %U %S" -o "$OUT/time.txt" "$@" > "$OUT/last.out" 2> "$OUT/last.err" || { cat "$OUT/last.err"; exit 1; }
  awk '{printf "%s %s %.2f\n", $1, $2, $3 + $4}' "$OUT/time.txt"
}
json() { python3 -c "import json,sys; d=json.load(open('$OUT/last.out')); print($1)"; }
median() { printf '%s\n' "$@" | sort -g | awk '{v[NR]=$1} END {print (NR%2) ? v[(NR+1)/2] : (v[NR/2]+v[NR/2+1])/2}'; }

# Full scale: ingest, then risk + windows of every recording.
ING_S=(); ING_RSS=(); FEAT_S=(); FEAT_RSS=()
for run in $(seq "$FULL_RUNS"); do
  rm -rf "$OUT/store"
  read -r s rss _ < <(timed $INGEST highd --raw "$RAW" --store "$OUT/store" --json)
  ING_S+=("$s"); ING_RSS+=("$rss")
  tracks_rows=$(json "d['rows']")
  read -r s rss _ < <(timed $FEATURES --store "$OUT/store" --datasets highD --json)
  FEAT_S+=("$s"); FEAT_RSS+=("$rss")
  windows=$(json "sum(s['rows'] for s in d['windows'])")
  echo "full run $run: ingest ${ING_S[-1]} s, features ${FEAT_S[-1]} s" >&2
done
win_bytes=$(du -cb "$OUT"/store/windows/highD/*.parquet | tail -1 | cut -f1)
risk_bytes=$(du -cb "$OUT"/store/risk/highD/*.parquet | tail -1 | cut -f1)

# The same subset through both implementations, alternating.
mkdir -p "$OUT/sub/tracks/highD"
rm -f "$OUT"/sub/tracks/highD/*.parquet
ls "$OUT"/store/tracks/highD/*.parquet | head -n "$SUBSET" | xargs -I{} cp {} "$OUT/sub/tracks/highD/"
SUB_S=(); SUB_RSS=(); NP_S=(); NP_RSS=(); BASE_S=(); BASE_RSS=(); SUB_CPU=(); NP_CPU=(); BASE_CPU=()
for run in $(seq "$RUNS"); do
  rm -rf "$OUT/sub/risk" "$OUT/sub/windows"
  read -r s rss cpu < <(timed $FEATURES --store "$OUT/sub" --datasets highD --json)
  SUB_S+=("$s"); SUB_RSS+=("$rss"); SUB_CPU+=("$cpu")
  sub_windows=$(json "sum(s['rows'] for s in d['windows'])")
  rm -rf "$OUT/numpy"
  read -r s rss cpu < <(timed python3 bench/features/numpy_features.py "$OUT/sub/tracks/highD" "$OUT/numpy" --check "$OUT/sub/risk/highD")
  # The --check work (reading our files, comparing) is not the implementation's: leave it out.
  check_s=$(sed -nE 's/^check took ([0-9.]+) s$/\1/p' "$OUT/last.err")
  NP_S+=("$(python3 -c "print(f'{$s - ${check_s:-0}:.2f}')")"); NP_RSS+=("$rss")
  NP_CPU+=("$(python3 -c "print(f'{max($cpu - ${check_s:-0}, 0):.2f}')")")  # check time taken as CPU
  check=$(grep "max relative difference" "$OUT/last.err" || true)
  if [ -n "$BASELINE" ]; then
    rm -rf "$OUT/base" && mkdir -p "$OUT/base/tracks" && cp -r "$OUT/sub/tracks/highD" "$OUT/base/tracks/"
    read -r s rss cpu < <(timed "$BASELINE" --store "$OUT/base" --datasets highD --json)
    BASE_S+=("$s"); BASE_RSS+=("$rss"); BASE_CPU+=("$cpu")
  fi
  echo "subset run $run: rhp-features ${SUB_S[-1]} s (CPU ${SUB_CPU[-1]}), numpy ${NP_S[-1]} s (CPU ${NP_CPU[-1]})${BASELINE:+, baseline ${BASE_S[-1]} s (CPU ${BASE_CPU[-1]})}" >&2
done
sub_bytes=$(du -cb "$OUT"/sub/windows/highD/*.parquet | tail -1 | cut -f1)
base_line=""
if [ -n "$BASELINE" ]; then
  base_bytes=$(du -cb "$OUT"/base/windows/highD/*.parquet | tail -1 | cut -f1)
  python3 bench/features/compare_stores.py "$OUT/base" "$OUT/sub" | tail -1 >&2
  base_line="$(median "${BASE_S[@]}") $(median "${BASE_RSS[@]}") $base_bytes $(median "${BASE_CPU[@]}")"
fi

python3 - "$raw_rows" "$tracks_rows" "$(median "${ING_S[@]}")" "$(median "${ING_RSS[@]}")" \
  "$(median "${FEAT_S[@]}")" "$(median "${FEAT_RSS[@]}")" "$windows" "$win_bytes" "$risk_bytes" \
  "$SUBSET" "$sub_windows" "$(median "${SUB_S[@]}")" "$(median "${SUB_RSS[@]}")" \
  "$(median "${NP_S[@]}")" "$(median "${NP_RSS[@]}")" "$check" "$RUNS" "$FULL_RUNS" "$sub_bytes" "$base_line" \
  "$(median "${SUB_CPU[@]}")" "$(median "${NP_CPU[@]}")" <<'PY'
import os, sys
a = sys.argv[1:]
raw_rows, tracks_rows = int(a[0]), int(a[1])
ingest_s, ingest_rss, feat_s, feat_rss = float(a[2]), float(a[3]), float(a[4]), float(a[5])
windows, win_bytes, risk_bytes = int(a[6]), int(a[7]), int(a[8])
subset, sub_windows, sub_s, sub_rss, np_s, np_rss = int(a[9]), int(a[10]), float(a[11]), float(a[12]), float(a[13]), float(a[14])
check, runs, full_runs, sub_bytes, base = a[15], int(a[16]), int(a[17]), int(a[18]), a[19].split()
sub_cpu, np_cpu = float(a[20]), float(a[21])
cpu = next((l.split(":", 1)[1].strip() for l in open("/proc/cpuinfo") if l.startswith("model name")), "?")
load = open("/proc/loadavg").read().split()[0]
print(f"machine: {os.cpu_count()} cores ({cpu}), load average {load} at the end; "
      f"{raw_rows} raw rows -> {tracks_rows} tracks rows at 5 Hz -> {windows} windows")
print(f"medians of {full_runs} full-scale run(s) and {runs} subset run(s) of each implementation")
print("| what | wall s | CPU s | windows/s | bytes/window | peak RSS MB |")
print("|---|---|---|---|---|---|")
print(f"| rhp-ingest highd | {ingest_s:.1f} | | | | {ingest_rss/1024:.0f} |")
print(f"| rhp-features (risk + windows) | {feat_s:.1f} | | {windows/feat_s:.0f} | {win_bytes/max(windows,1):.0f} | {feat_rss/1024:.0f} |")
print(f"| ingest + features | {ingest_s+feat_s:.1f} | | | | {max(ingest_rss, feat_rss)/1024:.0f} |")
print(f"| rhp-features, {subset} recordings | {sub_s:.2f} | {sub_cpu:.2f} | {sub_windows/sub_s:.0f} | {sub_bytes/max(sub_windows,1):.0f} | {sub_rss/1024:.0f} |")
if base:
    bs, brss, bbytes, bcpu = float(base[0]), float(base[1]), int(base[2]), float(base[3])
    print(f"| baseline rhp-features, same {subset} recordings | {bs:.2f} | {bcpu:.2f} | {sub_windows/bs:.0f} | {bbytes/max(sub_windows,1):.0f} | {brss/1024:.0f} |")
print(f"| numpy / pandas, same {subset} recordings | {np_s:.1f} | {np_cpu:.1f} | {sub_windows/np_s:.0f} | | {np_rss/1024:.0f} |")
print(f"speed-up over numpy / pandas: {np_s/sub_s:.1f}x wall, {np_cpu/sub_cpu:.1f}x CPU"
      + (f"; over the baseline build: {float(base[0])/sub_s:.2f}x wall, {float(base[3])/sub_cpu:.2f}x CPU" if base else "")
      + f"; risk files {risk_bytes/1e6:.0f} MB, windows files {win_bytes/1e6:.0f} MB")
print(check)
PY
