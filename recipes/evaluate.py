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
evaluation is continued instead of redone.
"""

import hashlib
import json
import re
import shlex
import sys
from datetime import UTC, datetime
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from tr_forest import validation as V
from tr_forest.envs.forest_env import TRAIN_SEED_POOL
from tr_forest.envs.maps import MAPS
from tr_forest.evaluation.episodes import EpisodeRecord, records_to_json, summarize
from tr_forest.evaluation.files import FORMAT, load_results, result_path, run_environment, write_summary_csv
from tr_forest.evaluation.runs import EpisodeResult, check_rows, iter_results, make_tasks
from tr_forest.io import save_json
from tr_forest.training.trained_policy import with_training_config
from tr_forest.validation import ConfigError, exit_on_config_error

EVAL_BLOCKS = ("evaluate", "row_specs")  # this recipe's own blocks: not part of a row's train_sac config
# train_sac blocks that say where a training run writes (checkpoint.dir holds a timestamp): they never reach an
# episode, so evaluate.resume does not compare them
WRITE_ONLY_BLOCKS = ("checkpoint", "logger")


def validate_evaluate_config(cfg) -> None:
    e = cfg.evaluate
    specs = cfg.row_specs
    rows = list(e.rows)
    if not rows or len(set(rows)) != len(rows):
        raise ConfigError(f"evaluate.rows must be a non-empty list of distinct row names, got {rows}")
    for row in rows:
        if row not in specs:
            raise ConfigError(f"evaluate.rows: unknown row {row!r}; allowed: {sorted(specs)} (row_specs)")
        if not re.fullmatch(r"[A-Za-z0-9_]+", row):
            raise ConfigError(f"evaluate.rows: row name {row!r} must be letters, digits and _ (it names files)")
    maps = list(e.maps)
    if not maps or len(set(maps)) != len(maps) or any(m not in MAPS for m in maps):
        raise ConfigError(f"evaluate.maps must be a non-empty list of distinct map names from {sorted(MAPS)}, "
                          f"got {maps}")
    V.check_int("evaluate.episodes", e.episodes, low=1)
    V.check_int("evaluate.world_seed_first", e.world_seed_first, low=TRAIN_SEED_POOL)  # never a training world
    V.check_int("evaluate.workers", e.workers, low=1)
    V.check_bool("evaluate.deterministic", e.deterministic)
    V.check_bool("evaluate.overwrite", e.overwrite)
    V.check_bool("evaluate.resume", e.resume)
    if e.overwrite and e.resume:
        raise ConfigError("evaluate.overwrite and evaluate.resume are both true: pick one (overwrite replaces the "
                          "existing row files, resume extends them)")
    V.check_float("evaluate.v_ref_mps", e.v_ref_mps, 0.0, low_open=True)
    V.check_float("evaluate.confidence", e.confidence, 0.0, 1.0, low_open=True, high_open=True)
    V.check_int("seed", cfg.seed, low=0)
    V.check_int("threads", cfg.threads, low=1)


def command_line_overrides() -> list[str]:
    """This command line's overrides of train_sac keys, re-applied over each row's own (the command line wins);
    additions (+key) and deletions (~key) are already in the composed config."""
    return [o for o in HydraConfig.get().overrides.task
            if not o.startswith(("+", "~")) and o.split("=", 1)[0].split(".", 1)[0] not in EVAL_BLOCKS]


def check_targets(out: Path, rows: list[str], maps: list[str], overwrite: bool, resume: bool = False) -> dict:
    """The row file of each (row, map); existing ones are refused unless ``overwrite`` or ``resume``."""
    targets = {(row, m): result_path(out, row, m) for row in rows for m in maps}
    existing = [str(p) for p in targets.values() if p.exists()]
    if existing and not (overwrite or resume):
        raise FileExistsError(f"evaluate.out_dir already holds results of the selected rows and maps: {existing}; "
                              "pick another evaluate.out_dir, replace them with evaluate.overwrite=true, or extend "
                              "them to evaluate.episodes with evaluate.resume=true")
    return targets


def file_sha256(path: str | None) -> str | None:
    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _differing_keys(a, b, prefix: str) -> list[str]:
    """The dotted keys where the plain values ``a`` and ``b`` differ (a key missing on one side counts)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [k for key in sorted(set(a) | set(b), key=str)
                for k in _differing_keys(a.get(key), b.get(key), f"{prefix}.{key}")]
    return [] if a == b else [prefix]


def earlier_results(path: Path, row: str, map_name: str, spec: dict, e,
                    seed: int) -> tuple[list[EpisodeResult], dict | None]:
    """The episodes of an existing row file that ``evaluate.resume`` keeps: all of them, when the file was made
    with the same row config (but :data:`WRITE_ONLY_BLOCKS`), checkpoint (by content), seed, worlds and
    determinism, so they are the first episodes of this run, with the file's provenance (kept under ``extends``);
    ([], None) without a file. Anything else is an error naming the file and what differs."""
    if not path.exists():
        return [], None
    doc = json.loads(path.read_text())
    episode_config = lambda c: {k: v for k, v in c.items() if k not in WRITE_ONLY_BLOCKS}
    ours = {"config": episode_config(json.loads(json.dumps(spec["config"]))),
            "checkpoint_sha256": spec["checkpoint_sha256"],
            "seed": seed, "evaluate.world_seed_first": e.world_seed_first,
            "evaluate.deterministic": e.deterministic, "summary.v_ref_mps": e.v_ref_mps,
            "summary.confidence": e.confidence}
    theirs = {"config": episode_config(doc["config"]), "checkpoint_sha256": doc.get("checkpoint_sha256"),
              "seed": doc.get("seed"),
              "evaluate.world_seed_first": doc["evaluate"]["world_seed_first"],
              "evaluate.deterministic": doc["evaluate"]["deterministic"],
              "summary.v_ref_mps": doc["summary"].get("v_ref_mps"), "summary.confidence": doc["summary"]["confidence"]}
    differ = [k for key in ours for k in _differing_keys(ours[key], theirs[key], key)]
    if differ:
        raise ConfigError(f"evaluate.resume: {path} was made with other {differ} than this run's row {row}; extend "
                          "it only with the same settings, or replace it with evaluate.overwrite=true")
    n = len(doc["episodes"])
    if n > e.episodes:
        raise ConfigError(f"evaluate.resume: {path} already holds {n} episodes, more than evaluate.episodes="
                          f"{e.episodes}; resume extends a file, it never shortens one")
    tasks = make_tasks([row], [map_name], n, e.world_seed_first, seed)
    if doc["episode_seeds"] != [t.seed for t in tasks] or doc["world_seeds"] != [t.world_seed for t in tasks]:
        raise ConfigError(f"evaluate.resume: {path} holds other worlds or episode seeds than this run's first {n}")
    kept = [EpisodeResult(t, EpisodeRecord.from_json(ep), ep["wall_s"], ep["cpu_s"], tuple(doc["notes"]))
            for t, ep in zip(tasks, doc["episodes"])]
    return kept, {"episodes": n, **{k: doc.get(k) for k in ("command", "created_utc", "environment")}}


def _row_file(row: str, what: str, value) -> Path | None:
    if value is None:
        return None
    path = Path(hydra.utils.to_absolute_path(str(value)))
    if not path.is_file():
        raise FileNotFoundError(f"row {row}: {what} {path} does not exist (row_specs.{row}.{what} in "
                                "configs/evaluate.yaml; the full system's rows follow evaluate.full_system_dir): "
                                "pass the right path, or leave the row out of evaluate.rows")
    return path


def row_config(cfg: DictConfig, row: str, cli: list[str]) -> dict:
    """The row's train_sac config (plain, resolved), its checkpoint and the training config it started from."""
    spec = cfg.row_specs[row]
    checkpoint = _row_file(row, "checkpoint", spec.checkpoint)
    config_from = _row_file(row, "config_from", spec.config_from)
    if config_from is None and checkpoint is not None:
        config_from = _row_file(row, "config_from", checkpoint.parent / "config.yaml")
    overrides = [*spec.overrides, *cli]  # the command line last: it wins
    if config_from is not None:
        row_cfg = with_training_config(cfg, config_from, overrides, blocks=tuple(cfg.evaluate.trained_blocks))
    else:
        row_cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(overrides))
    plain = OmegaConf.to_container(row_cfg, resolve=True)
    for block in EVAL_BLOCKS:
        plain.pop(block, None)
    return {"config": plain, "checkpoint": None if checkpoint is None else str(checkpoint),
            "checkpoint_sha256": file_sha256(checkpoint),
            "config_from": None if config_from is None else str(config_from),
            "overrides": list(spec.overrides), "command_line_overrides": cli, "doc": spec.doc}


def write_row_file(cell: list, spec: dict, path: Path, e, common: dict, earlier: dict | None = None) -> None:
    """The JSON of one row on one map (``tr_forest.evaluation.files``), and its summary line on stdout. ``earlier``: the
    provenance of the file this one extends (``evaluate.resume``), kept under ``extends``."""
    records = [r.record for r in cell]
    episodes = records_to_json(records, e.v_ref_mps, trajectories=True)
    for d, r in zip(episodes, cell):
        d.update(episode=r.task.episode, seed=r.task.seed, wall_s=r.wall_s, cpu_s=r.cpu_s)
    row, m = cell[0].task.row, cell[0].task.map
    doc = {"format": FORMAT, "row": row, "map": m, "doc": spec["doc"],
           "summary": summarize(records, e.v_ref_mps, e.confidence), "episodes": episodes,
           "world_seeds": [r.task.world_seed for r in cell], "episode_seeds": [r.task.seed for r in cell],
           "checkpoint": spec["checkpoint"], "checkpoint_sha256": spec["checkpoint_sha256"],
           "config_from": spec["config_from"], "overrides": spec["overrides"],
           "command_line_overrides": spec["command_line_overrides"],
           "notes": sorted({n for r in cell for n in r.notes}), "config": spec["config"], **common,
           "workers": e.workers, "wall_s": sum(r.wall_s for r in cell), "cpu_s": sum(r.cpu_s for r in cell)}
    if earlier is not None:
        doc["extends"] = earlier
    save_json(doc, path, indent=None)
    s = doc["summary"]
    lo, hi = s["success_interval"]
    tqdm.write(f"{row:>16} map {m}: success {s['successes']}/{s['episodes']} [{lo:.2f}, {hi:.2f}], collisions "
          f"{s['collisions_per_episode']:.2f}/ep, lateral {s['lateral_deviation_m']:.3f} m, SPL {s['spl']:.3f}, "
          f"{doc['wall_s'] / len(cell):.1f} s wall, {doc['cpu_s'] / len(cell):.1f} s CPU per episode")


@hydra.main(config_path="../configs", config_name="evaluate", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    validate_evaluate_config(cfg)
    e = cfg.evaluate
    torch.set_num_threads(cfg.threads)
    out = Path(hydra.utils.to_absolute_path(e.out_dir))
    targets = check_targets(out, list(e.rows), list(e.maps), e.overwrite, e.resume)
    cli = command_line_overrides()
    rows = {row: row_config(cfg, row, cli) for row in e.rows}  # every file is checked before any episode runs
    found = {(row, m): earlier_results(path, row, m, rows[row], e, cfg.seed) if e.resume else ([], None)
             for (row, m), path in targets.items()}
    cells = {key: kept for key, (kept, _) in found.items()}
    earlier = {key: provenance for key, (kept, provenance) in found.items() if kept}
    tasks = [t for t in make_tasks(list(e.rows), list(e.maps), e.episodes, e.world_seed_first, cfg.seed)
             if t.episode >= len(cells[(t.row, t.map)])]
    print(f"{len(tasks)} episodes to run ({sum(map(len, cells.values()))} kept from earlier row files): rows "
          f"{list(e.rows)}, maps {list(e.maps)}, worlds {e.world_seed_first}..{e.world_seed_first + e.episodes - 1}, "
          f"{e.workers} worker(s)")
    row_configs = {k: {"config": v["config"], "checkpoint": v["checkpoint"]} for k, v in rows.items()}
    check_rows(row_configs, e.maps[0])
    common = {"evaluate": OmegaConf.to_container(e, resolve=True), "seed": cfg.seed,
              "command": "python recipes/evaluate.py " + shlex.join(sys.argv[1:]), "environment": run_environment(),
              "created_utc": datetime.now(UTC).isoformat(timespec="seconds")}
    for res in iter_results(tasks, row_configs, workers=e.workers, deterministic=e.deterministic, progress=True):
        key = (res.task.row, res.task.map)
        cells[key].append(res)
        if len(cells[key]) == e.episodes:  # a row and map is done: write it now
            write_row_file(cells[key], rows[res.task.row], targets[key], e, common, earlier.get(key))
    write_summary_csv(load_results(out), out / "summary.csv")
    print(f"wrote {len({(t.row, t.map) for t in tasks})} row files and summary.csv to {out}")


if __name__ == "__main__":
    main()
