"""The whole perception chain inside TransformedEnv on ForestTrailEnv: specs on every map, batched envs with partial
resets, stale camera frames, and the ablation switches."""

from __future__ import annotations

import functools

import pytest
import torch
from torchrl.envs import Compose, InitTracker, RewardSum, SerialEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from tr_forest.segmenters import GroundTruthSegmenter, HSVSegmenter
from tr_forest.transforms import (
    CenterlineCarryOver,
    ForkChoice,
    TrailCenterline,
    TrailFeatures,
    TrailReward,
    TrailSegmentation,
    make_perception_chain,
)

envs = pytest.importorskip("tr_forest.envs")
torch.set_num_threads(1)

CHAIN_TYPES = [TrailSegmentation, TrailCenterline, CenterlineCarryOver, TrailFeatures, TrailReward]


def make_base(map_name="A", **kwargs):
    return envs.ForestTrailEnv(map=map_name, map_seeds=[3], **kwargs)


def test_chain_order():
    chain = make_perception_chain(GroundTruthSegmenter())  # the recipes' chain: the fork rule is on
    assert [type(t) for t in chain] == [*CHAIN_TYPES[:3], ForkChoice, *CHAIN_TYPES[3:]]
    no_fork = make_perception_chain(GroundTruthSegmenter(), fork=False)
    assert [type(t) for t in no_fork] == CHAIN_TYPES
    no_memory = make_perception_chain(GroundTruthSegmenter(), carry_over=False, fork=False, reward=False)
    assert [type(t) for t in no_memory] == [TrailSegmentation, TrailCenterline, TrailFeatures]
    with pytest.raises(ValueError, match="segmenter"):
        make_perception_chain("gt")  # a name is not a segmenter: tr_forest.training.factories.make_segmenter builds one


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_check_env_specs_on_every_map(map_name):
    env = TransformedEnv(make_base(map_name), Compose(InitTracker(), *make_perception_chain(GroundTruthSegmenter()), RewardSum()))
    check_env_specs(env, seed=0)
    td = env.rollout(4, break_when_any_done=False)
    obs = td["next", "observation"]
    assert obs.shape == (4, 33) and torch.isfinite(obs).all()
    assert td["next", "centerline_valid"].any()  # the oracle mask shows the trail the robot starts on
    reward = td["next", "reward"]
    terms = {k: td["next", "reward_terms", k] for k in ("trail", "progress", "goal", "collision", "deviation")}
    expected = (terms["trail"] + 0.5 * terms["progress"] + 5.0 * terms["goal"] - terms["collision"]
                - 0.75 * terms["deviation"])
    torch.testing.assert_close(reward, expected)
    env.close()


def test_hsv_perception_reward_and_stale_camera_frames():
    base = make_base("A", camera_period=2)
    chain = make_perception_chain(HSVSegmenter(), reward_kwargs={"source": "perception"})
    env = TransformedEnv(base, chain)
    check_env_specs(env, seed=0)
    steps, td = [], env.reset()
    for _ in range(6):
        td["action"] = base.route_follow_action()
        td = env.step(td)
        steps.append(td.clone())
        td = step_mdp(td)
    td = torch.stack(steps)
    fresh = td["next", "camera_fresh"].squeeze(-1)
    assert fresh.tolist() == [False, True] * 3
    age = td["next", "centerline_age"].squeeze(-1)
    valid = td["next", "centerline_valid"].squeeze(-1)
    # HSV sees the trail the robot starts on, on fresh frames and on the frames carried over between them
    assert (fresh & valid).any() and (~fresh & valid).any()
    assert (age[fresh & valid] == 0).all() and (age[~fresh & valid] >= 1).all()
    assert torch.isfinite(td["next", "observation"]).all()
    # the reward is the paper's five terms of the perceived trail, recomputed here from the keys they come from
    nxt = td["next"]
    visible = nxt["centerline_valid"]
    lateral = nxt["trail_lateral_offset"]
    on_trail = (visible & (lateral.abs() <= nxt["centerline_half_width"])).float()
    progress = (nxt["velocity"][..., :1] * torch.cos(nxt["trail_heading_error"]) * visible).clamp_min(0.0)
    deviation = (torch.where(visible, lateral.abs(), torch.ones_like(lateral)) / 1.0) ** 2
    collision = (nxt["lidar"] <= 0.45).any(-1, keepdim=True).float()
    goal = (nxt["goal_rel"].norm(dim=-1, keepdim=True) < base.goal_radius_m).float()
    assert (deviation[visible] > 0).all()  # measured from the perceived centerline, not the no-trail default
    expected = on_trail + 0.5 * progress + 5.0 * goal - collision - 0.75 * deviation
    torch.testing.assert_close(nxt["reward"], expected)
    env.close()


def test_batched_env_with_partial_resets():
    # two envs that truncate at different steps, so the rollout resets one while the other keeps going
    makers = [functools.partial(make_base, "C", max_episode_s=0.3), functools.partial(make_base, "C", max_episode_s=0.5)]
    env = TransformedEnv(SerialEnv(2, makers), Compose(InitTracker(), *make_perception_chain(GroundTruthSegmenter()), RewardSum()))
    check_env_specs(env, seed=0)
    assert env.observation_spec["observation"].shape == (2, 33)
    assert env.observation_spec["centerline_branches"].shape == (2, 3, 20, 2)
    td = env.rollout(8, break_when_any_done=False)
    assert td.batch_size == (2, 8)
    done = td["next", "done"].squeeze(-1)
    assert done[0].sum() > done[1].sum()  # the partial-reset path was taken
    age = td["next", "centerline_age"]
    assert torch.isfinite(td["next", "observation"]).all() and (age >= 0).all()
    env.close()
