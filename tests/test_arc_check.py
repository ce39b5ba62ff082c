"""The DWA-style arc check (tr_forest.modules.arc_check) and its use in PurePursuit (use_arc_check)."""

import math

import pytest
import torch

from tr_forest.modules.arc_check import (
    FOOTPRINT_HALF_LENGTH_M,
    FOOTPRINT_HALF_WIDTH_M,
    arc_poses,
    footprint_clearance,
    footprint_hits,
    safe_command,
)
from tr_forest.modules.pure_pursuit import PurePursuit

ANGLES = torch.linspace(-math.pi, math.pi, 73)[:-1]
HALF_L, HALF_W = FOOTPRINT_HALF_LENGTH_M + 0.05, FOOTPRINT_HALF_WIDTH_M + 0.05
CURVATURES = torch.linspace(-2.5, 2.5, 11)


def check(v, omega, points, best_effort=False):
    pts = torch.tensor(points, dtype=torch.float32).reshape(-1, 2)
    return safe_command(torch.tensor([v]), torch.tensor([omega]), pts, torch.ones(len(pts), dtype=torch.bool),
                        half_length_m=HALF_L, half_width_m=HALF_W, check_m=0.6, curvatures=CURVATURES,
                        evade_speed_mps=0.3, best_effort=best_effort)


def test_the_footprint_is_the_robot_of_the_simulator():
    from tr_forest.envs import robot

    reach_x = max(abs(x) for x, _ in robot.WHEEL_OFFSETS) + robot.WHEEL_RADIUS_M
    reach_y = max(abs(y) for _, y in robot.WHEEL_OFFSETS) + robot.WHEEL_WIDTH_M / 2
    assert FOOTPRINT_HALF_LENGTH_M == pytest.approx(max(reach_x, robot.CHASSIS_HALF_EXTENTS[0]))
    assert FOOTPRINT_HALF_WIDTH_M == pytest.approx(max(reach_y, robot.CHASSIS_HALF_EXTENTS[1]))


def test_arc_poses_straight_and_quarter_circle():
    poses = arc_poses(torch.tensor([0.0, 1.0]), math.pi / 2, 5)
    assert poses[0, -1].tolist() == pytest.approx([math.pi / 2, 0.0, 0.0], abs=1e-6)
    assert poses[1, -1].tolist() == pytest.approx([1.0, 1.0, math.pi / 2], abs=1e-6)  # radius 1, a quarter turn


def test_footprint_hits_inside_the_rotated_rectangle_only():
    poses = torch.tensor([[[0.0, 0.0, 0.0]], [[0.0, 0.0, math.pi / 2]]])  # [C=2, T=1, 3]
    pts = torch.tensor([[0.3, 0.0], [0.0, 0.3]])
    hits = footprint_hits(pts[:1], torch.tensor([True]), poses, HALF_L, HALF_W)
    assert hits.tolist() == [True, True]  # 0.3 m ahead: inside 0.32 along, and 0.3 < 0.33 across when turned
    hits = footprint_hits(torch.tensor([[0.36, 0.0]]), torch.tensor([True]), poses, HALF_L, HALF_W)
    assert hits.tolist() == [False, False]
    assert not footprint_hits(pts, torch.tensor([False, False]), poses, HALF_L, HALF_W).any()


def test_a_rock_on_the_commanded_arc_is_passed_on_the_nearest_clear_curvature_slower():
    v, omega, blocked = check(0.8, 0.0, [[0.6, 0.15]])  # 0.6 m ahead, 0.15 m left: straight on touches it
    assert blocked.item() and v.item() == pytest.approx(0.3)
    kappa = omega.item() / v.item()
    assert kappa < 0  # away from it, to the right
    # the arc taken is clear of the rock, placed every centimetre (the check places it every 4 cm: clear within
    # 1 cm of the margin); every tried curvature nearer straight on (|k| smaller) touches it
    rock, yes = torch.tensor([[0.6, 0.15]]), torch.tensor([True])
    fine = arc_poses(torch.tensor([kappa]), 0.6, 61)
    assert not footprint_hits(rock, yes, fine, HALF_L - 0.01, HALF_W - 0.01).any()
    nearer = CURVATURES[CURVATURES.abs() < abs(kappa) - 1e-6]
    assert len(nearer) >= 3 and footprint_hits(rock, yes, arc_poses(nearer, 0.6, 7), HALF_L, HALF_W).all()


def test_nothing_in_reach_leaves_the_command_as_it_is():
    v, omega, blocked = check(0.8, 0.4, [[2.0, 0.0], [0.0, 0.5]])  # 2 m ahead; 0.5 m to the left, beside
    assert not blocked.item() and v.item() == pytest.approx(0.8) and omega.item() == pytest.approx(0.4)


def test_the_rear_corner_swinging_into_a_rock_beside_the_robot_is_caught():
    """A rock just off the left rear wheel: turning hard right swings the rear corner left into it; turning left or
    straight on does not touch it, so the check takes the nearest clear curvature."""
    rock = [[-0.15, 0.345]]  # 1.5 cm outside the footprint's side; a 2.5 1/m right turn sweeps 6.7 cm out there
    assert not check(0.5, 0.0, rock)[2].item()
    v, omega, blocked = check(0.5, -1.25, rock)  # kappa -2.5: a tight right turn
    assert blocked.item()
    assert omega.item() / v.item() > -2.5


def test_no_clear_arc_drives_the_commanded_one_slowly_and_rotation_passes():
    wall = [[0.4, y] for y in torch.linspace(-1.0, 1.0, 21).tolist()]  # a wall right in front
    v, omega, blocked = check(0.8, 0.2, wall)
    assert blocked.item() and v.item() == pytest.approx(0.3) and omega.item() / v.item() == pytest.approx(0.25)
    v, omega, blocked = check(0.0, 1.5, wall)  # rotating in place (a turn-back): not checked
    assert not blocked.item() and v.item() == 0.0 and omega.item() == pytest.approx(1.5)


def test_pure_pursuit_with_the_arc_check_turns_away_from_a_return_its_path_misses():
    """The path runs straight on; the robot is on it, but a return 0.6 m ahead and 0.2 m left is on the robot's
    own arc. Obstacle avoidance off, the arc check alone turns right at its evade speed; off, straight on."""
    cl = torch.stack([torch.linspace(0, 4, 20), torch.zeros(20)], -1)
    ranges = torch.full((72,), math.inf)
    a = math.atan2(0.2, 0.6)
    ranges[int(torch.argmin((ANGLES - a).abs()))] = math.hypot(0.6, 0.2)
    goal = torch.tensor([5.0, 0.0])
    on = PurePursuit(use_arc_check=True, lidar_angles_rad=ANGLES)
    off = PurePursuit(lidar_angles_rad=ANGLES)
    assert "lidar" in on.in_keys
    act_on = on.command(cl, torch.tensor([True]), lidar=ranges, goal_rel=goal)[0]
    act_off = off.command(cl, torch.tensor([True]), lidar=ranges, goal_rel=goal)[0]
    assert act_off.tolist() == pytest.approx([0.8, 0.0])
    assert act_on[0].item() == pytest.approx(0.3) and act_on[1].item() < -0.1
    batch = on.command(cl.expand(4, 20, 2), torch.ones(4, 1, dtype=torch.bool), lidar=ranges.expand(4, 72),
                       goal_rel=goal.expand(4, 2))[0]
    assert torch.allclose(batch, act_on.expand(4, 2))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"use_arc_check": True}, "lidar_angles_rad"),
    ({"use_arc_check": 1, "lidar_angles_rad": ANGLES}, "use_arc_check"),
    ({"arc_margin_m": -0.1}, "arc_margin_m"),
    ({"arc_evade_speed_mps": 2.0}, "arc_evade_speed_mps"),
    ({"arc_check_m": 0.0}, "arc_check_m"),
    ({"arc_curvature_samples": 1}, "arc_curvature_samples"),
])
def test_bad_arc_check_parameters_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PurePursuit(**kwargs)


def test_footprint_clearance_is_the_distance_outside_and_minus_the_depth_inside():
    poses = torch.tensor([[[0.0, 0.0, 0.0]], [[0.0, 0.0, math.pi / 2]]])  # [C=2, T=1, 3]
    yes = torch.tensor([True])
    ahead = footprint_clearance(torch.tensor([[0.5, 0.0]]), yes, poses, 0.27, 0.28)
    assert ahead.tolist() == pytest.approx([0.23, 0.22], abs=1e-6)  # 0.5 - 0.27; turned: 0.5 - 0.28
    corner = footprint_clearance(torch.tensor([[0.3, 0.32]]), yes, poses[:1], 0.27, 0.28)
    assert corner.item() == pytest.approx(math.hypot(0.03, 0.04), abs=1e-6)
    inside = footprint_clearance(torch.tensor([[0.1, 0.0]]), yes, poses[:1], 0.27, 0.28)
    assert inside.item() == pytest.approx(-0.17, abs=1e-6)  # 17 cm to the front edge
    assert footprint_clearance(torch.tensor([[0.1, 0.0]]), torch.tensor([False]), poses, 0.27, 0.28).isinf().all()
    # > 0 exactly where footprint_hits finds nothing inside
    pts = torch.tensor([[0.3, 0.0], [0.0, 0.3], [0.36, 0.0]])
    for k in range(3):
        assert (footprint_clearance(pts[k:k + 1], yes, poses, HALF_L, HALF_W) > 0).tolist() == \
            (~footprint_hits(pts[k:k + 1], yes, poses, HALF_L, HALF_W)).tolist()


def test_with_no_arc_clear_best_effort_holds_the_gap_beside_a_rock_rather_than_turn_the_rear_into_it():
    """A rock's surface 2 cm off the right side of the robot, beside its rear axle (Map B world 500012): every arc
    sweeps the margin-grown footprint over it. The commanded slow left turn back to the trail swings the rear
    corner right, into the rock; the best effort drives the arc that stays farthest from it."""
    rock = [[-0.1, -(HALF_W - 0.03)], [-0.2, -(HALF_W - 0.03)], [0.0, -(HALF_W - 0.03)]]
    v_cmd, omega_cmd = 0.3, 0.15  # kappa 0.5, to the left
    v, omega, blocked = check(v_cmd, omega_cmd, rock)
    assert blocked.item() and omega.item() == pytest.approx(omega_cmd)  # none clear: the commanded arc
    v, omega, blocked = check(v_cmd, omega_cmd, rock, best_effort=True)
    assert blocked.item() and v.item() == pytest.approx(0.3)
    pts, yes = torch.tensor(rock), torch.ones(3, dtype=torch.bool)
    taken = footprint_clearance(pts, yes, arc_poses(omega / v, 0.6, 16), HALF_L, HALF_W).item()
    commanded = footprint_clearance(pts, yes, arc_poses(torch.tensor([0.5]), 0.6, 16), HALF_L, HALF_W).item()
    assert taken > commanded + 0.01  # the rear corner of the left turn digs in deeper
    assert omega.item() / v.item() <= 0.0  # straight on or away to the right: the rear swings left, off the rock


def test_best_effort_changes_nothing_when_an_arc_is_clear():
    for points in ([[0.6, 0.15]], [[2.0, 0.0], [0.0, 0.5]]):
        assert [t.item() for t in check(0.8, 0.0, points)] == [t.item() for t in check(0.8, 0.0, points, True)]
