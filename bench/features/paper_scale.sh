#!/usr/bin/env bash
# highD at the paper's sampling, at full scale, in release: R generated recordings of M minutes
# (default 60 x 15, about highD's 16.5 h), ingested at 25 Hz, then `rhp-features --preset
# paper` with the layout left to its size rule (`auto`: keys where the dense files would exceed
# 4 GB). Prints each step's wall time and peak RSS (/usr/bin/time), the windows, windows per
# recording-hour and the bytes of each store folder, as one Markdown table.
#
# usage: bench/features/paper_scale.sh [--recordings R] [--minutes M] [--out DIR]
#   --out: where the raw data and the store go (default bench/out/paper-scale; several GB)
set -euo pipefail
cd "$(dirname "$0")/../.."
R=60; M=15; OUT=bench/out/paper-scale
while [ $# -gt 0 ]; do
  case "$1" in
    --recordings) R=$2; shift 2;;
    --minutes) M=$2; shift 2;;
    --out) OUT=$2; shift 2;;
    -h|--help) sed -n '2,9p' "$0" | sed 's/^# \{0,1\}//'; exit 0;;
    *) echo "bench/features/paper_scale.sh: unknown argument $1" >&2; exit 2;;
  esac
done
TARGET=${CARGO_TARGET_DIR:-target}
cargo build --quiet --release --workspace --bin rhp-ingest --bin rhp-features
B=$TARGET/release
mkdir -p "$OUT"
RAW=$OUT/raw-$R-$M; S=$OUT/store-$R-$M
if [ ! -f "$RAW/.complete" ]; then
  rm -rf "$RAW"
  "$B/rhp-ingest" synth highd --out "$RAW" --recordings "$R" --minutes "$M" --seed 7 > "$OUT/synth.log" 2>&1
  touch "$RAW/.complete"
fi
rm -rf "$S"
step() { # name, command...: wall seconds and peak RSS MB of one step
  local name=$1; shift
  local t0; t0=$(date +%s.%N)
  /usr/bin/time -f '%M' -o "$OUT/$name.rss" "$@" > "$OUT/$name.log" 2>&1
  echo "$name $(echo "$(date +%s.%N) - $t0" | bc) $(( $(tail -1 "$OUT/$name.rss") / 1024 ))" >> "$OUT/steps.txt"
}
: > "$OUT/steps.txt"
step ingest "$B/rhp-ingest" highd --raw "$RAW" --store "$S" --hz 25
step features "$B/rhp-features" --store "$S" --datasets highD --preset paper
windows=$(grep -o 'windows: [0-9]* done.*' "$OUT/features.log" | grep -o '[0-9]* rows' | cut -d' ' -f1)
tag=$(python3 -c "import pyarrow.parquet as pq,glob; f=sorted(glob.glob('$S/windows/highD/*.parquet'))[0]; print(pq.ParquetFile(f).metadata.metadata[b'rhp.schema'].decode())" 2>/dev/null || echo unknown)
echo "machine: $(nproc) cores, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), load average $(cut -d' ' -f1-3 /proc/loadavg); release build; commit $(git rev-parse --short HEAD 2>/dev/null || echo unknown); $R generated highD recordings of $M min at 25 Hz" | tee "$OUT/machine.txt"
echo
echo "| step | wall s | peak RSS MB |"
echo "|---|---:|---:|"
while read -r name s rss; do printf '| %s | %.1f | %s |\n' "$name" "$s" "$rss"; done < "$OUT/steps.txt"
echo
echo "| windows | per recording-hour | windows files | layout (schema tag) | tracks | risk | windows |"
echo "|---:|---:|---:|---|---:|---:|---:|"
printf '| %s | %.0f | %s | %s | %s | %s | %s |\n' "$windows" "$(echo "$windows / ($R * $M / 60)" | bc -l)" \
  "$(ls "$S/windows/highD" | grep -c parquet)" "$tag" \
  "$(du -sh "$S/tracks" | cut -f1)" "$(du -sh "$S/risk" | cut -f1)" "$(du -sh "$S/windows" | cut -f1)"
