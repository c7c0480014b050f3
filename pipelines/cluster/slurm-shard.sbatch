#!/usr/bin/env bash
# One array task = one shard (submitted by slurm.sh; or by hand:
#   sbatch --array=1-32 --export=ALL,STORE=...,RAW=...,BIN=... pipelines/cluster/slurm-shard.sbatch)
#SBATCH --job-name=rhp-shard
#SBATCH --cpus-per-task=4
#SBATCH --mem=8G
#SBATCH --time=02:00:00
#SBATCH --requeue
#SBATCH --output=rhp-shard-%A_%a.log
set -euo pipefail
export THREADS=${SLURM_CPUS_PER_TASK:-1}
exec "${SLURM_SUBMIT_DIR:-.}/pipelines/cluster/shard.sh" "$SLURM_ARRAY_TASK_ID" "$SLURM_ARRAY_TASK_COUNT"
