#!/usr/bin/env bash
# Installs the engines the cluster recipes' tests run (tests/tests/cluster_engines.rs;
# docs/cluster.md), idempotent and quick when done: GNU parallel, a single-node Slurm
# (slurm-wlm: slurmctld + slurmd, with munge for its authentication) from Debian, and from
# PyPI Ray (a local cluster) and kubernetes-validate (the Kubernetes API's JSON schemas, which
# validate the manifests offline). Nothing is fetched but from the package registries.
# Nothing is started here: each test starts its engine on 127.0.0.1 and stops it.
# A package that does not install is reported and its test skips (saying why), so CI still runs
# the rest.
set -euo pipefail
SUDO=""
[ "$(id -u)" -eq 0 ] || SUDO=sudo
need_apt=()
for p in parallel slurm-wlm munge; do
  dpkg -s "$p" >/dev/null 2>&1 || need_apt+=("$p")
done
if [ ${#need_apt[@]} -gt 0 ]; then
  $SUDO apt-get update -qq
  # Where an init system runs, Debian's packages also start the system's munged and Slurm
  # daemons; the tests use none of them (tests/cluster/slurm-local.sh starts its own, with its
  # own key, configuration and ports).
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
    "${need_apt[@]}" >/dev/null ||
    echo "setup-cluster: ${need_apt[*]} not installed; their tests will be skipped" >&2
fi
if command -v python3 >/dev/null 2>&1; then
  need_pip=()
  python3 -c "import ray" >/dev/null 2>&1 || need_pip+=(ray)
  python3 -c "import kubernetes_validate" >/dev/null 2>&1 || need_pip+=(kubernetes-validate)
  if [ ${#need_pip[@]} -gt 0 ]; then
    python3 -m pip install --quiet --disable-pip-version-check "${need_pip[@]}" ||
      echo "setup-cluster: ${need_pip[*]} not installed; their tests will be skipped" >&2
  fi
fi
