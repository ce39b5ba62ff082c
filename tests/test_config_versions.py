"""Numbered migrations of a run's config: each turns version n into n + 1, an unversioned config is version 0,
a newer one is refused, and today's train_sac.yaml is at CONFIG_VERSION."""

import pytest
from omegaconf import OmegaConf

from tr_forest.training.config_versions import CONFIG_VERSION, MIGRATIONS, config_version, migrate
from tr_forest.training.factories import compose_config
from tr_forest.validation import ConfigError

# a run's config as written before config_version existed, with every key a migration handles at its oldest
OLDEST = {
    "network": {"hidden": [256, 256]},
    "blend": {"mode": "confidence", "clip_to_action_spec": True},
    "perception": {"carry_over": True, "carry_over_kwargs": {"max_age_steps": 5}},
    "controller": {"pure_pursuit": {"lookahead_m": 1.2}},
}


def test_an_unversioned_config_is_migrated_to_how_its_run_drove():
    cfg = migrate(OmegaConf.create(OLDEST))
    assert cfg.config_version == CONFIG_VERSION == len(MIGRATIONS)
    assert cfg.network.controller_prior is False
    assert "clip_to_action_spec" not in cfg.blend
    assert OmegaConf.to_container(cfg.perception) == {"carry_over": {"max_age_steps": 5, "smoothing_gain": 0.4},
                                                      "recovery": None}
    assert OmegaConf.to_container(cfg.controller.pure_pursuit) == {
        "lookahead_m": 1.2, "use_obstacle_avoidance": False, "avoid_behind_m": 0.3, "avoid_best_effort": False,
        "avoid_speed_mps": None, "use_arc_check": False, "arc_best_effort": False, "arc_margin_m": 0.05}


def test_each_migration_changes_only_what_its_version_lacks():
    v2 = OmegaConf.create({"config_version": 2, "perception": {"carry_over": False},
                           "network": {}, "controller": {"pure_pursuit": {"use_obstacle_avoidance": True}}})
    cfg = migrate(v2)
    assert "controller_prior" not in cfg.network  # migration 0 is for versions below 1: not run
    assert cfg.perception.carry_over is None  # migration 2: false became null
    pp = cfg.controller.pure_pursuit
    assert pp.use_obstacle_avoidance is True and pp.avoid_behind_m == 0.3 and pp.use_arc_check is False
    assert cfg.perception.recovery is None  # migration 6: the run drove without the stuck recovery
    v6 = OmegaConf.create({"config_version": 6, "perception": {"recovery": {"backoff_steps": 8}}})
    assert migrate(v6).perception.recovery.backoff_steps == 8  # a block it already has is kept
    current = OmegaConf.create({"config_version": CONFIG_VERSION, "controller": {"pure_pursuit": {}}})
    assert OmegaConf.to_container(migrate(current)) == {"config_version": CONFIG_VERSION,
                                                        "controller": {"pure_pursuit": {}}}


def test_a_newer_or_malformed_version_is_refused():
    with pytest.raises(ConfigError, match=rf"^config_version {CONFIG_VERSION + 1} is newer than this tr-forest"):
        migrate(OmegaConf.create({"config_version": CONFIG_VERSION + 1}))
    with pytest.raises(ConfigError, match=r"^config_version must be an int >= 0, got -1$"):
        config_version(OmegaConf.create({"config_version": -1}))


def test_the_recipe_config_is_at_the_current_version():
    assert compose_config("train_sac").config_version == CONFIG_VERSION


def test_a_run_from_before_the_decision_rate_decided_every_tick():
    """Migration 7: a version-7 run trained with SAC deciding on every control tick; merged onto today's policy
    block (decision_period 2) it must still read 1, and a checkpoint then evaluates at the rate it trained at."""
    from tr_forest.training.factories import decision_period

    v7 = OmegaConf.create({"config_version": 7, "policy": {"name": "sac"}})
    assert migrate(v7).policy.decision_period == 1
    assert OmegaConf.to_container(migrate(OmegaConf.create({"config_version": 7}))) == {
        "config_version": CONFIG_VERSION, "policy": {"decision_period": 1}}  # no policy block: one is made
    kept = OmegaConf.create({"config_version": 7, "policy": {"decision_period": 3}})
    assert migrate(kept).policy.decision_period == 3  # only what the version lacks
    today = compose_config("train_sac")
    assert today.policy.decision_period == 2 and decision_period(today) == 2
    assert migrate(OmegaConf.create({"config_version": CONFIG_VERSION, "policy": {}})).policy == {}


def test_a_version_7_checkpoint_evaluates_at_10_hz(tmp_path):
    from tr_forest.training.factories import decision_period, env_blocks
    from tr_forest.training.trained_policy import with_training_config

    old = OmegaConf.to_container(compose_config("train_sac"), resolve=False)
    old["config_version"] = 7
    del old["policy"]["decision_period"], old["policy"]["camera_at_decisions"]
    (tmp_path / "config.yaml").write_text(OmegaConf.to_yaml(OmegaConf.create(old)))
    cfg = with_training_config(compose_config("train_sac"), tmp_path / "config.yaml")
    assert decision_period(cfg) == 1
    env, _, _, loop, _ = env_blocks(cfg)
    assert loop is None and env["camera_period"] == 1


def test_a_version_8_run_drives_the_plain_blend_and_today_has_the_shield():
    """Migration 8: a run from before ``blend.shield`` drove the plain blend; merged onto today's blend block
    (shield true) it must still read false."""
    assert migrate(OmegaConf.create({"config_version": 8, "blend": {"mode": "confidence"}})).blend.shield is False
    assert migrate(OmegaConf.create({"config_version": 8, "blend": {"shield": True}})).blend.shield is True
    assert "blend" not in migrate(OmegaConf.create({"config_version": 8}))  # no blend block: none is made
    assert compose_config("train_sac").blend.shield is True
