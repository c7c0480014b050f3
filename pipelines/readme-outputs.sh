#!/usr/bin/env bash
# Writes the README's sample outputs (the ```text block after each `<!-- output: NAME -->`
# marker) from a real run of the README's commands at the README's scale, in a temporary
# folder: tests/tests/readme_outputs.rs with RHP_README=write (the one home of which lines each
# block shows). Without RHP_README the same test runs the commands at a tiny scale and fails
# when a block drifts from what they print (numbers aside). About as long as the demo.
#
#   pipelines/readme-outputs.sh && git diff README.md
set -euo pipefail
cd "$(dirname "$0")/.."
pipelines/setup.sh
source pipelines/lib/build.sh
build_bins debug
RHP_README=write cargo test --workspace --test readme_outputs -- --nocapture \
  the_readme_shows_what_the_commands_print_and_its_snippets_run
