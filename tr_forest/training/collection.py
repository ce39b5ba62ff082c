"""Where a training run's batches come from: a TorchRL collector built from the ``collector`` config block, and
what happens to it at checkpoints.

| key (``collector.``) | default | unit | effect |
|---|---|---|---|
| ``mode`` | "sync" | – | "sync": collect a batch, then update on it; the env waits while the learner updates (one core busy at a time). "async": a `MultiAsyncCollector` worker process collects the next batch while the main process updates on this one, so collection and learning overlap on two cores |
| ``num_workers`` | 1 | – | env worker processes (one env each). sync: 1 is an in-process `Collector`, more a `MultiSyncCollector`; async: the `MultiAsyncCollector`'s workers. On a 2-core machine, async with 1 worker uses both cores |
| ``frames_per_batch`` | 1000 | frames | env steps per batch: the update phase in between, and the weight-sync interval |

**Weights in async mode.** The worker runs its own copy of the policy, never the learner's modules (TorchRL
would otherwise move the learner's parameters into shared memory, and the worker would read them while the
optimiser writes them, mid-batch). After each update phase the learner *stages* its weights
(:meth:`TrainingBatches.sync_weights`); `StagedWeightsAsyncCollector` copies them into the worker's copy at the
next batch boundary, while the worker waits for its next "continue" message. So the batch delivered after update
phase k was collected with the weights of update phase k - 1: a fixed lag of one batch, the same in every run.
With one worker an async run is bit-repeatable from its seed; with more, the copy lands while the other workers
are mid-batch, and it is not.

**Checkpoints.** Both modes reseed and reset the training envs at every checkpoint (`restart_envs`), so a run
resumed from ``last.pt`` collects exactly what the uninterrupted run collects. In async mode a batch is always
in flight: at a checkpoint it is received (it becomes ``pending_batch`` in ``last.pt``), the worker is shut down,
and a new one starts from the restarted envs with the checkpoint's weights. The resumed run does the same from
``last.pt``: it trains on the pending batch first, exactly as the uninterrupted run does.
"""

from __future__ import annotations

import copy

import numpy as np
from tensordict import TensorDict, TensorDictBase
from torchrl.collectors import Collector, MultiAsyncCollector, MultiSyncCollector
from torchrl.envs import ExplorationType

from tr_forest import validation as V
from tr_forest.training.distributed import make_ray_collector
from tr_forest.training.seeding import rng_states, set_rng_states

COLLECTOR_MODES = ("sync", "async")


class StagedWeightsAsyncCollector(MultiAsyncCollector):
    """A `MultiAsyncCollector` whose workers take new policy weights only at batch boundaries.

    Build it with ``update_at_each_batch=True`` and a copy of the learner's policy. TorchRL then calls
    ``update_policy_weights_()`` right after a worker delivers a batch and before it tells the worker to go on;
    this class makes that call copy the weights last given to :meth:`stage_policy_weights` (none staged: nothing
    changes), so a worker's weights never change inside a batch.
    """

    _staged: TensorDictBase | None = None

    def stage_policy_weights(self, policy) -> None:
        """Keep a detached copy of ``policy``'s weights for the next batch boundary (the worker is untouched)."""
        self._staged = TensorDict.from_module(policy).detach().clone()

    def update_policy_weights_(self, policy_or_weights=None, **kwargs) -> None:
        if policy_or_weights is None:
            if self._staged is None:
                return
            policy_or_weights, self._staged = self._staged, None
        super().update_policy_weights_(policy_or_weights, **kwargs)


def restart_envs(collector, seed: int, frames: int) -> None:
    """Reseed and reset the training envs: at the start and after every checkpoint. A run resumed from that
    checkpoint restarts its envs the same way, so it collects exactly what the uninterrupted run collects (an
    episode in flight at a checkpoint is cut there, in both)."""
    collector.set_seed(int(np.random.SeedSequence([seed, frames]).generate_state(1)[0]))
    if hasattr(collector, "reset"):
        collector.reset()


def make_collector(cfg, policy, make_train_env, total_frames: int | None = None):
    """The collector of ``cfg.collector`` (see the table above) for ``total_frames`` frames (default
    ``collector.total_frames``). Async mode gets a copy of ``policy`` (see "Weights in async mode")."""
    c = cfg.collector
    mode = V.check_choice("collector.mode", c.get("mode", "sync"), COLLECTOR_MODES)
    common = {"frames_per_batch": c.frames_per_batch,
              "total_frames": c.total_frames if total_frames is None else total_frames,
              "init_random_frames": c.init_random_frames, "exploration_type": ExplorationType.RANDOM,
              "device": c.device}
    if c.get("backend", "local") != "local":  # collector.backend=ray: TorchRL's RayCollector (tr_forest.training.distributed)
        return make_ray_collector(c, policy, make_train_env, total_frames=common["total_frames"])
    if mode == "async":
        return StagedWeightsAsyncCollector([make_train_env] * c.num_workers, copy.deepcopy(policy),
                                           update_at_each_batch=True, **common)
    if c.num_workers > 1:
        return MultiSyncCollector([make_train_env] * c.num_workers, policy, **common)
    return Collector(make_train_env(), policy, **common)


class TrainingBatches:
    """The batches of one training run, from ``frames`` (0, or where ``last.pt`` left off) to
    ``collector.total_frames``: ``next()`` gives the next batch (None at the end), ``sync_weights()`` after
    each update phase, ``checkpoint_state()`` and ``restart(frames)`` at each checkpoint, ``shutdown()`` at the
    end. ``pending_batch`` is what ``checkpoint_state()`` returned to the run that saved ``last.pt``."""

    def __init__(self, cfg, policy, make_train_env, frames: int, pending_batch: dict | None = None):
        self.cfg, self.policy, self.make_train_env = cfg, policy, make_train_env
        self.mode = V.check_choice("collector.mode", cfg.collector.get("mode", "sync"), COLLECTOR_MODES)
        self._pending = _batch_from_state(pending_batch) if pending_batch is not None else None
        self._build(frames)

    def _build(self, frames: int) -> None:
        pending = 0 if self._pending is None else self._pending.numel()
        left = self.cfg.collector.total_frames - frames - pending
        self._exhausted = left <= 0
        self._iter = None
        self.collector = None  # nothing left to collect: no collector (and no worker process) at all
        if not self._exhausted:
            with _children_ignore_sigint():  # Ctrl-C goes to the learner only: it stops with a checkpoint
                self.collector = make_collector(self.cfg, self.policy, self.make_train_env, total_frames=left)

    def restart(self, frames: int) -> None:
        """Reseed and reset the training envs (`restart_envs`) as the run stands after ``frames`` frames."""
        if self.mode == "async" and self._iter is not None:
            rng = rng_states()  # spawning a worker must not move the learner's random streams
            self.collector.shutdown()
            self._build(frames)
            set_rng_states(rng)
        if self.collector is not None:
            restart_envs(self.collector, self.cfg.seed, frames)

    def next(self) -> TensorDictBase | None:
        if self._pending is not None:
            batch, self._pending = self._pending, None
            return batch
        if self._exhausted:
            return None
        if self._iter is None:
            self._iter = iter(self.collector)
        return next(self._iter, None)

    def sync_weights(self) -> None:
        """After an update phase: sync mode copies the weights to the workers now (they are idle); async mode
        stages them for the next batch boundary."""
        if self.collector is None:
            return
        if self.mode == "async":
            self.collector.stage_policy_weights(self.policy)
        else:
            self.collector.update_policy_weights_()

    def checkpoint_state(self) -> dict:
        """What ``last.pt`` needs from the collection: in async mode the batch in flight, received now (it is
        trained on next, by this run and by a run resumed from the checkpoint); nothing in sync mode."""
        if self.mode != "async" or self._exhausted or self._iter is None:
            return {}
        batch = next(self._iter, None)
        if batch is None:
            return {}
        self._pending = batch
        return {"pending_batch": {"batch_size": list(batch.batch_size), "data": batch.to_dict()}}

    def shutdown(self) -> None:
        if self.collector is not None:
            self.collector.shutdown()


def _children_ignore_sigint():
    from tr_forest.training.checkpointing import StopOnInterrupt

    return StopOnInterrupt.children_ignore()


def finished_episodes(batch: TensorDictBase, frames_before: int) -> dict:
    """The episodes that end in ``batch`` (as the collector gives it: ``[T]`` for one env, ``[n_envs, T]`` for
    several stepping together), in the order they end, as lists: ``frames`` (the run's frame counter at the step
    the episode ended: ``frames_before`` + (t + 1) x the envs stepping together), ``episode_reward``,
    ``success``, ``map_index`` and ``episode_length`` (control ticks, from ``step_count`` when the batch has it: a
    frame is one SAC decision of ``policy.decision_period`` ticks)."""
    from tr_forest.envs.forest_env import is_success

    done = batch["next", "done"].squeeze(-1)
    envs = done[..., 0].numel()  # the leading dims: envs stepping together
    t = np.nonzero(done.reshape(envs, -1).numpy())
    if not len(t[0]):
        return {"frames": [], "episode_reward": [], "success": [], "map_index": [], "episode_length": []}
    order = np.lexsort((t[0], t[1]))  # by step, then env
    env_i, step_i = t[0][order], t[1][order]
    flat = batch.reshape(envs, -1)[env_i, step_i]["next"]
    priv = flat["privileged"]
    out = {"frames": [int(frames_before + (s + 1) * envs) for s in step_i],
           "episode_reward": flat["episode_reward"].squeeze(-1).tolist(),
           "success": [bool(x) for x in is_success(priv["status"], priv["collision_count"]).squeeze(-1).tolist()],
           "map_index": priv["map_index"].squeeze(-1).tolist()}
    steps = flat.get("step_count", None)
    out["episode_length"] = [] if steps is None else steps.squeeze(-1).tolist()
    return out


def _batch_from_state(state: dict) -> TensorDictBase:
    return TensorDict(state["data"], batch_size=state["batch_size"])
