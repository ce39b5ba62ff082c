#!/usr/bin/env bash
# Set everything up, then run the project's main job: evaluate the bundled full system (Mask R-CNN -> centerline
# -> SAC blended with Pure Pursuit) on held-out worlds of Maps A, B and C and print Table 1 of the report.
#   bash scripts/main.sh                      # 3 episodes per map (a few minutes)
#   bash scripts/main.sh --episodes 30        # the paper's 30 episodes per map
#   bash scripts/main.sh --full-system DIR    # another run directory with actor.pt and config.yaml
# Results: runs/main/eval/ (one JSON per map, summary.csv) and runs/main/REPORT.md.
set -euo pipefail
cd "$(dirname "$0")/.."
EPISODES=3
FULL_SYSTEM=artifacts/full_system
WORKERS=2
while [ $# -gt 0 ]; do
  case "$1" in
    --episodes) EPISODES="$2"; shift 2 ;;
    --full-system) FULL_SYSTEM="$2"; shift 2 ;;
    --workers) WORKERS="$2"; shift 2 ;;
    -h|--help) sed -n '2,7p' "$0"; exit 0 ;;
    *) echo "scripts/main.sh: unknown option $1 (allowed: --episodes N, --full-system DIR, --workers N)" >&2; exit 2 ;;
  esac
done
bash scripts/setup.sh
export WANDB_MODE=offline OMP_NUM_THREADS=1
OUT=runs/main
.venv/bin/python recipes/evaluate.py 'evaluate.rows=[full_system]' 'evaluate.maps=[A,B,C]' \
  "evaluate.episodes=$EPISODES" "evaluate.workers=$WORKERS" "evaluate.full_system_dir=$FULL_SYSTEM" \
  "evaluate.out_dir=$OUT/eval" evaluate.overwrite=true "hydra.run.dir=$OUT/hydra/evaluate"
.venv/bin/python recipes/report.py "report.eval_dir=$OUT/eval" "report.out=$OUT/REPORT.md" \
  "report.figures_dir=$OUT/figures" 'report.print=[table1]' 'report.figures.segmentation=[]' \
  "hydra.run.dir=$OUT/hydra/report"
