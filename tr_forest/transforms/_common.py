"""Plumbing the stateful perception transforms share: their base class, the centerline keys, the mask of the envs
being reset, and the lookup of an attribute of the env under a transform. Private to ``tr_forest.transforms``
(``PerceptionTransform`` is exported there)."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import Transform
from torchrl.envs.batched_envs import BatchedEnvBase


class PerceptionTransform(Transform):
    """Base of the perception transforms: TorchRL's ``Transform`` plus a public door to what it does on an env's
    step and reset, for benchmarks and scripts that drive a transform on TensorDicts without an env.

    ``forward`` stays TorchRL's offline path (replay buffers), which for a stateful transform is not what a step
    does: ``transform_step`` is."""

    def transform_step(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        """What the transform does to one step's output (the ``"next"`` TensorDict), its per-env state included."""
        return self._call(next_tensordict)

    def transform_reset(self, tensordict_reset: TensorDictBase, tensordict: TensorDictBase | None = None
                        ) -> TensorDictBase:
        """What the transform does on a reset: clears the state of the envs being reset (all of them unless
        ``tensordict`` holds a ``"_reset"`` mask) and writes its keys into ``tensordict_reset``."""
        if tensordict is None:
            tensordict = TensorDict({}, batch_size=tensordict_reset.batch_size)
        return self._reset(tensordict, tensordict_reset)


class StatefulPerceptionTransform(PerceptionTransform):
    """A perception transform with per-env state: a step runs ``_process(next_tensordict, reset=None)``, a reset
    ``_process(tensordict_reset, reset=<bool mask of the envs being reset>)`` (``batch_reset_mask``). A subclass
    defines ``_process`` and ``_batch_shape`` (the env batch shape of a reset TensorDict, read off one of its
    keys)."""

    def _process(self, tensordict: TensorDictBase, reset: np.ndarray | None) -> TensorDictBase:
        raise NotImplementedError

    def _batch_shape(self, tensordict_reset: TensorDictBase) -> torch.Size:
        raise NotImplementedError

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._process(next_tensordict, reset=None)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._process(tensordict_reset, reset=batch_reset_mask(tensordict, self._batch_shape(tensordict_reset)))


# What TrailCenterline writes (its OUT_KEYS) and CenterlineCarryOver carries over: one tuple for both.
CENTERLINE_KEYS = (
    "centerline",
    "centerline_valid",
    "centerline_branches",
    "centerline_branches_valid",
    "centerline_half_width",
    "centerline_age",
)


def batch_reset_mask(tensordict: TensorDictBase | None, batch_shape: torch.Size) -> np.ndarray:
    """Flat bool mask (prod(batch_shape),) of the envs being reset.

    TorchRL passes a ``"_reset"`` entry (``[*B, 1]``) for a partial reset of a batched env and nothing for a full
    reset. For the envs *not* being reset, TorchRL keeps their current values after the reset, so a stateful
    transform must leave their state alone."""
    n = int(np.prod(tuple(batch_shape))) if len(batch_shape) else 1
    flag = None if tensordict is None else tensordict.get("_reset", None)
    if flag is None:
        return np.ones(n, bool)
    return flag.reshape(n, -1).any(-1).cpu().numpy()


def base_env_attribute(transform: Transform, name: str):
    """``name`` of the env under a transform (``parent.base_env``), or None.

    Batched envs (SerialEnv, ParallelEnv) answer with one value per sub-env; they must agree, and the common value
    is returned."""
    parent = transform.parent
    base = getattr(parent, "base_env", None) if parent is not None else None
    if base is None:
        return None
    try:
        value = getattr(base, name)
    except (AttributeError, RecursionError):  # a batched env not started yet cannot answer
        return None
    if isinstance(base, BatchedEnvBase) and isinstance(value, list):
        if not value:
            return None
        first = value[0]
        if any(not np.array_equal(np.asarray(v), np.asarray(first)) for v in value[1:]):
            raise ValueError(f"{name} differs between the sub-envs of {type(base).__name__}; pass it explicitly")
        return first
    return value
