#!/usr/bin/env bash
# Scores a checkpoint of the campaign on the measuring sets and appends the
# figures to models/training/campaign.eval.csv, one row a set and camera
# setting: scripts/eval_strecha.sh with one camera for a set and with a
# camera an image, at match's threshold of the built-in model (0.01).
#   models/training/evaluate.sh CHECKPOINT [RDD_COLMAP_BINARY]
# Needs COLMAP 3.8 and .venv-colmap (.ci/install-colmap.sh) and ../shared;
# exits 3, writing nothing, where they are missing.
set -euo pipefail
cd "$(dirname "$0")/../.."
checkpoint=${1:?CHECKPOINT}
bin=${2:-target/release/rdd-colmap}
log=models/training/campaign.eval.csv
min_confidence=0.01

if ! command -v colmap > /dev/null || [ ! -x .venv-colmap/bin/python ] || [ ! -d ../shared/images/strecha ]; then
  echo "evaluate: COLMAP, .venv-colmap or ../shared/images/strecha missing (.ci/install-colmap.sh installs the first two): not evaluated" >&2
  exit 3
fi
step=$(python3 scripts/checkpoint_step.py "$checkpoint")
# A copy, so that the evaluation scores one step even if training writes
# the next checkpoint meanwhile.
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cp "$checkpoint" "$work/checkpoint.safetensors"
[ -f "$log" ] || echo "step,cameras,min_confidence,set,registered,auc5,auc10,auc20,verified_pairs,mean_inliers" > "$log"
for cameras in single default; do
  RDD_COLMAP=$bin nice -n 19 scripts/eval_strecha.sh --weights "$work/checkpoint.safetensors" --cameras "$cameras" \
    --min-confidence "$min_confidence" "$work/$cameras" > "$work/$cameras.log"
  tail -n +2 "$work/$cameras/results.tsv" | while IFS=$'\t' read -r set registered auc5 auc10 auc20 pairs inliers; do
    echo "$step,$cameras,$min_confidence,$set,$registered,$auc5,$auc10,$auc20,$pairs,$inliers" >> "$log"
  done
done
echo "evaluate: step $step scored ($log)" >&2
