#!/usr/bin/env bash
# Building the stage binaries for the pipelines (sourced). `build_bins PROFILE [cargo args...]`
# builds the workspace's binaries (PROFILE `debug` or `release`) with cargo's own progress on
# stderr and sets BIN to the folder cargo put them in: `target_directory` from cargo metadata,
# so a global CARGO_TARGET_DIR (or a `build.target-dir` setting) is followed.
#
# RHP_BIN=DIR skips the build and takes the binaries in DIR as they are: a long run (the
# ablation) keeps its binaries while the working tree is rebuilt for other work.
build_bins() {
  local profile=$1
  shift
  if [ -n "${RHP_BIN:-}" ]; then
    [ -x "$RHP_BIN/rhp-train" ] || { echo "build: RHP_BIN=$RHP_BIN has no rhp-train" >&2; return 1; }
    BIN=$RHP_BIN
    return 0
  fi
  local target
  target=$(cargo metadata --format-version 1 --no-deps | sed -n 's/.*"target_directory":"\([^"]*\)".*/\1/p')
  [ -n "$target" ] || { echo "build: cargo metadata named no target directory" >&2; return 1; }
  BIN=$target/$profile
  if [ ! -x "$BIN/rhp-train" ]; then
    echo "build: first build of the workspace ($profile): about 15-30 minutes on 2 cores; cargo's progress follows" >&2
  fi
  local flags=()
  [ "$profile" = release ] && flags+=(--release)
  cargo build "${flags[@]}" --workspace --bins "$@" >&2
}
