#!/usr/bin/env bash
# The paper's SHRP2 configuration on bird's-eye-view reconstructions: ingest the events,
# per-step risk and windows, J = 100 intentions from the SHRP2 training split, the RHP model
# with 3 encoder and 2 decoder layers (12 epochs, batch 128), then evaluation with the
# baselines, per crash / near-crash / safe and per collision group. Incremental like every stage.
#
#   pipelines/shrp2.sh RAW_DIR                       # store in ./store
#   STORE=/data/rhp ABLATIONS="a rhp i ii iii" pipelines/shrp2.sh /data/shrp2/bev
#   BASELINES="cs-lstm s-lstm" pipelines/shrp2.sh /data/shrp2/bev   # with CS-LSTM and S-LSTM
#
# RAW_DIR holds the events as pandas .h5 files (or their CSV / Parquet exports; see README).
# Environment as for pipelines/highd.sh (RUN defaults to rhp-shrp2).
set -euo pipefail
if [ "${1:-}" = "--preset" ]; then export PRESET=${2:?--preset default|paper}; shift 2; fi
RAW=${1:?usage: pipelines/shrp2.sh RAW_DIR}
cd "$(dirname "$0")/.."
DATASET=SHRP2 ENCODER_LAYERS=3 DECODER_LAYERS=2 RUN=${RUN:-rhp-shrp2} \
  exec pipelines/lib/paper.sh "$RAW"
