#!/usr/bin/env bash
# Fuzzes every reader of the pipeline in release (docs/fuzz.md):
#   bench/fuzz/run.sh CASES [READERS]
# CASES per reader (the goal: 100000), READERS `all` or a comma-separated list (highd,
# shrp2-h5, shrp2-csv, shrp2-parquet, tracks, windows, intentions, checkpoints). Builds the
# `rhp-fuzz` driver in release, runs each reader's cases on JOBS worker threads, and prints a
# Markdown table (cases, rejected, accepted, panics, panics a reader's guard turned into an
# error, unnamed errors, invalid outputs, hangs, slowest case, time, rate) with the machine it
# ran on. Exit 0 only when nothing was found.
#
# Environment: SEED (default 20), JOBS (worker threads per reader, default: the cores),
# TIME_LIMIT_S (a case running longer is a hang, default 10), OUT (reports and the log,
# default target/fuzz), CARGO_TARGET_DIR. A finding prints the command that replays its case.
set -euo pipefail
cd "$(dirname "$0")/../.."
CASES=${1:?usage: bench/fuzz/run.sh CASES [READERS]}
READERS=${2:-all}
SEED=${SEED:-20}
JOBS=${JOBS:-$(nproc)}
TIME_LIMIT_S=${TIME_LIMIT_S:-10}
target=${CARGO_TARGET_DIR:-target}
OUT=${OUT:-$target/fuzz}
mkdir -p "$OUT"
cargo build --release --workspace --bin rhp-fuzz --quiet
json=$OUT/report-$CASES.jsonl
log=$OUT/fuzz-$CASES.log
rm -f "$json"
start=$(date +%s)
rc=0
"$target/release/rhp-fuzz" "$READERS" --cases "$CASES" --seed "$SEED" --jobs "$JOBS" \
  --time-limit-s "$TIME_LIMIT_S" --work "$OUT/work" --json "$json" 2>"$log" || rc=$?
seconds=$(( $(date +%s) - start ))
cpu=$(grep -m1 'model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2 | sed 's/^ *//' || true)
echo
echo "rhp-fuzz $READERS, $CASES cases per reader, seed $SEED, $JOBS threads, per-case limit ${TIME_LIMIT_S} s"
echo "machine: $(nproc) cores${cpu:+ ($cpu)}, $(date -u +%Y-%m-%d); total ${seconds} s"
echo
echo "| reader | cases | rejected (error names the file) | accepted | panics | caught by a guard | unnamed errors | invalid outputs | hangs | slowest case | time | cases/s |"
echo "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
if [ -s "$json" ]; then
  # One JSON object per line; the fields are flat numbers and a name.
  while IFS= read -r line; do
    field() { echo "$line" | sed -n "s/.*\"$1\":\([^,}]*\).*/\1/p" | tr -d '"'; }
    c=$(field cases); s=$(field seconds)
    printf '| %s | %s | %s | %s | %s | %s | %s | %s | %s | %.0f ms | %.0f s | %.0f |\n' \
      "$(field reader)" "$c" "$(field rejected)" "$(field accepted)" "$(field panics)" \
      "$(field guarded_panics)" \
      "$(field unnamed_errors)" "$(field invalid_outputs)" "$(field hangs)" "$(field max_case_ms)" \
      "$s" "$(echo "$c $s" | awk '{ if ($2 > 0) print $1 / $2; else print 0 }')"
  done < "$json"
fi
case $rc in
  0) echo; echo "no findings (log: $log)" ;;
  3) echo; echo "a case ran past ${TIME_LIMIT_S} s (a hang): see $log" >&2 ;;
  *) echo; echo "findings above (exit $rc; log: $log)" >&2 ;;
esac
exit "$rc"
