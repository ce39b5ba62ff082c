"""Rate separation: SAC decides every ``decision_period`` control ticks, the controller runs on every tick.

``ControlLoop`` is the last transform of the env's chain (``training.factories.make_env`` appends it); one step of
the transformed env is one SAC decision. Modelled on TorchRL's ``FrameSkipTransform``, with a fresh controller
command on every tick instead of a repeated action.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded
from torchrl.envs import Compose, EnvBase, Transform

from tr_forest import validation as V

HOLD_MODES = ("residual", "action")


class ControlLoop(Transform):
    """One env step = one SAC decision = ``decision_period`` control ticks of the env under it.

    Tick 0 executes the ``action`` the policy chain wrote (actor -> controller -> ``ActionBlend``). Before each
    further tick the loop runs ``controller`` (Pure Pursuit) on the observation of the tick before, so it has a
    fresh ``pp_action``, adds the SAC decision of tick 0 held as a residual, ``sac_action - pp_action`` of tick 0
    (the sum clipped to the env's action bounds), and blends again with ``blend`` (the same ``ActionBlend`` as the
    chain's, so the confidence or curvature blend reads this tick's ``trail_confidence`` / ``pp_curvature``):
    ``action = lam (pp_new + residual) + (1 - lam) pp_new``. The ticks' rewards (and the leaves under
    ``summed_keys``) are summed, the flags of ``any_keys`` or-ed; the loop stops early on the first tick that is
    done (terminated or truncated); the step returns the last tick's observation.

    Why a residual, not the held action: a held action ignores the trail estimate of the ticks in between (100 ms
    at 10 Hz) and drives open loop; the residual keeps Pure Pursuit's feedback at the control rate, which is what
    the paper's split of the rates (SAC at 5 Hz, Pure Pursuit at the 10-20 Hz control rate) asks for: SAC's
    decision shifts the controller's command, it does not replace it. Why in the env and not in the policy: a policy that held its
    output every other step would hand the collector 10 Hz transitions whose actions SAC never sampled (the held
    ones); here every transition in the replay buffer is one decision, its summed reward and the observation the
    next decision sees, the semi-MDP SAC is trained on (``optim.gamma`` discounts per decision).

    Without ``sac_action`` and ``pp_action`` in the step's input (the collector's random warm-up policy writes
    ``action`` only) the loop holds ``action`` as ``FrameSkipTransform`` does. With a batched env it stops on the
    first tick any of its envs is done. The controller must be stateless (``PurePursuit``,
    ``NaiveWaypointController`` are): it also runs in the policy chain.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``controller`` | (required) | - | the TensorDict module that writes ``pp_action`` from the observation (the recipes' ``make_controller``) |
    | ``blend`` | None | - | the ``ActionBlend`` of the policy chain; None: ``action = pp_new + residual`` (lambda 1) |
    | ``decision_period`` | 2 | control ticks | ticks per SAC decision: 2 is 5 Hz at ``env.control_hz`` 10, the paper's SAC rate; 1 is every tick (the transform does nothing) |
    | ``hold`` | "residual" | - | what the ticks after the first keep of the decision: ``"residual"`` (the controller's fresh command plus SAC's offset, above) or ``"action"`` (the executed action itself, TorchRL's frame skip) |
    | ``summed_keys`` | ("reward_terms",) | - | keys summed over the ticks besides the env's reward (a nested key's leaves each), where present |
    | ``any_keys`` | (("privileged", "collision"),) | - | bool keys or-ed over the ticks ("a contact began during this decision"), where present |
    """

    def __init__(
        self,
        controller: TensorDictModuleBase,
        blend: TensorDictModuleBase | None = None,
        decision_period: int = 2,
        hold: str = "residual",
        summed_keys: tuple = ("reward_terms",),
        any_keys: tuple = (("privileged", "collision"),),
    ) -> None:
        super().__init__()
        self.decision_period = V.check_int("decision_period", decision_period, low=1)
        self.hold = V.check_choice("hold", hold, HOLD_MODES)
        if controller is None or "pp_action" not in getattr(controller, "out_keys", ()):
            raise ValueError(f"controller must be a TensorDict module writing 'pp_action', got {controller!r}")
        self.controller = controller
        self.blend = blend
        self.summed_keys = tuple(summed_keys)
        self.any_keys = tuple(any_keys)

    # ------------------------------------------------------------------------------------------ the env around it
    def _env_and_before(self) -> tuple[EnvBase, list[Transform]]:
        """The env this transform sits in and the transforms before it (its own ones, not the clones TorchRL's
        ``parent`` builds: the perception transforms keep per-env state that a clone would fork)."""
        env = self.container
        if env is None:
            raise RuntimeError("ControlLoop must be a transform of a TransformedEnv (its last one)")
        chain = env.transform
        transforms = list(chain.transforms) if isinstance(chain, Compose) else [chain]
        if transforms[-1] is not self:
            raise RuntimeError("ControlLoop must be the last transform of its env (after RewardSum): "
                               "env.append_transform(ControlLoop(...))")
        return env, transforms[:-1]

    def _tick(self, env: EnvBase, before: list[Transform], tensordict: TensorDictBase) -> TensorDictBase:
        """One control tick of the env under this transform, as ``TransformedEnv._step`` runs it."""
        tensordict_in = tensordict
        for t in reversed(before):
            tensordict_in = t.inv(tensordict_in)
        base = env.base_env
        next_tensordict = base._step(tensordict_in)
        base._complete_done(base.full_done_spec, next_tensordict)
        for t in before:
            next_tensordict = t._step(tensordict_in, next_tensordict)
        return next_tensordict

    # ------------------------------------------------------------------------------------------ the decision
    def _held(self, tensordict: TensorDictBase) -> tuple[str, torch.Tensor]:
        keys = tensordict.keys()
        if self.hold == "residual" and "sac_action" in keys and "pp_action" in keys:
            sac = tensordict.get("sac_action")
            return "residual", sac - tensordict.get("pp_action").to(sac)
        return "action", tensordict.get("action").clone()

    def _command(self, observation: TensorDictBase, held: tuple[str, torch.Tensor], bounds: tuple | None
                 ) -> TensorDictBase:
        """The input of the next tick: the last tick's observation with this tick's ``action``. ``bounds``: the
        env's action bounds ``(low, high)``, which the shifted SAC command is clipped to (SAC's decision at a bound
        plus Pure Pursuit's change would leave them), or None."""
        kind, value = held
        if kind == "action":
            observation.set("action", value)
            return observation
        self.controller(observation)
        pp = observation.get("pp_action").to(value)
        sac = pp + value
        if bounds is not None:
            sac = torch.maximum(torch.minimum(sac, bounds[1].to(sac)), bounds[0].to(sac))
        observation.set("sac_action", sac)
        if self.blend is None:
            observation.set("action", sac)
        else:
            self.blend(observation)  # a convex blend of two in-bounds commands is in bounds
        return observation

    @staticmethod
    def _bounds(env: EnvBase) -> tuple | None:
        spec = env.action_spec
        return (spec.space.low, spec.space.high) if isinstance(spec, Bounded) else None

    def _leaves(self, tensordict: TensorDictBase) -> list:
        """The keys of ``summed_keys`` present in ``tensordict``, a nested one as its leaves."""
        keys = []
        for key in self.summed_keys:
            value = tensordict.get(key, None)
            if isinstance(value, TensorDictBase):
                root = (key,) if isinstance(key, str) else tuple(key)
                keys += [root + (k if isinstance(k, tuple) else (k,))
                         for k in value.keys(include_nested=True, leaves_only=True)]
            elif value is not None:
                keys.append(key)
        return keys

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        if self.decision_period == 1:
            return next_tensordict
        env, before = self._env_and_before()
        reward_key, done_keys = env.reward_key, env.done_keys
        held, bounds = self._held(tensordict), self._bounds(env)
        summed = [reward_key, *self._leaves(next_tensordict)]
        any_keys = [k for k in self.any_keys if next_tensordict.get(k, None) is not None]
        totals = {k: next_tensordict.get(k).clone() for k in summed}
        flags = {k: next_tensordict.get(k).clone() for k in any_keys}
        for _ in range(self.decision_period - 1):
            if any(bool(next_tensordict.get(k).any()) for k in done_keys):
                break
            observation = next_tensordict.exclude(reward_key)  # as step_mdp leaves it
            next_tensordict = self._tick(env, before, self._command(observation, held, bounds))
            for k in summed:
                totals[k] = totals[k] + next_tensordict.get(k)
            for k in any_keys:
                flags[k] = flags[k] | next_tensordict.get(k)
        for k, v in {**totals, **flags}.items():
            next_tensordict.set(k, v)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        raise RuntimeError("ControlLoop steps the env under it: it works only as the last transform of a "
                           "TransformedEnv, not on stored data")


def decision_period_of(env) -> int:
    """The ``decision_period`` of the ``ControlLoop`` that ends ``env``'s transforms, 1 without one: control ticks
    per row of the env's rollouts."""
    chain = getattr(env, "transform", None)
    transforms = list(chain.transforms) if isinstance(chain, Compose) else [chain]
    last = transforms[-1] if transforms else None
    return last.decision_period if isinstance(last, ControlLoop) else 1
