"""Versions of a training run's config and the numbered migrations between them.

A run's ``config.yaml`` carries ``config_version`` (``configs/train_sac.yaml`` sets it to :data:`CONFIG_VERSION`).
:func:`migrate` brings an older config to today's keys so that its checkpoint drives as it was trained:
migration ``n`` turns a version ``n`` config into a version ``n + 1`` one. A config without ``config_version``
was written before versions existed and starts at 0. Every migration only fills in or converts what its version
lacks, so a config whose version is unknown (0) but that already has some newer keys keeps them.

| version | what changed in train_sac's config | a run from before reads as |
|---|---|---|
| 1 | ``network.controller_prior`` (the residual actor) | ``false``: the paper's plain actor |
| 2 | ``blend.clip_to_action_spec`` deleted | the key dropped: a blend of two in-bounds commands needs no clip |
| 3 | ``perception.carry_over`` a block of keyword arguments (was true/false plus ``carry_over_kwargs``) | the block, or null for false; without ``smoothing_gain``, the class default then, 0.4 |
| 4 | Pure Pursuit's LiDAR obstacle avoidance (``use_obstacle_avoidance``, ``avoid_behind_m``, ``avoid_best_effort``, ``avoid_speed_mps``) | avoidance off, and the class defaults of then: 0.3, false, null |
| 5 | Pure Pursuit's arc check (``use_arc_check``) | off |
| 6 | the arc check's best effort (``arc_best_effort``) and its margin in the YAML (``arc_margin_m``) | off: with no arc clear, the commanded one; the class default of then, 0.05 m |
| 7 | the stuck recovery (``perception.recovery``: back off when the wheels slip on the spot) | null: no recovery |
| 8 | SAC's decision rate (``policy.decision_period``, ``tr_forest.modules.ControlLoop``; default 2) | 1: SAC decided on every control tick |
| 9 | the shield after the blend (``blend.shield``, ``tr_forest.modules.ActionShield``; default true) | false: the plain blend |
"""

from __future__ import annotations

from collections.abc import Callable

from omegaconf import DictConfig, OmegaConf

from tr_forest.validation import ConfigError

CONFIG_VERSION = 9


def _v0_controller_prior(cfg: DictConfig) -> None:
    if "network" in cfg and "controller_prior" not in cfg.network:
        cfg.network.controller_prior = False


def _v1_drop_blend_clip(cfg: DictConfig) -> None:
    if "blend" in cfg and "clip_to_action_spec" in cfg.blend:
        cfg.blend.pop("clip_to_action_spec")


def _v2_carry_over_block(cfg: DictConfig) -> None:
    perception = cfg.get("perception")
    if perception is None:
        return
    if isinstance(perception.get("carry_over"), bool):
        kwargs = perception.pop("carry_over_kwargs", None) or {}
        perception.carry_over = OmegaConf.create(dict(kwargs)) if perception.carry_over else None
    if perception.get("carry_over") is not None and "smoothing_gain" not in perception.carry_over:
        # the class default of then; merging the run's {} onto today's block would keep today's 0.1
        perception.carry_over.smoothing_gain = 0.4


def _pure_pursuit(cfg: DictConfig) -> DictConfig | None:
    return cfg.get("controller", {}).get("pure_pursuit")


def _pure_pursuit_ran_with(cfg: DictConfig, **ran_with) -> None:
    """Pure Pursuit's keys the run's config lacks, at the values the run drove with."""
    pure_pursuit = _pure_pursuit(cfg)
    if pure_pursuit is None:
        return
    for key, value in ran_with.items():
        if key not in pure_pursuit:
            pure_pursuit[key] = value


def _v3_obstacle_avoidance(cfg: DictConfig) -> None:
    _pure_pursuit_ran_with(cfg, use_obstacle_avoidance=False, avoid_behind_m=0.3, avoid_best_effort=False,
                           avoid_speed_mps=None)


def _v4_arc_check(cfg: DictConfig) -> None:
    _pure_pursuit_ran_with(cfg, use_arc_check=False)


def _v5_arc_best_effort(cfg: DictConfig) -> None:
    _pure_pursuit_ran_with(cfg, arc_best_effort=False, arc_margin_m=0.05)


def _v6_stuck_recovery(cfg: DictConfig) -> None:
    perception = cfg.get("perception")
    if perception is not None and "recovery" not in perception:
        perception.recovery = None  # merged onto today's recipe, a missing block would read as today's {} (on)


def _v7_decision_period(cfg: DictConfig) -> None:
    # the run decided every tick; merged onto today's policy block, a missing key would read today's 2
    if "decision_period" not in cfg.get("policy", {}):
        OmegaConf.update(cfg, "policy.decision_period", 1, force_add=True)


def _v8_blend_shield(cfg: DictConfig) -> None:
    # the run drove the plain blend; merged onto today's blend block, a missing key would read today's true
    if "blend" in cfg and "shield" not in cfg.blend:
        cfg.blend.shield = False


# MIGRATIONS[n] turns a version-n config into a version n + 1 one
MIGRATIONS: tuple[Callable[[DictConfig], None], ...] = (
    _v0_controller_prior, _v1_drop_blend_clip, _v2_carry_over_block, _v3_obstacle_avoidance, _v4_arc_check,
    _v5_arc_best_effort, _v6_stuck_recovery, _v7_decision_period, _v8_blend_shield,
)
assert len(MIGRATIONS) == CONFIG_VERSION


def config_version(cfg: DictConfig) -> int:
    """The version ``cfg`` was written at: its ``config_version``, 0 without one. A version newer than this
    release knows, or one that is not a non-negative int, is a ConfigError."""
    version = cfg.get("config_version", 0)
    if not isinstance(version, int) or isinstance(version, bool) or version < 0:
        raise ConfigError(f"config_version must be an int >= 0, got {version!r}")
    if version > CONFIG_VERSION:
        raise ConfigError(f"config_version {version} is newer than this tr-forest reads (up to {CONFIG_VERSION}): "
                          "upgrade tr-forest to use this run")
    return version


def migrate(cfg: DictConfig) -> DictConfig:
    """``cfg`` (changed in place and returned) at :data:`CONFIG_VERSION`: the migrations from its version on, in
    order, then ``config_version`` set."""
    for step in MIGRATIONS[config_version(cfg):]:
        step(cfg)
    cfg.config_version = CONFIG_VERSION
    return cfg
