"""TrailFeatures (geometry, observation layout, LiDAR sectors, degenerate masks) and TrailReward (each term by hand)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded

from tr_forest.testing import render_trail_mask
from tr_forest.trail.camera import CameraModel
from tr_forest.trail.geometry import resample_polyline
from tr_forest.transforms import TrailCenterline, TrailFeatures, TrailReward
from tr_forest.transforms.features import trail_geometry

torch.set_num_threads(1)
CAM = CameraModel()
ANGLES = -np.pi + np.arange(72) * (2 * np.pi / 72)  # the env's LiDAR: 72 rays from straight behind, CCW


def line(angle_rad=0.0, offset_m=0.0, length_m=5.0, k=20):
    """K points of a straight centerline through (0, offset) with direction angle_rad, starting at x = 0."""
    s = np.linspace(0.0, length_m, k)
    return np.column_stack([s * np.cos(angle_rad), offset_m + s * np.sin(angle_rad)])


# ------------------------------------------------------------------------------------------------- geometry
def test_geometry_of_a_straight_trail_right_of_the_robot():
    heading, lateral, distance, curvature = trail_geometry(line(offset_m=-0.3), (1.0, 2.0, 3.0), 1.0)
    assert heading == pytest.approx(0.0, abs=1e-9)
    assert lateral == pytest.approx(0.3)  # robot left of the trail: positive
    assert distance == pytest.approx(0.3)
    np.testing.assert_allclose(curvature, 0.0, atol=1e-9)


def test_geometry_of_an_oblique_trail():
    pts = line(angle_rad=0.2, length_m=7.0) - 2.0 * np.array([math.cos(0.2), math.sin(0.2)]) + [0.0, 0.5]
    # through (0, 0.5) with heading 0.2 rad, from 2 m behind the robot
    heading, lateral, distance, _ = trail_geometry(pts, (1.0,), 1.0)
    assert heading == pytest.approx(-0.2)
    assert lateral == pytest.approx(-0.5 * math.cos(0.2))  # robot right of the trail
    assert distance == pytest.approx(0.5 * math.cos(0.2))


@pytest.mark.parametrize("radius_m", [4.0, -2.9])
def test_curvature_of_an_exact_arc(radius_m):
    s = np.linspace(0.0, 5.0, 400)
    arc = np.column_stack([radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m))])
    _, _, _, curvature = trail_geometry(resample_polyline(arc, 20), (1.0, 2.0, 3.0, 10.0), 1.0)
    np.testing.assert_allclose(curvature, 1.0 / radius_m, rtol=0.01)  # 10 m: past the end, the far window


# ------------------------------------------------------------------------------------------------- features
def _obs_td(centerline, valid, lidar=None, batch=(), goal=(8.0, 6.0), velocity=(0.7, -0.2), odom=(2.0, -1.0, 4.0)):
    b = tuple(batch)
    cl = torch.as_tensor(np.asarray(centerline), dtype=torch.float32).expand(*b, -1, -1).clone()
    lidar = torch.full((*b, 72), 12.0) if lidar is None else torch.as_tensor(lidar, dtype=torch.float32)
    return TensorDict(
        {
            "centerline": cl,
            "centerline_valid": torch.full((*b, 1), bool(valid)),
            "centerline_age": torch.full((*b, 1), 4.0),
            "centerline_half_width": torch.full((*b, 1), 0.45),
            "trail_confidence": torch.full((*b, 1), 0.9),
            "odom": torch.tensor(odom, dtype=torch.float32).expand(*b, 3).clone(),
            "goal_rel": torch.tensor(goal, dtype=torch.float32).expand(*b, 2).clone(),
            "velocity": torch.tensor(velocity, dtype=torch.float32).expand(*b, 2).clone(),
            "lidar": lidar,
        },
        batch_size=b,
    )


def test_observation_layout_matches_the_docstring():
    lidar = torch.full((72,), 12.0)
    lidar[36] = 3.0  # straight ahead (angle 0): sector 7 of 16 (72 rays split 5,5,...,5,4,...)
    lidar[0] = 0.6  # straight behind: sector 0
    t = TrailFeatures(lidar_angles_rad=ANGLES, lidar_max_range_m=12.0)
    td = t._call(_obs_td(line(offset_m=-0.3), True, lidar=lidar))
    obs = td["observation"]
    assert obs.shape == (33,) and t.observation_dim == 33 and obs.dtype == torch.float32
    expected_head = [0.2, -0.1, 4.0 - 2 * math.pi, 0.0, 0.3, 0.3, 0.0, 0.0, 0.0, 1.0, math.atan2(6, 8), 0.7, -0.2,
                     1.0, 0.4, 0.45, 0.9]
    torch.testing.assert_close(obs[:17], torch.tensor(expected_head), atol=1e-5, rtol=0)
    sectors = obs[17:]
    assert sectors[7].item() == pytest.approx(0.25) and sectors[0].item() == pytest.approx(0.05)
    assert (sectors[1:7] == 1.0).all() and (sectors[8:] == 1.0).all()
    assert td["trail_lateral_offset"].item() == pytest.approx(0.3)
    assert td["trail_visible"].item()


def test_trail_not_visible_is_a_valid_observation():
    td = TrailFeatures()._call(_obs_td(np.zeros((20, 2)), False))
    obs = td["observation"]
    assert torch.isfinite(obs).all()
    assert (obs[3:9] == 0).all() and obs[13] == 0 and obs[15] == 0  # geometry 0, visible 0, half width 0
    assert not td["trail_visible"].item()


@pytest.mark.parametrize("kind", ["empty", "full", "salt_pepper", "trail"])
def test_masks_give_finite_features(kind):
    rng = np.random.default_rng(3)
    shape = (CAM.height_px, CAM.width_px)
    s = np.arange(-2.0, 12.0, 0.01)
    masks = {
        "empty": np.zeros(shape, bool),
        "full": np.ones(shape, bool),
        "salt_pepper": rng.random(shape) < 0.5,
        "trail": render_trail_mask(CAM, [np.column_stack([s, np.full_like(s, 0.2)])], 0.4),
    }
    td = _obs_td(np.zeros((20, 2)), False, batch=(2,))
    td["trail_mask"] = torch.from_numpy(np.stack([masks[kind]] * 2))
    td = TrailCenterline(CAM)._reset(TensorDict({}, [2]), td)
    out = TrailFeatures()._call(td)
    for key in ("observation", "trail_heading_error", "trail_lateral_offset", "trail_distance", "trail_curvature"):
        assert torch.isfinite(out[key]).all(), key
    assert out["observation"].shape == (2, 33)
    if kind == "empty":
        assert not out["trail_visible"].any()
    if kind == "trail":
        assert out["trail_visible"].all()
        assert out["trail_lateral_offset"][0].item() == pytest.approx(-0.2, abs=0.05)


def test_batched_features_and_spec():
    td = TrailFeatures()._call(_obs_td(line(offset_m=0.1), True, batch=(2, 3)))
    assert td["observation"].shape == (2, 3, 33) and td["trail_curvature"].shape == (2, 3, 3)
    spec = Composite(
        centerline=Unbounded(shape=(2, 3, 20, 2)), centerline_valid=Unbounded(shape=(2, 3, 1)),
        odom=Unbounded(shape=(2, 3, 3)), goal_rel=Unbounded(shape=(2, 3, 2)), velocity=Unbounded(shape=(2, 3, 2)),
        lidar=Unbounded(shape=(2, 3, 72)), shape=(2, 3),
    )
    out = TrailFeatures().transform_observation_spec(spec)
    assert out["observation"].shape == (2, 3, 33)


def test_features_bad_config_names_the_parameter():
    with pytest.raises(ValueError, match="lookahead_m"):
        TrailFeatures(lookahead_m=())
    with pytest.raises(ValueError, match="lidar_sectors"):
        TrailFeatures(lidar_sectors=0)
    with pytest.raises(ValueError, match="pose_scale_m"):
        TrailFeatures(pose_scale_m=0.0)


# ------------------------------------------------------------------------------------------------- reward
def _reward_td():
    """Two envs: env 0 on the trail, fast, near an obstacle; env 1 off the trail, reversing, at the goal."""
    lidar = torch.full((2, 72), 12.0)
    lidar[0, 10] = 0.40  # <= d_min (0.45 m)
    lidar[1, 10] = 0.50  # > d_min
    return TensorDict(
        {
            "privileged": {
                "on_trail": torch.tensor([[True], [False]]),
                "speed": torch.tensor([[0.8], [-0.2]]),
                "heading_error": torch.tensor([[0.5], [0.1]]),
                "goal_reached": torch.tensor([[False], [True]]),
                "lateral_offset": torch.tensor([[0.4], [-1.5]]),
            },
            "lidar": lidar,
            "centerline_valid": torch.tensor([[True], [False]]),
            "centerline_half_width": torch.tensor([[0.4], [0.0]]),
            "trail_lateral_offset": torch.tensor([[0.3], [0.0]]),
            "trail_heading_error": torch.tensor([[0.2], [0.0]]),
            "velocity": torch.tensor([[1.0, 0.1], [0.6, 0.0]]),
            "goal_rel": torch.tensor([[0.5, 0.3], [4.0, 0.0]]),
        },
        batch_size=[2],
    )


def test_privileged_terms_and_reward_by_hand():
    td = TrailReward(source="privileged")._call(_reward_td())
    terms = {k: td["reward_terms", k].squeeze(-1).tolist() for k in ("trail", "progress", "goal", "collision", "deviation")}
    assert terms["trail"] == [1.0, 0.0]
    assert terms["progress"] == pytest.approx([0.8 * math.cos(0.5), 0.0])  # max(0, v cos(θ - ψ)); reversing → 0
    assert terms["goal"] == [0.0, 1.0]
    assert terms["collision"] == [1.0, 0.0]
    assert terms["deviation"] == pytest.approx([0.16, 2.25])  # (d⊥ / 1.0 m)²
    r0 = 1.0 * 1 + 0.5 * 0.8 * math.cos(0.5) + 5.0 * 0 - 1.0 * 1 - 0.75 * 0.16
    r1 = 0.0 + 0.0 + 5.0 * 1 - 0.0 - 0.75 * 2.25
    assert td["reward"].squeeze(-1).tolist() == pytest.approx([r0, r1])
    assert td["reward"].shape == (2, 1)


def test_goal_absorbing_gamma_pays_the_absorbing_goal_once_on_arrival():
    td = _reward_td()
    literal = TrailReward(source="privileged")._call(td.clone())["reward"]
    absorbing = TrailReward(source="privileged", goal_absorbing_gamma=0.99)._call(td.clone())
    # env 1 reaches the goal: + (w_trail + w_goal) * gamma / (1 - gamma) = 6 * 99 = 594; env 0 does not: unchanged
    assert (absorbing["reward"] - literal).squeeze(-1).tolist() == pytest.approx([0.0, 594.0])
    for name in ("trail", "progress", "goal", "collision", "deviation"):  # the logged terms stay the paper's
        assert torch.equal(absorbing["reward_terms", name], TrailReward(source="privileged")._call(td.clone())["reward_terms", name])
    weighted = TrailReward(source="privileged", w_trail=2.0, w_goal=1.0, goal_absorbing_gamma=0.5)._call(td.clone())
    plain = TrailReward(source="privileged", w_trail=2.0, w_goal=1.0)._call(td.clone())
    assert (weighted["reward"] - plain["reward"]).squeeze(-1).tolist() == pytest.approx([0.0, 3.0])  # 3 * 0.5 / 0.5
    for bad in (0.0, 1.0, 1.5):
        with pytest.raises(ValueError, match="goal_absorbing_gamma"):
            TrailReward(goal_absorbing_gamma=bad)


def test_perception_terms_and_reward_by_hand():
    td = TrailReward(source="perception", goal_radius_m=0.75)._call(_reward_td())
    terms = {k: td["reward_terms", k].squeeze(-1).tolist() for k in ("trail", "progress", "goal", "collision", "deviation")}
    assert terms["trail"] == [1.0, 0.0]  # |0.3| <= 0.4 half width; env 1 sees no trail
    assert terms["progress"] == pytest.approx([1.0 * math.cos(0.2), 0.0])  # no trail visible → 0
    assert terms["goal"] == [1.0, 0.0]  # |(0.5, 0.3)| = 0.58 < 0.75
    assert terms["collision"] == [1.0, 0.0]
    assert terms["deviation"] == pytest.approx([0.09, 1.0])  # no trail visible → d⊥ = d_max
    r0 = 1.0 + 0.5 * math.cos(0.2) + 5.0 - 1.0 - 0.75 * 0.09
    assert td["reward"].squeeze(-1).tolist() == pytest.approx([r0, -0.75])


def test_custom_weights_and_thresholds():
    t = TrailReward(w_trail=2.0, w_progress=0.0, w_goal=0.0, w_collision=3.0, w_deviation=1.0, d_min_m=0.3,
                    d_max_m=2.0)
    td = t._call(_reward_td())
    assert td["reward_terms", "collision"].squeeze(-1).tolist() == [0.0, 0.0]  # 0.40 > 0.3
    assert td["reward"].squeeze(-1).tolist() == pytest.approx([2.0 - 0.04, -(1.5 / 2.0) ** 2])


def test_reward_spec_and_terms_spec():
    t = TrailReward()
    reward_spec = t.transform_reward_spec(Composite(reward=Unbounded(shape=(4, 1)), shape=(4,)))
    assert reward_spec["reward"].shape == (4, 1)
    obs_spec = Composite(
        lidar=Unbounded(shape=(4, 72)),
        privileged=Composite(
            {k: Unbounded(shape=(4, 1)) for k in ("on_trail", "speed", "heading_error", "goal_reached", "lateral_offset")},
            shape=(4,),
        ),
        shape=(4,),
    )
    out = t.transform_observation_spec(obs_spec)
    assert out["reward_terms", "deviation"].shape == (4, 1)


def test_reward_bad_config_names_the_parameter():
    with pytest.raises(ValueError, match="source"):
        TrailReward(source="oracle")
    with pytest.raises(ValueError, match="w_goal"):
        TrailReward(w_goal=-1.0)
    with pytest.raises(ValueError, match="d_max_m"):
        TrailReward(d_max_m=0.0)
