#!/usr/bin/env bash
#SBATCH --job-name=rdd-extract
# One shard of the images (`--shard auto`: this array task's index and the
# array's size) into a database of its own. Rerun a failed task alone with
# `sbatch --array=K ...`: it resumes where it stopped.
set -euo pipefail
# shellcheck disable=SC2086 # EXTRACT_ARGS is a list of options
exec "$RDD_COLMAP" --threads "${SLURM_CPUS_PER_TASK:-1}" extract --quiet --shard auto \
    --database "$WORK/extract_${SLURM_ARRAY_TASK_ID}.db" --image-path "$IMAGES" $EXTRACT_ARGS
