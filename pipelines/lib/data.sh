#!/usr/bin/env bash
# Generated data into a store (sourced; BIN set), shared by demo.sh and ablation.sh.
#
# generated_store STORE RAW HIGHD_RECORDINGS MINUTES SHRP2_EVENTS SEED STRIDE K: raw highD- and
# SHRP2-format data in RAW (generated once per configuration: the generators are
# deterministic), then ingest, per-step risk and windows every STRIDE steps, and K intentions
# from highD's training split, each stage incremental.
generated_store() {
  local store=$1 raw=$2 recordings=$3 minutes=$4 events=$5 seed=$6 stride=$7 k=$8
  if [ ! -f "$raw/highD/.complete-$recordings-$minutes-$seed" ]; then
    rm -rf "$raw/highD"
    $BIN/rhp-ingest synth highd --out "$raw/highD" --recordings "$recordings" --minutes "$minutes" --seed "$seed"
    touch "$raw/highD/.complete-$recordings-$minutes-$seed"
  fi
  if [ ! -f "$raw/SHRP2/.complete-$events-$seed" ]; then
    rm -rf "$raw/SHRP2"
    $BIN/rhp-ingest synth shrp2 --out "$raw/SHRP2" --events "$events" --seed "$seed"
    touch "$raw/SHRP2/.complete-$events-$seed"
  fi
  $BIN/rhp-ingest highd --raw "$raw/highD" --store "$store"
  $BIN/rhp-ingest shrp2 --raw "$raw/SHRP2" --store "$store"
  $BIN/rhp-features --store "$store" --stride "$stride"
  $BIN/rhp-cluster --store "$store" --datasets highD --k "$k" --seed "$seed"
}
