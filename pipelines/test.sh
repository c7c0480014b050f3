#!/usr/bin/env bash
# The project's test command (README, .ci/run): installs what a fresh machine lacks, then runs
# the format check, clippy and every test of the workspace.
set -euo pipefail
cd "$(dirname "$0")/.."
pipelines/setup.sh
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --quiet -- -D warnings
cargo test --workspace
