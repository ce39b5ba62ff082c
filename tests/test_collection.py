"""tr_forest.training.collection: the async collector's worker takes the learner's weights only at batch boundaries (a
fixed one-batch lag), never the learner's live parameters; bad modes are refused."""

import copy

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.training import factories as F
from tr_forest.training.collection import StagedWeightsAsyncCollector, TrainingBatches


def _policy_and_env_factory():
    cfg = F.compose_config("train_sac", ["env.map_seeds=[3]", "env.max_episode_s=30.0"])
    make_env = F.env_factory(cfg.env, cfg.perception, cfg.reward)
    env = make_env()
    actor, policy = F.make_policy_parts(cfg, env)
    policy(env.fake_tensordict())
    env.close()
    return cfg, actor, policy, make_env


def _replay(policy, batch):
    """The deterministic sac_action ``policy`` gives on ``batch``'s observations."""
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        return policy(batch.exclude("action", "sac_action", "pp_action", "next").clone())["sac_action"]


def test_async_worker_takes_weights_at_batch_boundaries_one_batch_behind():
    torch.manual_seed(0)
    cfg, actor, policy, make_env = _policy_and_env_factory()
    with torch.no_grad():  # a non-trivial residual: the zero-initialised last layer would hide weight changes
        for p in actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    before = copy.deepcopy(policy)
    collector = StagedWeightsAsyncCollector([make_env], copy.deepcopy(policy), frames_per_batch=20, total_frames=60,
                                            update_at_each_batch=True, exploration_type=ExplorationType.DETERMINISTIC)
    try:
        collector.set_seed(1)
        batches = iter(collector)
        first = next(batches)
        with torch.no_grad():  # the learner's update phase on the first batch
            for p in actor.parameters():
                p.add_(0.5 * torch.randn_like(p))
        assert not next(actor.parameters()).is_shared()  # the worker never reads the learner's live parameters
        collector.stage_policy_weights(policy)
        second, third = next(batches), next(batches)
    finally:
        collector.shutdown()
    # the second batch was in flight during the update: old weights; the third has the staged ones
    for batch, weights in ((first, before), (second, before), (third, policy)):
        torch.testing.assert_close(batch["sac_action"], _replay(weights, batch), rtol=1e-4, atol=1e-4)
    assert (_replay(policy, second) - second["sac_action"]).abs().max() > 1e-2  # the update did change actions


def test_collector_mode_is_checked():
    cfg = OmegaConf.create({"seed": 0, "collector": {"mode": "overlap", "total_frames": 10}})
    with pytest.raises(ValueError, match="collector.mode must be one of"):
        TrainingBatches(cfg, None, None, frames=0)
