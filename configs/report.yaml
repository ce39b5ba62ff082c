# python recipes/report.py [report.eval_dir=results/eval] [report.out=results/REPORT.md]
# Reads the row files of recipes/evaluate.py and writes REPORT.md: the paper's claims with a verdict each,
# Tables 1-4, Figs. 4-6, the rows, and the commands, seeds, versions and hardware behind every number.
# train_sac.yaml comes along for its perception block (the segmenters of the segmentation figure).
defaults:
  - train_sac
  - _self_

report:
  eval_dir: results/eval    # where recipes/evaluate.py wrote <row>_<map>.json
  out: results/REPORT.md    # the report
  figures_dir: results/figures  # its figures (PNG), linked from it
  print: []                 # tables also printed to stdout: table1, table2, table3, table4, claims
  maps: [A, B, C]           # the maps of the tables, in order; "all maps" pools them (only where a row has all)
  table2_rows: [full_system, no_sac, no_maskrcnn, no_pure_pursuit]  # the ablations (Table 2)
  comparison_rows: [oracle, pure_pursuit, sac_alone, gap_follower, image_steering, full_system]  # Tables 3-4
  labels:                   # every row the report knows, in the order of the trajectory figures and the row list
    full_system: full system
    no_sac: without SAC
    no_maskrcnn: without Mask R-CNN
    no_pure_pursuit: without Pure Pursuit
    oracle: oracle
    pure_pursuit: Pure Pursuit alone
    sac_alone: SAC alone
    gap_follower: gap follower (LiDAR)
    image_steering: image steering (CNN)
  segmentation_iou:         # test-split IoU of each perception option (perception.segmenter of a row)
    gt: {value: 1.0, note: "the simulator's own mask"}
    maskrcnn: {file: artifacts/maskrcnn_realtime/test_metrics.json, key: overall.iou}
    hsv: {file: artifacts/hsv/tuning.json, key: test.overall.iou}
  claims:                   # the paper's claims, and the rows that test them
    full_row: full_system
    paper_full_success: 0.867   # the paper's full-system success rate
    ablations:              # row: the paper's success rate of that ablation
      no_pure_pursuit: 0.745
      no_sac: 0.711
      no_maskrcnn: 0.634
    vision_row: full_system # "vision wins at forks": this row beats lidar_row on fork_map
    lidar_row: gap_follower # "LiDAR wins on rugged ground": this row beats vision_row on rugged_map
    fork_map: C
    rugged_map: B
  targets:                  # the issue's targets for the full system, on each map
    success: 0.9
    collisions_per_episode: 0.1
    lateral_deviation_m: 0.2
    beats_on_map: B         # ... and on this map it beats these rows outside the intervals
    beats_rows: [pure_pursuit, no_sac]
  figures:
    trajectories: true      # Fig. 5: every row's path on the first world of each map
    training_curves: true   # Fig. 6: training_curve.png of each row's checkpoint directory (or from history.json)
    # Fig. 4: these segmenters on one frame per map ([]: no figure); Mask R-CNN takes ~3 s on the CPU
    segmentation: [hsv, maskrcnn]

logger:
  backend: ""

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/report.py: write results/REPORT.md (claims and verdicts, Tables 1-4, figures, reproduction) from
      the row files of recipes/evaluate.py. Every key is commented in configs/report.yaml (report block).
    footer: |-
      Examples:
        python recipes/report.py
        python recipes/report.py report.eval_dir=runs/main/eval report.out=runs/main/REPORT.md report.print=[table1]
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/report/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/report/multirun/${now:%Y-%m-%d_%H-%M-%S}
