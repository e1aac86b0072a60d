#!/bin/bash
# The full study as a Slurm array job: each task runs the trials whose id modulo
# the array size is its index, into its own folder; merge them afterwards:
#   sbatch headless/slurm-study.sh
#   gazegrasp merge runs/study/shard-* --out runs/study/merged
# A task that is retried resumes from its results.jsonl; nothing is run twice.
#SBATCH --job-name=gazegrasp-study
#SBATCH --array=0-7
#SBATCH --cpus-per-task=2
#SBATCH --mem=4G
#SBATCH --time=02:00:00
#SBATCH --output=runs/study/slurm-%A_%a.log
set -euo pipefail
mkdir -p runs/study
# --shard-index and --shard-count default from SLURM_ARRAY_TASK_ID and
# SLURM_ARRAY_TASK_COUNT.
exec ./target/release/gazegrasp study \
  --scene scenes/paper-table1.toml --trials 15 --seed 1 \
  --out "runs/study/shard-${SLURM_ARRAY_TASK_ID}"
