#!/usr/bin/env bash
#SBATCH --job-name=rdd-merge
# merge.sbatch OUT 'PATTERN...': the patterns are expanded here, when the
# shards exist; `merge` itself refuses a missing or unfinished shard.
set -euo pipefail
cd "$WORK"
output=$1
# shellcheck disable=SC2086 # the patterns are meant to be expanded
exec "$RDD_COLMAP" merge --quiet --output "$output" $2
