#!/usr/bin/env bash
# One dataset in the paper's configuration (called by pipelines/highd.sh and shrp2.sh, which
# set DATASET, ENCODER_LAYERS, DECODER_LAYERS and RUN).
set -euo pipefail
RAW=$1
STORE=${STORE:-store}
EPOCHS=${EPOCHS:-12}
BATCH=${BATCH:-128}
SEED=${SEED:-0}
DEVICE=${DEVICE:-cpu}
K=${K:-100}
ABLATIONS=${ABLATIONS:-}
BASELINES=${BASELINES:-}
FEATURES=${FEATURES:-}
PRESET=${PRESET:-default}
lower=$(echo "$DATASET" | tr '[:upper:]' '[:lower:]')
# PRESET=paper: the authors' sampling (docs/sampling.md): tracks at the source rate, a window
# on every raw frame, their slot neighbours (N = 30). The windows layout is rhp-features'
# default (`auto`: keys, the window keys and neighbour ids only, where the dense files would
# exceed 4 GB, as on full highD; every later stage assembles the tensors while reading);
# FEATURES_LAYOUT=dense or keys fixes it.
PRESET=${PRESET:-default}
INGEST_HZ=5
FEATURES_ARGS=()
if [ "$PRESET" = paper ]; then
  case "$DATASET" in highD) INGEST_HZ=25 ;; SHRP2) INGEST_HZ=10 ;; esac
  FEATURES_ARGS=(--preset paper ${FEATURES_LAYOUT:+--layout "$FEATURES_LAYOUT"})
fi

pipelines/setup.sh
# Release build: the full datasets take hours in a debug build.
source pipelines/lib/build.sh
build_bins release ${FEATURES:+--features "rhp-train/$FEATURES"}

$BIN/rhp-ingest "$lower" --raw "$RAW" --store "$STORE" --hz "$INGEST_HZ"
$BIN/rhp-features --store "$STORE" --datasets "$DATASET" ${FEATURES_ARGS[@]+"${FEATURES_ARGS[@]}"}
$BIN/rhp-cluster --store "$STORE" --datasets "$DATASET" --k "$K" --seed "$SEED"
source pipelines/lib/runs.sh
RUNS=$(train_and_evaluate "$STORE" "$DATASET" "$DATASET-k$K" "$RUN" rhp "$ABLATIONS" \
  --epochs "$EPOCHS" --batch "$BATCH" --seed "$SEED" --device "$DEVICE" --preset "$PRESET" \
  --encoder-layers "$ENCODER_LAYERS" --decoder-layers "$DECODER_LAYERS")
if [ -n "$BASELINES" ]; then
  # The learned baselines (CS-LSTM, S-LSTM) on the same windows, the same epochs and batch.
  RUNS="$RUNS,$(train_and_evaluate_baselines "$STORE" "$DATASET" "$RUN" "$BASELINES" \
    --epochs "$EPOCHS" --batch "$BATCH" --seed "$SEED" --device "$DEVICE")"
fi
$BIN/rhp-eval compare --store "$STORE" --runs "$RUNS"
