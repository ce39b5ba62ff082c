# python recipes/export_policy.py [export.checkpoint=runs/sac/<exp>/<time>/actor.pt] [export.out_dir=...]
# Exports the deployable pipeline (README, "Export"): the realtime Mask R-CNN and the deterministic policy chain
# (actor, Pure Pursuit, blend) through torch.export to ONNX, checks them against eager, and writes a driver
# script. The policy blocks (network, controller, blend) and env/perception of train_sac.yaml apply: they must
# match the checkpoint's training run.
defaults:
  - train_sac
  - _self_

export:
  checkpoint: artifacts/sac_mapA_gt_prior_confidence/actor.pt  # actor.pt / last.pt of recipes/train_sac.py; null: the untrained actor (the residual actor is then Pure Pursuit)
  segmenter: ${perception.maskrcnn.model}  # Mask R-CNN checkpoint to export; its thresholds come from perception.maskrcnn
  image_sizes: [[120, 160], [240, 320]]    # (H, W) frame sizes: one segmenter file each (the exported graph has a fixed size)
  parity_states: 50     # policy inputs recorded along an eager rollout, to compare eager and ONNX outputs on
  parity_frames_per_map: 4  # camera frames per map (A, B, C) and image size, to compare eager and ONNX masks on
  policy_tolerance: 1.0e-4  # refuse to finish when an exported policy output differs from eager by more
  mask_iou_min: 0.99    # refuse to finish when an exported mask's IoU with the eager mask is lower
  out_dir: runs/export/${now:%Y-%m-%d_%H-%M-%S}  # policy.onnx, segmenter_<H>x<W>.onnx, export.json, drive_onnx.py
  overwrite: false      # a non-empty out_dir is refused; true deletes its files first

logger:
  backend: ""           # nothing to log

hydra:
  help:
    header: |-
      recipes/export_policy.py: export the Mask R-CNN segmenter and the deterministic policy chain to ONNX, check
      them against eager, write a script that drives the env with onnxruntime. Every key is commented in
      configs/export_policy.yaml (export block) and configs/train_sac.yaml (the rest).
    footer: |-
      Example: python recipes/export_policy.py export.out_dir=runs/export/mine && python runs/export/mine/drive_onnx.py
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/export_policy/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/export_policy/multirun/${now:%Y-%m-%d_%H-%M-%S}
