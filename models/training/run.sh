#!/usr/bin/env bash
# The built-in model's training campaign (models/training/README.md): starts,
# or resumes from models/training/campaign.safetensors, on one thread at low
# priority. DATA is the folder scripts/prepare_training_data.sh filled.
#   models/training/run.sh DATA [RDD_COLMAP_BINARY]
set -euo pipefail
cd "$(dirname "$0")/../.."
data=${1:?DATA folder}
bin=${2:-target/release/rdd-colmap}
exec nice -n 19 "$bin" --threads 1 train --stage both --init models/rdd-small.safetensors --resume \
    --images ../shared/images/sacre_coeur ../shared/images/sceaux_castle fixtures/training-photos \
             "$data/CUrban100" "$data/CSun_Hays80" \
    --output models/training/campaign.safetensors --steps 100000 --batch 2 --resolution 256 \
    --lr 3e-4 --lr-decay-start 60000 --lr-decay-every 10000 --checkpoint-every 50 --seed 17 --quiet
