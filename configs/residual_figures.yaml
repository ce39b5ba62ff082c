# python recipes/residual_figures.py residuals.row_file=results/eval/<row>_<map>.json [residuals.episodes=[3,9]]
# Replays episodes of an evaluation row file of a row with SAC in its action (full_system, sac_alone, ...) with the
# row config recipes/evaluate.py built for that file (its evaluate block and command-line overrides over
# configs/evaluate.yaml), the episode's world seed and episode seed, and the file's determinism
# (tr_forest/evaluation/replay.py); checks that each replay ends as the file says (status, control ticks,
# collisions) and names what differs where it does not; plots SAC's residual against Pure Pursuit's command per
# episode (tr_forest.reporting.figures.residual_figure).
residuals:
  row_file: ???             # an evaluation row file, results/eval/<row>_<map>.json (relative to the working directory)
  episodes: null            # indices of the file's episodes to replay, from 0, e.g. [3,9]; null: every episode that did
                            # not succeed (none: only residuals.json, saying so)
  window_s: 2.0             # s, span before the first contact that each episode's before_first_contact numbers cover
                            # (shaded in the figure)
  overrides: []             # train_sac.yaml keys (or evaluate.*, row_specs.*) on top of the row's; quote each on the
                            # command line: "residuals.overrides=['perception.segmenter=gt','env.max_episode_s=10']".
                            # The replay then differs from the file on purpose, and its check says so
  out_dir: null             # a PNG per episode (<row>_<map>_ep<i>.png) and residuals.json; null: runs/residuals/<row>_<map>
  overwrite: false          # an out_dir holding a residuals.json is refused; true writes over it (and over the
                            # figures of the episodes replayed; others there stay)

hydra:
  help:                 # what --help prints above and below the resolved config
    header: |-
      recipes/residual_figures.py: replay the failed episodes of a SAC row's evaluation row file and plot SAC's
      residual against Pure Pursuit's command; writes a PNG per episode and residuals.json. Every key is
      commented in configs/residual_figures.yaml (residuals block).
    footer: |-
      Examples:
        python recipes/residual_figures.py residuals.row_file=results/eval/full_system_B.json
        python recipes/residual_figures.py residuals.row_file=results/eval/full_system_B.json residuals.episodes=[3,9]
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/residual_figures/${now:%Y-%m-%d_%H-%M-%S}
  sweep:     # the same for --multirun
    dir: runs/hydra/residual_figures/multirun/${now:%Y-%m-%d_%H-%M-%S}
