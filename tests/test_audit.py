"""The contact record (`tr_forest.envs.audit`, `tr_forest.evaluation.episodes`): what was touched, whether a sensor showed
it before, and the failure class."""

import numpy as np
import pytest
import torch

from tr_forest.envs import ForestTrailEnv
from tr_forest.envs.audit import ObstacleAudit, trail_obstacles_in_view
from tr_forest.envs.scene import Obstacle
from tr_forest.evaluation.episodes import failure_class

torch.set_num_threads(1)

EMPTY = dict(tree_density_per_m2=0.0, bush_density_per_m2=0.0, rocks_per_10m=0.0, low_branches_per_10m=0.0,
             logs_per_10m=0.0, roots_per_10m=0.0)


def test_obstacle_over_the_trail_is_a_hole_and_one_beside_it_is_not():
    mask = np.zeros((10, 20), dtype=bool)
    mask[:, 5:15] = True
    seg = np.full((10, 20), 1, dtype=np.int64)  # body 1: the trail surface and the ground
    mask[2:6, 8:12] = False
    seg[2:6, 8:12] = 7  # 16 pixels of body 7 inside the trail's span
    seg[0:5, 0:4] = 9  # body 9 left of the trail: no hole
    assert trail_obstacles_in_view(seg, mask, {7, 9}, min_pixels=12) == {7}
    assert trail_obstacles_in_view(seg, mask, {7, 9}, min_pixels=17) == set()


def test_shown_distance_is_the_distance_driven_since_the_first_sighting():
    audit = ObstacleAudit(control_dt_s=0.1, lookback_s=5.0)
    for k in range(30):  # 0.1 m per step along x; the LiDAR sees body 4 from step 10 on
        ids = np.array([4 if k >= 10 else -1, -1])
        audit.observe(np.array([0.1 * k, 0.0]), ids, {4} if k >= 25 else set())
    audit.contact(29, 4, Obstacle("rock", (3.2, 0.0), (3.2, 0.0), 0.1, 0.13), np.array([2.9, 0.0]), 0.8)
    event = audit.events[0]
    assert event.kind == "rock" and event.speed_mps == 0.8
    assert event.lidar_shown_m == pytest.approx(1.9)  # from x = 1.0 (step 10) to the onset at x = 2.9
    assert event.camera_shown_m == pytest.approx(0.4)
    assert event.shown_m() == pytest.approx(1.9)


def test_sighting_older_than_the_lookback_does_not_count():
    audit = ObstacleAudit(control_dt_s=0.1, lookback_s=1.0)
    for k in range(30):
        audit.observe(np.array([0.1 * k, 0.0]), np.array([4 if k < 5 else -1]), set())
    audit.contact(29, 4, None, np.array([2.9, 0.0]), 0.5)
    assert audit.events[0].lidar_shown_m is None and audit.events[0].kind == "unknown"


def test_env_records_the_contact_with_a_test_obstacle_on_the_trail():
    straight = EMPTY | {"max_curvature_per_m": 0.0}  # a straight trail: the obstacle ahead stands on it
    env = ForestTrailEnv(map="A", map_seeds=1, map_overrides=straight, start_noise=False)
    td = env.reset()
    ground, rot, _, _ = env.sim.base_state()
    env.sim.add_test_obstacle(ground[:2] + rot[:2, 0] * 2.5, radius=0.15, height=1.0)
    events = []
    for _ in range(60):
        td["action"] = torch.tensor([0.6, 0.0])
        td = env.step(td)["next"]
        if env.audit.events:
            events = env.audit.events
            break
    assert len(events) == 1
    e = events[0]
    assert e.kind == "test" and 0.5 < e.speed_mps < 0.65  # it came in at the commanded 0.6 m/s
    # driven straight at it from 2.5 m: both sensors saw it from the start, 2.5 - 0.15 - 0.25 (chassis) ~ 2.1 m
    assert 1.8 < e.lidar_shown_m < 2.3 and 1.8 < e.camera_shown_m < 2.3
    env.close()


@pytest.mark.parametrize("status,success,contacts,expected", [
    ("goal", True, [], ""),
    ("goal", False, [{"step": 10, "kind": "trunk"}], "goal after trunk"),
    ("stuck", False, [{"step": 10, "kind": "rock"}, {"step": 200, "kind": "log"}], "stuck after log"),
    ("off_trail", False, [{"step": 10, "kind": "rock"}], "off_trail"),  # 19 s before the end: not the cause
    ("flipped", False, [], "flipped"),
])
def test_failure_class(status, success, contacts, expected):
    assert failure_class(status, success, contacts, steps=200, control_dt_s=0.1) == expected


def test_path_gap_measures_the_shifted_path_one_step_before_the_contact():
    from tensordict import TensorDict

    from tr_forest.evaluation.episodes import contact_path_gap

    xs = torch.linspace(0.0, 3.0, 13)
    td = TensorDict({
        "centerline": torch.stack([xs, torch.zeros(13)], -1).expand(3, 13, 2).clone(),
        "centerline_valid": torch.ones(3, 1, dtype=torch.bool),
        "privileged": {"pose": torch.zeros(3, 3)},
    }, batch_size=[3])
    rock = Obstacle("trail_rock", (1.0, 0.5), (1.0, 0.5), 0.1, 0.2)
    assert contact_path_gap(td, 2, rock) == pytest.approx(0.4, abs=1e-6)
    td["pp_avoid_shift"] = torch.tensor([[0.0], [0.3], [0.0]])  # row 1: the step before the onset at step 2
    assert contact_path_gap(td, 2, rock) == pytest.approx(0.1, abs=1e-6)
    td["centerline_valid"][1] = False
    assert contact_path_gap(td, 2, rock) is None
