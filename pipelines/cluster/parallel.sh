#!/usr/bin/env bash
# GNU parallel on one machine (or over ssh with --sshloginfile and a shared STORE):
#   STORE=store RAW=raw SHARDS=8 JOBS=4 pipelines/cluster/parallel.sh
# The line itself, to paste elsewhere:
#   parallel -j "$JOBS" --halt now,fail=1 pipelines/cluster/shard.sh {} "$SHARDS" ::: $(seq 1 "$SHARDS") && pipelines/cluster/finish.sh
set -euo pipefail
cd "$(dirname "$0")/../.."
: "${STORE:?set STORE}" "${RAW:?set RAW}"
SHARDS=${SHARDS:-8}
JOBS=${JOBS:-$SHARDS}
export STORE RAW BIN="${BIN:-target/release}" THREADS="${THREADS:-1}"
parallel -j "$JOBS" --halt now,fail=1 pipelines/cluster/shard.sh {} "$SHARDS" ::: $(seq 1 "$SHARDS") \
  && pipelines/cluster/finish.sh
