#!/usr/bin/env bash
# The embedded default, end to end from nothing: generate small highD-format and SHRP2-format
# datasets, ingest them into a store, compute per-step risk and windows, cluster the intention
# trajectories, train the RHP model for a few epochs on the CPU, and print what the store holds.
# (Evaluation, baselines and plots come with the evaluation stage.) Idempotent and
# incremental: a second run does no work; new recordings are the only work of the next run.
#
#   pipelines/demo.sh            # raw data in demo-raw/, the store in demo-store/
#   STORE=/tmp/s RAW=/tmp/r HIGHD_RECORDINGS=2 MINUTES=0.5 pipelines/demo.sh
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=${STORE:-demo-store}
RAW=${RAW:-demo-raw}
HIGHD_RECORDINGS=${HIGHD_RECORDINGS:-3}
MINUTES=${MINUTES:-2}
SHRP2_EVENTS=${SHRP2_EVENTS:-40}
SEED=${SEED:-7}
STRIDE=${STRIDE:-5}      # a window every second keeps the CPU training to minutes
EPOCHS=${EPOCHS:-2}
K=${K:-100}

pipelines/setup.sh
cargo build --workspace --bins --quiet
BIN=target/debug

# Raw data is generated once per configuration (the generators are deterministic).
if [ ! -f "$RAW/highD/.complete-$HIGHD_RECORDINGS-$MINUTES-$SEED" ]; then
  rm -rf "$RAW/highD"
  $BIN/rhp-ingest synth highd --out "$RAW/highD" --recordings "$HIGHD_RECORDINGS" --minutes "$MINUTES" --seed "$SEED"
  touch "$RAW/highD/.complete-$HIGHD_RECORDINGS-$MINUTES-$SEED"
fi
if [ ! -f "$RAW/SHRP2/.complete-$SHRP2_EVENTS-$SEED" ]; then
  rm -rf "$RAW/SHRP2"
  $BIN/rhp-ingest synth shrp2 --out "$RAW/SHRP2" --events "$SHRP2_EVENTS" --seed "$SEED"
  touch "$RAW/SHRP2/.complete-$SHRP2_EVENTS-$SEED"
fi

$BIN/rhp-ingest highd --raw "$RAW/highD" --store "$STORE"
$BIN/rhp-ingest shrp2 --raw "$RAW/SHRP2" --store "$STORE"
$BIN/rhp-features --store "$STORE" --stride "$STRIDE"
$BIN/rhp-cluster --store "$STORE" --datasets highD --k "$K" --seed "$SEED"
# Training is not incremental by design: a finished run is left as it is (re-run with a new
# RUN name, or --resume with more --epochs to extend it).
RUN=demo-rhp-highd
if [ ! -f "$STORE/runs/$RUN/config.json" ]; then
  $BIN/rhp-train --store "$STORE" --datasets highD --intentions "highD-k$K" --run "$RUN" \
    --epochs "$EPOCHS" --batch 64 --seed "$SEED"
else
  echo "rhp-train: run $RUN exists; skipped"
fi

echo
echo "store $STORE:"
find "$STORE" -name '*.parquet' | sort | sed 's/^/  /'
