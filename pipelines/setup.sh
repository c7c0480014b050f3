#!/usr/bin/env bash
# Installs what a fresh machine lacks for building and testing (idempotent, quick when done):
# the HDF5 C library for the SHRP2 reader, a TrueType font for the plots' text, Mesa's lavapipe
# (a Vulkan implementation on the CPU) for the wgpu training test, Chromium for the test that
# renders rhp-eval's report in a headless browser (tests/tests/report_browser.rs), pandas +
# PyTables for the tests that check the generated .h5 files with real pandas, and pyarrow,
# polars and DuckDB, with which tests/tests/readme_outputs.rs runs the README's snippets.
set -euo pipefail
need_apt=()
dpkg -s libhdf5-dev >/dev/null 2>&1 || need_apt+=(libhdf5-dev)
dpkg -s pkg-config >/dev/null 2>&1 || need_apt+=(pkg-config)
dpkg -s fonts-dejavu-core >/dev/null 2>&1 || need_apt+=(fonts-dejavu-core)
dpkg -s mesa-vulkan-drivers >/dev/null 2>&1 || need_apt+=(mesa-vulkan-drivers)
dpkg -s libvulkan1 >/dev/null 2>&1 || need_apt+=(libvulkan1)
command -v chromium >/dev/null 2>&1 || dpkg -s chromium >/dev/null 2>&1 || need_apt+=(chromium)
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi
if command -v python3 >/dev/null 2>&1 && ! python3 -c "import pandas, tables" >/dev/null 2>&1; then
  python3 -m pip install --quiet pandas tables || echo "setup: pandas/tables not installed; the pandas cross-checks will be skipped" >&2
fi
if command -v python3 >/dev/null 2>&1 && ! python3 -c "import pyarrow, polars, duckdb" >/dev/null 2>&1; then
  python3 -m pip install --quiet pyarrow polars duckdb || echo "setup: pyarrow/polars/duckdb not installed; the README's snippets will be skipped" >&2
fi
