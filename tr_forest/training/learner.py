"""What SAC learns with in a training run: the update phase after each batch, and the learner's part of a
checkpoint (``factories.make_learner`` builds it; ``recipes/train_sac.py`` runs it)."""

from __future__ import annotations

from collections.abc import Callable

from torchrl._utils import timeit

from tr_forest.modules import store_next_commands
from tr_forest.modules.sac import load_replay_buffer_state, replay_buffer_state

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
    """

    def __init__(self, actor, parts, sample: Callable | None = None, utd_ratio: float = 1.0,
                 actor_delay_frames: int = 0):
        self.actor, self.parts = actor, parts
        self.sample = parts.replay_buffer.sample if sample is None else sample
        self.utd_ratio, self.actor_delay_frames = utd_ratio, actor_delay_frames

    def update_phase(self, data, frames: int) -> tuple[int, bool, list]:
        """Store the flat batch ``data`` in the replay buffer, then ``int(len(data) * utd_ratio)`` gradient steps,
        the actor's too once ``frames`` (the run's count after ``data``) is past ``actor_delay_frames``. Each part
        is timed (``timeit``: rb_extend, rb_sample, update). Returns ``(n_updates, train_actor, losses)``."""
        with timeit("rb_extend"):
            # the controller's command on next states, once per transition: updates reuse it (stored keys)
            stored = store_next_commands(self.actor, data)
            self.parts.replay_buffer.extend(data.select(*self.parts.loss.in_keys, *stored))
        n_updates = int(data.numel() * self.utd_ratio)
        train_actor = frames > self.actor_delay_frames
        losses = []
        for _ in range(n_updates):
            with timeit("rb_sample"):
                batch = self.sample()
            with timeit("update"):
                losses.append(self.parts.update(batch, train_actor))
        return n_updates, train_actor, losses

    def checkpoint_state(self, replay_buffer: bool = True) -> dict:
        """The entries of ``last.pt`` that :meth:`load_checkpoint_state` reads back: the loss (critics, target
        networks, alpha), the optimiser, the actor and, with ``replay_buffer``, the filled part of the buffer
        (not its preallocated slots)."""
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
