# Training and evaluation of a run and its ablations, shared by the pipelines (sourced; BIN set).
#
# train_and_evaluate STORE DATASETS INTENTIONS RUN VARIANT "ABLATIONS" [rhp-train options...]
# trains RUN (VARIANT) and one run per ablation variant (RUN with the variant in place of
# `rhp`), evaluates each with the baselines, and prints the comma-separated run names for
# `rhp-eval compare`. EVAL_DATASETS (comma-separated) evaluates on other datasets' windows
# too (default: the run's training datasets). A finished run is left as it is (training is not incremental by design:
# a new configuration needs a new run name, or --resume with more --epochs extends it).
train_and_evaluate() {
  local store=$1 datasets=$2 intentions=$3 run=$4 variant=$5 ablations=$6
  shift 6
  local runs="" v name
  for v in $variant $ablations; do
    if [ "$v" = "$variant" ]; then name=$run; else name=${run/rhp/$v}; fi
    [ "$name" = "$run" ] && [ "$v" != "$variant" ] && name="$run-$v"
    if [ ! -f "$store/runs/$name/best/model.bpk" ]; then
      if [ -f "$store/runs/$name/checkpoints/latest.json" ]; then
        # A killed run: continue it where it stopped.
        $BIN/rhp-train --store "$store" --run "$name" --resume >&2 || return 1
      else
        $BIN/rhp-train --store "$store" --datasets "$datasets" --intentions "$intentions" \
          --run "$name" --variant "$v" "$@" >&2 || return 1
      fi
    else
      echo "rhp-train: run $name exists; skipped" >&2
    fi
    $BIN/rhp-eval --store "$store" --run "$name" ${EVAL_DATASETS:+--datasets "$EVAL_DATASETS"} >&2 || return 1
    runs="${runs:+$runs,}$name"
  done
  echo "$runs"
}
