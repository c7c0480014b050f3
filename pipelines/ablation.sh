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
#   TRAIN_ON=SHRP2 SHRP2_EVENTS=1100 METHODS=rhp pipelines/ablation.sh  # trained on SHRP2, with Fig. 4 / 5
#
# Environment: STORE (ablation-store), RAW (ablation-raw), HIGHD_RECORDINGS (6), MINUTES (3),
# SHRP2_EVENTS (60), STRIDE (5), EPOCHS (3), BATCH (16), K (100), SEEDS ("0 1 2"), METHODS
# ("rhp a b rhp:paper"), TRAIN_ON (highD, or SHRP2: every run trains on that dataset's windows
# with intentions clustered from its training split, runs named abl-shrp2-...), NAME (highd, or
# shrp2), PLOTS (1 to draw each run's plots, Fig. 4 and Fig. 5 among them; the default with
# TRAIN_ON=SHRP2), DATA_SEED (11), EXTRA (more rhp-train options for every run).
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
TRAIN_ON=${TRAIN_ON:-highD}
case $TRAIN_ON in
  highD) prefix=abl; PLOTS=${PLOTS:-0} ;;
  SHRP2) prefix=abl-shrp2; PLOTS=${PLOTS:-1} ;;
  *) echo "ablation: TRAIN_ON must be highD or SHRP2, not $TRAIN_ON" >&2; exit 2 ;;
esac
NAME=${NAME:-$(echo "$TRAIN_ON" | tr 'A-Z' 'a-z')}
DATA_SEED=${DATA_SEED:-11}
EXTRA=${EXTRA:-}

pipelines/setup.sh
source pipelines/lib/build.sh
build_bins debug

# Raw data is generated once per configuration (the generators are deterministic).
source pipelines/lib/data.sh
generated_store "$STORE" "$RAW" "$HIGHD_RECORDINGS" "$MINUTES" "$SHRP2_EVENTS" "$DATA_SEED" "$STRIDE" "$K"
# generated_store clusters highD's intentions; SHRP2's are clustered from its own training split.
if [ "$TRAIN_ON" = SHRP2 ]; then
  $BIN/rhp-cluster --store "$STORE" --datasets SHRP2 --k "$K" --seed "$DATA_SEED"
fi
eval_plots=()
[ "$PLOTS" = 1 ] || eval_plots=(--no-plots)

start=$(date +%s)
sets=()
for method in $METHODS; do
  variant=${method%%:*}
  opts=()
  label=$variant
  case $variant in
    # The learned baselines are models of their own (no variant, no intentions).
    cs-lstm | s-lstm) opts+=(--model "$variant") ;;
    *) opts+=(--variant "$variant" --intentions "$TRAIN_ON-k$K") ;;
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
    run="$prefix-$(echo "$label" | tr ':=,' '---')-s$seed"
    if [ -f "$STORE/runs/$run/checkpoints/latest.json" ]; then
      # Continues a killed run where it stopped; a finished one has nothing left to do.
      $BIN/rhp-train --store "$STORE" --run "$run" --resume >&2
    elif [ ! -f "$STORE/runs/$run/best/model.bpk" ]; then
      rm -rf "$STORE/runs/$run"
      # shellcheck disable=SC2086
      $BIN/rhp-train --store "$STORE" --datasets "$TRAIN_ON" --run "$run" \
        "${opts[@]}" --epochs "$EPOCHS" --batch "$BATCH" --seed "$seed" $EXTRA >&2
    fi
    $BIN/rhp-eval --store "$STORE" --run "$run" --datasets highD,SHRP2 "${eval_plots[@]}" >&2
    runs="${runs:+$runs,}$run"
  done
  sets+=(--set "$label=$runs")
done
echo "ablation: trained and evaluated in $(( $(date +%s) - start )) s" >&2
$BIN/rhp-eval seeds --store "$STORE" "${sets[@]}" --out "$STORE/ablation/$NAME.parquet"
echo "rows: $STORE/ablation/$NAME.parquet"
