#!/usr/bin/env bash
# Effects measured over seeds: generate a highD-format dataset larger than the demo's, train
# each chosen method (a variant, optionally with a preset: `rhp`, `a`, `b`, `rhp:paper`, ...; or
# a learned baseline: `cs-lstm`, `s-lstm`) once per seed, evaluate every run on the same test windows (highD and SHRP2, with the kinematic
# baselines), and print Table I and Tables III/IV as mean +- std over the seeds, in the paper's
# convention. The rows are also written as Parquet (`seed_summary`) to
# $STORE/ablation/<NAME>.parquet. Finished runs are kept: a re-run only trains what is missing.
#
#   pipelines/ablation.sh                                     # rhp, a, b, rhp:paper; seeds 0 1 2
#   METHODS="rhp a" SEEDS="0 1 2 3 4" pipelines/ablation.sh
#   METHODS="rhp rhp:form=output=direct" pipelines/ablation.sh  # one switch over the default
#   METHODS="rhp a cs-lstm s-lstm" pipelines/ablation.sh          # the learned baselines beside RHP
#
# Environment: STORE (ablation-store), RAW (ablation-raw), HIGHD_RECORDINGS (6), MINUTES (3),
# SHRP2_EVENTS (60), STRIDE (5), EPOCHS (3), BATCH (16), K (100), SEEDS ("0 1 2"), METHODS
# ("rhp a b rhp:paper"), NAME (highd), DATA_SEED (11), EXTRA (more rhp-train options for every run).
set -euo pipefail
cd "$(dirname "$0")/.."
STORE=${STORE:-ablation-store}
RAW=${RAW:-ablation-raw}
HIGHD_RECORDINGS=${HIGHD_RECORDINGS:-6}
MINUTES=${MINUTES:-3}
SHRP2_EVENTS=${SHRP2_EVENTS:-60}
STRIDE=${STRIDE:-5}
EPOCHS=${EPOCHS:-3}
BATCH=${BATCH:-16}
K=${K:-100}
SEEDS=${SEEDS:-0 1 2}
METHODS=${METHODS:-rhp a b rhp:paper}
NAME=${NAME:-highd}
DATA_SEED=${DATA_SEED:-11}
EXTRA=${EXTRA:-}

pipelines/setup.sh
source pipelines/lib/build.sh
build_bins debug

# Raw data is generated once per configuration (the generators are deterministic).
source pipelines/lib/data.sh
generated_store "$STORE" "$RAW" "$HIGHD_RECORDINGS" "$MINUTES" "$SHRP2_EVENTS" "$DATA_SEED" "$STRIDE" "$K"

start=$(date +%s)
sets=()
for method in $METHODS; do
  variant=${method%%:*}
  opts=()
  label=$variant
  case $variant in
    # The learned baselines are models of their own (no variant, no intentions).
    cs-lstm | s-lstm) opts+=(--model "$variant") ;;
    *) opts+=(--variant "$variant" --intentions "highD-k$K") ;;
  esac
  if [ "$method" != "$variant" ]; then
    option=${method#*:}
    case $option in
      form=*) opts+=(--form "${option#form=}") ;;
      *) opts+=(--preset "$option") ;;
    esac
    label=$method
  fi
  runs=""
  for seed in $SEEDS; do
    run="abl-$(echo "$label" | tr ':=,' '---')-s$seed"
    if [ -f "$STORE/runs/$run/checkpoints/latest.json" ]; then
      # Continues a killed run where it stopped; a finished one has nothing left to do.
      $BIN/rhp-train --store "$STORE" --run "$run" --resume >&2
    elif [ ! -f "$STORE/runs/$run/best/model.bpk" ]; then
      rm -rf "$STORE/runs/$run"
      # shellcheck disable=SC2086
      $BIN/rhp-train --store "$STORE" --datasets highD --run "$run" \
        "${opts[@]}" --epochs "$EPOCHS" --batch "$BATCH" --seed "$seed" $EXTRA >&2
    fi
    $BIN/rhp-eval --store "$STORE" --run "$run" --datasets highD,SHRP2 --no-plots >&2
    runs="${runs:+$runs,}$run"
  done
  sets+=(--set "$label=$runs")
done
echo "ablation: trained and evaluated in $(( $(date +%s) - start )) s" >&2
$BIN/rhp-eval seeds --store "$STORE" "${sets[@]}" --out "$STORE/ablation/$NAME.parquet"
echo "rows: $STORE/ablation/$NAME.parquet"
