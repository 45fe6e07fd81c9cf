#!/usr/bin/env bash
# Issue 4's retrieval figure: on each image set, the share of the pairs that
# exhaustive matching verifies with >= 50 inliers that `--pairs retrieval
# --num-neighbors K` also selects, next to the ceiling of any global
# descriptor: the recall of the K nearest neighbours by the true inlier count
# (each image paired with its K pairs of most inliers), hloc's semantics with
# a perfect similarity. Where an image has more than K verified partners the
# ceiling is below 100%: K-NN pairs (union over the images) cannot cover them.
#
#   scripts/retrieval_recall.sh [--weights FILE] [--k K] WORK_DIR [SET_DIR...]
#
# SET_DIR defaults to every image set of ../shared/images. Prints a markdown table.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bin="$here/target/release/rdd-colmap"
weights=()
k=5
while [[ $# -gt 0 ]]; do
  case "$1" in
    --weights) weights=(--weights "$2"); shift 2 ;;
    --k) k="$2"; shift 2 ;;
    *) break ;;
  esac
done
work="${1:?usage: $0 [--weights FILE] [--k K] WORK_DIR [SET_DIR...]}"; shift
sets=("$@")
if [[ ${#sets[@]} -eq 0 ]]; then
  shared="$here/../shared/images"
  sets=("$shared/sacre_coeur" "$shared/sceaux_castle" "$shared/strecha/fountain-P11/images" "$shared/strecha/Herz-Jesus-P8/images")
fi
[[ -x "$bin" ]] || { echo "build first: cargo build --release" >&2; exit 1; }
mkdir -p "$work"

# Pairs of a database as "min_id max_id" lines (COLMAP's pair_id decoding).
pairs() { sqlite3 "$1" "SELECT pair_id / 2147483647, pair_id % 2147483647 FROM $2;" | tr '|' ' ' | sort; }

# The K-NN pairs of a database ranked by inliers (ties to the lower image id).
best_knn_pairs() {
  sqlite3 "$1" "WITH p AS (SELECT pair_id / 2147483647 AS a, pair_id % 2147483647 AS b, rows AS r FROM two_view_geometries),
    e AS (SELECT a AS q, b AS o, r FROM p UNION ALL SELECT b, a, r FROM p),
    ranked AS (SELECT q, o, ROW_NUMBER() OVER (PARTITION BY q ORDER BY r DESC, o) AS rank FROM e)
    SELECT DISTINCT MIN(q, o), MAX(q, o) FROM ranked WHERE rank <= $2;" | tr '|' ' ' | sort
}
percent() { awk -v b="$1" -v v="$2" 'BEGIN { if (v == 0) print "n/a"; else printf "%.1f%%", 100 * b / v }'; }

echo "| set | images | verified pairs (>= 50 inliers) | retrieved (K = $k) | recall | ceiling: K-NN by inliers |"
echo "|---|---|---|---|---|---|"
for set in "${sets[@]}"; do
  name="$(basename "$(dirname "$set")")"; [[ "$(basename "$set")" != images ]] && name="$(basename "$set")"
  base="$work/$name"
  rm -f "$base".*.db
  "$bin" extract --database "$base.exhaustive.db" --image-path "$set" "${weights[@]}" --quiet
  cp "$base.exhaustive.db" "$base.retrieval.db"
  "$bin" match --database "$base.exhaustive.db" --pairs exhaustive --quiet
  "$bin" match --database "$base.retrieval.db" --pairs retrieval --num-neighbors "$k" --quiet
  sqlite3 "$base.exhaustive.db" "SELECT pair_id / 2147483647, pair_id % 2147483647 FROM two_view_geometries WHERE rows >= 50;" | tr '|' ' ' | sort > "$base.verified.txt"
  pairs "$base.retrieval.db" matches > "$base.retrieved.txt"
  best_knn_pairs "$base.exhaustive.db" "$k" > "$base.ceiling.txt"
  verified=$(wc -l < "$base.verified.txt")
  both=$(comm -12 "$base.verified.txt" "$base.retrieved.txt" | wc -l)
  reachable=$(comm -12 "$base.verified.txt" "$base.ceiling.txt" | wc -l)
  images=$(sqlite3 "$base.exhaustive.db" "SELECT COUNT(*) FROM images;")
  echo "| $name | $images | $verified | $both | $(percent "$both" "$verified") | $reachable ($(percent "$reachable" "$verified")) |"
done
