"""PurePursuit: geometry of the goal point, the control law, the RPP options and a closed-loop check."""

import math

import pytest
import torch
from tensordict import TensorDict

from tr_forest.modules import PurePursuit, lookahead_point

torch.set_num_threads(1)

LIDAR_ANGLES = torch.linspace(-math.pi, math.pi, 73)[:-1]  # 72 rays, 0 = forward, like the env's default


def arc(radius_m: float, length_m: float = 4.0, num_points: int = 41) -> torch.Tensor:
    """Points on a circle of signed radius (left turn > 0) starting at the robot, tangent to its heading."""
    s = torch.linspace(0.0, length_m, num_points, dtype=torch.float64)
    r = abs(radius_m)
    sign = math.copysign(1.0, radius_m)
    return torch.stack([r * torch.sin(s / r), sign * r * (1 - torch.cos(s / r))], -1).float()


def straight(offset_m: float, length_m: float = 5.0, num_points: int = 21) -> torch.Tensor:
    x = torch.linspace(0.0, length_m, num_points)
    return torch.stack([x, torch.full_like(x, offset_m)], -1)


def run(pp: PurePursuit, centerline: torch.Tensor, valid: bool = True, **keys: torch.Tensor) -> TensorDict:
    keys.setdefault("goal_rel", torch.tensor([10.0, 0.0]))  # the default invalid behaviour reads it
    td = TensorDict({"centerline": centerline, "centerline_valid": torch.tensor([valid]), **keys}, [])
    return pp(td)


@pytest.mark.parametrize("radius_m", [2.0, 5.0, 10.0, -3.0])
def test_arc_curvature_within_2_percent(radius_m):
    out = run(PurePursuit(), arc(radius_m))
    kappa = out["pp_curvature"].item()
    assert kappa == pytest.approx(1.0 / radius_m, rel=0.02)
    v, omega = out["pp_action"].tolist()
    assert v == pytest.approx(0.8)
    assert omega == pytest.approx(v * kappa, rel=1e-5)


@pytest.mark.parametrize("offset_m", [0.3, -0.3, 0.05])
def test_straight_line_offset_sign_and_value(offset_m):
    out = run(PurePursuit(lookahead_m=1.0), straight(offset_m))
    assert out["pp_curvature"].item() == pytest.approx(2 * offset_m / 1.0**2, rel=1e-4)
    # trail to the left (y > 0) -> turn left (omega > 0, CCW)
    assert math.copysign(1.0, out["pp_action"][1].item()) == math.copysign(1.0, offset_m)


def test_lookahead_interpolates_between_vertices():
    # |p1| = 0.71 < L = 1 < |p2| = 1.58: the circle crosses segment p1 -> p2 at (sqrt(0.75), 0.5).
    line = torch.tensor([[0.0, 0.0], [0.5, 0.5], [1.5, 0.5]])
    goal = lookahead_point(line, torch.tensor([1.0]))
    torch.testing.assert_close(goal, torch.tensor([math.sqrt(0.75), 0.5]), atol=1e-6, rtol=0)
    # kappa = 2 y / L^2 = 1.0 exactly; snapping to the vertex (1.5, 0.5) would give 0.4
    assert run(PurePursuit(lookahead_m=1.0), line)["pp_curvature"].item() == pytest.approx(1.0, abs=1e-5)


def test_short_centerline_extrapolates_last_segment():
    line = torch.tensor([[0.0, 0.0], [0.2, 0.1], [0.4, 0.2]])  # slope 1/2, ends 0.45 m away
    goal = lookahead_point(line, torch.tensor([1.0]))
    torch.testing.assert_close(goal, torch.tensor([2 / math.sqrt(5), 1 / math.sqrt(5)]), atol=1e-6, rtol=0)


def test_trail_starting_beyond_lookahead_targets_first_point_at_its_distance():
    out = run(PurePursuit(lookahead_m=1.0), torch.tensor([[3.0, 1.0], [4.0, 1.0]]))
    assert out["pp_curvature"].item() == pytest.approx(2 * 1.0 / 10.0, abs=1e-6)


def test_a_line_beginning_behind_the_robot_is_pursued_ahead_of_it():
    """A carried-over line from 1.1 m behind the robot, passing 0.1 m to its right, on to 2 m ahead (Map B world
    500038): the goal point is on it 1 m ahead, not its first vertex 1.1 m back."""
    x = torch.linspace(-1.1, 2.0, 32)
    line = torch.stack([x, torch.full_like(x, -0.1)], dim=-1)
    goal = lookahead_point(line, torch.tensor([1.0]))
    torch.testing.assert_close(goal, torch.tensor([math.sqrt(1.0 - 0.01), -0.1]), atol=1e-5, rtol=0)
    # the first vertex (1.1 m back, beyond L_d) would give kappa = 2 * (-0.1) / 1.22 = -0.16: a turn towards it
    assert run(PurePursuit(lookahead_m=1.0), line)["pp_curvature"].item() == pytest.approx(-0.2, abs=1e-4)


def test_the_nearest_vertex_beyond_lookahead_is_the_goal_when_the_robot_is_far_off_the_line():
    # every vertex is more than L_d away; the one nearest the robot (the second) is the goal, at its distance
    line = torch.tensor([[-2.0, 1.5], [0.5, 1.5], [3.0, 1.5]])
    torch.testing.assert_close(lookahead_point(line, torch.tensor([1.0])), torch.tensor([0.5, 1.5]))


@pytest.mark.parametrize(
    ("speed_mps", "expected_m"), [(0.0, 0.6), (0.4, 0.6), (0.8, 1.0), (-0.8, 1.0), (1.0, 1.25), (5.0, 1.5)]
)
def test_velocity_scaled_lookahead_clamps(speed_mps, expected_m):
    pp = PurePursuit(use_velocity_scaled_lookahead=True)
    assert "velocity" in pp.in_keys
    out = run(pp, straight(0.2), velocity=torch.tensor([speed_mps, 0.0]))
    assert out["pp_lookahead_m"].item() == pytest.approx(expected_m)
    assert out["pp_curvature"].item() == pytest.approx(2 * 0.2 / expected_m**2, rel=1e-4)


def test_curvature_regulation_scales_speed_by_radius_ratio():
    # offset 0.8 at L = 1: g = (0.6, 0.8), kappa = 1.6, r = 0.625 < r_min = 1 -> v = 0.8 * 0.625 = 0.5
    off = run(PurePursuit(), straight(0.8))
    on = run(PurePursuit(use_curvature_regulation=True), straight(0.8))
    assert off["pp_action"][0].item() == pytest.approx(0.8)
    assert on["pp_action"][0].item() == pytest.approx(0.5, rel=1e-4)
    assert on["pp_action"][1].item() == pytest.approx(0.5 * 1.6, rel=1e-4)
    # bends wider than r_min are not slowed
    assert run(PurePursuit(use_curvature_regulation=True), arc(5.0))["pp_action"][0].item() == pytest.approx(
        0.8
    )


def test_curvature_regulation_floor_and_omega_saturation_keep_the_arc():
    # L = 0.5, offset 0.45: kappa = 3.6; regulated 0.8 / 3.6 = 0.22 is floored to 0.25, omega = 0.9
    reg = run(PurePursuit(lookahead_m=0.5, use_curvature_regulation=True), straight(0.45))
    assert reg["pp_action"].tolist() == pytest.approx([0.25, 0.9], rel=1e-4)
    # unregulated omega would be 0.8 * 3.6 = 2.88 > 2: v drops to 2 / 3.6 so omega / v stays kappa
    sat = run(PurePursuit(lookahead_m=0.5), straight(0.45))
    v, omega = sat["pp_action"].tolist()
    assert omega == pytest.approx(2.0)
    assert v == pytest.approx(2.0 / 3.6, rel=1e-4)


@pytest.mark.parametrize(
    ("angle_rad", "range_m", "expected_v"),
    [(0.0, 0.65, 0.4), (0.0, 0.2, 0.0), (0.0, 12.0, 0.8), (math.pi / 2, 0.2, 0.8), (0.0, float("nan"), 0.8)],
)
def test_proximity_regulation(angle_rad, range_m, expected_v):
    # v *= clamp((d - 0.3) / (1.0 - 0.3), 0, 1) for the nearest return within +-0.35 rad of forward
    pp = PurePursuit(use_proximity_regulation=True, lidar_angles_rad=LIDAR_ANGLES)
    lidar = torch.full((72,), 12.0)
    lidar[(LIDAR_ANGLES - angle_rad).abs().argmin()] = range_m
    out = run(pp, straight(0.0), lidar=lidar)
    assert out["pp_action"][0].item() == pytest.approx(expected_v, abs=1e-5)


def test_proximity_lidar_angle_mismatch_is_a_clear_error():
    pp = PurePursuit(use_proximity_regulation=True, lidar_angles_rad=LIDAR_ANGLES)
    with pytest.raises(ValueError, match="lidar_angles_rad"):
        run(pp, straight(0.0), lidar=torch.full((10,), 12.0))


@pytest.mark.parametrize(
    ("behavior", "expected"),
    [
        ("stop", [0.0, 0.0]),
        ("creep", [0.2, 0.0]),
        ("creep_to_goal", [0.2, math.pi / 4]),
        ("rotate_to_goal", [0.0, math.pi / 4]),
    ],
)
def test_invalid_centerline_behaviors(behavior, expected):
    pp = PurePursuit(invalid_behavior=behavior)
    assert ("goal_rel" in pp.in_keys) == behavior.endswith("_to_goal")
    out = run(pp, straight(0.5), valid=False, goal_rel=torch.tensor([3.0, 3.0]))
    assert out["pp_action"].tolist() == pytest.approx(expected, abs=1e-6)
    assert out["pp_curvature"].item() == 0.0


def test_creep_slows_near_obstacles_and_nan_centerline_counts_as_invalid():
    pp = PurePursuit(use_proximity_regulation=True, lidar_angles_rad=LIDAR_ANGLES, invalid_behavior="creep")
    lidar = torch.full((72,), 12.0)
    lidar[36] = 0.65  # straight ahead: half speed
    line = straight(0.3)
    line[5] = float("nan")
    out = run(pp, line, valid=True, lidar=lidar)
    assert out["pp_action"].tolist() == pytest.approx([0.1, 0.0], abs=1e-6)


@pytest.mark.parametrize(
    "centerline",
    [
        torch.zeros(20, 2),
        torch.full((20, 2), float("nan")),
        torch.tensor([[0.5, 0.2]]).repeat(20, 1),
        torch.tensor([[0.0, 1e-7], [0.0, 2e-7]]),
        torch.tensor([[0.4, 0.0]]),
        torch.tensor([[1e30, -1e30], [float("inf"), 0.0]]),
        torch.zeros(0, 2),
    ],
)
@pytest.mark.parametrize("valid", [True, False])
def test_degenerate_inputs_give_finite_bounded_commands(centerline, valid):
    pp = PurePursuit(use_velocity_scaled_lookahead=True, use_curvature_regulation=True)
    out = run(
        pp, centerline, valid=valid, velocity=torch.tensor([float("nan"), 0.0]), goal_rel=torch.zeros(2)
    )
    action = out["pp_action"]
    assert torch.isfinite(action).all() and torch.isfinite(out["pp_curvature"]).all()
    assert 0.0 <= action[0].item() <= 1.2
    assert abs(action[1].item()) <= 2.0


def test_batched_matches_per_element():
    lines = torch.stack([arc(2.0), arc(-4.0), straight(0.3, num_points=41), arc(8.0)]).reshape(2, 2, 41, 2)
    valid = torch.tensor([True, True, False, True]).reshape(2, 2, 1)
    goal = torch.tensor([[1.0, 1.0], [1.0, -1.0], [0.0, 2.0], [5.0, 0.0]]).reshape(2, 2, 2)
    pp = PurePursuit()
    batched = pp(TensorDict({"centerline": lines, "centerline_valid": valid, "goal_rel": goal}, [2, 2]))
    assert batched["pp_action"].shape == (2, 2, 2)
    for i in range(2):
        for j in range(2):
            single = run(pp, lines[i, j], valid=bool(valid[i, j]), goal_rel=goal[i, j])
            torch.testing.assert_close(batched["pp_action"][i, j], single["pp_action"])


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"lookahead_m": 0.0}, "lookahead_m"),
        ({"min_lookahead_m": 2.0}, "min_lookahead_m"),
        ({"desired_speed_mps": 2.0}, "desired_speed_mps"),
        ({"invalid_behavior": "fly"}, "invalid_behavior"),
        ({"proximity_stop_m": 1.5}, "proximity_stop_m"),
        ({"avoid_clearance_m": 0.0}, "avoid_clearance_m"),
        ({"avoid_shift_step_m": 0.6}, "avoid_shift_step_m"),
        ({"use_obstacle_avoidance": True}, "lidar_angles_rad"),
        ({"max_angular_speed_radps": float("nan")}, "max_angular_speed_radps"),
    ],
)
def test_bad_config_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PurePursuit(**kwargs)


def test_params_dataclass_keyword_overrides_and_unknown_names():
    import dataclasses

    from tr_forest import validation as V
    from tr_forest.modules.pure_pursuit import PurePursuitParams

    assert PurePursuit().params == PurePursuitParams()
    base = PurePursuitParams(lookahead_m=1.5, use_curvature_regulation=True)
    pp = PurePursuit(base, desired_speed_mps=0.5)  # keywords replace fields of the given params
    assert (pp.params.lookahead_m, pp.params.use_curvature_regulation, pp.params.desired_speed_mps) == (1.5, True, 0.5)
    lookahead = PurePursuit(lookahead_m=2).params.lookahead_m  # a YAML int reads as a float
    assert lookahead == 2.0 and isinstance(lookahead, float)
    torch.testing.assert_close(run(PurePursuit(base), arc(3.0))["pp_action"],
                               run(PurePursuit(lookahead_m=1.5, use_curvature_regulation=True), arc(3.0))["pp_action"])
    with pytest.raises(dataclasses.FrozenInstanceError):
        base.lookahead_m = 2.0
    with pytest.raises(ValueError, match="lookahead_m must be a finite number > 0, got 0"):
        dataclasses.replace(base, lookahead_m=0)  # replace checks again
    with pytest.raises(ValueError, match=r"^lookahed_m is not a parameter of PurePursuit \(allowed: lookahead_m, "):
        PurePursuit(lookahed_m=1.0)
    with pytest.raises(ValueError, match="params must be a PurePursuitParams or None"):
        PurePursuit({"lookahead_m": 1.0})
    with pytest.raises(V.ConfigError, match=r"^controller\.pure_pursuit\.lookahed_m is not a parameter"), \
            V.config_block("controller.pure_pursuit"):
        PurePursuit(lookahed_m=1.0)


def test_closed_loop_unicycle_tracks_a_5m_circle():
    """Exact unicycle integration at 10 Hz; the centerline is the circle ahead, sampled like TrailCenterline
    (20 points over 6 m of arc from the robot's foot on it). Start 0.3 m inside the circle."""
    radius, dt, steps = 5.0, 0.1, 600
    center = torch.tensor([0.0, radius], dtype=torch.float64)
    x, y, theta = 0.0, 0.3, 0.0
    pp = PurePursuit()
    valid, goal = torch.tensor([True]), torch.zeros(2)
    errors = []
    for step in range(steps):
        phi = math.atan2(y - center[1].item(), x - center[0].item())
        angles = phi + torch.linspace(0.0, 6.0, 20, dtype=torch.float64) / radius  # CCW, the robot's way
        world = center + radius * torch.stack([torch.cos(angles), torch.sin(angles)], -1)
        rel = world - torch.tensor([x, y], dtype=torch.float64)
        c, s = math.cos(theta), math.sin(theta)
        local = torch.stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]], -1).float()
        v, omega = pp.command(local, valid, goal_rel=goal)[0].tolist()
        if abs(omega) > 1e-9:
            x += v / omega * (math.sin(theta + omega * dt) - math.sin(theta))
            y -= v / omega * (math.cos(theta + omega * dt) - math.cos(theta))
        else:
            x += v * dt * math.cos(theta)
            y += v * dt * math.sin(theta)
        theta += omega * dt
        if step * dt >= 10.0:  # settled
            errors.append(abs(math.hypot(x - center[0].item(), y - center[1].item()) - radius))
    mean_error = sum(errors) / len(errors)
    assert mean_error < 0.05, mean_error  # measured: 1.4 mm


def disc_scan(pose, centre, radius_m, max_range_m=12.0, start_m=0.34):
    """LiDAR ranges of the env's 72 rays from ``pose`` (x, y, heading) to a disc: the sim's rays start 0.34 m out."""
    x, y, th = pose
    c, s_ = math.cos(th), math.sin(th)
    cx, cy = centre[0] - x, centre[1] - y
    rel = torch.tensor([c * cx + s_ * cy, -s_ * cx + c * cy])
    d = torch.stack([torch.cos(LIDAR_ANGLES), torch.sin(LIDAR_ANGLES)], -1)
    b = d @ rel
    disc = b * b - (rel @ rel - radius_m**2)
    t = b - torch.sqrt(disc.clamp_min(0.0))
    return torch.where((disc > 0) & (t > start_m), t, torch.full_like(t, max_range_m))


def test_avoidance_shifts_away_from_a_rock_and_not_without_one():
    pp = PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES)
    line = straight(0.0)
    free = torch.full((72,), 12.0)
    assert pp.avoidance_shift(line, free).item() == 0.0
    # a rock against the left edge 1.5 m ahead (inner edge 0.1 m left of the path): pass on the right, by the
    # smallest step that leaves 0.35 m (0.1 + 0.35 -> 0.3 m of shift: steps of 0.1)
    left_rock = disc_scan((0.0, 0.0, 0.0), (1.5, 0.3), 0.2)
    assert pp.avoidance_shift(line, left_rock).item() == pytest.approx(-0.3)
    right_rock = disc_scan((0.0, 0.0, 0.0), (1.5, -0.3), 0.2)
    assert pp.avoidance_shift(line, right_rock).item() == pytest.approx(0.3)
    # a return beyond avoid_range_m (+ clearance) of path is not an obstacle yet
    assert pp.avoidance_shift(line, disc_scan((0.0, 0.0, 0.0), (2.5, 0.0), 0.2)).item() == 0.0
    # avoidance off: the same scan leaves the command as the paper's Pure Pursuit
    plain = run(PurePursuit(), line)["pp_action"]
    off = run(PurePursuit(use_proximity_regulation=False, lidar_angles_rad=LIDAR_ANGLES), line, lidar=left_rock)
    torch.testing.assert_close(off["pp_action"], plain)
    steer = run(pp, line, lidar=left_rock)["pp_action"]
    assert steer[1].item() < -0.1  # turns right, away from the rock
    torch.testing.assert_close(run(pp, line, lidar=free)["pp_action"], plain)


def _drive_past(rock, radius_m, avoid: bool):
    """Unicycle at 10 Hz along a straight trail (y = 0) past a disc obstacle; returns the smallest gap between
    the robot's centre and the disc's edge, and the final pose."""
    pp = PurePursuit(use_obstacle_avoidance=avoid, lidar_angles_rad=LIDAR_ANGLES)
    x, y, th, dt, gap = 0.0, 0.0, 0.0, 0.1, math.inf
    for _ in range(80):
        xs = torch.linspace(0.0, 3.5, 20) + x
        c, s_ = math.cos(th), math.sin(th)
        dx, dy = xs - x, -y
        line = torch.stack([c * dx + s_ * dy, -s_ * dx + c * dy], -1)
        line = line[line[:, 0] >= -0.05]
        lidar = disc_scan((x, y, th), rock, radius_m)
        v, omega = run(pp, line, lidar=lidar)["pp_action"].tolist()
        x, y, th = x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th + omega * dt
        gap = min(gap, math.hypot(x - rock[0], y - rock[1]) - radius_m)
    return gap, (x, y, th)


@pytest.mark.parametrize(("rock", "radius_m"), [((2.0, 0.3), 0.2), ((2.0, -0.15), 0.15)])
def test_closed_loop_avoidance_passes_a_rock_on_the_trail(rock, radius_m):
    """A Map B on-trail rock: the robot's half width over the wheels is 0.28 m, so a gap under that is contact."""
    gap_plain, _ = _drive_past(rock, radius_m, avoid=False)
    gap, (x, y, th) = _drive_past(rock, radius_m, avoid=True)
    assert gap_plain < 0.15  # the paper's Pure Pursuit drives into it
    assert gap > 0.3  # passes it with room
    assert x > 5.5 and abs(y) < 0.05 and abs(th) < 0.05  # and is back on the trail centre afterwards


def test_best_effort_takes_the_widest_squeeze_when_no_shift_is_clear():
    # rocks 1 m ahead on both sides, 0.2 m from the path each (radius 0.15): no shift up to 0.5 m leaves 0.35 m
    both = torch.minimum(disc_scan((0.0, 0.0, 0.0), (1.0, 0.35), 0.15), disc_scan((0.0, 0.0, 0.0), (1.0, -0.5), 0.15))
    line = straight(0.0)
    strict = PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES)
    assert strict.avoidance_shift(line, both).item() == 0.0  # unshifted: 0.2 m from the left rock
    best = PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES, avoid_best_effort=True)
    # the gap between the rocks' edges runs from y = 0.2 to y = -0.35: its middle is y = -0.075, the nearest
    # tried shift -0.1 m
    assert best.avoidance_shift(line, both).item() == pytest.approx(-0.1)
    # with a clear shift, best effort changes nothing
    left_rock = disc_scan((0.0, 0.0, 0.0), (1.5, 0.3), 0.2)
    assert best.avoidance_shift(line, left_rock).item() == pytest.approx(-0.3)


def test_avoid_speed_caps_v_only_while_the_path_is_blocked():
    pp = PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES, avoid_speed_mps=0.5)
    line = straight(0.0)
    free = torch.full((72,), 12.0)
    assert run(pp, line, lidar=free)["pp_action"][0].item() == pytest.approx(0.8)
    left_rock = disc_scan((0.0, 0.0, 0.0), (1.5, 0.3), 0.2)
    out = run(pp, line, lidar=left_rock)
    assert out["pp_action"][0].item() == pytest.approx(0.5)
    assert out["pp_avoid_shift"].item() == pytest.approx(-0.3)
    # the point it steered at lies on the shifted path, 1 m ahead
    assert out["pp_goal_point"][1].item() == pytest.approx(-0.3, abs=1e-4)
    with pytest.raises(ValueError, match="avoid_speed_mps"):
        PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES, avoid_speed_mps=0.0)


def test_the_overlay_draws_the_point_pure_pursuit_steered_at_on_the_shifted_path():
    """A rock 1.5 m ahead, 0.3 m left of a straight trail: avoidance shifts the path 0.3 m to the right, so the goal
    point at L_d = 1 m is (sqrt(1 - 0.3^2), -0.3) = (0.954, -0.3), where the lookahead point on the unshifted
    centerline (what the overlay draws for a rollout without ``pp_goal_point``) is (1, 0). The video's dot is at
    the first."""
    import numpy as np

    from tr_forest.reporting.viz import GOAL_DOT_RGB, overlay_frame, overlay_goal_point
    from tr_forest.trail.camera import CameraModel

    pp = PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES)
    out = run(pp, straight(0.0), lidar=disc_scan((0.0, 0.0, 0.0), (1.5, 0.3), 0.2))
    assert out["pp_avoid_shift"].item() == pytest.approx(-0.3)
    steered = out["pp_goal_point"].numpy()
    np.testing.assert_allclose(steered, [0.95394, -0.3], atol=1e-4)
    drawn, unshifted = overlay_goal_point(out), overlay_goal_point(out.exclude("pp_goal_point"))
    assert (drawn == steered).all()
    np.testing.assert_allclose(unshifted, [1.0, 0.0], atol=1e-5)
    assert drawn[1] - unshifted[1] == pytest.approx(-0.3, abs=1e-5)  # the shift

    camera = CameraModel()
    out["pixels"] = torch.zeros(camera.height_px, camera.width_px, 3, dtype=torch.uint8)
    centres = []
    for td in (out, out.exclude("pp_goal_point")):
        dot = (overlay_frame(td, camera, scale=2) == GOAL_DOT_RGB).all(-1)
        assert dot.sum() > 10
        centres.append(np.argwhere(dot).mean(0)[::-1])  # (u, v) pixels of the dot's centre
    uv, in_front = camera.project(np.array([[*drawn, 0.0]]))
    assert in_front[0] and np.abs(centres[0] - 2 * uv[0]).max() < 1.5
    assert centres[0][0] > centres[1][0] + 20  # right of the unshifted point in the image


def test_avoid_behind_holds_the_shift_until_the_obstacle_is_past():
    line = straight(0.0)
    # a rock behind the robot's centre on the left: its returns lie at x < -0.35 m, within 0.5 m of the path's start
    beside_rear = disc_scan((0.0, 0.0, 0.0), (-0.45, 0.25), 0.1)
    kw = dict(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES, avoid_clearance_m=0.5)
    short = PurePursuit(**kw)
    assert short.avoidance_shift(line, beside_rear).item() == 0.0  # behind -0.3 m: not counted
    long = PurePursuit(**kw, avoid_behind_m=0.6)
    assert long.avoidance_shift(line, beside_rear).item() < 0.0


def test_the_turn_back_rotation_aims_at_the_unshifted_path():
    """Rotating in place onto a path straight behind, the LiDAR returns swing from side to side and with them the
    avoidance shift; a goal point on the shifted path flipped the turn's direction (a robot rotating back and
    forth beside a tree). The rotation aims at the path itself: the same direction with a return beside it."""
    pp = PurePursuit(use_obstacle_avoidance=True, lidar_angles_rad=LIDAR_ANGLES)
    behind = torch.stack([torch.linspace(0.0, -3.0, 21), torch.linspace(0.0, 0.05, 21)], -1)  # bearing ~ +179°
    free = torch.full((72,), 12.0)
    near_left = disc_scan((0.0, 0.0, 0.0), (0.0, 0.5), 0.15)  # a trunk beside the robot, by the path's start
    turn = {"fork_turn_back": torch.tensor([True])}
    shifted = run(pp, behind, lidar=near_left, **turn)
    # the return shifts the path, and the goal point on it lies right of straight behind (bearing ~ -175°)
    assert shifted["pp_avoid_shift"].item() == pytest.approx(0.1) and shifted["pp_goal_point"][1].item() < -0.05
    for lidar in (free, near_left):
        v, omega = run(pp, behind, lidar=lidar, **turn)["pp_action"].tolist()
        assert v == 0.0 and omega > 1.0  # rotating left in place, towards the path's side of straight behind
