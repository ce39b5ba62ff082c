"""Train the end-to-end pixel policy (the stand-in for the paper's reference [25]) by behaviour cloning plus
DAgger from the privileged oracle.

    python recipes/train_pixel_policy.py                                   # configs/train_pixel_policy.yaml
    python recipes/train_pixel_policy.py dagger.iterations=1 dagger.oracle_worlds=2 dagger.learner_worlds=1 \\
        splits.val=[100000,1] train.first_steps=200 train.steps=100 out_dir=runs/pixel_policy/small
    python recipes/train_pixel_policy.py resume=true out_dir=runs/pixel_policy/<time>     # continue a run

Iteration 0: the oracle (`tr_forest.modules.OraclePlanner`) drives training worlds of maps A, B and C, every
visited state (camera frame, goal_rel, velocity) recorded with its command as the label; iterations 1..K: the
learner drives (a beta-mixture with the oracle), the oracle labels every state it visits, the data are aggregated
and the learner trained further (`tr_forest.training.dagger`). Writes ``model.pt`` (loadable by
``policy.name=pixel_policy``), ``metrics.json`` (per iteration: data set size, loss, validation success) and
``config.yaml`` to ``out_dir`` after every iteration, and checkpoints every iteration to ``state_dir``.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from tr_forest.io import check_run_dir, prepare_run_dir
from tr_forest.training.dagger import DaggerRun, validate_config
from tr_forest.validation import exit_on_config_error


@hydra.main(config_path="../configs", config_name="train_pixel_policy", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    validate_config(cfg)
    out = Path(hydra.utils.to_absolute_path(cfg.out_dir))
    state = Path(hydra.utils.to_absolute_path(cfg.state_dir))
    if cfg.resume:
        check_run_dir(state, resume=True, resume_file="state.pt", what="state_dir")
    else:
        for path, what in ((out, "out_dir"), (state, "state_dir")):
            check_run_dir(path, overwrite=cfg.overwrite, what=what)
    torch.set_num_threads(cfg.threads)
    run = DaggerRun(cfg, out, state)
    try:
        if not cfg.resume:  # once everything is built: a run that fails to start deletes nothing
            for path, what in ((out, "out_dir"), (state, "state_dir")):
                prepare_run_dir(path, overwrite=cfg.overwrite, what=what)
        out.mkdir(parents=True, exist_ok=True)
        last = run.run()
    finally:
        run.close()
    print(f"validation success {last['val']['success_rate']:.2f}; wrote {out}")


if __name__ == "__main__":
    main()
