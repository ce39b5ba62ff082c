"""Factories the recipes call, one concern each (TorchRL sota-implementations style, but importable and tested).

Each takes the matching block of ``configs/train_sac.yaml`` (an OmegaConf node or a plain dict) and returns one
part: env, segmenter, policy pieces, collector, logger, checkpoint I/O.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from pathlib import Path

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import Compose, InitTracker, RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType

from tr_forest.envs import ForestTrailEnv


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
    """``perception.segmenter``: "gt" (simulator oracle), "hsv" (colour thresholds), "maskrcnn" (trained model);
    the options of each sit under the block of the same name (``perception.hsv``, ``perception.maskrcnn``)."""
    from tr_forest.segmenters import GroundTruthSegmenter, HSVSegmenter

    cfg = _plain(perception_cfg)
    name = cfg.get("segmenter", "gt")
    if name == "gt":
        return GroundTruthSegmenter()
    if name == "hsv":
        return HSVSegmenter(**cfg.get("hsv", {}))
    if name == "maskrcnn":
        from tr_forest.segmenters.maskrcnn import MaskRCNNSegmenter

        kw = dict(cfg.get("maskrcnn", {}))
        if "model" not in kw:
            raise ValueError("perception.maskrcnn.model must name a checkpoint (recipes/train_segmenter.py best.pt)")
        path = kw.pop("model")
        return MaskRCNNSegmenter.from_checkpoint(path, **kw)
    raise ValueError(f"perception.segmenter must be 'gt', 'hsv' or 'maskrcnn', got {name!r}")


def make_env(env_cfg: Mapping, perception_cfg: Mapping, reward_cfg: Mapping | None = None) -> TransformedEnv:
    """ForestTrailEnv + the perception chain (segmentation → centerline → carry-over → features → reward) +
    episode bookkeeping (InitTracker, RewardSum → ``episode_reward``).

    ``perception_cfg``: ``segmenter`` ("gt" | "hsv" | "maskrcnn") with its options under the block of that
    name, and ``centerline``, ``carry_over`` (bool), ``carry_over_kwargs``, ``features`` blocks of keyword
    arguments of the matching transforms."""
    from tr_forest.transforms import make_perception_chain

    torch.set_num_threads(1)
    base = ForestTrailEnv(**_plain(env_cfg))
    pcfg = _plain(perception_cfg)
    chain = make_perception_chain(
        make_segmenter(pcfg),
        camera=base.camera,
        centerline_kwargs=pcfg.get("centerline", {}),
        carry_over=pcfg.get("carry_over", True),
        carry_over_kwargs=pcfg.get("carry_over_kwargs", {}),
        fork=pcfg.get("fork", True),
        fork_kwargs=pcfg.get("fork_kwargs", {}),
        features_kwargs=pcfg.get("features", {}),
        reward_kwargs=_plain(reward_cfg),
    )
    return TransformedEnv(base, Compose(InitTracker(), *chain, RewardSum()))


def env_factory(env_cfg: Mapping, perception_cfg: Mapping, reward_cfg: Mapping | None = None):
    """A picklable zero-argument constructor, for collector workers (spawn start method)."""
    return functools.partial(make_env, _plain(env_cfg), _plain(perception_cfg), _plain(reward_cfg))


# ------------------------------------------------------------------------------------------------- policy
def make_controller(controller_cfg: Mapping, env) -> TensorDictModule:
    """``controller.name``: "pure_pursuit" (paper) or "naive_waypoint" (the "without Pure Pursuit" ablation)."""
    from tr_forest.modules import NaiveWaypointController, PurePursuit

    cfg = _plain(controller_cfg)
    name = cfg.get("name", "pure_pursuit")
    base = getattr(env, "base_env", env)
    if name == "pure_pursuit":
        kw = dict(cfg.get("pure_pursuit", {}))
        if kw.get("use_proximity_regulation"):
            kw["lidar_angles_rad"] = base.lidar_angles_rad.tolist()
        return PurePursuit(**kw)
    if name == "naive_waypoint":
        return NaiveWaypointController(**cfg.get("naive_waypoint", {}))
    raise ValueError(f"controller.name must be 'pure_pursuit' or 'naive_waypoint', got {name!r}")


def make_blend(blend_cfg: Mapping, env):
    from tr_forest.modules import ActionBlend

    kw = dict(_plain(blend_cfg))
    clip = kw.pop("clip_to_action_spec", False)
    return ActionBlend(**kw, action_spec=env.action_spec if clip else None)


def make_actor(cfg, env, controller=None):
    """``policy.name``: "sac" (trained actor) or "rule_based" (the "without SAC" ablation, nothing trained).

    With ``network.controller_prior: true`` the SAC actor runs ``controller`` itself and centres its
    distribution on the controller's command (``tr_forest.modules.ControllerPriorNet``); pass the controller
    from ``make_controller`` then."""
    from tr_forest.modules import RuleBasedPolicy, make_sac_actor

    name = cfg.policy.name
    if name == "sac":
        prior = bool(cfg.network.get("controller_prior", False))
        if prior and controller is None:
            raise ValueError("network.controller_prior=true needs the controller: make_actor(cfg, env, controller)")
        return make_sac_actor(env.observation_spec, env.action_spec, hidden=list(cfg.network.hidden),
                              scale_lb=cfg.network.scale_lb, controller=controller if prior else None)
    if name == "rule_based":
        base = getattr(env, "base_env", env)
        return RuleBasedPolicy(lidar_angles_rad=base.lidar_angles_rad.tolist(), **_plain(cfg.policy.rule_based))
    raise ValueError(f"policy.name must be 'sac' or 'rule_based', got {name!r}")


def make_policy_chain(actor, controller, blend) -> TensorDictSequential:
    """actor -> controller -> blend; the controller is left out when the actor already runs it (prior actor)."""
    from tr_forest.modules import make_policy

    return make_policy(actor, None if "pp_action" in actor.out_keys else controller, blend)


def make_policy_parts(cfg, env) -> tuple:
    """``(actor, policy)`` from the ``policy``, ``network``, ``controller`` and ``blend`` blocks: the actor is
    what SACLoss trains and checkpoints save, the policy is what collectors and evaluation run."""
    controller = make_controller(cfg.controller, env)
    actor = make_actor(cfg, env, controller)
    return actor, make_policy_chain(actor, controller, make_blend(cfg.blend, env))


# ------------------------------------------------------------------------------------------------- collector
def make_collector(cfg, policy, make_train_env) -> Collector | MultiSyncCollector:
    """One env in-process, or a MultiSyncCollector over ``collector.num_workers`` spawned workers."""
    c = cfg.collector
    common = dict(frames_per_batch=c.frames_per_batch, total_frames=c.total_frames,
                  init_random_frames=c.init_random_frames, exploration_type=ExplorationType.RANDOM,
                  device=c.device)
    if c.num_workers > 1:
        return MultiSyncCollector([make_train_env] * c.num_workers, policy, **common)
    return Collector(make_train_env(), policy, **common)


# ------------------------------------------------------------------------------------------------- logging
def make_logger(logger_cfg, exp_name: str, config: dict):
    """wandb (offline by default), CSV, or None (backend "")."""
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
                                        "group": logger_cfg.group, "config": config})
    raise ValueError(f"logger.backend must be 'wandb', 'csv' or '' (none), got {backend!r}")


# ------------------------------------------------------------------------------------------------- checkpoints
def save_checkpoint(path: str | Path, **state) -> None:
    """Atomic save: a crash mid-write never leaves a truncated ``last.pt``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist (checkpoint.resume=true needs it)")
    try:
        return torch.load(path, map_location="cpu", weights_only=False)
    except Exception as err:
        raise RuntimeError(f"checkpoint {path} is unreadable or corrupt: {err}") from err
