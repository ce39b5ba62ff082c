"""The files of a training run directory that a resume reads and a reader looks at: ``last.pt`` with
``history.json`` beside it, ``actor.pt`` and the ``actor_<frames>.pt`` snapshots (``recipes/train_sac.py``).

``last.pt`` holds everything a resumed run continues from: the counters, history and notes
(``history.TrainingHistory``), the resolved config, the RNG states of the process (``seeding.rng_states``) and of
the evaluation env, what the collection needs (``collection.TrainingBatches.checkpoint_state``) and the learner's
models, optimiser and replay buffer (``learner.SACLearner.checkpoint_state``). Every file is written atomically
(``tr_forest.io``)."""

from __future__ import annotations

from pathlib import Path

from tr_forest.envs import base_env
from tr_forest.io import save_json, save_torch
from tr_forest.training.factories import load_checkpoint, save_checkpoint
from tr_forest.training.seeding import rng_states


class RunCheckpoints:
    """The checkpoint files of the run in ``run_dir``.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``run_dir`` | (required) | - | the run directory (``checkpoint.dir``, resolved). |
    | ``checkpoint_cfg`` | (required) | - | the ``checkpoint`` block: ``every_frames`` (a Ctrl-C between two checkpoints is noted on resume), ``save_replay_buffer`` (the buffer's filled part in ``last.pt``), ``actor_snapshots`` (``actor_<frames>.pt`` at every evaluation). |
    | ``config`` | (required) | - | the run's resolved config (plain dict), saved in every ``last.pt``. |
    | ``eval_env`` | (required) | - | the evaluation env, whose random state ``last.pt`` keeps. |
    | ``learner`` | None | - | the ``learner.SACLearner``; None for a policy SAC does not train (no models in ``last.pt``, no actor files). |
    """

    def __init__(self, run_dir: str | Path, checkpoint_cfg, config: dict, eval_env, learner=None):
        self.run_dir = Path(run_dir)
        self.cfg, self.config, self.eval_env, self.learner = checkpoint_cfg, config, eval_env, learner

    @property
    def last(self) -> Path:
        return self.run_dir / "last.pt"

    def save(self, history, collection: dict | None = None, **extra) -> None:
        """``last.pt`` (with ``collection``'s entries and ``extra``, e.g. ``interrupted_at``), then history.json. With
        ``optim.n_step`` > 1 the learner first stores the frames its n-step windows still hold
        (``learner.SACLearner.checkpoint_state``), so ``last.pt``'s replay buffer holds every frame collected."""
        state = {**history.checkpoint_state(), "config": self.config, "rng": rng_states(),
                 "eval_env": base_env(self.eval_env).rng_state(), **(collection or {}), **extra}
        if self.learner is not None:
            state.update(self.learner.checkpoint_state(self.cfg.save_replay_buffer))
        save_checkpoint(self.last, **state)
        self.save_history(history)

    def save_history(self, history, **final) -> None:
        save_json(history.to_json(**final), self.run_dir / "history.json")

    def resume(self, history, resumed_notes=()) -> dict:
        """Continue from ``last.pt``: ``history`` (counters, records, notes merged as
        ``TrainingHistory.resume_notes`` says), the learner and the evaluation env's random state. Returns the
        checkpoint, for what is restored later (``pending_batch``, the process's RNG states)."""
        state = load_checkpoint(self.last)
        history.load(state)
        if self.learner is not None:
            history.note(*self.learner.load_checkpoint_state(state))
        if "eval_env" in state:
            base_env(self.eval_env).set_rng_state(state["eval_env"])
        history.resume_notes(state, self.cfg.every_frames, resumed_notes)
        print(f"resumed from {self.last} at {history.frames} frames")
        return state

    def save_actor_snapshot(self, frames: int) -> None:
        """``actor_<frames>.pt`` with ``checkpoint.actor_snapshots`` (~0.6 MB each: re-evaluated later, e.g. by
        ``recipes/select_snapshot.py``)."""
        if self.learner is not None and self.cfg.actor_snapshots:
            save_torch(self.learner.actor.state_dict(), self.run_dir / f"actor_{frames}.pt")

    def save_actor(self) -> None:
        """``actor.pt``, the trained actor's weights (what rollout and evaluation load)."""
        if self.learner is not None:
            save_torch(self.learner.actor.state_dict(), self.run_dir / "actor.pt")
