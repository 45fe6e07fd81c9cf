#!/usr/bin/env bash
# The built-in model's training campaign (models/training/README.md): starts,
# or resumes from models/training/campaign.safetensors, on one thread at low
# priority, and scores the checkpoint of every EVAL_EVERY-th step on the
# measuring sets (models/training/evaluate.sh, where COLMAP is installed).
# DATA is the folder scripts/prepare_training_data.sh filled (its scenes/
# give the real pairs, half of each batch).
#   models/training/run.sh DATA [RDD_COLMAP_BINARY] [EVAL_EVERY]
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:?DATA folder}
bin=${2:-target/release/rdd-colmap}
every=${3:-2500}
checkpoint=models/training/campaign.safetensors
last_step=100000

# Phase 2 starts after this step: Kodak24 and three more real scenes, and
# the rate back at 1e-4 (phase 1's had halved to 1.9e-5 while the
# evaluations stayed level), halving every 2000 steps from step 26000.
phase2=20000
phase1_scenes=(buddha lund sacre_coeur sceaux_castle)

# train_until STEP: trains (or resumes) up to STEP, in the phase of STEP.
train_until() {
  local images=(../shared/images/sacre_coeur ../shared/images/sceaux_castle fixtures/training-photos
                "$data/CUrban100" "$data/CSun_Hays80")
  local scenes=("${phase1_scenes[@]/#/$data/scenes/}") schedule=(--lr 3e-4 --lr-decay-start 13600 --lr-decay-every 2000)
  if [ "$1" -gt "$phase2" ]; then
    images+=("$data/Kodak24")
    scenes=("$data"/scenes/*)
    schedule=(--lr 1e-4 --lr-decay-start 26000 --lr-decay-every 2000)
  fi
  nice -n 19 "$bin" --threads 1 train --stage both --init models/rdd-small.safetensors --resume \
    --images "${images[@]}" --scenes "${scenes[@]}" --scene-share 0.5 \
    --output "$checkpoint" --steps "$1" --batch 2 --resolution 256 \
    "${schedule[@]}" --checkpoint-every 50 --seed 17 --quiet
}

# evaluated STEP: whether the evaluation log already holds STEP.
evaluated() {
  [ -f models/training/campaign.eval.csv ] && grep -q "^$1," models/training/campaign.eval.csv
}

# The step of the checkpoint on disk (0 before the first).
step_on_disk() {
  [ -f "$checkpoint" ] || { echo 0; return; }
  python3 scripts/checkpoint_step.py "$checkpoint"
}

step=$(step_on_disk)
while [ "$step" -lt "$last_step" ]; do
  next=$(( (step / every + 1) * every ))
  # A phase ends at its own step, evaluated whatever EVAL_EVERY is.
  [ "$step" -lt "$phase2" ] && [ "$next" -gt "$phase2" ] && next=$phase2
  train_until "$next"
  step=$(step_on_disk)
  if ! evaluated "$step"; then
    models/training/evaluate.sh "$checkpoint" "$bin" || echo "run: step $step not evaluated" >&2
  fi
done
