"""TensorDict modules of the policy chain: SAC actor -> trail controller -> blend (see DESIGN.md).

``make_policy(actor, controller, blend)`` is what a collector runs. Each ablation swaps one element:
``RuleBasedPolicy`` for the actor ("without SAC"), ``NaiveWaypointController`` for ``PurePursuit``
("without Pure Pursuit"); the SAC loss is only ever built on a real actor.
"""

from __future__ import annotations

from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from tr_forest.modules.baselines import NaiveWaypointController, RuleBasedPolicy
from tr_forest.modules.blend import BLEND_MODES, ActionBlend
from tr_forest.modules.pure_pursuit import INVALID_BEHAVIORS, PurePursuit, fallback_command, lookahead_point
from tr_forest.modules.sac import (
    make_qvalue,
    make_replay_buffer,
    make_sac_actor,
    make_sac_loss,
    make_sac_optimizer,
    sac_update,
)


def make_policy(
    actor: TensorDictModuleBase,
    controller: TensorDictModuleBase,
    blend: TensorDictModuleBase,
) -> TensorDictSequential:
    """Chain ``actor`` (writes ``sac_action``) -> ``controller`` (writes ``pp_action``) -> ``blend`` (``action``).

    The result is the collector's policy; ``set_exploration_type`` reaches the ProbabilisticActor inside it.
    Train SAC on ``actor`` alone (the loss reads ``sac_action``), never on this chain.
    """
    for name, module, key in (("actor", actor, "sac_action"), ("controller", controller, "pp_action")):
        if key not in module.out_keys:
            raise ValueError(f"{name} must write {key!r}, but its out_keys are {module.out_keys}")
    if "action" not in blend.out_keys:
        raise ValueError(f"blend must write 'action', but its out_keys are {blend.out_keys}")
    return TensorDictSequential(actor, controller, blend)


__all__ = [
    "BLEND_MODES",
    "INVALID_BEHAVIORS",
    "ActionBlend",
    "NaiveWaypointController",
    "PurePursuit",
    "RuleBasedPolicy",
    "fallback_command",
    "lookahead_point",
    "make_policy",
    "make_qvalue",
    "make_replay_buffer",
    "make_sac_actor",
    "make_sac_loss",
    "make_sac_optimizer",
    "sac_update",
]
