#!/usr/bin/env bash
# The embedded default, end to end from nothing: generate small highD-format and SHRP2-format
# datasets, ingest them into a store, compute per-step risk and windows, cluster the intention
# trajectories, train the RHP model and its risk-free ablation (variant A) for a few epochs on
# the CPU, evaluate both with the constant-velocity and constant-acceleration baselines on the
# test split, print the paper's tables once (`rhp-eval compare`) and write one HTML page of the
# results (`rhp-eval report`: tables, training curves, configurations, plots), whose path is the
# last line. Idempotent and incremental: a second run does no work; new recordings are the only
# work of the next run (and what depends on them).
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
EPOCHS=${EPOCHS:-3}
BATCH=${BATCH:-16}       # the demo's ~2000 training windows: small batches give enough steps
K=${K:-100}

pipelines/setup.sh
source pipelines/lib/build.sh
build_bins debug

# Raw data is generated once per configuration (the generators are deterministic).
source pipelines/lib/data.sh
generated_store "$STORE" "$RAW" "$HIGHD_RECORDINGS" "$MINUTES" "$SHRP2_EVENTS" "$SEED" "$STRIDE" "$K"
source pipelines/lib/runs.sh
# The highD-trained models are evaluated on both datasets' test windows (SHRP2 per crash /
# near-crash / safe as well), quietly: the tables are printed once, by compare, below.
export EVAL_QUIET=1
RUNS=$(EVAL_DATASETS=highD,SHRP2 train_and_evaluate "$STORE" highD "highD-k$K" demo-rhp-highd rhp "${ABLATIONS-a}" \
  --epochs "$EPOCHS" --batch "$BATCH" --seed "$SEED")
if [ -n "${BASELINES:-}" ]; then
  # BASELINES="cs-lstm s-lstm": the learned baselines beside them (docs/baselines.md).
  RUNS="$RUNS,$(EVAL_DATASETS=highD,SHRP2 train_and_evaluate_baselines "$STORE" highD demo-rhp-highd "$BASELINES" \
    --epochs "$EPOCHS" --batch "$BATCH" --seed "$SEED")"
fi
echo
$BIN/rhp-eval compare --store "$STORE" --runs "$RUNS"
echo
echo "store $STORE: $(find "$STORE" -name '*.parquet' | wc -l) Parquet files (docs/artifacts.md), plots in $STORE/eval/<run>/test/plots/"
# The last step: the page with everything above, its path the last line.
$BIN/rhp-eval report --store "$STORE" --runs "$RUNS" --name demo >&2
echo "the report: $STORE/reports/demo.html (open it in a browser)"
