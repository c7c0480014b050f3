#!/usr/bin/env bash
# The paper's highD configuration on real recordings: ingest the raw CSVs, per-step risk and
# windows (every step, N = 8 neighbours), J = 100 intentions from the training split, the RHP
# model (1 encoder + 1 decoder layer, 12 epochs, batch 128), then evaluation with the
# constant-velocity and constant-acceleration baselines. Every stage is incremental: re-run
# after adding recordings and only their work (and what depends on it) runs again.
#
#   pipelines/highd.sh RAW_DIR                       # store in ./store
#   STORE=/data/rhp ABLATIONS="a b c d e f g h" pipelines/highd.sh /data/highD/data
#   pipelines/highd.sh --preset paper RAW_DIR        # the paper's model form (docs/deviations.md)
#   BASELINES="cs-lstm s-lstm" pipelines/highd.sh /data/highD/data   # with CS-LSTM and S-LSTM
#
# RAW_DIR holds highD's NN_tracks.csv, NN_tracksMeta.csv and NN_recordingMeta.csv.
# Environment: STORE, RUN (default rhp-highd), EPOCHS (12), BATCH (128), SEED (0), DEVICE
# (cpu; wgpu or cuda with the cargo feature), ABLATIONS (variants to train and evaluate
# beside RHP, printed as one table), BASELINES (learned baselines trained and evaluated beside
# them: `cs-lstm s-lstm`, docs/baselines.md), FEATURES (cargo features of the build, e.g. wgpu),
# PRESET (default or paper: rhp-train --preset; also `--preset paper` as the first arguments).
set -euo pipefail
if [ "${1:-}" = "--preset" ]; then export PRESET=${2:?--preset default|paper}; shift 2; fi
RAW=${1:?usage: pipelines/highd.sh RAW_DIR}
cd "$(dirname "$0")/.."
DATASET=highD ENCODER_LAYERS=1 DECODER_LAYERS=1 RUN=${RUN:-rhp-highd} \
  exec pipelines/lib/paper.sh "$RAW"
