# python recipes/select_snapshot.py select.run_dir=runs/sac/<exp>/<time> [select.episodes=10] [select.maps=[A,B,C]]
# Scores every actor_<frames>.pt of a train_sac.py run (checkpoint.actor_snapshots=true writes them) on the same
# validation worlds of every map, and keeps the best (tr_forest/evaluation/snapshots.py): highest success pooled over the
# maps, then fewest collisions per episode, then fewest frames. A long run: select.shortlist=4 scores only the 4 best by
# the run's own evaluations during training (history.json), or select.frames=[...] names them.
select:
  run_dir: ???              # the train_sac.py run directory (config.yaml, actor_<frames>.pt)
  maps: [A, B, C]           # map families each snapshot drives
  episodes: 10              # validation episodes per snapshot and map
  world_seed_first: 100000  # episode i of a map drives world world_seed_first + i; must stay in [100000, 200000)
  seed: 0                   # episode seeds (start noise, lighting), as recipes/evaluate.py
  workers: 2                # spawned processes running episodes; results never depend on it
  overrides: []             # train_sac.yaml keys on top of the run's policy blocks; quote each on the command line:
                            # "select.overrides=['perception.segmenter=gt','env.max_episode_s=40']"
  copy_best: true           # also write the best snapshot as <run_dir>/actor_best.pt
  frames: null              # null: every snapshot; a list, e.g. [80000,120000,150000]: only these (frames of actor_<frames>.pt)
  shortlist: null           # null: no shortlist; k: only the k best by the run's own evaluations during training
                            # (history.json eval: success, then collisions, reward, later frames); not with frames
  reuse_scored: false       # true: snapshots that <run_dir>/snapshot_selection.json scored with the same maps,
                            # episodes, worlds, seed and overrides (and the same file, by sha256) keep their rows
                            # and are not driven again; other settings there are an error naming them
  package_dir: null         # null: nothing more; a directory (artifacts/full_system): the best snapshot as actor.pt
                            # with the run's config.yaml, history.json, training_curve.png, snapshot_selection.json
                            # and its eval_<frames>.mp4 (the README there is yours to write)
  package_overwrite: false  # true: replace the actor.pt already in package_dir (and drop its old eval_*.mp4)

hydra:
  help:
    header: |-
      recipes/select_snapshot.py: score a training run's actor snapshots on validation worlds and keep the best.
      Writes <run_dir>/snapshot_selection.json (the table and the choice) and, with select.copy_best,
      <run_dir>/actor_best.pt.
    footer: |-
      Example: python recipes/select_snapshot.py select.run_dir=runs/sac/<exp>/<time> select.episodes=10
      Hydra's own options: --hydra-help
  run:       # Hydra's own output folder (the composed config and the log), in the runs/ tree
    dir: runs/hydra/select_snapshot/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/hydra/select_snapshot/multirun/${now:%Y-%m-%d_%H-%M-%S}
