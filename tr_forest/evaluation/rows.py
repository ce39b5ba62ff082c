"""The rows of an evaluation (``recipes/evaluate.py``, ``configs/evaluate.yaml``): the checks of the ``evaluate``
block, each row's train_sac config and checkpoint, the row files an evaluation writes, and what
``evaluate.resume`` keeps of existing ones. No Hydra here: paths are resolved against a given directory (the
recipe passes the one it was started in).

| name | what |
|---|---|
| :func:`validate_evaluate_config` | the ``evaluate`` block, ``seed`` and ``threads``, before anything is built |
| :func:`command_line_overrides` | the command line's overrides of train_sac keys, applied over each row's own |
| :func:`check_targets` | the row file of each (row, map); existing ones refused unless overwritten or resumed |
| :func:`row_config` | a row's resolved train_sac config, checkpoint (and its sha256) and provenance |
| :func:`episode_row_configs` | what the episode workers need of each row (``runs.EpisodeRunner``) |
| :func:`earlier_results` | the episodes of one existing row file that ``evaluate.resume`` keeps, after checking it matches |
| :func:`kept_results` | the same for every (row, map), with the provenance of each file extended |
| :func:`run_provenance` | what every row file of this evaluation says about how it was made |
| :func:`write_row_file` | one row on one map as JSON (``evaluation.files``), and its summary line |
"""

from __future__ import annotations

import hashlib
import json
import re
from datetime import UTC, datetime
from pathlib import Path

from omegaconf import DictConfig, OmegaConf
from tqdm import tqdm

from tr_forest import validation as V
from tr_forest.envs.forest_env import TRAIN_SEED_POOL
from tr_forest.envs.maps import MAPS
from tr_forest.evaluation.episodes import EpisodeRecord, records_to_json, summarize
from tr_forest.evaluation.files import FORMAT, relative_to_cwd, result_path, run_environment
from tr_forest.evaluation.runs import EpisodeResult, make_tasks
from tr_forest.io import save_json
from tr_forest.training.trained_policy import with_training_config
from tr_forest.validation import ConfigError

EVAL_BLOCKS = ("evaluate", "row_specs")  # the evaluation's own blocks: not part of a row's train_sac config
# train_sac blocks that say where a training run writes (checkpoint.dir holds a timestamp): they never reach an
# episode, so evaluate.resume does not compare them
WRITE_ONLY_BLOCKS = ("checkpoint", "logger")


def validate_evaluate_config(cfg) -> None:
    """The ``evaluate`` block (rows of ``row_specs``, maps, episodes, held-out worlds, workers, flags, summary
    settings), ``seed`` and ``threads``: a ConfigError names the key, the value and what is allowed."""
    e = cfg.evaluate
    _check_rows(list(e.rows), cfg.row_specs)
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


def _check_rows(rows: list, specs) -> None:
    if not rows or len(set(rows)) != len(rows):
        raise ConfigError(f"evaluate.rows must be a non-empty list of distinct row names, got {rows}")
    for row in rows:
        if row not in specs:
            raise ConfigError(f"evaluate.rows: unknown row {row!r}; allowed: {sorted(specs)} (row_specs)")
        if not re.fullmatch(r"[A-Za-z0-9_]+", row):
            raise ConfigError(f"evaluate.rows: row name {row!r} must be letters, digits and _ (it names files)")


def command_line_overrides(task_overrides) -> list[str]:
    """Of the command line's overrides (Hydra's ``overrides.task``), those of train_sac keys, re-applied over each
    row's own (the command line wins); additions (+key) and deletions (~key) are already in the composed
    config, and the evaluation's own blocks (:data:`EVAL_BLOCKS`) are not a row's."""
    return [o for o in task_overrides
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


def file_sha256(path: str | Path | None) -> str | None:
    return None if path is None else hashlib.sha256(Path(path).read_bytes()).hexdigest()


def differing_keys(a, b, prefix: str) -> list[str]:
    """The dotted keys where the plain values ``a`` and ``b`` differ (a key missing on one side counts)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return [k for key in sorted(set(a) | set(b), key=str)
                for k in differing_keys(a.get(key), b.get(key), f"{prefix}.{key}")]
    return [] if a == b else [prefix]


def _episode_config(config: dict) -> dict:
    return {k: v for k, v in config.items() if k not in WRITE_ONLY_BLOCKS}


def _resume_mismatch(doc: dict, spec: dict, e, seed: int) -> list[str]:
    """What a row file was made with that differs from this run's row (``spec``), ``evaluate`` block and seed."""
    ours = {"config": _episode_config(json.loads(json.dumps(spec["config"]))),
            "checkpoint_sha256": spec["checkpoint_sha256"],
            "seed": seed, "evaluate.world_seed_first": e.world_seed_first,
            "evaluate.deterministic": e.deterministic, "summary.v_ref_mps": e.v_ref_mps,
            "summary.confidence": e.confidence}
    theirs = {"config": _episode_config(doc["config"]), "checkpoint_sha256": doc.get("checkpoint_sha256"),
              "seed": doc.get("seed"),
              "evaluate.world_seed_first": doc["evaluate"]["world_seed_first"],
              "evaluate.deterministic": doc["evaluate"]["deterministic"],
              "summary.v_ref_mps": doc["summary"].get("v_ref_mps"), "summary.confidence": doc["summary"]["confidence"]}
    return [k for key in ours for k in differing_keys(ours[key], theirs[key], key)]


def earlier_results(path: Path, row: str, map_name: str, spec: dict, e,
                    seed: int) -> tuple[list[EpisodeResult], dict | None]:
    """The episodes of an existing row file that ``evaluate.resume`` keeps: all of them, when the file was made
    with the same row config (but :data:`WRITE_ONLY_BLOCKS`), checkpoint (by content), seed, worlds and
    determinism, so they are the first episodes of this run, with the file's provenance (kept under ``extends``);
    ([], None) without a file. Anything else is an error naming the file and what differs. ``spec``: the row's
    :func:`row_config`; ``e``: the ``evaluate`` block."""
    if not path.exists():
        return [], None
    doc = json.loads(path.read_text())
    differ = _resume_mismatch(doc, spec, e, seed)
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


def kept_results(targets: dict, rows: dict, e, seed: int) -> tuple[dict, dict]:
    """``(cells, earlier)`` per (row, map) of ``targets``: the episodes kept from its existing row file
    (:func:`earlier_results`; none without ``evaluate.resume``), and the provenance of each file kept from."""
    found = {(row, m): earlier_results(path, row, m, rows[row], e, seed) if e.resume else ([], None)
             for (row, m), path in targets.items()}
    cells = {key: kept for key, (kept, _) in found.items()}
    earlier = {key: provenance for key, (kept, provenance) in found.items() if kept}
    return cells, earlier


def resolve_path(value, base_dir: str | Path | None = None) -> Path:
    """``value`` as a path; a relative one joined to ``base_dir`` (default: the working directory), as
    ``hydra.utils.to_absolute_path`` does with the directory a recipe was started in."""
    path = Path(str(value))
    return path if path.is_absolute() else Path(base_dir or Path.cwd()) / path


def _row_file(row: str, what: str, value, base_dir) -> Path | None:
    if value is None:
        return None
    path = resolve_path(value, base_dir)
    if not path.is_file():
        raise FileNotFoundError(f"row {row}: {what} {path} does not exist (row_specs.{row}.{what} in "
                                "configs/evaluate.yaml; the full system's rows follow evaluate.full_system_dir): "
                                "pass the right path, or leave the row out of evaluate.rows")
    return path


def row_config(cfg: DictConfig, row: str, cli: list[str], base_dir: str | Path | None = None) -> dict:
    """The row's train_sac config (plain, resolved), its checkpoint and the training config it started from
    (``row_specs.<row>.checkpoint`` and ``config_from``, relative paths against ``base_dir``, default the working
    directory; a checkpoint without ``config_from`` takes the ``config.yaml`` beside it), with the row's
    overrides, then ``cli`` (:func:`command_line_overrides`)."""
    spec = cfg.row_specs[row]
    checkpoint = _row_file(row, "checkpoint", spec.checkpoint, base_dir)
    config_from = _row_file(row, "config_from", spec.config_from, base_dir)
    if config_from is None and checkpoint is not None:
        config_from = _row_file(row, "config_from", checkpoint.parent / "config.yaml", base_dir)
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


def episode_row_configs(rows: dict) -> dict:
    """Of each :func:`row_config`, what an episode is built from (``runs.EpisodeRunner``): config and checkpoint."""
    return {k: {"config": v["config"], "checkpoint": v["checkpoint"]} for k, v in rows.items()}


def run_provenance(e, seed: int, command: str) -> dict:
    """What every row file of this evaluation records about it: the ``evaluate`` block, the seed, the
    ``command``, versions and hardware (``files.run_environment``), and when it was made (UTC)."""
    return {"evaluate": OmegaConf.to_container(e, resolve=True), "seed": seed, "command": command,
            "environment": run_environment(), "created_utc": datetime.now(UTC).isoformat(timespec="seconds")}


def _shown(path: str | None) -> str | None:
    return None if path is None else relative_to_cwd(path)


def write_row_file(cell: list, spec: dict, path: Path, e, common: dict, earlier: dict | None = None) -> None:
    """The JSON of one row on one map (``tr_forest.evaluation.files``), and its summary line on stdout. ``earlier``:
    the provenance of the file this one extends (``evaluate.resume``), kept under ``extends``."""
    records = [r.record for r in cell]
    episodes = records_to_json(records, e.v_ref_mps, trajectories=True)
    for d, r in zip(episodes, cell):
        d.update(episode=r.task.episode, seed=r.task.seed, wall_s=r.wall_s, cpu_s=r.cpu_s)
    row, m = cell[0].task.row, cell[0].task.map
    doc = {"format": FORMAT, "row": row, "map": m, "doc": spec["doc"],
           "summary": summarize(records, e.v_ref_mps, e.confidence), "episodes": episodes,
           "world_seeds": [r.task.world_seed for r in cell], "episode_seeds": [r.task.seed for r in cell],
           # paths as a user types them from the repository root (committed row files hold no machine's paths)
           "checkpoint": _shown(spec["checkpoint"]), "checkpoint_sha256": spec["checkpoint_sha256"],
           "config_from": _shown(spec["config_from"]), "overrides": spec["overrides"],
           "command_line_overrides": spec["command_line_overrides"],
           "notes": sorted({n for r in cell for n in r.notes}), "config": spec["config"], **common,
           "workers": e.workers, "wall_s": sum(r.wall_s for r in cell), "cpu_s": sum(r.cpu_s for r in cell)}
    if earlier is not None:
        doc["extends"] = earlier
    save_json(doc, path, indent=None)
    tqdm.write(_summary_line(doc, len(cell)))


def _summary_line(doc: dict, episodes: int) -> str:
    s = doc["summary"]
    lo, hi = s["success_interval"]
    return (f"{doc['row']:>16} map {doc['map']}: success {s['successes']}/{s['episodes']} [{lo:.2f}, {hi:.2f}], "
            f"collisions {s['collisions_per_episode']:.2f}/ep, lateral {s['lateral_deviation_m']:.3f} m, SPL "
            f"{s['spl']:.3f}, {doc['wall_s'] / episodes:.1f} s wall, {doc['cpu_s'] / episodes:.1f} s CPU per episode")
