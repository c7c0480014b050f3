#!/usr/bin/env bash
# Slurm: an array job of N shards, then the single-process steps once every shard succeeded.
#   STORE=/shared/store RAW=/shared/raw BIN=/opt/rhp/bin SHARDS=32 pipelines/cluster/slurm.sh
# STORE and RAW must be on a file system every node mounts (NFS, Lustre, GPFS, CephFS).
set -euo pipefail
cd "$(dirname "$0")/../.."
: "${STORE:?set STORE}" "${RAW:?set RAW}"
SHARDS=${SHARDS:-32}
export STORE RAW BIN="${BIN:-$PWD/target/release}"
array=$(sbatch --parsable --array="1-$SHARDS" --export=ALL pipelines/cluster/slurm-shard.sbatch)
sbatch --dependency="afterok:$array" --export=ALL pipelines/cluster/slurm-finish.sbatch
