"""The recipe factories build working parts from configs/train_sac.yaml (composed by Hydra, as the recipes do)."""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs.utils import check_env_specs

from tr_forest.training import factories as F

CONFIGS = str(Path(__file__).resolve().parents[1] / "configs")


def config(*overrides):
    with initialize_config_dir(config_dir=CONFIGS, version_base=None):
        return compose(config_name="train_sac", overrides=["env.map_seeds=3", *overrides])


@pytest.mark.parametrize("segmenter", ["gt", "hsv"])
def test_env_and_policy_from_config(segmenter):
    cfg = config(f"perception.segmenter={segmenter}")
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    check_env_specs(env, seed=0)
    _, policy = F.make_policy_parts(cfg, env)
    td = env.rollout(4, policy)
    assert td["next", "observation"].shape == (4, 33)
    lam = td["blend_lambda"]
    expected = lam * td["sac_action"] + (1 - lam) * td["pp_action"]
    assert torch.allclose(td["action"], expected, atol=1e-6)
    assert torch.isfinite(td["next", "reward"]).all()
    env.close()


def test_ablations_are_config_overrides():
    from tr_forest.modules import ActionBlend, NaiveWaypointController, RuleBasedPolicy
    from tr_forest.segmenters import HSVSegmenter
    from tr_forest.transforms import CenterlineCarryOver

    cfg = config("policy.name=rule_based", "controller.name=naive_waypoint", "perception.segmenter=hsv",
                 "perception.carry_over=null")
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    transforms = list(env.transform)
    assert isinstance(transforms[2].segmenter, HSVSegmenter)  # after InitTracker, StepCounter
    assert not any(isinstance(t, CenterlineCarryOver) for t in transforms)
    actor, policy = F.make_policy_parts(cfg, env)
    assert [type(m) for m in policy.module] == [RuleBasedPolicy, NaiveWaypointController, ActionBlend]
    assert not F.policy_is_trained(cfg)
    td = env.rollout(3, policy)
    assert td["action"].abs().max() <= 2.0
    env.close()
    full = config()
    assert F.policy_is_trained(full) and full.controller.name == "pure_pursuit" and full.perception.segmenter == "gt"
    with pytest.raises(ValueError, match="perception.segmenter"):
        F.make_segmenter({"segmenter": "sobel"})
    with pytest.raises(FileNotFoundError):
        F.load_checkpoint("/nonexistent/last.pt")


def test_controller_prior_policy_from_config_runs_pure_pursuit_once():
    cfg = config("network.controller_prior=true", "network.hidden=[32]")
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    _, policy = F.make_policy_parts(cfg, env)
    assert [type(m).__name__ for m in policy.module] == ["ProbabilisticActor", "TensorDictSequential"]
    assert [type(m).__name__ for m in policy.module[-1].module] == ["ActionBlend", "ActionShield"]  # blend.shield
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    with set_exploration_type(ExplorationType.DETERMINISTIC):
        td = env.rollout(4, policy)
    # Untrained residual: the deterministic SAC command is Pure Pursuit's, so the blend is too.
    assert torch.allclose(td["sac_action"], td["pp_action"], atol=1e-4)
    assert torch.allclose(td["action"], td["pp_action"], atol=1e-4)
    with pytest.raises(ValueError, match="controller_prior"):
        F.make_actor(cfg, env)
    env.close()


def test_paper_literal_actor_is_an_override():
    cfg = config("network.controller_prior=false", "network.hidden=[32]", "blend.mode=static")
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    actor, policy = F.make_policy_parts(cfg, env)
    assert actor.in_keys == ["observation"]
    assert [type(m).__name__ for m in policy.module] == ["ProbabilisticActor", "PurePursuit", "TensorDictSequential"]
    assert [type(m).__name__ for m in policy.module[-1].module] == ["ActionBlend", "ActionShield"]  # blend.shield
    env.close()
