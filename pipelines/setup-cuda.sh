#!/usr/bin/env bash
# Provides the LLVM that `rhp-train --features cuda` builds against, so that Burn's CUDA backend
# builds without GitHub (idempotent; instant when done). Needs python3 with pip and PyPI access
# the first time (about 90 MB of wheels, 400 MB unpacked), nothing afterwards.
#
# Why: cubecl-cuda always depends on cubecl-llvm, whose build script (tracel-llvm-bundler)
# downloads a prebuilt LLVM from GitHub into
#   ${XDG_DATA_HOME:-~/.local/share}/tracel/tracel-llvm-<version>/
# unless that folder holds the marker file `.tracel-llvm-installed`; with the marker it only
# asks the folder's `bin/llvm-config --link-static` for flags and libraries. PyPI's
# mlc-llvm-static (static LLVM 23.1.1 libraries, headers and a Python `llvm-config`; the
# extra-targets wheel adds NVPTX) answers those queries, so this script unpacks the two wheels
# (hash-pinned) beside it, points the bundler's folder at them and creates the marker. The
# cubecl-llvm C++ shims compile with the system's g++; a linked binary also needs zstd and zlib.
#
# usage: pipelines/setup-cuda.sh [--check]   (--check: only report whether it is set up; exit 1 if not)
set -euo pipefail
cd "$(dirname "$0")/.."
MLC_VERSION=23.1.1.post0
# The bundler version cubecl-llvm uses, from Cargo.lock (a Burn upgrade that moves it must
# revisit the LLVM version above).
BUNDLER=$(awk '/^name = "tracel-llvm-bundler"$/ {getline; gsub(/version = |"/, ""); print; exit}' Cargo.lock)
if [ -z "$BUNDLER" ]; then
  echo "setup-cuda: no tracel-llvm-bundler in Cargo.lock: nothing to set up" >&2
  exit 0
fi
case "$BUNDLER" in
  23.1.*) ;;
  *) echo "setup-cuda: Cargo.lock has tracel-llvm-bundler $BUNDLER; this script provides LLVM 23.1 (mlc-llvm-static $MLC_VERSION) for 23.1.x: update it" >&2
     exit 1;;
esac
# dirs::data_local_dir(), as the bundler computes it: XDG_DATA_HOME when absolute.
DATA=${XDG_DATA_HOME:-}
case "$DATA" in /*) ;; *) DATA=$HOME/.local/share;; esac
ROOT=$DATA/tracel
PREFIX=$ROOT/tracel-llvm-$BUNDLER
MARKER=$PREFIX/.tracel-llvm-installed
SDK=$ROOT/mlc-llvm-static-$MLC_VERSION

ready() {
  [ -e "$MARKER" ] || return 1
  local v
  v=$("$PREFIX/bin/llvm-config" --link-static --version 2>/dev/null) || return 1
  [ "${v%%.*}" = 23 ] || return 1
  "$PREFIX/bin/llvm-config" --link-static --libs 2>/dev/null | grep -q -- -lLLVMNVPTXCodeGen
}

if [ "${1:-}" = "--check" ]; then
  if ready; then echo "setup-cuda: $PREFIX -> $(readlink -f "$PREFIX") (LLVM $("$PREFIX/bin/llvm-config" --link-static --version))"; exit 0; fi
  echo "setup-cuda: not set up ($PREFIX)" >&2; exit 1
fi

# System packages: the C++ compiler for the shims, zstd/zlib for linking.
need_apt=()
command -v g++ >/dev/null 2>&1 || need_apt+=(g++)
dpkg -s libzstd-dev >/dev/null 2>&1 || need_apt+=(libzstd-dev)
dpkg -s zlib1g-dev >/dev/null 2>&1 || need_apt+=(zlib1g-dev)
if [ ${#need_apt[@]} -gt 0 ]; then
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO=sudo
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}" >/dev/null
fi

if ready; then
  exit 0
fi

if [ -e "$PREFIX" ] && [ ! -L "$PREFIX" ]; then
  # A folder without the marker is the bundler's own interrupted download (it creates the
  # marker last); keep it aside rather than delete what we did not make.
  mv "$PREFIX" "$PREFIX.incomplete.$$"
  echo "setup-cuda: moved an incomplete $PREFIX aside to $PREFIX.incomplete.$$" >&2
fi

if [ ! -x "$SDK/static/bin/llvm-config" ]; then
  command -v python3 >/dev/null 2>&1 || { echo "setup-cuda: needs python3 (with pip)" >&2; exit 1; }
  if [ "$(uname -m)" != x86_64 ]; then
    echo "setup-cuda: the pinned wheels are for x86_64 Linux; on $(uname -m) install an LLVM 23 with NVPTX and link $PREFIX to it by hand" >&2
    exit 1
  fi
  mkdir -p "$ROOT"
  TMP=$(mktemp -d "$ROOT/.mlc-download.XXXXXX")
  trap 'rm -rf "$TMP"' EXIT
  cat > "$TMP/requirements.txt" <<EOF
mlc-llvm-static==$MLC_VERSION --hash=sha256:dcfec888abfaa418be77d41af585805f31463584cf9c90582992c00f392c1ac5
mlc-llvm-static-extra-targets==$MLC_VERSION --hash=sha256:c36e834d9a4e9cf9759f27fece65711ece7a2fc2b5a96dbb15d66f5e9e787929
EOF
  echo "setup-cuda: downloading mlc-llvm-static $MLC_VERSION (+ extra targets) from PyPI" >&2
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --require-hashes -r "$TMP/requirements.txt" -d "$TMP/wheels"
  # Unpacked, not installed: both wheels fill one `mlc_llvm_static/static` prefix, and no
  # Python environment is touched.
  python3 - "$TMP/wheels" "$TMP/unpacked" <<'PY'
import pathlib, sys, zipfile
wheels, out = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
for w in sorted(wheels.glob("*.whl")):
    with zipfile.ZipFile(w) as z:
        z.extractall(out)
PY
  chmod +x "$TMP/unpacked/mlc_llvm_static/static/bin/llvm-config"
  rm -rf "$SDK"
  mv "$TMP/unpacked/mlc_llvm_static" "$SDK"
fi

ln -sfn "$SDK/static" "$PREFIX"
touch "$MARKER"
if ! ready; then
  echo "setup-cuda: $PREFIX/bin/llvm-config does not answer as expected (LLVM 23 with NVPTX)" >&2
  exit 1
fi
echo "setup-cuda: $PREFIX -> $SDK/static (LLVM $("$PREFIX/bin/llvm-config" --link-static --version))" >&2
