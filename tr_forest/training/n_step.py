"""n-step returns for SAC's replay buffers (``optim.n_step``): each stored transition carries the discounted sum of
the next n rewards and the state n decisions later, TorchRL's ``MultiStepTransform`` with three changes.

What a transition becomes, for a window of ``k = min(n, steps left in its trajectory)`` decisions (a frame is one SAC
decision, ``tr_forest.modules.ControlLoop``)::

    ("next", "reward")      r_t + gamma r_{t+1} + ... + gamma^(k-1) r_{t+k-1}
    ("next", <any other>)   the value at t + k - 1: next observation, done, terminated, truncated, pp_action, ...
    "steps_to_next_obs"     k

SACLoss's TD(0) value estimator (``TD0Estimator.value_estimate``, TorchRL 0.14.1) reads ``steps_to_next_obs`` and
discounts the bootstrap by ``gamma ** steps_to_next_obs``, and masks it with ``("next", "terminated")``: so the
target is ``sum + gamma^k (1 - terminated_{t+k-1}) V(s_{t+k})``. With n = 1 nothing of this runs (the learner
stores transitions as before, bit for bit).

The three changes to ``MultiStepTransform`` (``torchrl/envs/transforms/rb_transforms.py`` and
``_multi_step_func`` in ``torchrl/data/postprocs/postprocs.py``, read in 0.14.1):

* **done flags.** Its ``done_keys`` (default done, truncated, terminated) are left at time t, not moved to t + k - 1
  with the next observation: a window that reaches a terminal step would bootstrap from the terminal state. Here
  ``done_keys=[]``, so they are gathered with the rest of ``next``.
* **trajectory ends.** It splits windows at ``("next", "done")`` only. Two frames can follow each other without a
  done between them and still not be one trajectory: the training envs are reset at every checkpoint
  (``collection.restart_envs``), and with several async workers consecutive batches come from different envs. A
  frame ends its window here also where the next frame does not continue it (its ``observation`` is not this
  frame's ``("next", "observation")``, or its ``is_init`` is set).
* **flush.** It holds back the last n frames of every extend (their windows are not complete yet) until the next
  one, and has no way to let them go. :meth:`NStepTransitions.flush` stores them with the steps they have (the
  windows end there): for the end of the demonstrations, and at every checkpoint of a run, where the envs are
  reset anyway, so the checkpoint's replay buffer holds every frame collected and a resumed run continues with
  nothing held, exactly as the uninterrupted run does after its flush.

The reward (``tr_forest.transforms.TrailReward``): the goal bonus of ``reward.goal_absorbing_gamma`` pays, on the
arrival step, the discounted value ``(w1 + w3) gamma / (1 - gamma)`` of staying in an absorbing goal, and the step
terminates the episode. In an n-step sum that step's reward is discounted by gamma per decision before it, exactly
as one-step targets pass it back one decision at a time, and the window stops there (nothing bootstraps from the
goal). So the bonus means the same with any n, as long as ``goal_absorbing_gamma`` is ``optim.gamma`` (the recipe's
default interpolates it): the n-step sum, its ``gamma^k`` and the bonus all discount per decision.

| parameter | default | unit | effect |
|---|---|---|---|
| ``n_steps`` | (required) | decisions | n: rewards summed per transition (``optim.n_step``); 1 is one-step TD. |
| ``gamma`` | (required) | - | discount per decision (``optim.gamma``), of the rewards in the window; SACLoss uses its own gamma for the bootstrap (``gamma ** steps_to_next_obs``), the same number in the recipe. |
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data.postprocs.postprocs import _multi_step_func
from torchrl.envs.transforms import MultiStepTransform

from tr_forest import validation as V

__all__ = ["STEPS_KEY", "WINDOW_KEYS", "NStepTransitions", "check_n_step"]

STEPS_KEY = "steps_to_next_obs"  # TorchRL's name, and the key SACLoss's value estimator reads
WINDOW_KEYS = (("next", "done"), "observation", ("next", "observation"), "is_init")  # what the windows' ends read
_CUT_KEY = "_n_step_window_end"  # under "next": where a window must end (done, or the next frame is no continuation)
_DROPPED = ("gamma", "nonterminal", ("next", "original_reward"), ("next", _CUT_KEY))  # written by TorchRL, unused


def check_n_step(value) -> int:
    """``optim.n_step`` checked: an int >= 1 (a bool, a float such as 3.0, a string are refused)."""
    return V.check_int("optim.n_step", value, low=1)


def _window_ends(data: TensorDictBase) -> TensorDictBase:
    """A shallow copy of ``data`` ([*B, T], time last) with ``("next", _CUT_KEY)``: done, or the next frame is not
    the continuation of this one (another observation than this frame's next one, or ``is_init``)."""
    data = data.clone(False)
    done = data.get(("next", "done"))
    end = done.reshape(data.shape).clone()
    if data.shape[-1] > 1:
        this, following = data[..., :-1], data[..., 1:]
        nxt, obs = this.get(("next", "observation"), None), following.get("observation", None)
        if nxt is not None and obs is not None:
            same = (nxt == obs) | (nxt.isnan() & obs.isnan())
            end[..., :-1] |= ~same.reshape(*same.shape[: data.ndim], -1).all(-1)
        init = following.get("is_init", None)
        if init is not None:
            end[..., :-1] |= init.reshape(following.shape)
    data.set(("next", _CUT_KEY), end.reshape(done.shape))
    return data


class NStepTransitions(MultiStepTransform):
    """``transitions = nstep(batch)``: the n-step transitions of a batch ([T] of one env, or [envs, T], time last:
    the collector's layout, before it is flattened) whose windows are complete, flat ([N]); the last n frames per
    env are held until the next batch or :meth:`flush`. None while nothing is complete. See the module docstring;
    the parameters are the module's table."""

    def __init__(self, n_steps: int, gamma: float):
        n_steps = check_n_step(n_steps)
        gamma = V.check_float("optim.gamma", gamma, 0, 1, low_open=True)
        super().__init__(n_steps, gamma, done_key=_CUT_KEY, done_keys=[])

    def _append_tensordict(self, data: TensorDictBase) -> TensorDictBase:
        # TorchRL's: the held frames, then ``data``; the last n of both are held, here as a copy of their own (TorchRL
        # keeps a shallow one, whose tensors a collector reusing its buffers could overwrite); the window ends marked
        total = super()._append_tensordict(data)
        self._buffer = self._buffer.clone()
        return _window_ends(total)

    @property
    def held(self) -> int:
        """Frames held back (their windows wait for the next batch)."""
        return 0 if self._buffer is None else self._buffer.numel()

    def __call__(self, data: TensorDictBase) -> TensorDictBase | None:
        """The transitions of ``data`` whose windows are complete now (see the class docstring)."""
        return self._flat(self.inv(data))

    def flush(self) -> TensorDictBase | None:
        """The held frames as transitions whose windows end with them (flat, [held]); None when none are held."""
        if self._buffer is None:
            return None
        held, self._buffer = _window_ends(self._buffer), None
        held.get(("next", _CUT_KEY)).view(held.shape)[..., -1] = True
        return self._flat(_multi_step_func(held, done_key=_CUT_KEY, done_keys=[], reward_keys=self.reward_keys,
                                           mask_key=self.mask_key, n_steps=self.n_steps, gamma=self.gamma))

    def transitions(self, data: TensorDictBase) -> TensorDictBase:
        """All the transitions of ``data`` (one stream, as the demonstrations are), the last windows ending with it:
        ``len(data)`` of them. A fresh transform's; it holds nothing afterwards."""
        parts = [t for t in (self(data), self.flush()) if t is not None]
        return torch.cat(parts, 0) if len(parts) > 1 else parts[0]

    @staticmethod
    def _flat(out: TensorDictBase | None) -> TensorDictBase | None:
        if out is None or out.numel() == 0:
            return None
        out = out.exclude(*_DROPPED).reshape(-1)
        out.set(STEPS_KEY, out.get(STEPS_KEY).reshape(out.shape[0], 1))
        return out
