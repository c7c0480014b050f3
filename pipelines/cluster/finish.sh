#!/usr/bin/env bash
# The single-process steps after every shard of pipelines/cluster/shard.sh has finished:
#   STORE=/shared/store BIN=/opt/rhp/bin pipelines/cluster/finish.sh
# k-means intentions over the training windows (rhp-cluster), then training (rhp-train; it
# resumes a run that has a checkpoint, so a pre-empted job is simply run again).
#
# Environment: STORE (required); BIN (default target/release); DATASET (default highD); K
# (default 100); SEED (default 7); RUN (default rhp-<dataset>); TRAIN_ARGS (more rhp-train
# options, e.g. "--epochs 3 --device cuda").
set -euo pipefail
: "${STORE:?set STORE to the shared store}"
BIN=${BIN:-target/release}
DATASET=${DATASET:-highD}
K=${K:-100}
SEED=${SEED:-7}
RUN=${RUN:-rhp-$(echo "$DATASET" | tr '[:upper:]' '[:lower:]')}
read -r -a train_args <<< "${TRAIN_ARGS:-}"
"$BIN/rhp-cluster" --store "$STORE" --datasets "$DATASET" --k "$K" --seed "$SEED"
if [ -f "$STORE/runs/$RUN/checkpoints/latest.json" ]; then
  "$BIN/rhp-train" --store "$STORE" --run "$RUN" --resume
else
  "$BIN/rhp-train" --store "$STORE" --run "$RUN" --datasets "$DATASET" \
    --intentions "$DATASET-k$K" --seed "$SEED" "${train_args[@]+"${train_args[@]}"}"
fi
