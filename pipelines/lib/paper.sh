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
lower=$(echo "$DATASET" | tr '[:upper:]' '[:lower:]')

pipelines/setup.sh
# Release build: the full datasets take hours in a debug build.
cargo build --release --workspace --bins --quiet ${FEATURES:+--features "rhp-train/$FEATURES"}
BIN=target/release

$BIN/rhp-ingest "$lower" --raw "$RAW" --store "$STORE"
$BIN/rhp-features --store "$STORE" --datasets "$DATASET"
$BIN/rhp-cluster --store "$STORE" --datasets "$DATASET" --k "$K" --seed "$SEED"
source pipelines/lib/runs.sh
RUNS=$(train_and_evaluate "$STORE" "$DATASET" "$DATASET-k$K" "$RUN" rhp "$ABLATIONS" \
  --epochs "$EPOCHS" --batch "$BATCH" --seed "$SEED" --device "$DEVICE" \
  --encoder-layers "$ENCODER_LAYERS" --decoder-layers "$DECODER_LAYERS")
if [ -n "$BASELINES" ]; then
  # The learned baselines (CS-LSTM, S-LSTM) on the same windows, the same epochs and batch.
  RUNS="$RUNS,$(train_and_evaluate_baselines "$STORE" "$DATASET" "$RUN" "$BASELINES" \
    --epochs "$EPOCHS" --batch "$BATCH" --seed "$SEED" --device "$DEVICE")"
fi
$BIN/rhp-eval compare --store "$STORE" --runs "$RUNS"
