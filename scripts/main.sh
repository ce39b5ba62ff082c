#!/usr/bin/env bash
# Set everything up, then run the project's main job: a map preview, then the full perception-control loop
# (committed Mask R-CNN segmenter -> centerline -> Pure Pursuit) on held-out Map-A worlds, with episode metrics.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export WANDB_MODE=offline OMP_NUM_THREADS=1
.venv/bin/tr-forest preview --map C --seed 3 --out preview_mapC_seed3.png
.venv/bin/python recipes/rollout.py perception.segmenter=maskrcnn blend.mode=static blend.lambda_static=0.0 env.map=A \
  rollout.episodes=3 rollout.video_episodes=1 rollout.out_dir=runs/main/maskrcnn_pure_pursuit_mapA \
  hydra.run.dir=runs/main/hydra
