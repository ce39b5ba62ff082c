"""Snapshot selection: score a training run's actor snapshots on validation worlds and pick the best.

``train_sac.py`` with ``checkpoint.actor_snapshots=true`` writes ``actor_<frames>.pt`` at every evaluation. The
weights a run ends with are seldom the best it passed through (the committed 30k-frame actor was past its
best). So each snapshot drives the same validation worlds on every map, and the best one is kept. Validation
worlds lie in [100000, 200000): never training worlds ([0, 10000)) and never those of an evaluation (200000+).

Best means the highest success pooled over the maps; ties go to fewer collisions per episode, then to the
earlier snapshot (fewer frames: the same result for less training).

    python recipes/select_snapshot.py run_dir=runs/sac/<exp>/<time> episodes=10 maps=[A,B,C]
"""

from __future__ import annotations

import re
from pathlib import Path

from omegaconf import OmegaConf

from tr_forest.evaluation.episodes import summarize
from tr_forest.evaluation.runs import iter_results, make_tasks
from tr_forest.training import factories as F
from tr_forest.training.trained_policy import with_training_config
from tr_forest.validation import ConfigError

__all__ = ["VALIDATION_WORLDS", "best_snapshot", "score_snapshots", "snapshot_paths"]

VALIDATION_WORLDS = (100_000, 200_000)  # [first, end): validation worlds of every map
_SNAPSHOT = re.compile(r"actor_(\d+)\.pt")


def snapshot_paths(run_dir: str | Path) -> list[tuple[int, Path]]:
    """``(frames, path)`` of every ``actor_<frames>.pt`` in ``run_dir``, by frames. A run without snapshots is
    an error naming the option that writes them."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise FileNotFoundError(f"run_dir {run_dir} has no config.yaml: pass a train_sac.py run directory")
    found = sorted((int(m.group(1)), p) for p in run_dir.iterdir() if (m := _SNAPSHOT.fullmatch(p.name)))
    if not found:
        raise FileNotFoundError(f"run_dir {run_dir} has no actor_<frames>.pt: train with "
                                "checkpoint.actor_snapshots=true")
    return found


def check_validation_worlds(world_seed_first: int, episodes: int) -> None:
    lo, hi = VALIDATION_WORLDS
    if not (lo <= world_seed_first and world_seed_first + episodes <= hi):
        raise ConfigError(f"world_seed_first={world_seed_first} with episodes={episodes} drives worlds "
                          f"{world_seed_first}..{world_seed_first + episodes - 1}; validation worlds are "
                          f"[{lo}, {hi}) (training and evaluation worlds are never used to select)")


def score_snapshots(run_dir: str | Path, maps: list[str], episodes: int, world_seed_first: int = 100_000,
                    seed: int = 0, workers: int = 1, overrides: list[str] | tuple = ()) -> list[dict]:
    """One row per snapshot: ``frames``, ``checkpoint``, per map ``success_rate`` and
    ``collisions_per_episode``, and pooled over the maps. Every snapshot drives the same worlds from the same
    starts (``tr_forest.evaluation.runs``), with the run's own config and ``overrides`` on top."""
    check_validation_worlds(world_seed_first, episodes)
    run_dir = Path(run_dir)
    snapshots = snapshot_paths(run_dir)
    # Hydra overrides (``+key=value`` too) on today's config, the run's policy blocks on top, then the plain
    # overrides again so that they win over the run's blocks
    base = F.compose_config("train_sac", list(overrides))
    cfg = with_training_config(base, run_dir / "config.yaml", [o for o in overrides if not o.startswith(("+", "~"))])
    plain = OmegaConf.to_container(cfg, resolve=True)
    rows = {f"actor_{frames}": {"config": plain, "checkpoint": str(path)} for frames, path in snapshots}
    records: dict = {}
    tasks = make_tasks(list(rows), list(maps), episodes, world_seed_first, seed)
    for result in iter_results(tasks, rows, workers=workers, progress=True):
        records.setdefault(result.task.row, {}).setdefault(result.task.map, []).append(result.record)
    table = []
    for frames, path in snapshots:
        per_map = {m: summarize(records[f"actor_{frames}"][m]) for m in maps}
        pooled = summarize([r for m in maps for r in records[f"actor_{frames}"][m]])
        table.append({"frames": frames, "checkpoint": path.name,
                      **{f"success_{m}": s["success_rate"] for m, s in per_map.items()},
                      **{f"collisions_{m}": s["collisions_per_episode"] for m, s in per_map.items()},
                      "success": pooled["success_rate"], "collisions_per_episode": pooled["collisions_per_episode"]})
    return table


def best_snapshot(table: list[dict]) -> dict:
    """The row of the best snapshot: highest pooled success, then fewest collisions, then fewest frames."""
    if not table:
        raise ValueError("best_snapshot needs at least one scored snapshot")
    return min(table, key=lambda r: (-r["success"], r["collisions_per_episode"], r["frames"]))
