"""StuckRecovery: the LiDAR scan against the wheel odometry tells wheels slipping on the spot from driving, a
back-off follows, bounded; Pure Pursuit drives it. Synthetic scans of a static world of posts, no simulator."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tr_forest.modules import PurePursuit
from tr_forest.transforms import StuckRecovery
from tr_forest.transforms.recovery import SlipMonitor, SlipMonitorParams
from tr_forest.validation import ConfigError

torch.set_num_threads(1)
ANGLES = np.linspace(-np.pi, np.pi, 72, endpoint=False)
POSTS = np.array([[3.0, 1.0], [4.0, -2.0], [-2.0, 2.5], [1.0, 3.0], [6.0, 0.5], [-3.0, -1.5], [2.0, -3.5],
                  [8.0, 4.0], [-5.0, 4.0], [5.0, -5.0]])
POST_RADIUS_M = 0.15


def scan(pose, rng, max_range_m=12.0):
    """Ranges of the 72 rays from ``pose`` to the posts (discs), 5 mm noise as the env's LiDAR."""
    x, y, th = pose
    d = np.stack([np.cos(ANGLES + th), np.sin(ANGLES + th)], -1)
    rel = POSTS - [x, y]
    b = d @ rel.T  # [rays, posts]
    disc = b**2 - ((rel**2).sum(-1) - POST_RADIUS_M**2)
    t = np.where(disc > 0, b - np.sqrt(np.clip(disc, 0, None)), np.inf)
    t = np.where(t > 0.1, t, np.inf).min(-1)
    hit = np.isfinite(t) & (t < max_range_m)
    return np.where(hit, t + rng.normal(0, 0.005, len(t)), max_range_m)


def drive(monitor, true_speed_mps, odom_speed_mps, steps, rng, omega=0.0):
    """Steps of 0.1 s: the robot moves at ``true_speed_mps``, its odometry counts ``odom_speed_mps``. Returns the
    back-off flag of each step."""
    pose, odom, flags = np.zeros(3), np.zeros(3), []
    for _ in range(steps):
        flags.append(monitor.step(scan(pose, rng), odom.copy()))
        for state, v in ((pose, true_speed_mps), (odom, odom_speed_mps)):
            state += [v * math.cos(state[2]) * 0.1, v * math.sin(state[2]) * 0.1, omega * 0.1]
    return np.array(flags)


def test_wheels_spinning_on_the_spot_start_a_back_off_of_backoff_steps():
    p = SlipMonitorParams()
    flags = drive(SlipMonitor(ANGLES, p), 0.0, 0.8, 40, np.random.default_rng(0))
    first = int(np.argmax(flags))
    # the window fills (window_steps + 1 scans), then confirm_steps slipping steps
    assert first == p.window_steps + p.confirm_steps - 1
    assert flags[first : first + p.backoff_steps].all() and not flags[first + p.backoff_steps]


def test_a_robot_that_drives_as_its_odometry_says_is_never_flagged():
    for omega in (0.0, 0.6):
        assert not drive(SlipMonitor(ANGLES), 0.8, 0.8, 60, np.random.default_rng(1), omega=omega).any()


def test_the_two_hypotheses_differ_by_the_claimed_motion():
    rng = np.random.default_rng(2)
    m = SlipMonitor(ANGLES)
    still = scan(np.zeros(3), rng)
    static, moved = m.residuals(still, np.zeros(3), scan(np.zeros(3), rng), np.array([0.8, 0.0, 0.0]))
    assert static < 0.01 and moved > 0.3  # noise alone, against most of the 0.8 m claimed
    static, moved = m.residuals(still, np.zeros(3), scan(np.array([0.8, 0.0, 0.0]), rng), np.array([0.8, 0.0, 0.0]))
    # the rays hit the posts elsewhere from 0.8 m on: a few cm, an order below the unmoved scan's misfit
    assert moved < 0.05 and static > 0.3


def test_back_offs_are_bounded_and_too_few_returns_decide_nothing():
    p = SlipMonitorParams(max_backoffs=2)
    flags = drive(SlipMonitor(ANGLES, p), 0.0, 0.8, 200, np.random.default_rng(3))
    assert np.count_nonzero(flags[1:] & ~flags[:-1]) + flags[0] == 2
    open_ground = SlipMonitor(ANGLES, SlipMonitorParams(max_range_m=2.0))  # no post within 2 m
    assert not drive(open_ground, 0.0, 0.8, 40, np.random.default_rng(4)).any()


@pytest.mark.parametrize(("kwargs", "name"), [({"window_steps": 0}, "window_steps"),
                                              ({"static_residual_m": 0.0}, "static_residual_m"),
                                              ({"residual_ratio": 0.5}, "residual_ratio"),
                                              ({"max_backoffs": -1}, "max_backoffs")])
def test_bad_parameters_name_themselves(kwargs, name):
    with pytest.raises((ConfigError, ValueError), match=name):
        SlipMonitorParams(**kwargs)
    with pytest.raises(ConfigError, match="backof_steps is not a parameter of StuckRecovery"):
        StuckRecovery(ANGLES, backof_steps=3)


def test_the_transform_writes_stuck_recovery_per_env_and_clears_it_on_reset():
    t = StuckRecovery(ANGLES)
    rng = np.random.default_rng(5)
    odom = torch.zeros(2, 3)
    lidar = torch.as_tensor(np.stack([scan(np.zeros(3), rng)] * 2), dtype=torch.float32)
    out = t.transform_reset(TensorDict({"lidar": lidar, "odom": odom}, [2]))
    assert not out["stuck_recovery"].any() and out["stuck_recovery"].shape == (2, 1)
    flags = []
    for k in range(1, 16):
        odom = torch.tensor([[0.08 * k, 0.0, 0.0], [0.0, 0.0, 0.0]])  # env 0's wheels spin, env 1 stands
        lidar = torch.as_tensor(np.stack([scan(np.zeros(3), rng)] * 2), dtype=torch.float32)
        flags.append(t.transform_step(TensorDict({"lidar": lidar, "odom": odom}, [2]))["stuck_recovery"][:, 0])
    flags = torch.stack(flags)
    assert flags[:, 0].any() and not flags[:, 1].any()


def test_pure_pursuit_backs_off_straight_while_stuck_recovery_is_true():
    pp = PurePursuit()
    line = torch.stack([torch.linspace(0, 4, 21), torch.linspace(0, 1, 21)], -1)
    base = {"centerline": line, "centerline_valid": torch.tensor([True]), "goal_rel": torch.tensor([9.0, 0.0])}
    plain = pp(TensorDict(dict(base), []))["pp_action"]
    off = pp(TensorDict({**base, "stuck_recovery": torch.tensor([False])}, []))["pp_action"]
    back = pp(TensorDict({**base, "stuck_recovery": torch.tensor([True])}, []))["pp_action"]
    torch.testing.assert_close(off, plain)
    assert plain[0] > 0.5 and back.tolist() == [pytest.approx(-0.25), 0.0]
    with pytest.raises(ConfigError, match="recovery_speed_mps must be in"):
        PurePursuit(recovery_speed_mps=0.1)
