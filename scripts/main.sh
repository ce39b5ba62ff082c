#!/usr/bin/env bash
# Set everything up, then run the project's main job: a map preview and a short rollout with episode metrics.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export WANDB_MODE=offline OMP_NUM_THREADS=1
.venv/bin/tr-forest preview --map C --seed 3 --out preview_mapC_seed3.png
.venv/bin/tr-forest drive --map A --seed 100 --episodes 2
