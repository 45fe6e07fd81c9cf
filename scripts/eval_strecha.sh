#!/usr/bin/env bash
# Reconstruction benchmark of issue 5 on the Strecha sets (never trained on):
# rdd-colmap extract (one SIMPLE_RADIAL camera per set, as the SIFT baseline)
# + rdd-colmap match (exhaustive) + COLMAP's `colmap mapper`, or with --sift
# COLMAP's own SIFT pipeline in their place, scored against the
# ground-truth cameras by ../shared/tools/eval_reconstruction.py (which uses the
# largest model when the mapper makes several). Prints one markdown table with
# the columns of the baseline table in ../shared/images/README.md, the SIFT
# baseline rows beside ours.
#
# Usage: scripts/eval_strecha.sh [--weights FILE] [--max-image-size S] [--max-keypoints K]
#          [--cameras single|default] [--min-confidence P] [--features-from DIR]
#          [--sets "SET..."] [--dense N] [--sift] WORK_DIR
#   --cameras default: COLMAP's defaults (one camera an image: these files
#   have no EXIF) instead of one camera for the set; --min-confidence: match's
#   threshold (default: match's own); --features-from: copy each set's
#   database from an earlier WORK_DIR and match it again (--overwrite)
#   instead of extracting; --sets: default all three Strecha sets; --dense N:
#   RDD* (extract --dense N, match --semi-dense); --sift: COLMAP 3.8's
#   feature_extractor and exhaustive_matcher (CPU, 2 threads, the camera
#   setting of --cameras) instead of rdd-colmap, the baseline measured the
#   same way (with --features-from: the matcher again on the copied features).
#   WORK_DIR/<set>/ gets the database, the sparse models and one log per step;
#   WORK_DIR/results.md the table; WORK_DIR/results.tsv one row a set (set,
#   registered, AUC@5, @10, @20, verified pairs, mean inliers) for scripts.
#   Exit status 1 when a step fails (named on stderr).
# Environment: RDD_COLMAP (binary; default target/release/rdd-colmap),
#   COLMAP (default colmap), PYTHON (with pycolmap + numpy; default .venv-colmap/bin/python).
set -euo pipefail

repo=$(cd "$(dirname "$0")/.." && pwd)
shared=$repo/../shared
bin=${RDD_COLMAP:-$repo/target/release/rdd-colmap}
colmap=${COLMAP:-colmap}
python=${PYTHON:-$repo/.venv-colmap/bin/python}
sets=(fountain-P11 Herz-Jesus-P8 Herz-Jesus-P25)
camera_args=(--single-camera --camera-model SIMPLE_RADIAL)
match_args=()
features_from=
sift=
single_camera=1

usage() { echo "usage: $0 [--weights FILE] [--max-image-size S] [--max-keypoints K] [--cameras single|default] [--min-confidence P] [--features-from DIR] [--sets \"SET...\"] [--dense N] [--sift] WORK_DIR" >&2; exit 2; }
die() { echo "eval_strecha: $*" >&2; exit 1; }

model_args=()
work=
while [ $# -gt 0 ]; do
  case $1 in
    --weights) [ $# -ge 2 ] || usage; model_args+=(--weights "$2"); weights=$2; shift 2 ;;
    --max-image-size) [ $# -ge 2 ] || usage; model_args+=(--max-image-size "$2"); max_size=$2; shift 2 ;;
    --max-keypoints) [ $# -ge 2 ] || usage; model_args+=(--max-keypoints "$2"); max_keypoints=$2; shift 2 ;;
    --cameras) [ $# -ge 2 ] || usage
      case $2 in single) ;; default) camera_args=(); single_camera=0 ;; *) usage ;; esac; cameras=$2; shift 2 ;;
    --min-confidence) [ $# -ge 2 ] || usage; match_args+=(--min-confidence "$2"); min_confidence=$2; shift 2 ;;
    --features-from) [ $# -ge 2 ] || usage; features_from=$(cd "$2" && pwd); shift 2 ;;
    --sets) [ $# -ge 2 ] || usage; read -r -a sets <<< "$2"; shift 2 ;;
    --dense) [ $# -ge 2 ] || usage; model_args+=(--dense "$2"); match_args+=(--semi-dense); shift 2 ;;
    --sift) sift=1; shift ;;
    -h|--help) sed -n '2,28p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    -*) usage ;;
    *) [ -z "$work" ] || usage; work=$1; shift ;;
  esac
done
[ -n "$work" ] || usage
[ -n "$sift" ] || [ -x "$bin" ] || die "$bin not found (build it with \`cargo build --release\`, or set RDD_COLMAP)"
command -v "$colmap" > /dev/null || die "$colmap not found (COLMAP 3.8 is the reference mapper)"
"$python" -c 'import pycolmap, numpy' 2> /dev/null || die "$python lacks pycolmap/numpy (set PYTHON)"
[ -z "${weights:-}" ] || [ -f "$weights" ] || die "weights $weights not found"
mkdir -p "$work"
work=$(cd "$work" && pwd)

now() { date +%s.%N; }
calc() { awk "BEGIN { printf \"%.1f\", $1 }"; }
seconds() { calc "$2 - $1"; }

# run_step SET STEP COMMAND...: runs the command with its output in
# WORK_DIR/SET/STEP.log; on failure names the set and the step and stops.
run_step() {
  local set=$1 step=$2; shift 2
  local rc=0
  "$@" > "$work/$set/$step.log" 2>&1 || rc=$?
  [ "$rc" -eq 0 ] || step_failed "$set" "$step" "$rc"
}

step_failed() {
  local log=$work/$1/$2.log
  tail -n 20 "$log" >&2
  die "$1: step '$2' failed (exit $3; log $log)"
}

# map_step SET IMAGES DB SPARSE: colmap mapper. Finding no initial pair is a
# result (COLMAP 3.8 then exits 1 with "failed to create sparse model" and
# writes no model), scored as nothing registered; any other failure stops.
map_step() {
  local set=$1 rc=0 log=$work/$1/mapper.log
  "$colmap" mapper --database_path "$3" --image_path "$2" --output_path "$4" > "$log" 2>&1 || rc=$?
  [ "$rc" -eq 0 ] && return
  if grep -q 'failed to create sparse model' "$log" && [ -z "$(ls -A "$4")" ]; then
    echo "eval_strecha: $set: colmap mapper made no model (no initial pair): nothing registered" >&2
  else
    step_failed "$set" mapper "$rc"
  fi
}

# evaluate SET: the pipeline on one set; prints "registered auc5 auc10 auc20
# extract_s match_s mapper_s models verified_pairs mean_inliers".
evaluate() {
  local set=$1
  local images=$shared/images/strecha/$set/images cameras=$shared/images/strecha/$set/cameras
  local dir=$work/$set db=$work/$set/database.db
  [ -d "$images" ] && [ -d "$cameras" ] || die "$set: $images or $cameras missing"
  rm -rf "$dir"; mkdir -p "$dir/sparse"

  local t0 t1 t2 t3
  t0=$(now)
  if [ -n "$features_from" ]; then
    cp "$features_from/$set/database.db" "$db"
    [ -z "$sift" ] || "$python" -c 'import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); c.execute("DELETE FROM matches"); c.execute("DELETE FROM two_view_geometries"); c.commit()' "$db"
  elif [ -n "$sift" ]; then
    run_step "$set" extract "$colmap" feature_extractor --database_path "$db" --image_path "$images" \
      --ImageReader.camera_model SIMPLE_RADIAL --ImageReader.single_camera "$single_camera" \
      --SiftExtraction.use_gpu 0 --SiftExtraction.num_threads 2
  else
    run_step "$set" extract "$bin" extract --database "$db" --image-path "$images" \
      "${camera_args[@]}" --quiet "${model_args[@]}"
  fi
  t1=$(now)
  if [ -n "$sift" ]; then
    run_step "$set" match "$colmap" exhaustive_matcher --database_path "$db" --SiftMatching.use_gpu 0 --SiftMatching.num_threads 2
  else
    run_step "$set" match "$bin" match --database "$db" --pairs exhaustive --overwrite --quiet "${match_args[@]}"
  fi
  t2=$(now)
  map_step "$set" "$images" "$db" "$dir/sparse"
  t3=$(now)
  run_step "$set" score "$python" "$shared/tools/eval_reconstruction.py" "$dir/sparse" "$cameras"

  local models
  models=$(find "$dir/sparse" -mindepth 1 -maxdepth 1 -type d | wc -l)
  "$python" -c '
import json, sys
s = json.loads([l for l in open(sys.argv[1]) if l.startswith("{")][-1])
import sqlite3
rows = sqlite3.connect(sys.argv[2]).execute("SELECT rows FROM two_view_geometries WHERE config >= 2").fetchall()
inliers = sum(r for (r,) in rows) / max(len(rows), 1)
print("%d/%d" % (s["registered"], s["total"]), s["auc5"], s["auc10"], s["auc20"], *sys.argv[3:], len(rows), "%.0f" % inliers)
' "$dir/score.log" "$db" "$(seconds "$t0" "$t1")" "$(seconds "$t1" "$t2")" "$(seconds "$t2" "$t3")" "$models"
}

# baseline_row SET: the SIFT row of ../shared/images/README.md, cells separated by spaces.
baseline_row() {
  grep -m1 "^| $1 |" "$shared/images/README.md" | tr -d ' ' | tr '|' ' ' | cut -d' ' -f3-
}

step_of() {
  [ -n "${weights:-}" ] || { echo "binary default"; return; }
  echo "rdd_train_step $(python3 "$repo/scripts/checkpoint_step.py" "$weights" 2> /dev/null || echo "?")"
}

declare -A ours
for set in "${sets[@]}"; do
  echo "eval_strecha: $set ..." >&2
  ours[$set]=$(evaluate "$set") || exit 1
done

{
  if [ -n "$sift" ]; then
    echo "Strecha reconstruction: COLMAP SIFT feature_extractor + exhaustive_matcher + colmap mapper; cameras ${cameras:-single}"
  else
    echo "Strecha reconstruction: rdd-colmap extract + match (exhaustive) + colmap mapper"
    echo "RDD weights: ${weights:-the binary default} ($(step_of)); --max-image-size ${max_size:-1024 (default)};" \
    "--max-keypoints ${max_keypoints:-the model default};" \
    "cameras ${cameras:-single}; --min-confidence ${min_confidence:-the match default}"
  fi
  echo
  echo "| set | registered | AUC@5 | AUC@10 | AUC@20 | extract s | match s | mapper s | verified pairs, mean inliers |"
  echo "|---|---|---|---|---|---|---|---|---|"
  for set in "${sets[@]}"; do
    read -r reg a5 a10 a20 te tm tr models pairs inliers <<< "${ours[$set]}"
    echo "| $set ($([ -n "$sift" ] && echo "SIFT, this run" || echo RDD)) | $reg | $a5 | $a10 | $a20 | $te | $tm | $tr | $pairs pairs, $inliers |"
    read -r sreg sa5 sa10 sa20 ste stm str sinl <<< "$(baseline_row "$set")"
    echo "| $set (SIFT, README) | $sreg | $sa5 | $sa10 | $sa20 | $ste | $stm | $str | $sinl |"
  done
  echo
  for set in "${sets[@]}"; do
    read -r reg a5 a10 a20 te tm tr models pairs inliers <<< "${ours[$set]}"
    read -r sreg sa5 sa10 sa20 ste stm str sinl <<< "$(baseline_row "$set")"
    goal="not met"
    [ "${reg%/*}" = "${reg#*/}" ] && awk -v a="$a10" -v b="$sa10" 'BEGIN { exit !(a >= 0.9 * b) }' && goal=met
    case $models in 0) models="no model" ;; 1) models="1 model" ;; *) models="$models models, the largest scored" ;; esac
    echo "$set: $models; AUC@10 $(calc "100 * $a10 / $sa10")% of SIFT's;" \
      "extract+match $(calc "$te + $tm") s against SIFT's $(calc "$ste + $stm") s;" \
      "goal (every image registered, AUC@10 >= 90% of SIFT's): $goal"
  done
} | tee "$work/results.md"

{
  printf 'set\tregistered\tauc5\tauc10\tauc20\tverified_pairs\tmean_inliers\n'
  for set in "${sets[@]}"; do
    read -r reg a5 a10 a20 _ _ _ _ pairs inliers <<< "${ours[$set]}"
    printf '%s\t%s\t%s\t%s\t%s\t%s\t%s\n' "$set" "$reg" "$a5" "$a10" "$a20" "$pairs" "$inliers"
  done
} > "$work/results.tsv"
