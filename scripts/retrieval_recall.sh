#!/usr/bin/env bash
# Issue 19's retrieval figures: on each image set, every pair matched and
# verified (`match --pairs exhaustive`), then `benches/retrieval_quality.rs`
# compares `--pairs retrieval` at K = 5 and 10 (VLAD's ranking alone and the
# default re-ranked one) with an oracle ranking of each image's partners by
# their true inlier counts, and prints the mAP.
#
#   scripts/retrieval_recall.sh [--weights FILE] WORK_DIR [SET_DIR...]
#
# SET_DIR defaults to every image set of ../shared/images. Prints a markdown table.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
bin="$here/target/release/rdd-colmap"
weights=()
if [[ "${1:-}" == --weights ]]; then weights=(--weights "$2"); shift 2; fi
work="${1:?usage: $0 [--weights FILE] WORK_DIR [SET_DIR...]}"; shift
sets=("$@")
if [[ ${#sets[@]} -eq 0 ]]; then
  shared="$here/../shared/images"
  sets=("$shared/sacre_coeur" "$shared/sceaux_castle" "$shared/strecha/fountain-P11/images" "$shared/strecha/Herz-Jesus-P8/images" "$shared/strecha/Herz-Jesus-P25/images")
fi
[[ -x "$bin" ]] || { echo "build first: cargo build --release" >&2; exit 1; }
mkdir -p "$work"
databases=()
for set in "${sets[@]}"; do
  name="$(basename "$(dirname "$set")")"; [[ "$(basename "$set")" != images ]] && name="$(basename "$set")"
  db="$work/$name.exhaustive.db"
  rm -f "$db"
  "$bin" extract --database "$db" --image-path "$set" "${weights[@]}" --quiet
  "$bin" match --database "$db" --pairs exhaustive --quiet
  databases+=("$db")
done
cd "$here" && cargo bench --quiet --bench retrieval_quality -- "${databases[@]}"
