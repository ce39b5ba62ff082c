"""Snapshot selection: score a training run's actor snapshots on validation worlds and pick the best.

``train_sac.py`` with ``checkpoint.actor_snapshots=true`` writes ``actor_<frames>.pt`` at every evaluation. The
weights a run ends with are seldom the best it passed through (the committed 30k-frame actor was past its
best). So each snapshot drives the same validation worlds on every map, and the best one is kept. Validation
worlds lie in [100000, 200000): never training worlds ([0, 10000)) and never those of an evaluation (200000+).

Best means the highest success pooled over the maps; ties go to fewer collisions per episode, then to the
earlier snapshot (fewer frames: the same result for less training).

Scoring every snapshot of a long run is costly (15 snapshots x 3 maps x 10 episodes of ~30 s with Mask R-CNN:
about 4 h on one core), so the snapshots can be narrowed first: ``frames`` names them, or ``shortlist`` keeps the
k best by the run's own evaluations during training (``history.json`` ``eval``: the same deterministic policy
on a few validation worlds; :func:`shortlist_from_history`).

    python recipes/select_snapshot.py run_dir=runs/sac/<exp>/<time> episodes=10 maps=[A,B,C]
"""

from __future__ import annotations

import re
from collections.abc import Callable
from pathlib import Path

from omegaconf import OmegaConf

from tr_forest.evaluation.episodes import summarize
from tr_forest.evaluation.rows import file_sha256
from tr_forest.evaluation.runs import iter_results, make_tasks
from tr_forest.training import factories as F
from tr_forest.training.trained_policy import with_training_config
from tr_forest.validation import ConfigError

__all__ = ["PACKAGE_FILES", "VALIDATION_WORLDS", "best_snapshot", "package_selection", "plot_validation_curve",
           "reusable_rows", "score_snapshots", "shortlist_from_history", "snapshot_paths"]

VALIDATION_WORLDS = (100_000, 200_000)  # [first, end): validation worlds of every map
_SNAPSHOT = re.compile(r"actor_(\d+)\.pt")


def snapshot_paths(run_dir: str | Path, frames: list[int] | None = None) -> list[tuple[int, Path]]:
    """``(frames, path)`` of every ``actor_<frames>.pt`` in ``run_dir``, by frames (only those of ``frames`` when
    given: one the run has no snapshot of is an error naming those it has). A run without snapshots is an error
    naming the option that writes them."""
    run_dir = Path(run_dir)
    if not (run_dir / "config.yaml").is_file():
        raise FileNotFoundError(f"run_dir {run_dir} has no config.yaml: pass a train_sac.py run directory")
    found = sorted((int(m.group(1)), p) for p in run_dir.iterdir() if (m := _SNAPSHOT.fullmatch(p.name)))
    if not found:
        raise FileNotFoundError(f"run_dir {run_dir} has no actor_<frames>.pt: train with "
                                "checkpoint.actor_snapshots=true")
    if frames is not None:
        have = {f for f, _ in found}
        if not frames or set(frames) - have:
            raise ConfigError(f"frames={list(frames)}: run_dir {run_dir} has snapshots at {sorted(have)} frames "
                              "only; name some of those (or leave frames null for all)")
        found = [(f, p) for f, p in found if f in set(frames)]
    return found


def shortlist_from_history(run_dir: str | Path, k: int) -> list[dict]:
    """The ``k`` snapshots ranked best by the run's evaluations during training (``history.json`` ``eval``, one
    entry per evaluation; only those with an ``actor_<frames>.pt``): highest success, then fewest collisions per
    episode, then the highest reward per episode, then more frames (those few episodes tie often, and a later
    snapshot has trained longer). Returns the ranked entries (``frames``, ``success_rate``,
    ``collisions_per_episode``, ``reward_per_episode``, ``episodes``)."""
    import json

    if isinstance(k, bool) or not isinstance(k, int) or k < 1:
        raise ConfigError(f"shortlist must be an int >= 1 (snapshots to keep), got {k!r}")
    run_dir = Path(run_dir)
    have = {f for f, _ in snapshot_paths(run_dir)}
    history = run_dir / "history.json"
    if not history.is_file():
        raise ConfigError(f"run_dir {run_dir} has no history.json to shortlist from: pass frames instead")
    evals = [e for e in json.loads(history.read_text()).get("eval", []) if e.get("frames") in have]
    if not evals:
        raise ConfigError(f"history.json of {run_dir} has no evaluation at a snapshot's frames ({sorted(have)}): "
                          "pass frames instead")
    ranked = sorted(evals, key=lambda e: (-e["success_rate"], e["collisions_per_episode"],
                                          -(e.get("reward_per_episode") or 0.0), -e["frames"]))
    keys = ("frames", "success_rate", "collisions_per_episode", "reward_per_episode", "episodes")
    return [{key: e.get(key) for key in keys} for e in ranked[:k]]


def check_validation_worlds(world_seed_first: int, episodes: int) -> None:
    lo, hi = VALIDATION_WORLDS
    if not (lo <= world_seed_first and world_seed_first + episodes <= hi):
        raise ConfigError(f"world_seed_first={world_seed_first} with episodes={episodes} drives worlds "
                          f"{world_seed_first}..{world_seed_first + episodes - 1}; validation worlds are "
                          f"[{lo}, {hi}) (training and evaluation worlds are never used to select)")


def score_snapshots(run_dir: str | Path, maps: list[str], episodes: int, world_seed_first: int = 100_000,
                    seed: int = 0, workers: int = 1, overrides: list[str] | tuple = (),
                    frames: list[int] | None = None, scored: list[dict] | tuple = (),
                    on_snapshot: Callable[[list[dict]], None] | None = None) -> list[dict]:
    """One row per snapshot (of ``frames`` only, when given): ``frames``, ``checkpoint`` (and its ``sha256``),
    per map ``success_rate`` and ``collisions_per_episode``, and pooled over the maps. Every snapshot drives the
    same worlds from the same starts (``tr_forest.evaluation.runs``), with the run's own config and ``overrides``
    on top. Rows of ``scored`` (:func:`reusable_rows`: the same settings, the same file) are kept as they are and
    their snapshots not driven again: a long run is scored as its snapshots arrive.

    ``on_snapshot`` is called with the table so far (``scored`` and every snapshot whose episodes are all in,
    sorted by frames) each time a snapshot's last episode comes in, so a caller can save it: a selection killed
    after hours loses only the snapshot it was driving (``recipes/select_snapshot.py`` writes
    ``snapshot_selection.json`` each time, which ``select.reuse_scored=true`` then continues from)."""
    check_validation_worlds(world_seed_first, episodes)
    run_dir = Path(run_dir)
    kept = {r["frames"]: r for r in scored}
    every = snapshot_paths(run_dir, frames)
    snapshots = [(at, path) for at, path in every if at not in kept]
    if not snapshots:
        return [kept[at] for at, _ in every]
    # Hydra overrides (``+key=value`` too) on today's config, the run's policy blocks on top, then the plain
    # overrides again so that they win over the run's blocks
    base = F.compose_config("train_sac", list(overrides))
    cfg = with_training_config(base, run_dir / "config.yaml", [o for o in overrides if not o.startswith(("+", "~"))])
    plain = OmegaConf.to_container(cfg, resolve=True)
    by_row = {f"actor_{at}": (at, path) for at, path in snapshots}
    rows = {name: {"config": plain, "checkpoint": str(path)} for name, (_, path) in by_row.items()}
    kept_rows = [kept[at] for at, _ in every if at in kept]  # of the selected snapshots only
    records: dict = {}
    done: list[dict] = []
    tasks = make_tasks(list(rows), list(maps), episodes, world_seed_first, seed)
    for result in iter_results(tasks, rows, workers=workers, progress=True):
        per_map = records.setdefault(result.task.row, {})
        per_map.setdefault(result.task.map, []).append(result.record)
        if all(len(per_map.get(m, ())) == episodes for m in maps):
            done.append(_snapshot_row(*by_row[result.task.row], per_map, maps))
            if on_snapshot is not None:
                on_snapshot(sorted([*done, *kept_rows], key=lambda r: r["frames"]))
    return sorted([*done, *kept_rows], key=lambda r: r["frames"])


def _snapshot_row(at: int, path: Path, per_map_records: dict, maps: list[str]) -> dict:
    """A snapshot's row of the selection table from its episode records per map."""
    per_map = {m: summarize(per_map_records[m]) for m in maps}
    pooled = summarize([r for m in maps for r in per_map_records[m]])
    return {"frames": at, "checkpoint": path.name, "sha256": file_sha256(path),
            **{f"success_{m}": s["success_rate"] for m, s in per_map.items()},
            **{f"collisions_{m}": s["collisions_per_episode"] for m, s in per_map.items()},
            "success": pooled["success_rate"], "collisions_per_episode": pooled["collisions_per_episode"]}


_SAME_SETTINGS = ("maps", "episodes", "world_seed_first", "seed", "overrides")


def reusable_rows(run_dir: str | Path, settings: dict) -> list[dict]:
    """The rows of ``<run_dir>/snapshot_selection.json`` that need not be driven again: scored with the same
    ``maps``, ``episodes``, ``world_seed_first``, ``seed`` and ``overrides`` as ``settings``, of a snapshot whose
    file is unchanged (its sha256; a row written before rows carried one is matched by file name). Nothing when
    there is no earlier selection; an earlier one with other settings is an error naming the keys that differ
    (score again without reuse, or with the earlier settings)."""
    import json

    path = Path(run_dir) / "snapshot_selection.json"
    if not path.is_file():
        return []
    doc = json.loads(path.read_text())
    before = doc.get("settings", {})
    differ = [k for k in _SAME_SETTINGS if before.get(k) != settings.get(k)]
    if differ:
        raise ConfigError(f"select.reuse_scored: {path} was scored with other {', '.join(differ)} "
                          f"({', '.join(f'{k}={before.get(k)!r}' for k in differ)}); score again with "
                          "select.reuse_scored=false, or with those settings")
    rows = []
    for row in doc.get("snapshots", []):
        snapshot = Path(run_dir) / row["checkpoint"]
        if snapshot.is_file() and row.get("sha256", now := file_sha256(snapshot)) == now:
            rows.append(row)
    return rows


# what package_selection copies from a run directory (a file the run lacks is skipped, the actor never)
PACKAGE_FILES = ("config.yaml", "history.json", "training_curve.png", "snapshot_selection.json")


def package_selection(run_dir: str | Path, best: dict, out_dir: str | Path, overwrite: bool = False) -> list[Path]:
    """Copy the selected snapshot as ``<out_dir>/actor.pt`` with the run's ``config.yaml``, ``history.json``
    (losses, episodes, evaluations, launch commands), ``training_curve.png`` and ``snapshot_selection.json`` (the
    per-snapshot validation table, the choice and its command), and the snapshot's evaluation video
    ``eval_<frames>.mp4`` when the run wrote one: what ``recipes/evaluate.py evaluate.full_system_dir=<out_dir>``
    and ``recipes/rollout.py`` read. An ``out_dir`` that already holds an ``actor.pt`` is refused unless
    ``overwrite``; then the earlier package's ``eval_*.mp4`` go too (they are of another actor). Returns the files
    written. The README beside them (what the run was, how it was launched and resumed) is the author's."""
    import shutil

    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if (out_dir / "actor.pt").exists() and not overwrite:
        raise ConfigError(f"select.package_dir={out_dir} already holds an actor.pt; pass "
                          "select.package_overwrite=true to replace it")
    out_dir.mkdir(parents=True, exist_ok=True)
    for old in out_dir.glob("eval_*.mp4"):
        old.unlink()
    written = [out_dir / "actor.pt"]
    shutil.copyfile(run_dir / best["checkpoint"], written[0])
    video = f"eval_{best['frames']}.mp4"
    for name in (*PACKAGE_FILES, video):
        if (run_dir / name).is_file():
            shutil.copyfile(run_dir / name, out_dir / name)
            written.append(out_dir / name)
    return written


def best_snapshot(table: list[dict]) -> dict:
    """The row of the best snapshot: highest pooled success, then fewest collisions, then fewest frames."""
    if not table:
        raise ValueError("best_snapshot needs at least one scored snapshot")
    return min(table, key=lambda r: (-r["success"], r["collisions_per_episode"], r["frames"]))


def plot_validation_curve(run_dir: str | Path, table: list[dict], maps: list[str], curve_cfg: dict,
                          path: str | Path | None = None) -> Path | None:
    """The run's training curve (``history.json``: episode rewards, t_c, the evaluations during training, the
    paper's plateau) with each scored snapshot's validation success per map of ``table``
    (:func:`score_snapshots`), to ``path`` (default ``<run_dir>/training_curve.png``, which it replaces). None
    (nothing drawn) when the history has no episodes."""
    import json

    from tr_forest.training.curves import plot_training_curve

    run_dir = Path(run_dir)
    history = json.loads((run_dir / "history.json").read_text())
    if not history.get("episode_reward"):
        return None
    path = Path(path) if path is not None else run_dir / "training_curve.png"
    rows = sorted(table, key=lambda r: r["frames"])
    validation = {f"map {m}": ([r["frames"] for r in rows], [r[f"success_{m}"] for r in rows]) for m in maps}
    evals = history.get("eval", [])
    plot_training_curve(history["frames"], history["episode_reward"], str(path), **curve_cfg,
                        title=f"{run_dir.name}: training and validation", eval_frames=[e["frames"] for e in evals],
                        eval_success=[e["success_rate"] for e in evals], validation=validation)
    return path
