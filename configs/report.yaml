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
  print: []                 # tables also printed to stdout: table1, table2, table3, table4, claims, failures,
                            # segmentation, results, seeds
  readme: null              # a README whose results block (between the markers of tr_forest.reporting.report) is
                            # rewritten with the report's results table; null leaves every README alone
  maps: [A, B, C]           # the maps of the tables, in order; "all maps" pools them (only where a row has all)
  table2_rows: [full_system, no_sac, no_maskrcnn, no_pure_pursuit, paper_literal]  # the ablations (Table 2; paper_literal is ours)
  comparison_rows: [oracle, pp_defaults, sac_alone, gap_follower, image_steering, pp_hsv, pixel_policy, recurrent_sac, lidar_grid, full_system]  # Tables 3-4
  require_one_commit: true  # every row file must come from the same code (environment.git_commit); false lets a
                            # report mix code revisions (each named in "How the numbers were made"), for drafts only
  confidence: 0.95          # of every interval of the claims (Wilson for rates, Student t for means)
  labels:                   # every row the report knows, in the order of the trajectory figures and the row list
    full_system: full system
    no_sac: without SAC
    no_maskrcnn: without Mask R-CNN
    no_pure_pursuit: without Pure Pursuit
    oracle: oracle
    pure_pursuit: Pure Pursuit alone (full system's blocks)
    pp_defaults: Pure Pursuit + LiDAR avoidance
    sac_alone: SAC alone
    gap_follower: gap follower (LiDAR)
    image_steering: image steering (CNN)
    pp_hsv: HSV features + Pure Pursuit
    pixel_policy: end-to-end pixels to action
    recurrent_sac: recurrent SAC (LSTM)
    lidar_grid: LiDAR grid planner
    paper_literal: the paper's formulation (plain actor, static blend)
  segmentation_metrics:     # test-split metrics of each perception option (perception.segmenter of a row): a file
                            # of recipes/eval_segmenter.py or recipes/tune_hsv.py and the key of its block that holds
                            # "overall" and "per_map" (iou, dice, f1, pixel_accuracy), or a fixed value
    gt: {value: 1.0, note: "the simulator's own mask"}
    maskrcnn: {file: artifacts/maskrcnn_realtime_v2/test_metrics.json, key: test_split}
    hsv: {file: artifacts/hsv/tuning.json, key: test}
  table2_segmenters:        # the segmenter behind each Table 2 row's IoU
    full_system: maskrcnn
    no_sac: maskrcnn
    no_maskrcnn: hsv
    no_pure_pursuit: maskrcnn
  paper_segmenter: maskrcnn # the segmenter the paper's segmentation figures describe
  claims:
    full_row: full_system   # the full system: Table 1, and "ours" of Tables 3-4
  methods:                  # the paper's methods of Tables 3-4 (its reference numbers): the row standing in for each,
                            # what the original is (its reference and, where the paper says, what it does) and how ours differs
    "21": {row: image_steering, original: "Giusti et al., 'A machine learning approach to visual perception of forest trails for mobile robots' (IEEE RA-L 1, 2016): a deep CNN classifies the forward camera image as the trail turning left, going straight or turning right, trained on trail video recorded by a hiker, and steers a quadrotor by the class", differs: "a small CNN classifying left / straight / right, trained from scratch on our simulator's frames (Giusti et al. trained on real trail video)"}
    "24": {row: pp_hsv, original: "Niu, Newlands, Zauner and Tarapore 2023, 'An embarrassingly simple approach for visual navigation of forest environments' (Front. Robot. AI); the paper calls it a lightweight feature-based approach, computationally efficient but hurt by partial occlusion and changing light", differs: "colour thresholds (HSV) tuned on our frames, with our centerline and Pure Pursuit; nothing learned"}
    "25": {row: pixel_policy, original: "Niu, Zauner and Tarapore 2023, 'End-to-end learning for visual navigation of forest environments' (Forests): a learned model from the camera image to the motion command; the paper credits its learned features with the best vision-only baseline results", differs: "behaviour cloning with DAgger from our privileged oracle, not reinforcement learning from pixels; a small CNN; our training budget"}
    "46": {row: recurrent_sac, original: "Santos and Romero 2022, 'A deep reinforcement learning approach with visual semantic navigation with memory for mobile robots in indoor home context' (J. Intell. Robot. Syst.): deep RL over semantic visual input with a memory, made for indoor homes; the paper finds it generalises poorly to outdoor terrain", differs: "an LSTM over our segmentation features trained by our SAC, not the original semantic memory architecture"}
    "53": {row: pp_defaults, original: "Ben Abdallah, Bouali and Meausoone 2023, 'Autonomous navigation of a forestry robot equipped with a scanning laser' (AgriEngineering); the paper lists it as vision + LiDAR and finds it best on its rugged Map B", differs: "our own fusion: Mask R-CNN centerline for the path, a 3-beam LiDAR to shift it around obstacles and check the arc"}
    "54": {row: lidar_grid, original: "Ruetz et al. 2024, 'ForestTrav: 3D lidar-only forest traversability estimation for autonomous ground vehicles' (IEEE Access): traversability learned from 3D LiDAR maps of forest, used to plan; no camera", differs: "an occupancy grid from our LiDAR and wheel odometry with A* and regulated pure pursuit; no learned traversability"}
    ours: {row: full_system, original: "the paper's own system: Mask R-CNN trail segmentation, centerline extraction and SAC blended with Pure Pursuit, vision only", differs: ""}
  setup_differs:            # where our setup differs from the paper's in a way that bears on a metric's verdict
    success: ""
    time_to_goal_s: "the paper gives neither its route lengths nor its speeds; ours: the rows' route_length_m, a 0.8 m/s cruise"
    lateral_deviation_m: "ours: per episode, the mean distance to the true route centerline; the paper does not say to which centerline"
    collisions_per_episode: "ours: a new physical contact with an obstacle in pybullet; the paper's penalty term counts proximity readings below d_min"
    reward_per_episode: "our weights (the paper gives none) summed per SAC decision; not comparable in scale"
    segmentation: "ours: rendered frames of our maps (test split by world); the paper: labelled real forest video"
  convergence_tolerance_steps: 30000  # ours: "about 120k" agrees when our convergence point is within this of it
  paper:                    # the paper's published numbers: the left column of every claim
    episodes_per_map: 30    # "30 randomized episodes executed in each environment"
    sac_rate_hz: 5          # "the high-level SAC policy (e.g. 5 Hz)"
    training_steps: 150000  # "approximately 1.5x10^5 environment interaction steps"
    convergence_steps: 120000  # "the reward reached a plateau after approximately 120,000 steps"
    table1:                 # Table 1, the full system per map ("all": its Mean column)
      A: {success: 0.900, time_to_goal_s: 19.8, lateral_deviation_m: 0.28, collisions_per_episode: 0.1, reward_per_episode: 18.3}
      B: {success: 0.867, time_to_goal_s: 22.5, lateral_deviation_m: 0.34, collisions_per_episode: 0.3, reward_per_episode: 16.9}
      C: {success: 0.833, time_to_goal_s: 21.7, lateral_deviation_m: 0.32, collisions_per_episode: 0.2, reward_per_episode: 17.1}
      all: {success: 0.867, time_to_goal_s: 21.3, lateral_deviation_m: 0.31, collisions_per_episode: 0.2, reward_per_episode: 17.4}
    table2:                 # Table 2, over all maps
      full_system: {success: 0.867, collisions_per_episode: 0.2, iou: 0.87}
      no_sac: {success: 0.711, collisions_per_episode: 0.6, iou: 0.87}
      no_maskrcnn: {success: 0.634, collisions_per_episode: 1.1, iou: 0.48}
      no_pure_pursuit: {success: 0.745, collisions_per_episode: 0.5, iou: 0.87}
    segmentation: {iou: 0.872, dice: 0.889, f1: 0.891, pixel_accuracy: 0.912}  # the test set, Mask R-CNN
    table3:                 # Table 3, success per map
      "21": {A: 0.733, B: 0.683, C: 0.700}
      "46": {A: 0.850, B: 0.783, C: 0.800}
      "24": {A: 0.800, B: 0.750, C: 0.767}
      "25": {A: 0.833, B: 0.800, C: 0.817}
      "53": {A: 0.817, B: 0.883, C: 0.767}
      "54": {A: 0.833, B: 0.867, C: 0.783}
      ours: {A: 0.900, B: 0.867, C: 0.833}
    table3_best: {A: ours, B: "53", C: ours}  # who the paper's Table 3 has best per map (pooled: Table 4)
    table4:                 # Table 4, averages over all maps
      "21": {success: 0.705, time_to_goal_s: 29.8, lateral_deviation_m: 0.55, collisions_per_episode: 1.1}
      "46": {success: 0.811, time_to_goal_s: 24.1, lateral_deviation_m: 0.40, collisions_per_episode: 0.6}
      "24": {success: 0.772, time_to_goal_s: 26.3, lateral_deviation_m: 0.48, collisions_per_episode: 0.8}
      "25": {success: 0.817, time_to_goal_s: 23.9, lateral_deviation_m: 0.39, collisions_per_episode: 0.5}
      "53": {success: 0.822, time_to_goal_s: 22.8, lateral_deviation_m: 0.35, collisions_per_episode: 0.4}
      "54": {success: 0.828, time_to_goal_s: 22.5, lateral_deviation_m: 0.34, collisions_per_episode: 0.4}
      ours: {success: 0.867, time_to_goal_s: 21.3, lateral_deviation_m: 0.31, collisions_per_episode: 0.2}
    modality:               # the paper's reading of Table 3
      - {map: B, winner: "53", loser: ours, why: "LiDAR excels on rugged ground"}
      - {map: C, winner: ours, loser: "53", why: "vision wins where trails fork"}
      - {map: C, winner: ours, loser: "54", why: "vision wins where trails fork"}
  targets:                  # OUR targets for the full system (not the paper's), on each map
    success: 0.95
    collisions_per_episode: 0.1
    lateral_deviation_m: 0.2
    beats_on_map: B         # ... and on this map it beats these rows outside the intervals
    beats_rows: [pp_defaults, no_sac]
    worst_seed_success: 0.90  # default 0.90, a fraction in [0, 1]; "Training seeds": each entry's worst seed,
                            # success pooled over every episode of every map, is checked against it (with seeds only)
  seeds: {}                 # default {} (no "Training seeds" section); name -> list of row names, one per training
                            # seed, each evaluated like any row (<row>_<map>.json in eval_dir), e.g.
                            # {full_system: [full_system_seed0, full_system_seed1, full_system_seed2]}: a table per
                            # entry (every seed per map and pooled, mean ± sample std across seeds, the IQM over
                            # seeds × maps with its stratified bootstrap interval at report.confidence, the worst
                            # seed against targets.worst_seed_success); seed rows without every map are named missing.
                            # On the command line: +report.seeds.full_system=[full_system_seed0,full_system_seed1]
  seed_bootstrap:           # the IQM's interval in the "Training seeds" section (tr_forest.evaluation.aggregate)
    reps: 2000              # default 2000; resamples (int >= 1): more gives steadier interval ends, slower
    seed: 0                 # default 0; the bootstrap's numpy Generator seed (int >= 0): same seed, same interval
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
