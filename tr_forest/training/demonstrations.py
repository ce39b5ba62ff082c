"""Demonstrations for SAC: Pure Pursuit's own transitions, sampled beside the online data as in RLPD.

RLPD (Ball et al. 2023, "Efficient Online Reinforcement Learning with Offline Data") keeps the offline data in
a buffer of its own and draws every batch half from it, half from the online buffer ("symmetric sampling").
Here the offline data is Pure Pursuit driving alone on the training maps, through the same env and perception
as SAC. Each transition is labelled with ``sac_action`` equal to the command it executed (``pp_action``), so
it is a transition of the blended MDP whatever SAC's weight lambda: a blend of two equal commands is that
command. For the residual actor, the critic sees from its first update what following the controller is
worth. The paper's plain actor also gets a prior it can imitate.

    python recipes/train_sac.py demonstrations.frames=5000 demonstrations.fraction=0.5

| parameter (``demonstrations.*``) | default | unit | effect |
|---|---|---|---|
| ``frames`` | 0 | env steps | transitions collected before training with Pure Pursuit alone (episodes reset as they end); 0 turns demonstrations off |
| ``fraction`` | 0.5 | - | share of every SAC batch drawn from them (RLPD: 0.5); the rest comes from the online buffer |

A resumed run collects them again: the same transitions, since their env is seeded from ``seed``.
"""

from __future__ import annotations

import warnings

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential

from tr_forest import validation as V

__all__ = ["DEMO_SEED_OFFSET", "check_demonstrations", "collect_demonstrations", "demonstration_policy", "mixed_batch"]

DEMO_SEED_OFFSET = 2  # the demonstrations' env is seeded seed + 2 (the eval env takes seed + 1)


def check_demonstrations(frames, fraction) -> tuple[int, float]:
    """``(frames, fraction)`` checked: an int >= 0 and a float in [0, 1)."""
    frames = V.check_int("demonstrations.frames", frames, low=0)
    fraction = V.check_float("demonstrations.fraction", fraction, 0.0, 1.0, high_open=True)
    return int(frames), float(fraction)


def demonstration_policy(controller: TensorDictModuleBase) -> TensorDictSequential:
    """``controller`` (writing ``pp_action``) followed by a copy of its command into ``sac_action`` and
    ``action``: Pure Pursuit drives, and the transition reads as SAC having chosen that command."""
    copy = TensorDictModule(lambda a: (a.clone(), a.clone()), in_keys=["pp_action"],
                            out_keys=["sac_action", "action"])
    return TensorDictSequential(controller, copy)


@torch.no_grad()
def collect_demonstrations(env, controller: TensorDictModuleBase, frames: int, seed: int) -> TensorDictBase:
    """``frames`` transitions [frames] of ``controller`` driving ``env`` (a single env; episodes reset as they
    end), seeded ``seed``."""
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    env.set_seed(seed)
    td = env.rollout(frames, policy=demonstration_policy(controller), break_when_any_done=False,
                     auto_cast_to_device=False)
    return td.reshape(-1)


def mixed_batch(online, demos, batch_size: int, fraction: float) -> TensorDictBase:
    """One batch of ``batch_size``: ``round(fraction * batch_size)`` transitions sampled from the replay buffer
    ``demos``, the rest from ``online`` (RLPD's symmetric sampling at ``fraction`` 0.5)."""
    n_demo = round(fraction * batch_size)
    with warnings.catch_warnings():
        # both buffers were built with their own batch_size; the sizes asked for here are the ones that count
        warnings.filterwarnings("ignore", message="Got conflicting batch_sizes", category=UserWarning)
        parts = [online.sample(batch_size - n_demo)]
        if n_demo:
            parts.append(demos.sample(n_demo))
    return torch.cat(parts, 0) if len(parts) > 1 else parts[0]
