#!/usr/bin/env bash
# The single-process steps (k-means, training) after the array (slurm.sh submits it with
# --dependency=afterok:<array job>). Ask for a GPU with --gres=gpu:1 and TRAIN_ARGS="--device cuda".
#SBATCH --job-name=rhp-finish
#SBATCH --cpus-per-task=16
#SBATCH --mem=32G
#SBATCH --time=24:00:00
#SBATCH --requeue
#SBATCH --output=rhp-finish-%j.log
set -euo pipefail
exec "${SLURM_SUBMIT_DIR:-.}/pipelines/cluster/finish.sh"
