#!/usr/bin/env bash
# One shard of the sharded steps, the unit of work every engine in this folder schedules:
#   STORE=/shared/store RAW=/shared/raw BIN=/opt/rhp/bin pipelines/cluster/shard.sh I N
# runs the highD and SHRP2 ingest (of RAW/highD and RAW/SHRP2, where present) and then the
# features stage, each with `--shard I/N`, on the shared store. No barrier is needed between
# the two: a features unit (`highD/07`) needs only the ingest unit of the same name, which the
# stable hash of the name puts in the same shard. Shards run side by side on one store (each
# holds its own lock; the manifests are merged under a lock), and each step is incremental, so
# a failed or pre-empted shard is simply run again.
#
# Environment: STORE, RAW (required); BIN (default target/release); THREADS (worker threads
# per step, default one per core); HZ (ingest rate, default 5); FEATURES_ARGS (more
# rhp-features options, e.g. "--stride 5").
set -euo pipefail
I=${1:?usage: shard.sh I N (1 <= I <= N)}
N=${2:?usage: shard.sh I N (1 <= I <= N)}
: "${STORE:?set STORE to the shared store}" "${RAW:?set RAW to the raw data folder}"
BIN=${BIN:-target/release}
threads=()
[ -n "${THREADS:-}" ] && threads=(--threads "$THREADS")
read -r -a features_args <<< "${FEATURES_ARGS:-}"
for dataset in highD SHRP2; do
  if [ -d "$RAW/$dataset" ]; then
    lower=$(echo "$dataset" | tr '[:upper:]' '[:lower:]')
    "$BIN/rhp-ingest" "$lower" --raw "$RAW/$dataset" --store "$STORE" --hz "${HZ:-5}" \
      --shard "$I/$N" "${threads[@]+"${threads[@]}"}"
  fi
done
"$BIN/rhp-features" --store "$STORE" --shard "$I/$N" "${threads[@]+"${threads[@]}"}" \
  "${features_args[@]+"${features_args[@]}"}"
