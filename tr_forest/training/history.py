"""What ``history.json`` of a training run holds: the frame, episode and actor-update counters, one entry per
finished training episode, one per update phase and per evaluation, and the notes a reader of the run must know.
``recipes/train_sac.py`` keeps one :class:`TrainingHistory`; ``last.pt`` saves it and a resumed run continues it.

| name | what |
|---|---|
| :class:`TrainingHistory` | the counters, the per-episode lists, the ``train`` and ``eval`` entries, the notes; their ``train/`` log metrics |
| :func:`config_notes` | what a run's own config makes a reader of its history.json need to know (checkpoint cadence, an actor never trained) |
| :func:`untrained_note` | the note of a trainable actor that the run never updates |
| :func:`reward_term_metrics` | the reward's terms of a batch, unweighted, as ``reward_terms/`` log metrics |
| :func:`progress_postfix` | the log metrics the progress bar shows |
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

from tr_forest.training.checkpointing import cadence_warnings
from tr_forest.training.collection import finished_episodes
from tr_forest.training.curves import frames_to_success_rate, plot_training_curve

RECENT_EPISODES = 20  # the episodes the train/ means of the log average over
# notes each run derives from its own config again (config_notes, untrained_note): a resume does not keep the
# earlier run's copies
RECOMPUTED_NOTES = ("the actor is never trained", "checkpoint.every_frames=")
POSTFIX_KEYS = ("train/episode_reward", "train/success_rate_last20", "train/alpha")


def untrained_note(cfg) -> str:
    return (f"the actor is never trained: collector.total_frames={cfg.collector.total_frames} <= "
            f"optim.actor_delay_frames={cfg.optim.actor_delay_frames} (critic warm-up), so actor.pt is the "
            "initial actor")


def config_notes(cfg, trainable: bool) -> list[str]:
    """The notes of the run's config: checkpoints shorter than an episode (``checkpoint.cadence_warnings``, for
    every training env stepping together: ``collector.ray.num_collectors`` with the ray backend, else
    ``collector.num_workers``; an episode in frames, ``policy.decision_period`` ticks each) and a trainable actor
    whose critic warm-up outlasts the run."""
    c = cfg.collector
    num_envs = c.ray.num_collectors if c.get("backend", "local") == "ray" else c.num_workers
    from tr_forest.training.factories import decision_period

    period = decision_period(cfg) if "policy" in cfg else 1  # a frame is one SAC decision of `period` ticks
    notes = cadence_warnings(cfg.checkpoint.every_frames, round(cfg.env.max_episode_s * cfg.env.control_hz), num_envs,
                             period)
    if trainable and c.total_frames <= cfg.optim.actor_delay_frames:
        notes.append(untrained_note(cfg))
    return notes


def reward_term_metrics(data) -> dict:
    """The paper's five reward terms of a flat batch, unweighted, mean per step (none when the env writes none)."""
    if ("next", "reward_terms") not in data.keys(True):
        return {}
    return {f"reward_terms/{k}": float(v.float().mean()) for k, v in data["next", "reward_terms"].items()}


def progress_postfix(metrics: dict) -> dict:
    """The metrics the progress bar shows (:data:`POSTFIX_KEYS`), by their last name, rounded to 3 decimals."""
    return {k.split("/")[-1]: round(v, 3) for k, v in metrics.items() if k in POSTFIX_KEYS}


class TrainingHistory:
    """The counters and records of one training run (a resumed run included), as ``history.json`` and ``last.pt``
    keep them.

    ``record`` is the ``history`` of ``last.pt``: per finished episode ``frames`` (the run's frame count at the
    step it ended), ``episode_reward``, ``success``, ``map_index`` (which of ``env.map``'s families) and
    ``episode_length``; ``train`` (one entry per update phase: frames, updates, whether the actor trained, mean
    losses) and ``eval`` (frames and the evaluation summary). ``trainable``: the policy has an actor that SAC
    trains (``factories.policy_is_trained``); without one, history.json says ``actor_trained: true``."""

    def __init__(self, trainable: bool = True):
        self.trainable = trainable
        self.frames, self.episodes, self.actor_updates = 0, 0, 0
        self.record = {"frames": [], "episode_reward": [], "success": [], "eval": [], "train": []}
        self.notes: list[str] = []

    def note(self, *messages: str) -> None:
        """Record ``messages`` in history.json's notes, each also a warning."""
        for message in messages:
            self.notes.append(message)
            warnings.warn(message, stacklevel=1)

    def note_once(self, message: str) -> None:
        if message not in self.notes:
            self.note(message)

    @property
    def has_episodes(self) -> bool:
        return bool(self.record["episode_reward"])

    # ---------------------------------------------------------------------------------------------- collection
    def add_batch(self, batch) -> int:
        """Count the frames of ``batch`` (as the collector gives it) and record the episodes that end in it, each
        at the frame it ended (``collection.finished_episodes``). Returns the frame count after it."""
        ended = finished_episodes(batch, self.frames)
        self.frames += batch.numel()
        if ended["frames"]:
            self.episodes += len(ended["frames"])
            for key in ("frames", "episode_reward", "success"):
                self.record[key] += ended[key]
            self.record.setdefault("map_index", [])  # which of env.map's families (several: one policy for all)
            self.record["map_index"] += ended["map_index"]
            if ended["episode_length"]:
                self.record.setdefault("episode_length", [])
                self.record["episode_length"] += ended["episode_length"]
        return self.frames

    def train_metrics(self) -> dict:
        """``train/`` log metrics: the counters, and the means over the last :data:`RECENT_EPISODES` episodes."""
        metrics = {"train/frames": self.frames, "train/episodes": self.episodes}
        r = self.record
        if r["episode_reward"]:
            metrics["train/episode_reward"] = float(np.mean(r["episode_reward"][-RECENT_EPISODES:]))
            metrics["train/success_rate_last20"] = float(np.mean(r["success"][-RECENT_EPISODES:]))
        if r.get("episode_length"):
            metrics["train/episode_length"] = float(np.mean(r["episode_length"][-RECENT_EPISODES:]))
        return metrics

    # ---------------------------------------------------------------------------------------------- learning
    def add_updates(self, n_updates: int, train_actor: bool, losses: list) -> dict:
        """Count an update phase of ``n_updates`` gradient steps (the actor's too with ``train_actor``) and record
        the mean of its ``losses`` (TensorDicts of scalars); returns them as ``train/`` log metrics."""
        self.actor_updates += n_updates if train_actor else 0
        if not losses:
            return {}
        mean = {k: float(v) for k, v in torch.stack(losses).mean().items()}
        self.record["train"].append({"frames": self.frames, "updates": n_updates, "actor": train_actor, **mean})
        return {f"train/{k}": v for k, v in mean.items()}

    def add_eval(self, summary: dict) -> None:
        self.record["eval"].append({"frames": self.frames, **summary})

    def add_launch(self, command: str, environment: dict) -> None:
        """Record one start of the run (the first, then each resume) in ``launches``: the frame count it started
        from, the command line, the code revision, versions and hardware (``evaluation.files.run_environment``)
        and when (UTC). A run resumed across commits says so here, and its artifacts name every revision."""
        self.record.setdefault("launches", []).append(
            {"frames": self.frames, "command": command, "environment": environment,
             "started_utc": datetime.now(UTC).isoformat(timespec="seconds")})

    # ---------------------------------------------------------------------------------------------- files
    def checkpoint_state(self) -> dict:
        """The entries of ``last.pt`` that :meth:`load` reads back."""
        return {"frames": self.frames, "episodes": self.episodes, "actor_updates": self.actor_updates,
                "history": self.record, "notes": self.notes}

    def load(self, state: dict) -> None:
        """Continue from a ``last.pt`` (older ones lack ``train``, ``episodes`` and ``actor_updates``). The notes
        are not read here: :meth:`resume_notes` merges them."""
        self.frames, self.record = state["frames"], state["history"]
        self.record.setdefault("train", [])
        self.episodes = state.get("episodes", len(self.record["episode_reward"]))
        self.actor_updates = state.get("actor_updates", 0)

    def resume_notes(self, state: dict, every_frames: int, resumed: Iterable[str] = ()) -> None:
        """The notes of a resumed run: the earlier runs' notes first (but :data:`RECOMPUTED_NOTES`, which this
        run made from its config already), this run's, how the run was stopped when Ctrl-C stopped it, then
        ``resumed`` (what the command line changed, ``checkpointing.resume_config``)."""
        self.notes[:0] = [n for n in state.get("notes", [])
                          if n not in self.notes and not n.startswith(RECOMPUTED_NOTES)]
        if "interrupted_at" in state:  # between two checkpoints, the envs restart where the run never would
            at = state["interrupted_at"]
            self.notes.append(f"stopped by Ctrl-C at {at} frames and resumed" + (
                ": the training envs restarted there, so from then on this run is a continuation but not "
                "bit-identical to an uninterrupted one" if at % every_frames else " (at a checkpoint: exactly)"))
        self.notes.extend(resumed)

    def to_json(self, **final) -> dict:
        """The document of history.json: the record, the counters, whether the actor was trained, the notes, and
        ``final`` (what the end of the run adds: convergence, frames to 90 % success, timings)."""
        return {**self.record, "frames_total": self.frames, "episodes_total": self.episodes,
                "actor_updates": self.actor_updates, "actor_trained": self.actor_updates > 0 or not self.trainable,
                "notes": self.notes, **final}

    # ---------------------------------------------------------------------------------------------- the end
    def training_curve(self, path: str | Path, curve_cfg, title: str = "") -> int | None:
        """Plot the episode rewards (and the evaluations' success) to ``path`` (``curves.plot_training_curve``
        with the ``curve`` block) and return the frame it converged at (None: never). Without a finished
        episode: no plot, a note, None."""
        if not self.has_episodes:
            self.note(f"no training episode ended in {self.frames} frames: history.json has no episodes and there "
                      "is no training curve (episodes are cut at every checkpoint, see checkpoint.every_frames)")
            return None
        r = self.record
        return plot_training_curve(r["frames"], r["episode_reward"], str(path), **curve_cfg, title=title,
                                   eval_frames=[e["frames"] for e in r["eval"]],
                                   eval_success=[e["success_rate"] for e in r["eval"]])

    def frames_to_success(self, target: float, window: int, map_names: list[str]) -> dict:
        """``curves.frames_to_success_rate`` per map family; a history without ``map_index`` for every episode
        (written before env.map could name several families) counts as one map."""
        r = self.record
        map_index = r.get("map_index")
        return frames_to_success_rate(r["frames"], r["success"],
                                      map_index if map_index and len(map_index) == len(r["success"]) else None,
                                      target=target, window=window, map_names=map_names)
