"""GapFollower (LiDAR-only baseline): on hand-made scans it turns away from walls, takes the gap toward the goal,
slows for what is ahead; it is bounded on random scans; bad parameters are refused; the factory wires it."""

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tr_forest.modules import GapFollower

torch.set_num_threads(1)

ANGLES = -np.pi + np.arange(72) * (2 * np.pi / 72)  # the env's 72 rays (ForestSim.lidar_angles_rad)
MAX_RANGE = 12.0
AHEAD = np.array([10.0, 0.0])


def open_scan() -> np.ndarray:
    return np.full(72, MAX_RANGE)


def ray(deg: float) -> int:
    return int(np.argmin(np.abs(ANGLES - math.radians(deg))))


def test_open_scan_drives_straight_at_cruise_speed():
    d = GapFollower(ANGLES).decide(open_scan(), AHEAD)
    assert d.v == pytest.approx(0.6, abs=0.01)
    assert abs(d.omega) < 0.02


def test_wall_on_the_left_turns_right():
    scan = open_scan()
    left = ANGLES > 0
    scan[left] = np.minimum(MAX_RANGE, 0.8 / np.sin(ANGLES[left]).clip(1e-3))  # a wall along y = +0.8 m
    d = GapFollower(ANGLES).decide(scan, AHEAD)
    assert d.nearest_m == pytest.approx(0.8, abs=1e-6)
    assert d.heading_rad < -0.2 and d.omega < -0.3  # steers away from the wall, although the goal is ahead
    mirrored = GapFollower(ANGLES).decide(np.roll(scan[::-1], 1), AHEAD)  # wall on the right
    assert mirrored.omega == pytest.approx(-d.omega, abs=1e-6)


def gap_scan() -> np.ndarray:
    """Obstacles at 1 m all round, except a narrow gap at +30..+55 deg and a wide one at -90..-30 deg."""
    scan = np.full(72, 1.0)
    scan[ray(30):ray(55) + 1] = MAX_RANGE
    scan[ray(-90):ray(-30) + 1] = MAX_RANGE
    scan[ray(95)] = 0.95  # the nearest return, away from both gaps
    return scan


def test_gap_toward_the_goal_beats_a_wider_gap_away_from_it():
    follower = GapFollower(ANGLES)
    goal = 10.0 * np.array([math.cos(math.radians(45)), math.sin(math.radians(45))])
    d = follower.decide(gap_scan(), goal)
    widths = [hi - lo for lo, hi in d.gaps]
    assert len(d.gaps) == 2 and max(widths) == pytest.approx(math.radians(60), abs=1e-6)
    lo, hi = d.gaps[d.chosen]
    assert lo <= math.radians(45) <= hi and hi - lo < max(widths)  # the narrow one, which holds the goal
    assert math.radians(30) <= d.heading_rad <= math.radians(55) and d.omega > 0.8
    goal_right = 10.0 * np.array([math.cos(math.radians(-60)), math.sin(math.radians(-60))])
    d_right = follower.decide(gap_scan(), goal_right)
    assert d_right.omega < -0.8 and math.radians(-90) <= d_right.heading_rad <= math.radians(-30)


def test_obstacle_ahead_slows_and_stops():
    follower = GapFollower(ANGLES)
    for distance_m, v_max in ((0.4, 0.01), (0.9, 0.3)):
        scan = open_scan()
        scan[ray(-5):ray(5) + 1] = distance_m
        d = follower.decide(scan, AHEAD)
        assert d.front_m == pytest.approx(distance_m)
        assert d.v < v_max, (distance_m, d.v)
    scan = open_scan()
    scan[ray(-5):ray(5) + 1] = 0.4
    assert abs(follower.decide(scan, AHEAD).omega) > 0.5  # and turns away to a gap beside it


def test_no_gap_rotates_in_place_toward_the_farthest_return():
    scan = np.full(72, 0.6)
    scan[ray(-80)] = 1.2
    d = GapFollower(ANGLES).decide(scan, AHEAD)
    assert d.chosen is None and d.v == 0.0 and d.omega == pytest.approx(-1.0)


def test_bounded_finite_deterministic_over_random_scans():
    g = torch.Generator().manual_seed(0)
    lidar = 0.34 + 11.66 * torch.rand(500, 72, generator=g) ** 3
    lidar[::5, ::9] = float("nan")
    td = TensorDict({"lidar": lidar, "goal_rel": 20 * torch.randn(500, 2, generator=g)}, [500])
    follower = GapFollower(ANGLES)
    a = follower(td.clone())["action"]
    assert a.shape == (500, 2) and torch.isfinite(a).all()
    assert (a[:, 0] >= 0).all() and (a[:, 0] <= 0.6).all() and (a[:, 1].abs() <= 2.0).all()
    assert torch.equal(a, follower(td.clone())["action"])
    batched = follower(td.reshape(50, 10).clone())["action"]
    assert torch.equal(batched.reshape(500, 2), a)


@pytest.mark.parametrize("kwargs, match", [
    ({"clearance_m": 0.0}, "clearance_m"),
    ({"fov_rad": 3.5}, "fov_rad"),
    ({"stop_distance_m": 2.0}, "stop_distance_m"),
    ({"cruise_speed_mps": 1.5}, "cruise_speed_mps"),
    ({"blocked_turn_radps": 3.0}, "blocked_turn_radps"),
    ({"front_sector_rad": 2.0}, "front_sector_rad"),
    ({"heading_gain": float("nan")}, "heading_gain"),
    ({"bubble_radius_m": "0.4"}, "bubble_radius_m"),
])
def test_bad_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        GapFollower(ANGLES, **kwargs)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="lidar_angles_rad"):
        GapFollower(None)
    with pytest.raises(ValueError, match="ascending"):
        GapFollower(ANGLES[::-1])
    with pytest.raises(ValueError, match="72 angles"):
        GapFollower(ANGLES).decide(np.ones(10), AHEAD)


def test_factory_wires_gap_follower_alone():
    from tr_forest.training import factories as F

    cfg = F.compose_config("train_sac", ["policy.name=gap_follower", "env.map_seeds=3"])
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    actor, policy = F.make_policy_parts(cfg, env)
    assert actor is policy and isinstance(policy, GapFollower)
    assert policy.max_angular_speed_radps == float(env.base_env.action_high[1])
    assert policy.clearance_m == cfg.policy.gap_follower.clearance_m
    td = env.rollout(5, policy)
    assert td["action"].shape == (5, 2) and (td["action"][:, 0] >= 0).all()
    env.close()
    with pytest.raises(ValueError, match="policy.name"):
        F.make_actor(F.compose_config("train_sac", ["policy.name=gap"]), env)
