"""Factories the recipes call, one concern each (TorchRL sota-implementations style, but importable and tested).

Each takes the matching block of ``configs/train_sac.yaml`` (an OmegaConf node or a plain dict) and returns one
part: env, segmenter, policy pieces, SAC parts (critic, loss, optimiser, replay buffer) and the learner that
updates them, logger, checkpoint I/O (the collector: ``tr_forest.training.collection``). A sub-block of keyword
arguments is passed on as ``**kwargs`` unchanged; what a part needs from the env (LiDAR angles, the map, the
action bounds) the factory adds itself.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import Compose, InitTracker, RewardSum, StepCounter, Transform, TransformedEnv

from tr_forest import validation as V
from tr_forest.envs import ForestTrailEnv, base_env
from tr_forest.io import load_torch, save_torch
from tr_forest.modules import HOLD_MODES, actor_runs_controller
from tr_forest.training.checkpointing import check_frame_counts
from tr_forest.training.collection import COLLECTOR_MODES
from tr_forest.training.distributed import check_backend


def config_dir() -> Path:
    """The folder of the recipes' configs: the package's own ``tr_forest.configs`` (what a wheel installs, and an
    editable install maps to ``configs/``), else the checkout's ``configs/`` beside the package (a plain
    checkout on ``PYTHONPATH``, or an editable install made before the configs were package data)."""
    import importlib.util

    spec = importlib.util.find_spec("tr_forest.configs")
    candidates = [Path(p) for p in (spec.submodule_search_locations or [])] if spec is not None else []
    candidates.append(Path(__file__).resolve().parents[2] / "configs")
    for folder in candidates:
        if (folder / "train_sac.yaml").is_file():
            return folder.resolve()
    raise FileNotFoundError(f"no recipe configs (train_sac.yaml) in {[str(c) for c in candidates]}: reinstall "
                            "tr-forest (pip install .), whose wheel holds them as tr_forest/configs")


def compose_config(name: str = "train_sac", overrides: list[str] | tuple = ()):
    """The ``DictConfig`` of a recipe config (``configs/<name>.yaml``, installed as ``tr_forest/configs``:
    :func:`config_dir`) as the recipe sees it (Hydra defaults list included, e.g. the segmenter preset its Mask
    R-CNN thresholds interpolate from), with dotlist ``overrides``: for scripts and tests that are not Hydra
    apps. A plain ``OmegaConf.load`` of the yaml misses the defaults list."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    configs = str(config_dir())
    if GlobalHydra.instance().is_initialized():  # inside a Hydra app or another compose: leave it alone
        return compose(name, overrides=list(overrides))
    with initialize_config_dir(config_dir=configs, version_base=None):
        return compose(name, overrides=list(overrides))


def _plain(cfg) -> dict:
    if cfg is None:
        return {}
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, (DictConfig, ListConfig)):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover - omegaconf is a dependency
        pass
    return dict(cfg)


# ------------------------------------------------------------------------------------------------- perception
def make_segmenter(perception_cfg: Mapping):
    """``perception.segmenter``: "gt" (simulator oracle), "hsv" (colour thresholds), "maskrcnn" (trained model),
    "onnx" (an exported Mask R-CNN run with onnxruntime, ``recipes/export_policy.py``); the options of each sit
    under the block of the same name (``perception.hsv``, ``perception.maskrcnn``, ``perception.onnx``)."""
    cfg = _plain(perception_cfg)
    name = cfg.get("segmenter", "gt")
    with V.config_block(f"perception.{name}", cfg.get(name)):  # "perception.hsv.<key> must be ..."
        return _make_segmenter(name, cfg)


def _make_segmenter(name: str, cfg: dict):
    from tr_forest.segmenters import GroundTruthSegmenter, HSVSegmenter

    if name == "gt":
        return GroundTruthSegmenter()
    if name == "hsv":
        return HSVSegmenter(**cfg.get("hsv", {}))
    if name == "maskrcnn":
        from tr_forest.segmenters.maskrcnn import MaskRCNNSegmenter

        kw = cfg.get("maskrcnn", {})
        if "model" not in kw:
            raise ValueError("perception.maskrcnn.model must name a checkpoint (recipes/train_segmenter.py best.pt)")
        return MaskRCNNSegmenter(**kw)
    if name == "onnx":
        from tr_forest.segmenters.onnx import OnnxMaskRCNNSegmenter

        kw = cfg.get("onnx", {})
        if "model" not in kw:
            raise ValueError("perception.onnx.model must name an exported segmenter (recipes/export_policy.py)")
        return OnnxMaskRCNNSegmenter(**kw)
    raise V.ConfigError(f"perception.segmenter must be 'gt', 'hsv', 'maskrcnn' or 'onnx', got {name!r}")


def _optional_block(cfg: dict, name: str, default: dict | None) -> dict | None:
    """A block of keyword arguments that may be switched off: a mapping (on), or null (off)."""
    block = cfg.get(name, default)
    if block is not None and not isinstance(block, Mapping):
        raise ValueError(f"perception.{name} must be a block of keyword arguments ({{}} for the defaults) or null "
                         f"(leave the transform out), got {block!r}")
    return None if block is None else dict(block)


def make_perception(perception_cfg: Mapping, camera=None, reward_cfg: Mapping | None = None):
    """The perception chain of the ``perception`` block (segmentation → centerline → carry-over → fork choice →
    features) and the ``reward`` block (``TrailReward``), as a ``Compose``.

    ``perception_cfg``: ``segmenter`` ("gt" | "hsv" | "maskrcnn") with its options under the block of that
    name; ``centerline`` and ``features`` blocks of keyword arguments of the matching transforms; ``carry_over``,
    ``fork`` and ``recovery`` blocks of keyword arguments, or null to leave the transform out (carry-over is on,
    the fork choice and the stuck recovery off when the block is missing)."""
    from tr_forest.transforms import make_perception_chain

    pcfg = _plain(perception_cfg)
    carry_over = _optional_block(pcfg, "carry_over", {})
    fork = _optional_block(pcfg, "fork", None)
    recovery = _optional_block(pcfg, "recovery", None)
    segmenter = make_segmenter(pcfg)
    reward = _plain(reward_cfg)
    # a parameter named in an error is looked up in both blocks (perception.centerline.<key>, reward.<key>)
    with V.config_block("", {"perception": pcfg, "reward": reward}):
        return make_perception_chain(
            segmenter,
            camera=camera,
            centerline_kwargs=pcfg.get("centerline", {}),
            carry_over=carry_over is not None,
            carry_over_kwargs=carry_over,
            fork=fork is not None,
            fork_kwargs=fork,
            recovery=recovery is not None,
            recovery_kwargs=recovery,
            features_kwargs=pcfg.get("features", {}),
            reward_kwargs=reward,
        )


def make_env(env_cfg: Mapping, perception_cfg: Mapping, reward_cfg: Mapping | None = None,
             control_loop: Mapping | None = None, memory: Mapping | None = None) -> TransformedEnv:
    """ForestTrailEnv + the perception chain of :func:`make_perception` + episode bookkeeping (InitTracker,
    StepCounter → ``step_count`` (no limit: the env truncates itself; it counts control ticks), RewardSum →
    ``episode_reward``), with a ``memory`` block (:func:`env_blocks`: ``{"hidden_size": H}``, a recurrent actor's)
    the ``TensorDictPrimer`` of its LSTM state (``tr_forest.modules.recurrent_primer``) after RewardSum, and with a
    ``control_loop`` block (:func:`env_blocks`) ``tr_forest.modules.ControlLoop`` last: one env step is then one
    SAC decision of ``decision_period`` ticks (the primer sits before it, so the state rides through its ticks)."""
    torch.set_num_threads(1)
    env_kw = _plain(env_cfg)
    with V.config_block("env", env_kw):  # errors name env.<key>, the key the user typed
        base = ForestTrailEnv(**env_kw)
    chain = make_perception(perception_cfg, base.camera, reward_cfg)
    primer = []
    if memory is not None:
        from tr_forest.modules import recurrent_primer

        primer = [recurrent_primer(V.check_int("network.recurrent.hidden_size", _plain(memory)["hidden_size"],
                                               low=1))]
    env = TransformedEnv(base, Compose(InitTracker(), StepCounter(), *chain, RewardSum(), *primer))
    if control_loop is not None:
        env.append_transform(make_control_loop(control_loop, env))
    return env


def env_factory(env_cfg: Mapping, perception_cfg: Mapping, reward_cfg: Mapping | None = None,
                control_loop: Mapping | None = None, memory: Mapping | None = None):
    """A picklable zero-argument constructor, for collector workers (spawn start method)."""
    return functools.partial(make_env, _plain(env_cfg), _plain(perception_cfg), _plain(reward_cfg),
                             None if control_loop is None else _plain(control_loop),
                             None if memory is None else _plain(memory))


def sac_has_no_say(cfg) -> bool:
    """True when no SAC output reaches the action: a policy that is not trained (rule-based, oracle, the
    baselines) or a static blend at lambda 0 (Pure Pursuit alone)."""
    return not policy_is_trained(cfg) or (cfg.blend.mode == "static" and cfg.blend.lambda_static == 0.0)


def decision_period(cfg) -> int:
    """Control ticks per SAC decision: ``policy.decision_period`` (checked: an int >= 1; 1 for a config from
    before it existed) where SAC has a say in the action, 1 where it has none (:func:`sac_has_no_say`: those rows
    drive every tick, as they always did)."""
    period = V.check_int("policy.decision_period", cfg.policy.get("decision_period", 1), low=1)
    return 1 if sac_has_no_say(cfg) else period


def recurrent_hidden_size(cfg) -> int:
    """``network.recurrent.hidden_size``: the LSTM cells of the recurrent actor (``tr_forest.modules.make_sac_actor``'s
    ``recurrent_hidden_size``), 0 (off) for a null block or size, or a config from before the key existed. An int
    >= 0, else a ``ConfigError`` naming the key."""
    network = cfg.get("network") if hasattr(cfg, "get") else None
    block = None if network is None else network.get("recurrent")
    if block is None:
        return 0
    if not isinstance(block, Mapping) and not OmegaConf.is_dict(block):
        raise V.ConfigError(f"network.recurrent must be a block {{hidden_size: <int>}} or null, got {block!r}")
    size = block.get("hidden_size")
    return 0 if size is None else V.check_int("network.recurrent.hidden_size", size, low=0)


def memory_block(cfg) -> dict | None:
    """The ``memory`` block of :func:`make_env` (``{"hidden_size": H}``) when SAC is the policy and its actor is
    recurrent (:func:`recurrent_hidden_size` > 0), else None (no primer: every env as before)."""
    size = recurrent_hidden_size(cfg)
    return {"hidden_size": size} if size > 0 and policy_is_trained(cfg) else None


def env_blocks(cfg, env_cfg: Mapping | None = None) -> tuple:
    """``(env, perception, reward, control_loop, memory)`` of ``cfg`` for :func:`make_env` / :func:`env_factory`:
    ``memory`` is :func:`memory_block` (a recurrent actor's LSTM state in the env, or None); the rates
    of the ``policy`` block applied: with a :func:`decision_period` n > 1, ``control_loop`` is the block of
    :func:`make_control_loop` (n, ``policy.decision_hold``, ``controller``, ``blend``), and with
    ``policy.camera_at_decisions`` the env's ``camera_period`` becomes n (the camera renders, and the segmenter
    runs, only on the ticks a decision reads; the carry-over moves the centerline by odometry in between).
    ``env_cfg``: the env block (default ``cfg.env``), e.g. the eval env's. With n = 1 both come out unchanged and
    ``control_loop`` is None."""
    env = _plain(cfg.env if env_cfg is None else env_cfg)
    period = decision_period(cfg)
    at_decisions = V.check_bool("policy.camera_at_decisions", cfg.policy.get("camera_at_decisions", False))
    loop = None
    if period > 1:
        hold = V.check_choice("policy.decision_hold", cfg.policy.get("decision_hold", "residual"), HOLD_MODES)
        loop = {"decision_period": period, "decision_hold": hold, "controller": _plain(cfg.controller),
                "blend": _plain(cfg.blend)}
        if at_decisions:
            camera = env.get("camera_period", 1)
            if camera not in (1, period):
                raise V.ConfigError(f"env.camera_period={camera!r} with policy.camera_at_decisions=true: the camera "
                                    f"runs at the decisions (every {period} ticks, policy.decision_period); set "
                                    "policy.camera_at_decisions=false to keep env.camera_period")
            env["camera_period"] = period
    return env, _plain(cfg.perception), _plain(cfg.get("reward")), loop, memory_block(cfg)


def make_control_loop(block: Mapping, env) -> Transform:
    """``tr_forest.modules.ControlLoop`` of a ``control_loop`` block of :func:`env_blocks`: the controller and the
    blend of the policy's own ``controller`` and ``blend`` blocks, every ``decision_period`` ticks a decision."""
    from tr_forest.modules import ControlLoop

    block = _plain(block)
    controller = make_controller(block["controller"], env)
    blend = make_blend(block["blend"], controller)
    with V.config_block("policy", block):  # "policy.decision_period must be ..."
        return ControlLoop(controller, blend, block["decision_period"], hold=block.get("decision_hold", "residual"))


# ------------------------------------------------------------------------------------------------- policy
def make_controller(controller_cfg: Mapping, env) -> TensorDictModule:
    """``controller.name``: "pure_pursuit" (paper) or "naive_waypoint" (the "without Pure Pursuit" ablation)."""
    cfg = _plain(controller_cfg)
    name = cfg.get("name", "pure_pursuit")
    with V.config_block(f"controller.{name}", cfg.get(name)):  # "controller.pure_pursuit.<key> must be ..."
        return _make_controller(cfg, env)


def _make_controller(cfg: dict, env) -> TensorDictModule:
    from tr_forest.modules import NaiveWaypointController, PurePursuit

    name = cfg.get("name", "pure_pursuit")
    base = base_env(env)
    if name == "pure_pursuit":
        kw = dict(cfg.get("pure_pursuit", {}))
        if kw.get("use_proximity_regulation") or kw.get("use_obstacle_avoidance") or kw.get("use_arc_check"):
            kw["lidar_angles_rad"] = base.lidar_angles_rad.tolist()
        return PurePursuit(**kw)
    if name == "naive_waypoint":
        return NaiveWaypointController(**cfg.get("naive_waypoint", {}))
    raise V.ConfigError(f"controller.name must be 'pure_pursuit' or 'naive_waypoint', got {name!r}")


def make_blend(blend_cfg: Mapping, controller=None):
    """``ActionBlend`` of the ``blend`` block. It does not clip: a convex blend of two in-bounds commands is in
    bounds, and the env itself clips or refuses the rest (``env.action_out_of_range``). With ``blend.shield``
    true, the blend followed by ``ActionShield`` of ``controller`` (Pure Pursuit's arc check and back-off on the
    blended command), one module wherever the blend runs: in the policy chain and on every tick of the
    ``ControlLoop``. A missing ``shield`` key (a run from before it) is false. The shield runs the controller's
    own checks, so with a controller that has none (``naive_waypoint``, the "without Pure Pursuit" ablation) the
    blend is left as it is."""
    from tr_forest.modules import ActionBlend, ActionShield, PurePursuit

    cfg = _plain(blend_cfg)
    shield = cfg.pop("shield", False)
    with V.config_block("blend", cfg):  # "blend.mode must be ...", the key the user typed
        blend = ActionBlend(**cfg)
    if not V.check_bool("blend.shield", shield):
        return blend
    if controller is None:
        raise V.ConfigError("blend.shield=true needs the controller whose checks it applies (make_blend(cfg, "
                            "controller))")
    if not isinstance(controller, PurePursuit):
        return blend
    return TensorDictSequential(blend, ActionShield(controller))


def policy_is_trained(cfg) -> bool:
    """Whether ``policy.name`` names a policy that the recipe trains (SAC) rather than one that drives as built."""
    return cfg.policy.name == "sac"


POLICIES_DRIVING_ALONE = ("oracle", "gap_follower", "lidar_grid", "image_steering", "pixel_policy")


def make_actor(cfg, env, controller=None):
    """``policy.name``: "sac" (trained actor), "rule_based" (the "without SAC" ablation, nothing trained),
    "oracle" (`OraclePlanner`: privileged, plans around the true obstacles; the upper bound of every table),
    "gap_follower" (`GapFollower`: LiDAR and goal direction only), "lidar_grid" (`LidarGridPlanner`: LiDAR
    occupancy grid, A* and regulated pure pursuit, from LiDAR, odometry and the goal; the stand-in for
    reference [54]), "image_steering" (`ImageSteeringPolicy`: a CNN classifies the camera frame as left /
    straight / right, Giusti et al. 2016) or "pixel_policy" (`PixelPolicy`: a CNN maps frame, goal and
    velocity straight to (v, omega), trained by DAgger from the oracle; the paper's reference [25]). The last
    five drive alone (``POLICIES_DRIVING_ALONE``); the env's LiDAR angles, range and action bounds are passed by
    this factory.

    With ``network.controller_prior: true`` the SAC actor runs ``controller`` itself and centres its
    distribution on the controller's command (``tr_forest.modules.ControllerPriorNet``); pass the controller
    from ``make_controller`` then."""
    name = cfg.policy.name
    # errors name the block the user typed: network.<key> for SAC's actor, policy.<name>.<key> for the others
    prefix, block = ("network", cfg.network) if name == "sac" else (f"policy.{name}", cfg.policy.get(name))
    with V.config_block(prefix, _plain(block) if block is not None else None):
        return _make_actor(cfg, env, controller)


def _make_actor(cfg, env, controller):
    from tr_forest.modules import RuleBasedPolicy, make_sac_actor

    name = cfg.policy.name
    if name == "sac":
        prior = bool(cfg.network.get("controller_prior", False))
        if prior and controller is None:
            raise ValueError("network.controller_prior=true needs the controller: make_actor(cfg, env, controller)")
        return make_sac_actor(env.observation_spec, env.action_spec, hidden=list(cfg.network.hidden),
                              scale_lb=cfg.network.scale_lb, controller=controller if prior else None,
                              recurrent_hidden_size=recurrent_hidden_size(cfg))
    if name == "rule_based":
        base = base_env(env)
        return RuleBasedPolicy(lidar_angles_rad=base.lidar_angles_rad.tolist(), **_plain(cfg.policy.rule_based))
    if name == "oracle":
        from tr_forest.modules import OraclePlanner

        base = base_env(env)
        if len(base.map_specs) > 1:  # it plans on worlds it regenerates from one MapSpec
            raise ValueError(f"policy.name=oracle needs a single map family in env.map, got {cfg.env.map!r}")
        kw = {"omega_limit_rps": float(base.action_high[1]), **_plain(cfg.policy.get("oracle", {}))}
        return OraclePlanner(base.map_spec, **kw)
    if name == "gap_follower":
        from tr_forest.modules import GapFollower

        base = base_env(env)
        return GapFollower(lidar_angles_rad=base.lidar_angles_rad.tolist(),
                           max_linear_speed_mps=float(base.action_high[0]),
                           max_angular_speed_radps=float(base.action_high[1]),
                           **_plain(cfg.policy.get("gap_follower", {})))
    if name == "lidar_grid":
        from tr_forest.modules import LidarGridPlanner

        base = base_env(env)
        return LidarGridPlanner(lidar_angles_rad=base.lidar_angles_rad.tolist(),
                                lidar_max_range_m=float(base.lidar_max_range_m),
                                max_linear_speed_mps=float(base.action_high[0]),
                                max_angular_speed_radps=float(base.action_high[1]),
                                **_plain(cfg.policy.get("lidar_grid", {})))
    if name in ("image_steering", "pixel_policy"):
        return _make_camera_policy(cfg, env, name)
    raise ValueError(f"policy.name must be 'sac', 'rule_based', 'oracle', 'gap_follower', 'lidar_grid', "
                     f"'image_steering' or 'pixel_policy', got {name!r}")


# the camera policies that drive alone from a trained model.pt: (class name, the recipe that trains it)
_CAMERA_POLICIES = {"image_steering": ("ImageSteeringPolicy", "recipes/train_image_steering.py"),
                    "pixel_policy": ("PixelPolicy", "recipes/train_pixel_policy.py")}


def _make_camera_policy(cfg, env, name: str):
    """``ImageSteeringPolicy`` or ``PixelPolicy`` from ``policy.<name>.checkpoint``, with the env's action
    bounds."""
    import tr_forest.modules as M

    cls_name, recipe = _CAMERA_POLICIES[name]
    base = base_env(env)
    kw = _plain(cfg.policy.get(name, {}))
    if kw.get("checkpoint") is None:
        raise ValueError(f"policy.{name}.checkpoint must name a model ({recipe} writes model.pt; "
                         f"artifacts/{name}/model.pt is committed)")
    return getattr(M, cls_name).from_checkpoint(v_limits_mps=(float(base.action_low[0]), float(base.action_high[0])),
                                                omega_limit_rps=float(base.action_high[1]), **kw)


def make_policy_chain(actor, controller, blend) -> TensorDictSequential:
    """actor -> controller -> blend; the controller is left out when the actor already runs it (prior actor)."""
    from tr_forest.modules import make_policy

    return make_policy(actor, None if actor_runs_controller(actor) else controller, blend)


def make_policy_parts(cfg, env) -> tuple:
    """``(actor, policy)`` from the ``policy``, ``network``, ``controller`` and ``blend`` blocks: the actor is
    what SACLoss trains and checkpoints save, the policy is what collectors and evaluation run."""
    if cfg.policy.name in POLICIES_DRIVING_ALONE:  # they write `action` themselves: no controller, no blend
        policy = make_actor(cfg, env)
        return policy, policy
    controller = make_controller(cfg.controller, env)
    actor = make_actor(cfg, env, controller)
    return actor, make_policy_chain(actor, controller, make_blend(cfg.blend, controller))


# ------------------------------------------------------------------------------------------------- SAC
@dataclass
class SACParts:
    """What SAC trains with, beside the actor: the critic, the loss with its target updater, the optimiser and
    the replay buffer."""

    qnet: TensorDictModule
    loss: torch.nn.Module
    target_updater: object
    optimizer: torch.optim.Optimizer
    replay_buffer: object
    update: object  # update(batch, train_actor=True) -> losses: one gradient step (modules.make_sac_update)


def critic_layer_norm(cfg) -> bool:
    """``network.critic_layer_norm``: LayerNorm after each hidden Linear of both critics (``make_qvalue``'s
    ``layer_norm``); false for a config from before the key existed. A bool, else a ``ConfigError`` naming the key."""
    return V.check_bool("network.critic_layer_norm", cfg.network.get("critic_layer_norm", False))


def optim_n_step(cfg) -> int:
    """``optim.n_step``: rewards summed per stored transition (``tr_forest.training.n_step``); 1 (one-step TD, as
    before) for a config from before the key existed. An int >= 1, else a ``ConfigError`` naming the key."""
    from tr_forest.training.n_step import check_n_step

    return check_n_step(cfg.optim.get("n_step", 1))


def n_step_transitions(cfg):
    """A fresh ``n_step.NStepTransitions`` of ``optim.n_step`` and ``optim.gamma``, or None with ``n_step`` 1."""
    from tr_forest.training.n_step import NStepTransitions

    n = optim_n_step(cfg)
    return None if n == 1 else NStepTransitions(n, cfg.optim.gamma)


def make_sac_parts(cfg, env, actor) -> SACParts:
    """The ``network``, ``optim`` and ``replay_buffer`` blocks: twin soft Q-networks (reading ``pp_action`` too
    when the actor runs the controller; ``network.critic_layer_norm``: LayerNorm in their hidden layers),
    ``SACLoss`` + ``SoftUpdate``, three grouped Adams and a uniform replay buffer sampling ``optim.batch_size``
    transitions (a ``replay_buffer.scratch_dir`` path is relative to the directory the recipe was started in); the
    ``compile`` block and ``optim.adam_impl`` / ``optim.amp_dtype`` shape the update step."""
    import hydra

    from tr_forest.modules import (
        make_qvalue,
        make_replay_buffer,
        make_sac_loss,
        make_sac_optimizer,
        make_sac_update,
    )

    o = cfg.optim
    qnet = make_qvalue(env.observation_spec, env.action_spec, hidden=list(cfg.network.hidden),
                       observe_controller=actor_runs_controller(actor), layer_norm=critic_layer_norm(cfg))
    loss, updater = make_sac_loss(actor, qnet, env.action_spec, gamma=o.gamma, alpha_init=o.alpha_init,
                                  target_entropy=o.target_entropy, loss_function=o.loss_function, tau=o.tau)
    optimizer = make_sac_optimizer(loss, lr=o.lr, adam_impl=o.adam_impl)
    update = make_sac_update(loss, optimizer, updater, compile=cfg.compile.compile, compile_mode=cfg.compile.mode,
                             amp_dtype=o.amp_dtype, bc_weight=o.get("bc_weight", 0.0), action_spec=env.action_spec)
    scratch = cfg.replay_buffer.scratch_dir
    rb = make_replay_buffer(cfg.replay_buffer.size, o.batch_size,
                            hydra.utils.to_absolute_path(scratch) if scratch else None)
    return SACParts(qnet, loss, updater, optimizer, rb, update)


DEMONSTRATIONS_FILE = "demonstrations.pt"  # in the run directory: a resume reloads them instead of driving again


def demonstration_recipe(cfg) -> dict:
    """What the demonstrations depend on: the env, perception, controller, reward and decision-rate blocks, the
    ``demonstrations`` block and the seed. A cached file is reused only when its recipe is this one."""
    from omegaconf import OmegaConf

    plain = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    recipe = {k: plain.get(k) for k in ("env", "perception", "controller", "reward", "demonstrations", "seed")}
    recipe["policy"] = {k: plain["policy"].get(k) for k in ("decision_period", "decision_hold",
                                                             "camera_at_decisions")}
    return recipe


def make_demonstrations(cfg, actor, loss, cache: str | Path | None = None):
    """The ``demonstrations`` block: a replay buffer of ``frames`` transitions of Pure Pursuit alone on the
    training env's maps (``tr_forest.training.demonstrations``, stored with the keys ``loss`` reads and the controller's
    command on next states), or None with ``frames`` 0 or no block (runs from before it existed). ``cache``: a
    :func:`save_demonstrations` file whose transitions are used when its recipe (:func:`demonstration_recipe`) is
    this config's (a resumed run: the same transitions, without the minutes of driving them again); otherwise they
    are driven. The buffer's ``transitions`` attribute holds the one-step transitions (what the cache keeps); with
    ``optim.n_step`` > 1 the buffer holds their n-step transitions, as many (each episode's windows end with it,
    and the last ones with the drive)."""
    from tr_forest.io import load_torch
    from tr_forest.modules import make_replay_buffer, store_next_commands, write_recurrent_states
    from tr_forest.training.demonstrations import (
        DEMO_SEED_OFFSET,
        check_demonstrations,
        collect_demonstrations,
    )

    block = _plain(cfg.get("demonstrations") or {})
    frames, _ = check_demonstrations(block.get("frames", 0), block.get("fraction", 0.5))
    if frames == 0:
        return None
    saved = load_torch(cache, what="demonstrations") if cache is not None and Path(cache).is_file() else None
    if saved is not None and saved.get("recipe") == demonstration_recipe(cfg):
        from tensordict import TensorDict

        data = TensorDict.from_dict(saved["transitions"], batch_dims=1)
    else:
        env = make_env(*env_blocks(cfg))  # at the decision rate SAC trains at
        # minutes with a learned segmenter and nothing else on screen: say what it is doing
        print(f"demonstrations: {cfg.controller.name} drives {frames} decisions for the replay buffer "
              "(saved with the run; a resume reuses them)", flush=True)
        started = time.monotonic()
        try:
            data = collect_demonstrations(env, make_controller(cfg.controller, env), frames,
                                          cfg.seed + DEMO_SEED_OFFSET)
        finally:
            env.close()
        print(f"demonstrations: {frames} decisions in {time.monotonic() - started:.0f} s", flush=True)
        write_recurrent_states(actor, data)  # a recurrent actor's states, as if it had ridden along
        stored = store_next_commands(actor, data)
        data = data.select(*loss.in_keys, *stored)
    rb = make_replay_buffer(frames, cfg.optim.batch_size)
    windows = n_step_transitions(cfg)
    if windows is None:
        rb.extend(data)
    else:
        from tr_forest.training.n_step import STEPS_KEY

        rb.extend(windows.transitions(data).select(*data.keys(True, True), STEPS_KEY))
    rb.transitions = data
    return rb


def save_demonstrations(learner, cfg, run_dir: str | Path) -> Path | None:
    """Write the learner's demonstrations to ``run_dir``/``DEMONSTRATIONS_FILE`` once (None: it has none, or the
    file is there), for :func:`make_demonstrations` to reload on a resume."""
    from tr_forest.io import save_torch

    demos = getattr(learner, "demonstrations", None)
    path = Path(run_dir) / DEMONSTRATIONS_FILE
    if demos is None or path.is_file():
        return None
    return save_torch({"recipe": demonstration_recipe(cfg), "transitions": demos.transitions.to_dict()}, path)


def make_learner(cfg, env, actor, demonstrations_cache: str | Path | None = None):
    """What SAC learns with (``tr_forest.training.learner.SACLearner``): :func:`make_sac_parts` of ``actor``, its
    gradient steps on replay-buffer batches, or on batches mixed with :func:`make_demonstrations` (a
    ``demonstrations.fraction`` of each, ``demonstrations.mixed_batch``; reloaded from ``demonstrations_cache``
    when it holds them, see there), ``optim.utd_ratio`` steps per frame on ``optim.n_step``-step transitions
    (:func:`n_step_transitions`; the demonstrations' too), the actor's from
    ``optim.actor_delay_frames`` on. The learner's ``demonstrations`` is that buffer (or None)."""
    from tr_forest.training.demonstrations import mixed_batch
    from tr_forest.training.learner import SACLearner

    sac = make_sac_parts(cfg, env, actor)
    demos = make_demonstrations(cfg, actor, sac.loss, demonstrations_cache)  # None with demonstrations.frames 0
    sample = None if demos is None else functools.partial(mixed_batch, sac.replay_buffer, demos,
                                                          cfg.optim.batch_size, cfg.demonstrations.fraction)
    learner = SACLearner(actor, sac, sample, utd_ratio=cfg.optim.utd_ratio,
                         actor_delay_frames=cfg.optim.actor_delay_frames, n_step=n_step_transitions(cfg))
    learner.demonstrations = demos
    return learner


# ------------------------------------------------------------------------------------------------- logging
def make_logger(logger_cfg, exp_name: str, config: dict, run_id: str | None = None):
    """wandb (offline by default), CSV, or None (backend ""). ``run_id``: the wandb run's id, kept in the run
    directory (``tr_forest.training.checkpointing.wandb_run_id``), so a resumed run logs to the same wandb run
    (``resume="allow"``: the run is created when it does not exist yet)."""
    from torchrl.record.loggers import CSVLogger, get_logger

    backend = logger_cfg.backend
    if not backend:
        return None
    if backend == "csv":
        return CSVLogger(exp_name=exp_name, log_dir=logger_cfg.log_dir)
    if backend == "wandb":
        os.environ.setdefault("WANDB_MODE", logger_cfg.mode)
        return get_logger("wandb", logger_name=logger_cfg.log_dir, experiment_name=exp_name,
                          wandb_kwargs={"mode": logger_cfg.mode, "project": logger_cfg.project,
                                        "group": logger_cfg.group, "config": config, "id": run_id,
                                        "resume": "allow"})
    raise ValueError(f"logger.backend must be 'wandb', 'csv' or '' (none), got {backend!r}")


def finish_logger(logger) -> None:
    """End the logger's run (wandb uploads or closes its offline run); nothing for the CSV logger or None."""
    if logger is not None and hasattr(logger, "experiment") and hasattr(logger.experiment, "finish"):
        logger.experiment.finish()


# ------------------------------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: str | Path, **state) -> None:
    """Atomic save (``tr_forest.io``): a crash mid-write never leaves a truncated ``last.pt``. ``state`` holds
    tensors, numbers, strings, lists and dicts only, so it loads with ``weights_only=True``."""
    save_torch(state, path)


def load_checkpoint(path: str | Path) -> dict:
    """``torch.load(weights_only=True)``: a foreign file cannot run code. Errors name the file."""
    return load_torch(path, "checkpoint")


# ------------------------------------------------------------------------------------------------- config checks
def validate_run_config(cfg) -> None:
    """The numbers of a recipe config that nothing else checks before envs are built (collector, optimiser,
    replay buffer, checkpoint and logger cadence). Errors name the key, the value and what is allowed. The
    ``env`` block is checked by ``ForestTrailEnv`` itself, the first thing the recipes build."""
    c = cfg.collector
    V.check_int("seed", cfg.seed, low=0)
    V.check_int("threads", cfg.threads, low=1)
    V.check_int("collector.total_frames", c.total_frames, low=1)
    V.check_int("collector.frames_per_batch", c.frames_per_batch, low=1)
    V.check_int("collector.init_random_frames", c.init_random_frames, low=0)
    V.check_int("collector.num_workers", c.num_workers, low=1)
    check_frame_counts(c.total_frames, c.frames_per_batch)
    V.check_choice("collector.mode", c.mode, COLLECTOR_MODES)
    check_backend(_plain(c))  # collector.backend and its ray block
    o = cfg.optim
    V.check_int("optim.actor_delay_frames", o.actor_delay_frames, low=0)
    V.check_int("optim.batch_size", o.batch_size, low=1)
    V.check_float("optim.utd_ratio", o.utd_ratio, 0.0, low_open=True)
    optim_n_step(cfg)  # optim.n_step: an int >= 1
    V.check_float("optim.lr", o.lr, 0.0, low_open=True)
    V.check_int("replay_buffer.size", cfg.replay_buffer.size, low=1)
    recurrent_hidden_size(cfg)  # network.recurrent.hidden_size: an int >= 0 (or null)
    critic_layer_norm(cfg)  # network.critic_layer_norm: a bool
    if cfg.get("demonstrations") is not None:
        from tr_forest.training.demonstrations import check_demonstrations

        check_demonstrations(cfg.demonstrations.frames, cfg.demonstrations.fraction)
    k = cfg.checkpoint
    V.check_int("checkpoint.every_frames", k.every_frames, low=1)
    for key in ("resume", "overwrite", "save_replay_buffer", "actor_snapshots"):
        V.check_bool(f"checkpoint.{key}", k[key])
    V.check_bool("logger.video", cfg.logger.video)
    V.check_int("logger.eval_every_frames", cfg.logger.eval_every_frames, low=1)
    V.check_int("logger.eval_episodes", cfg.logger.eval_episodes, low=1)


def recipe_blocks(overrides: list[str] | tuple = ()) -> dict:
    """The ``env``, ``perception`` and ``reward`` blocks of the recipes' config (``configs/train_sac.yaml`` with
    dotlist ``overrides``), plain and resolved: what the recipes' robot senses and is rewarded by."""
    cfg = OmegaConf.to_container(compose_config("train_sac", overrides), resolve=True)
    return {block: cfg[block] for block in ("env", "perception", "reward")}


def make_recipe_env(map: str = "A", overrides: list[str] | tuple = ()) -> TransformedEnv:
    """The recipes' env on ``map``: ``ForestTrailEnv`` with the recipes' env block, the perception chain of their
    ``perception`` block (fork rule, carry-over trail memory) and their reward, as :func:`make_env` builds it
    for training and evaluation. ``overrides`` are train_sac.yaml dotlist keys, e.g.
    ``["perception.segmenter=maskrcnn", "env.map_seeds=[100000]"]``."""
    blocks = recipe_blocks([f"env.map={map}", *overrides])
    return make_env(blocks["env"], blocks["perception"], blocks["reward"])
