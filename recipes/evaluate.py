"""Evaluate the rows of the paper's tables (the full system, its ablations, the baselines) on the same held-out
worlds of every map, episodes in parallel over spawned workers.

    python recipes/evaluate.py                                              # every row, Maps A-C, 30 episodes
    python recipes/evaluate.py evaluate.rows=[pure_pursuit,oracle] evaluate.maps=[A,B,C] evaluate.episodes=30
    python recipes/evaluate.py evaluate.rows=[full_system] evaluate.full_system_dir=runs/sac/<exp>/<time>

A row is a name in ``row_specs`` of ``configs/evaluate.yaml``: train_sac.yaml overrides, and optionally a
checkpoint whose run's ``config.yaml`` gives the policy blocks (``tr_forest.training.trained_policy``, as rollout.py).
Episode i of every map drives world ``evaluate.world_seed_first + i`` with a start and noise seeded from (map, i,
seed) alone (``tr_forest.evaluation.runs``), so every row meets the same worlds and ``evaluate.workers`` changes only
the wall time. Writes ``<row>_<map>.json`` (summary, per-episode records with trajectories, resolved config,
command, versions, hardware) and ``summary.csv`` under ``evaluate.out_dir``; ``recipes/report.py`` reads them.
With ``evaluate.resume=true`` a row file with fewer episodes is extended to ``evaluate.episodes`` by running only
the missing ones (the same records as one longer run, because of that seeding), so an interrupted or short
evaluation is continued instead of redone. The checks, the rows' configs and the row files are
``tr_forest.evaluation.rows``; the episodes and their workers ``tr_forest.evaluation.runs``.
"""

import shlex
import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig

from tr_forest.evaluation.files import load_results, write_summary_csv
from tr_forest.evaluation.rows import (
    check_targets,
    command_line_overrides,
    episode_row_configs,
    kept_results,
    row_config,
    run_provenance,
    validate_evaluate_config,
    write_row_file,
)
from tr_forest.evaluation.runs import check_rows, iter_results, make_tasks
from tr_forest.validation import exit_on_config_error


@hydra.main(config_path="../configs", config_name="evaluate", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    validate_evaluate_config(cfg)
    e = cfg.evaluate
    torch.set_num_threads(cfg.threads)
    out = Path(hydra.utils.to_absolute_path(e.out_dir))
    targets = check_targets(out, list(e.rows), list(e.maps), e.overwrite, e.resume)
    cli = command_line_overrides(HydraConfig.get().overrides.task)
    cwd = hydra.utils.get_original_cwd()  # where the rows' relative paths start
    rows = {row: row_config(cfg, row, cli, cwd) for row in e.rows}  # every file is checked before any episode runs
    cells, earlier = kept_results(targets, rows, e, cfg.seed)  # evaluate.resume: the episodes of existing files
    tasks = [t for t in make_tasks(list(e.rows), list(e.maps), e.episodes, e.world_seed_first, cfg.seed)
             if t.episode >= len(cells[(t.row, t.map)])]
    print(f"{len(tasks)} episodes to run ({sum(map(len, cells.values()))} kept from earlier row files): rows "
          f"{list(e.rows)}, maps {list(e.maps)}, worlds {e.world_seed_first}..{e.world_seed_first + e.episodes - 1}, "
          f"{e.workers} worker(s)")
    row_configs = episode_row_configs(rows)
    check_rows(row_configs, e.maps[0])
    common = run_provenance(e, cfg.seed, "python recipes/evaluate.py " + shlex.join(sys.argv[1:]))
    for res in iter_results(tasks, row_configs, workers=e.workers, deterministic=e.deterministic, progress=True):
        key = (res.task.row, res.task.map)
        cells[key].append(res)
        if len(cells[key]) == e.episodes:  # a row and map is done: write it now
            write_row_file(cells[key], rows[res.task.row], targets[key], e, common, earlier.get(key))
    write_summary_csv(load_results(out), out / "summary.csv")
    print(f"wrote {len({(t.row, t.map) for t in tasks})} row files and summary.csv to {out}")


if __name__ == "__main__":
    main()
