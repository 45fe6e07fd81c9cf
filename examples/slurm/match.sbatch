#!/usr/bin/env bash
#SBATCH --job-name=rdd-match
# One shard of the pairs: every task computes the same pair list from
# features.db, which all of them only read, and writes its share of the
# pairs into a database of its own.
set -euo pipefail
# shellcheck disable=SC2086 # MATCH_ARGS is a list of options
exec "$RDD_COLMAP" --threads "${SLURM_CPUS_PER_TASK:-1}" match --quiet --shard auto \
    --database "$WORK/features.db" --output "$WORK/matches_${SLURM_ARRAY_TASK_ID}.db" $MATCH_ARGS
