#!/usr/bin/env bash
# RDD features for COLMAP on a Slurm cluster: an extract job array, a merge,
# a match job array and a final merge, each waiting for the one before
# (afterok; a failed shard cancels what depends on it).
#
#   examples/slurm/submit.sh IMAGES WORK SHARDS [--wait]
#
# IMAGES and WORK must be on a file system every node sees. WORK ends up with
# database.db, ready for `colmap mapper`. Environment: RDD_COLMAP (the
# binary, default rdd-colmap on PATH), CPUS_PER_TASK (default 2),
# EXTRACT_ARGS and MATCH_ARGS (more options for every shard, e.g.
# EXTRACT_ARGS="--single-camera"). With --wait, returns when the final merge
# has ended, with its exit status.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
images=$(realpath "${1:?IMAGES folder}")
mkdir -p "${2:?WORK folder}"
work=$(realpath "$2")
shards=${3:?number of SHARDS}
wait=${4:-}
export IMAGES=$images WORK=$work RDD_COLMAP=${RDD_COLMAP:-rdd-colmap}
export EXTRACT_ARGS=${EXTRACT_ARGS:-} MATCH_ARGS=${MATCH_ARGS:-}

submit() {
    sbatch --parsable --kill-on-invalid-dep=yes --export=ALL --chdir="$work" \
        --cpus-per-task="${CPUS_PER_TASK:-2}" "$@"
}
array="--array=0-$((shards - 1))"
extract=$(submit "$array" --output="$work/extract_%a.log" "$here/extract.sbatch")
features=$(submit --dependency="afterok:$extract" --output="$work/merge_features.log" \
    "$here/merge.sbatch" features.db 'extract_*.db')
matches=$(submit --dependency="afterok:$features" "$array" --output="$work/match_%a.log" "$here/match.sbatch")
echo "submitted: extract $extract, merge $features, match $matches; final merge follows"
final=$(submit ${wait:+"$wait"} --dependency="afterok:$matches" --output="$work/merge.log" \
    "$here/merge.sbatch" database.db 'features.db matches_*.db')
echo "final merge $final -> $work/database.db"
