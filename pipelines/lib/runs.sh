# Training and evaluation of a run and its ablations, shared by the pipelines (sourced; BIN set).
#
# train_and_evaluate STORE DATASETS INTENTIONS RUN VARIANT "ABLATIONS" [rhp-train options...]
# trains RUN (VARIANT) and one run per ablation variant (RUN with the variant in place of
# `rhp`), evaluates each with the baselines, and prints the comma-separated run names for
# `rhp-eval compare`. EVAL_DATASETS (comma-separated) evaluates on other datasets' windows
# too (default: the run's training datasets); EVAL_QUIET=1 evaluates without printing the tables
# (for a script that prints them once, with `rhp-eval compare`). A finished run is left as it is (training is not incremental by design:
# a new configuration needs a new run name, or --resume with more --epochs extends it).
#
# train_and_evaluate_baselines STORE DATASETS RUN "MODELS" [rhp-train options...] does the
# same for the learned baselines (MODELS: `cs-lstm s-lstm`; runs named as the ablations, e.g.
# rhp-highd -> cs-lstm-highd), which need no intentions.

# train_one STORE NAME [rhp-train options...]: trains NAME unless it is finished (resumes a
# killed run, also one killed after its first epoch's best model), then evaluates it.
train_one() {
  local store=$1 name=$2
  shift 2
  if [ -f "$store/runs/$name/checkpoints/latest.json" ]; then
    # Continues a run killed after a checkpoint (it has a best model from an earlier epoch,
    # but not its last epochs); a finished run has nothing left to do.
    $BIN/rhp-train --store "$store" --run "$name" --resume >&2 || return 1
  elif [ ! -f "$store/runs/$name/best/model.bpk" ]; then
    $BIN/rhp-train --store "$store" --run "$name" "$@" >&2 || return 1
  else
    echo "rhp-train: run $name exists; skipped" >&2
  fi
  $BIN/rhp-eval --store "$store" --run "$name" ${EVAL_DATASETS:+--datasets "$EVAL_DATASETS"} \
    ${EVAL_QUIET:+--quiet} >&2 || return 1
}

# The run name of `kind` (a variant or a model) beside RUN: RUN with `kind` in place of `rhp`
# (RUN-kind where RUN has no `rhp`).
run_name() {
  local run=$1 kind=$2 name
  name=${run/rhp/$kind}
  [ "$name" = "$run" ] && name="$run-$kind"
  echo "$name"
}

train_and_evaluate() {
  local store=$1 datasets=$2 intentions=$3 run=$4 variant=$5 ablations=$6
  shift 6
  local runs="" v name
  for v in $variant $ablations; do
    if [ "$v" = "$variant" ]; then name=$run; else name=$(run_name "$run" "$v"); fi
    train_one "$store" "$name" --datasets "$datasets" --intentions "$intentions" \
      --variant "$v" "$@" || return 1
    runs="${runs:+$runs,}$name"
  done
  echo "$runs"
}

train_and_evaluate_baselines() {
  local store=$1 datasets=$2 run=$3 models=$4
  shift 4
  local runs="" m name
  for m in $models; do
    name=$(run_name "$run" "$m")
    train_one "$store" "$name" --datasets "$datasets" --model "$m" "$@" || return 1
    runs="${runs:+$runs,}$name"
  done
  echo "$runs"
}
