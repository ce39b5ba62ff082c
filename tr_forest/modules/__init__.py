"""TensorDict modules of the policy chain: SAC actor -> trail controller -> blend (keys in docs/KEYS.md).

``make_policy(actor, controller, blend)`` is what a collector runs. Each ablation swaps one element:
``RuleBasedPolicy`` for the actor ("without SAC"), ``NaiveWaypointController`` for ``PurePursuit``
("without Pure Pursuit"); the SAC loss is only ever built on a real actor. ``OraclePlanner``, ``GapFollower``
(LiDAR only), ``LidarGridPlanner`` (LiDAR occupancy grid + A*, the stand-in for reference [54]),
``ImageSteeringPolicy`` (camera classifier) and ``PixelPolicy`` (end-to-end CNN, DAgger from the oracle) are the
comparison rows: each drives alone.
"""

from __future__ import annotations

from tensordict.nn import TensorDictModuleBase, TensorDictSequential

from tr_forest.modules.baselines import NaiveWaypointController, RuleBasedPolicy
from tr_forest.modules.blend import BLEND_MODES, ActionBlend
from tr_forest.modules.control_loop import HOLD_MODES, ControlLoop, decision_period_of
from tr_forest.modules.gap_follower import GapFollower
from tr_forest.modules.image_steering import ImageSteeringNet, ImageSteeringPolicy
from tr_forest.modules.lidar_grid import LidarGridPlanner, LidarGridPlannerParams
from tr_forest.modules.oracle import OraclePlanner
from tr_forest.modules.pixel_policy import PixelPolicy, PixelPolicyNet
from tr_forest.modules.pure_pursuit import (
    INVALID_BEHAVIORS,
    PurePursuit,
    PurePursuitParams,
    fallback_command,
    lookahead_point,
)
from tr_forest.modules.sac import (
    ControllerPriorNet,
    StoredCommandController,
    actor_is_recurrent,
    make_qvalue,
    make_recurrent_memory,
    make_replay_buffer,
    make_sac_actor,
    make_sac_loss,
    make_sac_optimizer,
    make_sac_update,
    recurrent_primer,
    reuse_stored_commands,
    sac_update,
    store_next_commands,
    write_recurrent_states,
)
from tr_forest.modules.shield import ActionShield


def actor_runs_controller(actor: TensorDictModuleBase) -> bool:
    """Whether ``actor`` runs the controller itself (a controller-prior actor writes ``pp_action``): the policy
    chain then leaves the controller out, and the critics read ``pp_action`` too."""
    return "pp_action" in actor.out_keys


def make_policy(
    actor: TensorDictModuleBase,
    controller: TensorDictModuleBase | None,
    blend: TensorDictModuleBase,
) -> TensorDictSequential:
    """Chain ``actor`` (writes ``sac_action``) -> ``controller`` (writes ``pp_action``) -> ``blend`` (``action``).

    ``controller=None`` when the actor already runs it (a controller-prior actor, ``make_sac_actor(controller=
    ...)``): the chain is then ``actor -> blend``.

    The result is the collector's policy; ``set_exploration_type`` reaches the ProbabilisticActor inside it.
    Train SAC on ``actor`` alone (the loss reads ``sac_action``), never on this chain.
    """
    if "sac_action" not in actor.out_keys:
        raise ValueError(f"actor must write 'sac_action', but its out_keys are {actor.out_keys}")
    actor_has_controller = actor_runs_controller(actor)
    if controller is None and not actor_has_controller:
        raise ValueError("controller is None but the actor does not write 'pp_action'; pass the controller")
    if controller is not None and actor_has_controller:
        raise ValueError("the actor already runs a controller (it writes 'pp_action'); pass controller=None")
    if controller is not None and "pp_action" not in controller.out_keys:
        raise ValueError(f"controller must write 'pp_action', but its out_keys are {controller.out_keys}")
    if "action" not in blend.out_keys:
        raise ValueError(f"blend must write 'action', but its out_keys are {blend.out_keys}")
    modules = (actor, blend) if controller is None else (actor, controller, blend)
    return TensorDictSequential(*modules)


__all__ = [
    "BLEND_MODES",
    "HOLD_MODES",
    "INVALID_BEHAVIORS",
    "ActionBlend",
    "ActionShield",
    "ControlLoop",
    "ControllerPriorNet",
    "GapFollower",
    "ImageSteeringNet",
    "ImageSteeringPolicy",
    "LidarGridPlanner",
    "LidarGridPlannerParams",
    "NaiveWaypointController",
    "OraclePlanner",
    "PixelPolicy",
    "PixelPolicyNet",
    "PurePursuit",
    "PurePursuitParams",
    "RuleBasedPolicy",
    "StoredCommandController",
    "actor_is_recurrent",
    "actor_runs_controller",
    "decision_period_of",
    "fallback_command",
    "lookahead_point",
    "make_policy",
    "make_qvalue",
    "make_recurrent_memory",
    "make_replay_buffer",
    "make_sac_actor",
    "make_sac_loss",
    "make_sac_optimizer",
    "make_sac_update",
    "recurrent_primer",
    "reuse_stored_commands",
    "sac_update",
    "store_next_commands",
    "write_recurrent_states",
]
