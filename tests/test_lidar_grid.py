"""LidarGridPlanner (LiDAR occupancy grid + A* + regulated pure pursuit, the stand-in for reference [54]): a wall of
returns marks its cells occupied and the cells before it free; the grid keeps its cells in the odometry frame when
it re-centres; A* finds the detour around a block at the optimal cost; in a corridor of synthetic LiDAR it steers
to the free side; shut in, it turns toward the goal; one grid per env of a batch; bad parameters are refused; the
factory wires it alone; it reaches the goal of a short Map A episode."""

import itertools
import math

import numpy as np
import pytest
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from tr_forest.modules import LidarGridPlanner, LidarGridPlannerParams
from tr_forest.modules.lidar_grid import NEIGHBOURS, RollingGrid, astar

torch.set_num_threads(1)

ANGLES = -np.pi + np.arange(72) * (2 * np.pi / 72)  # the env's 72 rays (ForestSim.lidar_angles_rad)
MAX_RANGE = 12.0


def scan_of_segments(segments, pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Ranges of the 72 rays from ``pose`` against line segments ((x0, y0), (x1, y1)), MAX_RANGE for no hit."""
    x, y, th = pose
    out = np.full(ANGLES.size, MAX_RANGE)
    for i, a in enumerate(ANGLES + th):
        d = np.array([math.cos(a), math.sin(a)])
        for (x0, y0), (x1, y1) in segments:
            e = np.array([x1 - x0, y1 - y0])
            den = d[0] * -e[1] + d[1] * e[0]
            if abs(den) < 1e-12:
                continue
            w = np.array([x0 - x, y0 - y])
            t = (w[0] * -e[1] + w[1] * e[0]) / den  # along the ray
            u = (d[0] * w[1] - d[1] * w[0]) / den  # along the segment
            if t > 0 and 0 <= u <= 1:
                out[i] = min(out[i], t)
    return out


def box(x0, x1, y0, y1):
    return [((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))]


# ------------------------------------------------------------------------------------------------------ the grid
def test_a_wall_of_returns_marks_its_cells_occupied_and_the_cells_before_it_free():
    p = LidarGridPlannerParams(max_free_range_m=6.0)
    grid = RollingGrid(p)
    pose = np.array([0.05, 0.05, 0.0])  # the middle of a cell, so the ray straight ahead runs along a row
    wall = [((3.0, -6.0), (3.0, 6.0))]  # x = 3 m, across the robot's way
    ranges = scan_of_segments(wall, pose)
    grid.integrate(pose, ANGLES, ranges, MAX_RANGE)
    hit = ranges < MAX_RANGE
    ends = pose[:2] + ranges[hit, None] * np.stack([np.cos(ANGLES[hit]), np.sin(ANGLES[hit])], -1)
    rows, cols = grid.cell_of(ends)
    inside = grid.inside(rows, cols)
    assert inside.sum() >= 25  # the rays within +-63 deg hit the wall inside the 8 m half-grid
    assert np.all(grid.log_odds[rows[inside], cols[inside]] == pytest.approx(p.log_odds_occupied))
    assert grid.occupied().sum() == len(set(zip(rows[inside].tolist(), cols[inside].tolist())))
    assert np.all(grid.xy_of(*np.nonzero(grid.occupied()))[:, 0] == pytest.approx(3.05))  # the wall's cells
    # straight ahead: free from the robot to 0.15 m short of the wall, occupied at it, unknown behind it
    xs = np.arange(0.05, 2.8, 0.1)
    r_ahead, c_ahead = grid.cell_of(np.stack([xs, np.full_like(xs, 0.05)], -1))
    assert np.all(grid.log_odds[r_ahead, c_ahead] == pytest.approx(p.log_odds_free))
    assert grid.occupied()[grid.cell_of(np.array([3.05, 0.05]))]
    assert grid.log_odds[grid.cell_of(np.array([4.05, 0.05]))] == 0.0
    # a beam without return frees cells out to max_free_range_m (6 m here), not beyond
    assert grid.log_odds[grid.cell_of(np.array([-5.45, 0.05]))] == pytest.approx(p.log_odds_free)
    assert grid.log_odds[grid.cell_of(np.array([-6.55, 0.05]))] == 0.0
    assert grid.clearance()[grid.cell_of(np.array([2.05, 0.05]))] == pytest.approx(1.0, abs=1e-6)


def test_the_grid_recentres_by_whole_cells_and_keeps_cells_in_the_odometry_frame():
    p = LidarGridPlannerParams()
    grid = RollingGrid(p)
    grid.log_odds[grid.cell_of(np.array([1.05, 0.55]))] = 3.0
    assert not grid.recentre(np.array([1.9, 0.0]))  # under recenter_distance_m
    assert grid.recentre(np.array([2.5, -0.4]))
    assert np.abs(grid.centre - (2.5, -0.4)).max() <= p.cell_size_m
    assert grid.occupied().sum() == 1 and grid.occupied()[grid.cell_of(np.array([1.05, 0.55]))]
    assert grid.recentre(np.array([40.0, 0.0])) and not grid.occupied().any()  # driven off the grid: all unknown


def test_stale_cells_fade_to_unknown():
    p = LidarGridPlannerParams(decay_per_step=0.9)
    grid = RollingGrid(p)
    grid.log_odds[grid.cell_of(np.array([5.0, 5.0]))] = p.log_odds_max
    empty = np.full(72, MAX_RANGE)
    for _ in range(18):  # 3.5 * 0.9^18 = 0.53 < 0.6
        grid.integrate(np.array([0.0, 0.0, 0.0]), ANGLES[:1], empty[:1], MAX_RANGE)
    assert not grid.occupied().any()


# ------------------------------------------------------------------------------------------------------ A*
def grid_graph_cost(cost: np.ndarray, start, goal) -> float:
    """The optimal cost of the same 8-connected graph as ``astar``'s, by scipy's Dijkstra."""
    n_r, n_c = cost.shape
    src, dst, w = [], [], []
    for r in range(n_r):
        for c in range(n_c):
            if not np.isfinite(cost[r, c]):
                continue
            for dr, dc, length in NEIGHBOURS:
                rr, cc = r + dr, c + dc
                if 0 <= rr < n_r and 0 <= cc < n_c and np.isfinite(cost[rr, cc]):
                    src.append(r * n_c + c)
                    dst.append(rr * n_c + cc)
                    w.append(length * 0.5 * (cost[r, c] + cost[rr, cc]))
    graph = coo_matrix((w, (src, dst)), shape=(n_r * n_c, n_r * n_c)).tocsr()
    return float(dijkstra(graph, indices=start[0] * n_c + start[1])[goal[0] * n_c + goal[1]])


def path_cost(cost, path) -> float:
    return sum(math.hypot(b[0] - a[0], b[1] - a[1]) * 0.5 * (cost[a] + cost[b]) for a, b in itertools.pairwise(path))


def test_astar_finds_the_detour_around_a_block_at_the_optimal_cost():
    cost = np.ones((60, 60))
    cost[10:51, 28:33] = np.inf  # a block of 41 x 5 cells between start and goal
    start, goal = (30, 5), (30, 55)
    path = astar(cost, start, goal)
    assert path[0] == start and path[-1] == goal
    assert all(np.isfinite(cost[c]) for c in path)
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in itertools.pairwise(path))  # 8-connected
    assert path_cost(cost, path) == pytest.approx(grid_graph_cost(cost, start, goal), rel=1e-9)
    assert all(r <= 9 or r >= 51 for r, c in path if 28 <= c <= 32)  # round one end of the block
    # its length (cells; the costs are 1) against the taut string round the block's corner cells (9 or 51, 28
    # and 32; the same both ways): within 6 %
    taut = math.dist(start, (51, 28)) + 4 + math.dist((51, 32), goal)
    assert taut <= path_cost(cost, path) < 1.06 * taut


def test_astar_pays_for_expensive_cells_and_gives_partial_paths():
    cost = np.ones((40, 40))
    cost[:, 20] = 50.0  # a costly column: crossed once, straight across
    path = astar(cost, (20, 2), (20, 37))
    assert sum(1 for c in path if c[1] == 20) == 1
    walled = cost.copy()
    walled[:, 20] = np.inf  # unreachable: the path to the reached cell nearest the goal
    partial = astar(walled, (20, 2), (20, 37), min_progress_m=5.0)
    assert partial[-1] == (20, 19)
    assert astar(walled, (20, 15), (20, 37), min_progress_m=5.0) is None  # 4 cells of progress < 5


# ------------------------------------------------------------------------------------------------------ the planner
def run_static(planner, segments, goal_rel, ticks=3):
    """``ticks`` scans of ``segments`` (robot frame) from a robot standing at a cell's centre; the last decision."""
    pose = (0.05, 0.05, 0.0)
    state = planner.new_state(pose[:2])
    ranges = scan_of_segments([((a + 0.05, b + 0.05), (c + 0.05, d + 0.05)) for (a, b), (c, d) in segments], pose)
    for _ in range(ticks):
        d = planner.decide(state, ranges, np.array(pose), np.asarray(goal_rel, float), 0.0)
    return d


def test_in_a_corridor_it_steers_to_the_free_side_of_a_block():
    planner = LidarGridPlanner(ANGLES, MAX_RANGE)
    walls = [((-2.0, 1.5), (12.0, 1.5)), ((-2.0, -1.5), (12.0, -1.5))]
    block = box(2.0, 2.6, -0.2, 1.5)  # the left two thirds of the corridor, 2 m ahead
    d = run_static(planner, walls + block, (10.0, 0.0))
    assert d.mode == "follow" and d.v > 0.15
    assert d.omega < -0.3 and d.carrot_robot[1] < -0.05  # to the right, the free side
    at_block = d.path[np.abs(d.path[:, 0] - 0.05 - 2.3) < 0.1] - 0.05  # robot frame
    assert len(at_block) and at_block[:, 1].max() < -0.2 - planner.params.inflation_radius_m + 0.05
    mirrored = run_static(planner, [((a, -b), (c, -e)) for (a, b), (c, e) in walls + block], (10.0, 0.0))
    assert mirrored.omega == pytest.approx(-d.omega, abs=0.05)
    open_ahead = run_static(planner, walls, (10.0, 0.0))  # no block: straight down the middle at cruise speed
    assert abs(open_ahead.omega) < 0.1 and open_ahead.v == pytest.approx(planner.params.desired_speed_mps)


def test_shut_in_it_turns_toward_the_goal():
    planner = LidarGridPlanner(ANGLES, MAX_RANGE)
    ring = [((0.5 * math.cos(a), 0.5 * math.sin(a)), (0.5 * math.cos(b), 0.5 * math.sin(b)))
            for a, b in zip(np.linspace(0, 2 * np.pi, 41)[:-1], np.linspace(0, 2 * np.pi, 41)[1:])]
    d = run_static(planner, ring, (-3.0, 2.0))
    assert d.mode == "no_path" and d.v == 0.0 and d.omega == pytest.approx(planner.params.no_path_turn_radps)
    d = run_static(planner, ring, (-3.0, -2.0))
    assert d.omega == pytest.approx(-planner.params.no_path_turn_radps)


def test_a_carrot_behind_rotates_in_place_first():
    planner = LidarGridPlanner(ANGLES, MAX_RANGE)
    d = run_static(planner, [], (-8.0, 1.0), ticks=1)
    assert d.mode == "rotate" and d.v == 0.0 and 0.0 < d.omega <= planner.params.rotate_speed_radps


def test_at_the_odometry_goal_the_target_moves_on_along_the_approach():
    planner = LidarGridPlanner(ANGLES, MAX_RANGE)
    state = planner.new_state()
    goal = np.array([5.0, 1.0])
    assert np.array_equal(planner._target(state, np.zeros(2), goal), goal)
    assert np.array_equal(planner._target(state, np.array([2.0, -1.0]), goal), goal)  # 3.6 m: a new approach
    assert np.array_equal(planner._target(state, np.array([4.0, 0.0]), goal), goal)  # 1.4 m: approach kept
    moved = planner._target(state, np.array([4.6, 0.6]), goal)  # 0.57 m from it: reached in odometry
    approach = np.array([3.0, 2.0]) / math.hypot(3.0, 2.0)  # from (2, -1), the last point 2 m or more away
    assert moved == pytest.approx(goal + 3.0 * approach)
    assert planner._target(state, np.array([6.0, 2.0]), goal + 1.0) == pytest.approx(moved)  # latched
    stays = LidarGridPlanner(ANGLES, goal_overshoot_m=0.0)
    assert np.array_equal(stays._target(stays.new_state(), np.array([4.6, 0.6]), goal), goal)


def test_with_no_path_and_the_goal_straight_behind_it_keeps_turning_one_way():
    planner = LidarGridPlanner(ANGLES, MAX_RANGE)
    ring = [((0.5 * math.cos(a), 0.5 * math.sin(a)), (0.5 * math.cos(b), 0.5 * math.sin(b)))
            for a, b in itertools.pairwise(np.linspace(0, 2 * np.pi, 41))]
    state = planner.new_state((0.05, 0.05))
    pose = np.array([0.05, 0.05, 0.0])
    ranges = scan_of_segments([((a + 0.05, b + 0.05), (c + 0.05, d + 0.05)) for (a, b), (c, d) in ring], pose)
    turns = [planner.decide(state, ranges, pose, np.array([-5.0, y]), 0.0).omega for y in (0.2, -0.2, 0.2, -0.2)]
    assert turns == [planner.params.no_path_turn_radps] * 4  # behind on either side: the first side kept
    assert planner.decide(state, ranges, pose, np.array([1.0, -5.0]), 0.0).omega < 0  # clearly right: right


def test_one_grid_per_env_and_a_new_episode_resets_its_own():
    planner = LidarGridPlanner(ANGLES, MAX_RANGE)
    scans = torch.tensor(np.stack([scan_of_segments(box(2.0, 2.5, -0.5, 0.5)), np.full(72, MAX_RANGE)]),
                         dtype=torch.float32)
    odom, goal, vel = torch.zeros(2, 3), torch.tensor([[10.0, 0.0], [10.0, 0.0]]), torch.zeros(2, 2)
    for _ in range(4):
        action = planner.command(scans, odom, goal, vel, torch.zeros(2, 1, dtype=torch.bool))
    assert action.shape == (2, 2)
    assert planner._states[0].grid.occupied().any() and not planner._states[1].grid.occupied().any()
    assert planner._states[0].grid.log_odds.min() == pytest.approx(4 * -0.4, abs=0.05)  # four scans
    planner.command(scans, odom, goal, vel, torch.tensor([[False], [True]]))
    assert planner._states[1].grid.log_odds.min() == pytest.approx(-0.4)  # one scan since its reset
    assert planner._states[0].grid.log_odds.min() < -1.5
    low, high = action.min(0).values, action.max(0).values
    assert low[0] >= 0.0 and high[0] <= planner.params.max_linear_speed_mps
    assert max(abs(low[1]), abs(high[1])) <= planner.params.max_angular_speed_radps


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"cell_size_m": 0.0}, "cell_size_m"),
    ({"replan_period": 0}, "replan_period"),
    ({"replan_period": 2.5}, "replan_period"),
    ({"log_odds_free": 0.4}, "log_odds_free"),
    ({"decay_per_step": 1.5}, "decay_per_step"),
    ({"min_lookahead_m": 2.0}, "min_lookahead_m"),
    ({"desired_speed_mps": 2.0}, "desired_speed_mps"),
    ({"proximity_stop_m": 1.5}, "proximity_stop_m"),
    ({"rotate_speed_radps": 3.0}, "rotate_speed_radps"),
    ({"unknown_cost": -1.0}, "unknown_cost"),
    ({"robot_half_width_m": float("nan")}, "robot_half_width_m"),
    ({"lookahed_m": 1.0}, "lookahed_m is not a parameter of LidarGridPlanner"),
])
def test_bad_parameters_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LidarGridPlanner(ANGLES, MAX_RANGE, **kwargs)


def test_bad_inputs_are_refused():
    with pytest.raises(ValueError, match="lidar_angles_rad"):
        LidarGridPlanner(None)
    with pytest.raises(ValueError, match="lidar_max_range_m"):
        LidarGridPlanner(ANGLES, 0.0)
    planner = LidarGridPlanner(ANGLES)
    with pytest.raises(ValueError, match="72 angles"):
        planner.decide(planner.new_state(), np.ones(10), np.zeros(3), np.array([1.0, 0.0]))


# ------------------------------------------------------------------------------------------------------ the env
def test_factory_wires_it_alone_and_it_reaches_a_short_map_a_goal():
    """World 100000 of Map A with the goal 8 m down the trail, the recipes' env (its camera rendered once: the
    planner reads none): the goal, no collision."""
    from tr_forest.evaluation.episodes import run_episode
    from tr_forest.training import factories as F

    cfg = F.compose_config("train_sac", ["policy.name=lidar_grid", "env.map=A", "env.map_seeds=100000",
                                         "+env.map_overrides={goal_distance_m:8.0}", "env.max_episode_s=25.0",
                                         "env.camera_period=1000"])  # it reads no camera: render once
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    try:
        actor, policy = F.make_policy_parts(cfg, env)
        assert actor is policy and isinstance(policy, LidarGridPlanner)
        assert policy.params.max_angular_speed_radps == float(env.base_env.action_high[1])
        assert policy.params.unknown_cost == cfg.policy.lidar_grid.unknown_cost
        assert policy.lidar_max_range_m == env.base_env.lidar_max_range_m
        env.set_seed(0)
        record, td = run_episode(env, policy)
    finally:
        env.close()
    assert record.status == "goal" and record.collisions == 0, (record.status, record.collisions)
    assert (td["action"][:, 0] >= 0).all() and (td["action"][:, 1].abs() <= 2.0).all()
