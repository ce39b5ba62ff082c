"""What makes a long training run safe to stop and continue: the config of a resumed run, the cadence checks, a
Ctrl-C that ends in a checkpoint, and the wandb run id kept across resumes. ``recipes/train_sac.py`` calls these;
the files of a checkpoint are ``tr_forest.training.run_checkpoint``, the replay buffer's part of one
``tr_forest.modules.sac.replay_buffer_state``.

| function | what |
|---|---|
| :func:`resume_config` | the config a resumed run continues with: its own ``config.yaml``, plus the command line's changes to the keys that may change (``RESUMABLE_KEYS``); any other difference is refused |
| :func:`resumed_config` | the same on plain dicts (no Hydra): the saved config, the requested one, the keys the command line set |
| :func:`check_frame_counts` | ``collector.total_frames`` must be a whole number of ``collector.frames_per_batch`` batches |
| :func:`cadence_warnings` | checkpoints (each one resets the training envs) shorter than an episode |
| :class:`StopOnInterrupt` | the first Ctrl-C asks the loop to stop at the end of the batch, checkpointed; a second one quits |
| :func:`resume_command` | the command line that continues a run |
| :func:`wandb_run_id` | the run's wandb id: read from, or written to, ``<checkpoint.dir>/wandb_run_id`` |
| :func:`claim_run_dir` | once the run has started: the run directory emptied or kept, ``config.yaml`` and the wandb id written |
| :class:`Cadence` | every N frames from where the run stands (checkpoints, evaluations) |
"""

from __future__ import annotations

import copy
import os
import signal
import sys
import uuid
from collections.abc import Iterable, Mapping
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from tr_forest.io import prepare_run_dir, save_text, save_yaml
from tr_forest.training.config_versions import migrate

# What a resumed run may change on its command line: how long it runs, what it logs, how often it checkpoints,
# and CPU threads. Everything else (env, perception, reward, policy, network, optim, replay_buffer, collector
# batching, seed, ...) shapes what the saved models, optimisers and replay buffer mean, so it must stay the run's.
# A key ending in ".*" covers its whole block. checkpoint.dir and checkpoint.resume are how a resume is asked for;
# checkpoint.actor_snapshots only adds files.
RESUMABLE_KEYS = ("collector.total_frames", "logger.*", "checkpoint.every_frames", "checkpoint.dir",
                  "checkpoint.resume", "checkpoint.actor_snapshots", "threads")

_MISSING = "<missing>"


def _flatten(node, prefix: str = "") -> dict:
    """Dotted leaf keys of nested mappings; lists (and empty mappings) are leaves."""
    if isinstance(node, Mapping) and node:
        out = {}
        for k, v in node.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: node}


def _is_resumable(key: str) -> bool:
    return any(key == k or (k.endswith(".*") and key.startswith(k[:-1])) for k in RESUMABLE_KEYS)


def _set_dotted(tree: dict, key: str, value) -> None:
    *parents, leaf = key.split(".")
    for p in parents:
        if not isinstance(tree.get(p), dict):
            tree[p] = {}
        tree = tree[p]
    tree[leaf] = value


def _covers(touched: str, key: str) -> bool:
    return key == touched or key.startswith(touched + ".")


def resumed_config(saved: Mapping, requested: Mapping, touched: Iterable[str]) -> tuple[dict, dict, list]:
    """``(config, changes, added)`` of a resumed run, on plain (resolved) dicts.

    ``saved``: the run's ``config.yaml``; ``requested``: the config of this command line; ``touched``: the dotted
    keys (or blocks) the command line set. A touched key whose value differs from the saved one is taken when it
    is resumable (``RESUMABLE_KEYS``, into ``changes`` as ``{key: (saved, new)}``), and refused otherwise: a
    ValueError names every such key with both values. Keys the saved config lacks (added to the recipe after the
    run started) take the requested value and are listed in ``added``. Nothing else of ``requested`` is used."""
    saved_flat, req_flat = _flatten(saved), _flatten(requested)
    touched = list(touched)
    keys = [k for k in dict.fromkeys([*saved_flat, *req_flat]) if any(_covers(t, k) for t in touched)]
    differing = {k: (saved_flat.get(k, _MISSING), req_flat.get(k, _MISSING)) for k in keys
                 if saved_flat.get(k, _MISSING) != req_flat.get(k, _MISSING)}
    refused = {k: v for k, v in differing.items() if not _is_resumable(k)}
    if refused:
        lines = "\n".join(f"  {k}: {old!r} (config.yaml) -> {new!r} (command line)" for k, (old, new) in refused.items())
        raise ValueError(
            f"checkpoint.resume=true continues a run with its own config.yaml; the command line changes "
            f"{len(refused)} key(s) that cannot change in the middle of a run:\n{lines}\n"
            f"A resume may change only {', '.join(RESUMABLE_KEYS)}. Drop these overrides to continue the run, or "
            "start a new run (a new checkpoint.dir) to change them")
    config = copy.deepcopy(dict(saved))
    changes = {k: v for k, v in differing.items() if v[1] != _MISSING}
    for k, (_, new) in changes.items():
        _set_dotted(config, k, new)
    added = [k for k in req_flat if k not in saved_flat and not any(_covers(k, s) or _covers(s, k) for s in saved_flat)]
    for k in added:
        _set_dotted(config, k, copy.deepcopy(req_flat[k]))
    return config, changes, added


def _override_keys(overrides: Iterable[str]) -> list[str]:
    """The dotted keys (or config groups) of Hydra command-line overrides: ``a.b=1``, ``+a.b=1``, ``~a.b``."""
    keys = []
    for o in overrides:
        key = o.split("=", 1)[0].lstrip("+~")
        keys.append(key.split("@", 1)[0])
    return keys


def resume_config(cfg: DictConfig, overrides: Iterable[str], defaults: DictConfig) -> tuple[DictConfig, list]:
    """The config of a resumed run (``cfg.checkpoint.resume`` true): ``<cfg.checkpoint.dir>/config.yaml``, with
    what the command line ``overrides`` (Hydra's ``overrides.task``) change of the resumable keys; ``notes`` say
    what changed, for history.json. The keys the command line touched are those it names and those where ``cfg``
    differs from the recipe's ``defaults`` (its config composed with no override; a config group such as
    ``+preset=smoke`` sets many). A touched key that
    differs from the run's config and may not change raises ValueError (:func:`resumed_config`). ``config.yaml``
    itself is never written."""
    run_dir = Path(os.path.abspath(cfg.checkpoint.dir))
    config_file = run_dir / "config.yaml"
    if not config_file.is_file():
        raise FileNotFoundError(f"checkpoint.dir={str(cfg.checkpoint.dir)!r} has no config.yaml: a resumed run "
                                "continues with the config its run saved there")
    # a run from before a key changed continues as it ran, not with today's defaults (config_versions)
    saved = OmegaConf.to_container(migrate(OmegaConf.load(config_file)), resolve=True)
    requested = OmegaConf.to_container(cfg, resolve=True)
    defaults = OmegaConf.to_container(defaults, resolve=True)
    req_flat, def_flat = _flatten(requested), _flatten(defaults)
    touched = set(_override_keys(overrides)) | {k for k in req_flat if req_flat[k] != def_flat.get(k, _MISSING)}
    config, changes, added = resumed_config(saved, requested, touched)
    notes = []
    shown = {k: v for k, v in changes.items() if k not in ("checkpoint.resume", "checkpoint.dir")}
    if shown:
        notes.append("resumed with command-line changes: " +
                     ", ".join(f"{k} {old!r} -> {new!r}" for k, (old, new) in shown.items()))
    if added:
        notes.append("keys missing from the run's config.yaml (added to the recipe later), today's defaults used: "
                     + ", ".join(f"{k}={req_flat[k]!r}" for k in added))
    return OmegaConf.create(config), notes


def check_frame_counts(total_frames: int, frames_per_batch: int) -> None:
    """The collector works in whole batches: a total that is not a multiple of the batch would collect more than
    asked (600 of 1000 collects 1000). Refused, naming both keys and the nearest valid totals."""
    if total_frames % frames_per_batch:
        below = total_frames // frames_per_batch * frames_per_batch
        above = below + frames_per_batch
        nearest = f"{below} or {above}" if below else f"{above}"
        raise ValueError(
            f"collector.total_frames={total_frames} is not a multiple of collector.frames_per_batch="
            f"{frames_per_batch}: the collector collects whole batches, so it would run {above} frames. Use "
            f"collector.total_frames={nearest}, or a collector.frames_per_batch that divides {total_frames}")


def cadence_warnings(every_frames: int, episode_steps: int, num_envs: int, decision_period: int = 1) -> list[str]:
    """Why a run's history may stay empty: every checkpoint reseeds and resets the training envs (so a resumed
    run continues exactly), which cuts the episodes in flight; with checkpoints more often than an episode lasts
    (``episode_steps`` control ticks per env, one frame every ``decision_period`` of them, ``num_envs`` envs
    stepping together) a long episode never ends and is never recorded."""
    per_env = every_frames / num_envs
    episode_frames = -(-episode_steps // decision_period)
    if per_env >= episode_frames:
        return []
    length = ("steps per env = env.max_episode_s * env.control_hz" if decision_period == 1 else
              "frames per env = env.max_episode_s * env.control_hz / policy.decision_period")
    message = (f"checkpoint.every_frames={every_frames} is shorter than an episode ({episode_frames} {length}, "
               f"{num_envs} training env(s)): every checkpoint resets the training envs, so an episode longer than "
               f"{per_env:g} {'steps' if decision_period == 1 else 'frames'} is cut there and never recorded in "
               f"history.json (no training curve). Use checkpoint.every_frames >= {episode_frames * num_envs}")
    return [message]


def resume_command(run_dir: str | Path, cwd: str | Path | None = None) -> str:
    """``python recipes/train_sac.py checkpoint.resume=true checkpoint.dir=<run_dir>``, the directory relative
    to ``cwd`` (default: the working directory) when it lies inside it."""
    run_dir = Path(os.path.abspath(run_dir))
    cwd = Path(os.path.abspath(cwd or os.getcwd()))
    shown = run_dir.relative_to(cwd) if run_dir.is_relative_to(cwd) else run_dir
    return f"python recipes/train_sac.py checkpoint.resume=true checkpoint.dir={shown}"


class StopOnInterrupt:
    """A context in which the first SIGINT (Ctrl-C) only sets ``requested``: the training loop checks it at the
    end of each batch and stops there with a checkpoint, a consistent state to resume from (a KeyboardInterrupt in
    the middle of an update or a collector batch would leave none). A second SIGINT raises KeyboardInterrupt
    as usual (quit now, keep the previous checkpoint). :meth:`children_ignore` wraps the start of collector
    worker processes, so that a Ctrl-C in the terminal (sent to the whole process group) does not kill them
    before the learner has saved."""

    def __init__(self, message: str = ""):
        self.requested = False
        self.message = message
        self._previous = None

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print(f"\nCtrl-C: stopping at the end of this batch with a checkpoint{self.message} "
              "(Ctrl-C again quits now, without one)", file=sys.stderr, flush=True)

    def __enter__(self):
        self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._previous)
        return False

    @staticmethod
    def children_ignore():
        """A context: processes started inside it ignore SIGINT (the parent ignores it meanwhile; an ignored
        signal stays ignored in a spawned Python)."""
        return _IgnoreSigint()


class _IgnoreSigint:
    def __enter__(self):
        self._previous = signal.signal(signal.SIGINT, signal.SIG_IGN)

    def __exit__(self, *exc):
        signal.signal(signal.SIGINT, self._previous)
        return False


def wandb_run_id(run_dir: str | Path, resume: bool) -> tuple[str, bool]:
    """``(id, new)``: the wandb run id of the run in ``run_dir``, so that a resumed run logs to the same wandb run
    (``id=...``, ``resume="allow"``). A resume reads ``<run_dir>/wandb_run_id``; a new run (or a resume of a run
    that has none) makes one, which :func:`save_wandb_run_id` writes once the run has started."""
    path = Path(run_dir) / "wandb_run_id"
    if resume and path.is_file():
        run_id = path.read_text().strip()
        if run_id:
            return run_id, False
    return uuid.uuid4().hex[:8], True


def save_wandb_run_id(run_dir: str | Path, run_id: str) -> None:
    save_text(run_id + "\n", Path(run_dir) / "wandb_run_id")


def claim_run_dir(run_dir: str | Path, cfg, resume: bool, overwrite: bool,
                  new_wandb_run_id: str | None = None) -> None:
    """Call once the run has started (everything built): create ``run_dir`` (emptied first with ``overwrite``,
    ``tr_forest.io.prepare_run_dir``), record the config the artifacts come from as ``config.yaml`` (a resumed run
    keeps its own: the command line's changes go to history.json's notes), and write ``new_wandb_run_id`` when
    :func:`wandb_run_id` made one."""
    prepare_run_dir(run_dir, resume, overwrite)
    if not resume:
        save_yaml(cfg, Path(run_dir) / "config.yaml")
    if new_wandb_run_id is not None:
        save_wandb_run_id(run_dir, new_wandb_run_id)


class Cadence:
    """Every ``every`` frames, counted from 0, for a run that stands at ``frames``: the first point is the next
    multiple of ``every`` above it. :meth:`reached` is checked once per batch; a batch that passes several
    points is one hit, and the points left behind fall due one batch each after it."""

    def __init__(self, every: int, frames: int = 0):
        self.every = every
        self.next = (frames // every + 1) * every

    def reached(self, frames: int) -> bool:
        """Whether ``frames`` reached the next point; if so, the point after it is next."""
        if frames < self.next:
            return False
        self.next += self.every
        return True
