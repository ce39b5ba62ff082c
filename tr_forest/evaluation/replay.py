"""Replaying episodes of an evaluation row file (``recipes/evaluate.py``'s ``<row>_<map>.json``) with the rollout
kept: the row's config built as ``recipes/evaluate.py`` built it for that file (its ``evaluate`` block and its
command-line overrides, over this checkout's ``configs/evaluate.yaml``), the episode's world seed and episode seed
(``runs.make_tasks``), and the file's determinism; then whether the replay ended as the file says (status, control
ticks, collisions) and, where not, what differs in how the two were made (code revision, checkpoint by content,
row config, package versions). ``recipes/residual_figures.py`` plots SAC's residual of the replayed episodes.

| name | what |
|---|---|
| :func:`load_row_file` | the row file's JSON; a ConfigError for a missing file or one that is not a row file |
| :func:`episode_indices` | the episodes to replay: given indices (checked), or every one that did not succeed |
| :func:`replay_row_config` | the row's :func:`rows.row_config` for the file; a ConfigError for a row without SAC |
| :func:`row_timing` | ``(env.control_hz, decision period)`` of a row config: control ticks per second and per row |
| :func:`replay_task` | the ``EpisodeTask`` of one episode of the file, checked against its stored seeds |
| :func:`replay_episodes` | ``(index, EpisodeResult, rollout)`` per episode, in one ``EpisodeRunner`` |
| :func:`outcome_check` | the replay's outcome against the file's record, with what may explain a difference |
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path

from omegaconf import OmegaConf

from tr_forest import validation as V
from tr_forest.evaluation.files import FORMAT, run_environment
from tr_forest.evaluation.rows import WRITE_ONLY_BLOCKS, command_line_overrides, differing_keys, row_config
from tr_forest.evaluation.runs import EpisodeRunner, EpisodeTask, make_tasks
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError

OUTCOME = ("status", "steps", "collisions")  # what a replay must repeat of the file's record
ROW_FILE = "results/eval/<row>_<map>.json, written by recipes/evaluate.py"


def load_row_file(path: str | Path, name: str = "row_file") -> dict:
    """The JSON of the evaluation row file ``path``; a ConfigError naming ``name`` for a missing file, one that is
    not JSON, or JSON that is not a row file (its ``format`` is not :data:`files.FORMAT`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{name} must be an evaluation row file ({ROW_FILE}), got {str(path)!r}: no such file")
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ConfigError(f"{name} must be an evaluation row file ({ROW_FILE}), got {str(path)!r}: not JSON "
                          f"({err})") from err
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        found = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise ConfigError(f"{name} must be an evaluation row file ({ROW_FILE}, format {FORMAT!r}), got "
                          f"{str(path)!r}: its format is {found!r}")
    return doc


def episode_indices(doc: dict, episodes, name: str = "episodes") -> list[int]:
    """The indices of ``doc``'s episodes to replay: ``episodes`` (distinct ints in [0, episodes in the file)), or,
    with None, every episode that did not succeed (maybe none)."""
    n = len(doc["episodes"])
    if episodes is None:
        return [i for i, ep in enumerate(doc["episodes"]) if not ep["success"]]
    allowed = (f"null (every failed episode) or a non-empty list of distinct episode indices in [0, {n - 1}] "
               f"(the row file holds {n} episodes)")
    try:
        indices = V.check_int_list(name, episodes, low=0)
    except ConfigError:
        raise ConfigError(f"{name} must be {allowed}, got {episodes!r}") from None
    if len(set(indices)) != len(indices) or max(indices) >= n:
        raise ConfigError(f"{name} must be {allowed}, got {indices}")
    return indices


def _evaluate_keys(overrides: Sequence[str]) -> set[str]:
    return {o.split("=", 1)[0].split(".")[1] for o in overrides if o.startswith("evaluate.") and "=" in o}


def replay_row_config(doc: dict, overrides: Sequence[str] = (), base_dir: str | Path | None = None,
                      name: str = "row_file") -> dict:
    """The row's :func:`rows.row_config` as ``recipes/evaluate.py`` built it for ``doc``: ``configs/evaluate.yaml``
    with the file's command-line overrides, its ``evaluate`` block (``full_system_dir``, ``trained_blocks``: where
    the rows' checkpoints come from), then ``overrides`` (train_sac keys, and ``evaluate.*`` / ``row_specs.*``,
    which win over the file's), paths against ``base_dir``. A ConfigError naming ``name`` for a row this checkout
    does not have, or one with no SAC in its action (``factories.sac_has_no_say``: Pure Pursuit alone, the
    baselines)."""
    row, cli = doc["row"], [*doc.get("command_line_overrides", []), *overrides]
    cfg = F.compose_config("evaluate", cli)
    if row not in cfg.row_specs:
        raise ConfigError(f"{name}: its row {row!r} is not a row of configs/evaluate.yaml; allowed: "
                          f"{sorted(cfg.row_specs)}")
    given = _evaluate_keys(overrides)  # the caller's evaluate.* win over the file's
    kept = {k: v for k, v in (doc.get("evaluate") or {}).items() if k in cfg.evaluate and k not in given}
    cfg = OmegaConf.merge(cfg, {"evaluate": kept})
    spec = row_config(cfg, row, command_line_overrides(cli), base_dir)
    if F.sac_has_no_say(OmegaConf.create(spec["config"])):
        raise ConfigError(f"{name} must be the file of a row with SAC in its action (policy.name=sac and a blend "
                          f"lambda > 0: full_system, sac_alone, no_maskrcnn, ...), got row {row!r}: {spec['doc']}")
    return spec


def row_timing(spec: dict) -> tuple[float, int]:
    """``(env.control_hz, decision period)`` of a :func:`rows.row_config`: rollout row k is the decision at
    ``k * period / control_hz`` s (``factories.decision_period``: 1 for a run from before the 5 Hz loop)."""
    cfg = OmegaConf.create(spec["config"])
    return float(cfg.env.control_hz), F.decision_period(cfg)


def replay_task(doc: dict, index: int) -> EpisodeTask:
    """Episode ``index`` of the row file as ``recipes/evaluate.py`` ran it (``runs.make_tasks`` with the file's seed
    and first world); a ValueError when the file's stored world or episode seed is not that task's."""
    task = make_tasks([doc["row"]], [doc["map"]], index + 1, doc["evaluate"]["world_seed_first"], doc["seed"])[index]
    stored = (doc["world_seeds"][index], doc["episode_seeds"][index])
    if (task.world_seed, task.seed) != stored:
        raise ValueError(f"episode {index} of the row file has world and episode seed {stored}, not the "
                         f"{(task.world_seed, task.seed)} of evaluate's seeding (runs.make_tasks): it cannot be replayed")
    return task


def replay_episodes(doc: dict, indices: Sequence[int], spec: dict) -> Iterator[tuple]:
    """``(index, EpisodeResult, rollout)`` for each of ``indices``, run one after the other in one
    ``runs.EpisodeRunner`` (``keep_rollout``) with the file's ``evaluate.deterministic``."""
    runner = EpisodeRunner({doc["row"]: {"config": spec["config"], "checkpoint": spec["checkpoint"]}},
                           deterministic=bool(doc["evaluate"]["deterministic"]), keep_rollout=True)
    try:
        for i in indices:
            result = runner(replay_task(doc, i))
            yield i, result, runner.last_rollout
    finally:
        runner.close()


def episode_environment(doc: dict, index: int) -> dict:
    """``environment`` of the run that wrote episode ``index``: that of the file it extends (``extends``,
    ``evaluate.resume``) for the episodes that file held, else the file's own."""
    extends = doc.get("extends") or {}
    if index < extends.get("episodes", 0) and extends.get("environment"):
        return extends["environment"]
    return doc.get("environment") or {}


def provenance_differences(doc: dict, index: int, spec: dict, overrides: Sequence[str] = ()) -> list[str]:
    """What differs between how episode ``index`` of ``doc`` was made and this replay (``spec``: its
    :func:`replay_row_config`): code revision, checkpoint (by sha256), row config keys, package versions, and
    ``overrides`` given on purpose; one line saying nothing recorded differs when nothing does."""
    then, now = episode_environment(doc, index), run_environment()
    notes = []
    if then.get("git_commit") != now["git_commit"]:
        notes.append(f"code: the episode was run at commit {then.get('git_commit')}, the replay at {now['git_commit']}")
    if doc.get("checkpoint_sha256") != spec["checkpoint_sha256"]:
        notes.append(f"checkpoint: the file's {doc.get('checkpoint')} had sha256 {doc.get('checkpoint_sha256')}, "
                     f"the replay's {spec['checkpoint']} has {spec['checkpoint_sha256']}")
    plain = json.loads(json.dumps(spec["config"]))
    keys = differing_keys({k: v for k, v in plain.items() if k not in WRITE_ONLY_BLOCKS},
                          {k: v for k, v in doc["config"].items() if k not in WRITE_ONLY_BLOCKS}, "config")
    if keys:
        notes.append(f"row config: {len(keys)} keys differ from the file's ({', '.join(keys[:8])}"
                     f"{', ...' if len(keys) > 8 else ''})")
    versions = [f"{k} {v} (now {now['versions'].get(k)})" for k, v in (then.get("versions") or {}).items()
                if now["versions"].get(k) != v]
    if versions:
        notes.append(f"versions: {', '.join(versions)}")
    if overrides:
        notes.append(f"overrides {list(overrides)} change the row on purpose")
    same = "nothing recorded differs (same commit, checkpoint, config and versions): a replay that is not exact"
    return notes or [same]


def outcome_check(doc: dict, index: int, record, spec: dict, overrides: Sequence[str] = ()) -> dict:
    """Whether the replay's ``record`` (an ``EpisodeRecord``) ended as episode ``index`` of ``doc``: ``matches``,
    the :data:`OUTCOME` of each (``row_file``, ``replay``), the keys that ``differ`` and, where any does,
    ``why_it_may_differ`` (:func:`provenance_differences`)."""
    theirs = {k: doc["episodes"][index][k] for k in OUTCOME}
    ours = {k: getattr(record, k) for k in OUTCOME}
    differ = [k for k in OUTCOME if theirs[k] != ours[k]]
    out = {"matches": not differ, "row_file": theirs, "replay": ours, "differ": differ}
    if differ:
        out["why_it_may_differ"] = provenance_differences(doc, index, spec, overrides)
    return out
