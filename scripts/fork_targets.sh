#!/usr/bin/env bash
# Issue 10 targets on 100 held-out worlds per map (seeds 200000-200099, never used for training), one command each.
#   scripts/fork_targets.sh [episodes] [first_seed]      (defaults: 100 200000; outputs under runs/targets/)
# Pure Pursuit alone (blend lambda 0) with the perception chain of configs/train_sac.yaml, ForkChoice included.
set -euo pipefail
N=${1:-100}
FIRST=${2:-200000}
OUT=runs/targets
PP="blend.mode=static blend.lambda_static=0.0 perception.fork={} rollout.episodes=$N rollout.map_seeds_first=$FIRST rollout.video_episodes=0 rollout.trajectory_plots=0"
export OMP_NUM_THREADS=1 WANDB_MODE=offline
# success >= 95 % with ground-truth segmentation on A and C
python recipes/rollout.py env.map=A perception.segmenter=gt $PP rollout.out_dir=$OUT/pp_gt_A
python recipes/rollout.py env.map=C perception.segmenter=gt $PP rollout.out_dir=$OUT/pp_gt_C
# success >= 90 % with the committed Mask R-CNN (perception.maskrcnn.model) on C
python recipes/rollout.py env.map=C perception.segmenter=maskrcnn $PP rollout.out_dir=$OUT/pp_maskrcnn_C
# centerline lateral error against the true centerline: median <= 10 cm on B (p90 reported), A and C not worse
for m in A B C; do
  python recipes/eval_centerline.py --map $m --first-seed $FIRST --episodes $N --out $OUT/centerline_$m.json
done
