"""What SAC learns with in a training run: the update phase after each batch, and the learner's part of a
checkpoint (``factories.make_learner`` builds it; ``recipes/train_sac.py`` runs it)."""

from __future__ import annotations

from collections.abc import Callable

from torchrl._utils import timeit

from tr_forest.modules import store_next_commands
from tr_forest.modules.sac import load_replay_buffer_state, replay_buffer_state
from tr_forest.training.n_step import STEPS_KEY, WINDOW_KEYS, NStepTransitions

NO_BUFFER_NOTE = ("resumed without a saved replay buffer (checkpoint.save_replay_buffer was false): the buffer "
                  "restarts empty, so this is not an exact continuation")


class SACLearner:
    """The actor SAC trains and SAC's parts (``factories.SACParts``: loss, optimiser, replay buffer, update step).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``actor`` | (required) | - | the actor of the loss: its weights are ``actor.pt``; it writes the controller's command on next states before a batch is stored (``modules.store_next_commands``). |
    | ``parts`` | (required) | - | ``factories.SACParts`` of ``actor``. |
    | ``sample`` | None | - | what one gradient step trains on, ``sample()`` -> a batch; None: ``parts.replay_buffer.sample`` (``factories.make_learner`` mixes in demonstrations). |
    | ``utd_ratio`` | 1.0 | updates/frame | gradient steps per collected frame (``optim.utd_ratio``), rounded down per batch. |
    | ``actor_delay_frames`` | 0 | frames | the actor (and alpha) train only once the run is past this many frames (``optim.actor_delay_frames``: critic warm-up). |
    | ``n_step`` | None | - | None (``optim.n_step`` 1): one-step transitions, stored as collected. A ``n_step.NStepTransitions``: the batches become n-step transitions before they are stored; it holds the last n frames of each batch until the next one, and :meth:`checkpoint_state` stores those first (the training envs are reset at every checkpoint). |
    """

    def __init__(self, actor, parts, sample: Callable | None = None, utd_ratio: float = 1.0,
                 actor_delay_frames: int = 0, n_step: NStepTransitions | None = None):
        self.actor, self.parts = actor, parts
        self.sample = parts.replay_buffer.sample if sample is None else sample
        self.utd_ratio, self.actor_delay_frames = utd_ratio, actor_delay_frames
        self.n_step = n_step
        self._stored: list = []  # the keys stored per transition (update_phase)

    def update_phase(self, data, frames: int) -> tuple[int, bool, list]:
        """Store the batch ``data`` (the collector's: [T], or [envs, T]) in the replay buffer, flat (as n-step
        transitions with ``n_step``: those complete so far), then ``int(data.numel() * utd_ratio)`` gradient
        steps (none while the buffer is empty: n-step transitions of a first batch shorter than n), the actor's too
        once ``frames`` (the run's count after ``data``) is past ``actor_delay_frames``. Each part is timed
        (``timeit``: rb_extend, rb_sample, update). Returns ``(n_updates, train_actor, losses)``."""
        with timeit("rb_extend"):
            flat = data.reshape(-1)
            # the keys the loss reads, and the controller's command on next states, once per transition: updates
            # reuse it (stored keys)
            self._stored = [*self.parts.loss.in_keys, *store_next_commands(self.actor, flat)]
            if self.n_step is None:
                self.parts.replay_buffer.extend(flat.select(*self._stored))
            else:  # the windows along each env's time axis, of the stored keys only (not the images)
                windows = self.n_step(flat.select(*self._stored, *WINDOW_KEYS, strict=False).reshape(data.shape))
                if windows is not None:
                    self.parts.replay_buffer.extend(windows.select(*self._stored, STEPS_KEY))
        n_updates = int(data.numel() * self.utd_ratio) if len(self.parts.replay_buffer) else 0
        train_actor = frames > self.actor_delay_frames
        losses = []
        for _ in range(n_updates):
            with timeit("rb_sample"):
                batch = self.sample()
            with timeit("update"):
                losses.append(self.parts.update(batch, train_actor))
        return n_updates, train_actor, losses

    def flush(self) -> int:
        """Store the frames the n-step windows still hold, their windows ending with them; returns how many."""
        held = None if self.n_step is None else self.n_step.flush()
        if held is None:
            return 0
        self.parts.replay_buffer.extend(held.select(*self._stored, STEPS_KEY))
        return held.numel()

    def checkpoint_state(self, replay_buffer: bool = True) -> dict:
        """The entries of ``last.pt`` that :meth:`load_checkpoint_state` reads back: the loss (critics, target
        networks, alpha), the optimiser, the actor and, with ``replay_buffer``, the filled part of the buffer
        (not its preallocated slots). With n-step returns it first stores the frames held back (:meth:`flush`):
        the training envs are reset after every checkpoint, which ends their trajectories, and a run resumed from
        it starts with nothing held, so both continue from the same buffer."""
        self.flush()
        p = self.parts
        state = {"loss": p.loss.state_dict(), "optimizer": p.optimizer.state_dict(), "actor": self.actor.state_dict()}
        if replay_buffer:
            state["replay_buffer"] = replay_buffer_state(p.replay_buffer)
        return state

    def load_checkpoint_state(self, state: dict) -> list[str]:
        """Continue from a ``last.pt``; returns the notes a reader of the run must know (a checkpoint without its
        replay buffer is not an exact continuation)."""
        p = self.parts
        p.loss.load_state_dict(state["loss"])
        self.actor.load_state_dict(state["actor"])
        p.optimizer.load_state_dict(state["optimizer"])
        if "replay_buffer" not in state:
            return [NO_BUFFER_NOTE]
        load_replay_buffer_state(p.replay_buffer, state["replay_buffer"])
        return []
