"""Difficulty metrics on hand-built worlds, and the privileged oracle planner (plans around obstacles, reaches the
goal on a fixed world of every map)."""

import dataclasses

import numpy as np
import pytest
import torch

from tr_forest.envs import ForestTrailEnv
from tr_forest.envs.difficulty import difficulty, free_widths
from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import MAPS
from tr_forest.envs.world import Terrain, Trail
from tr_forest.modules.oracle import OraclePlanner

STRAIGHT = MAPS["A"].with_overrides(
    max_curvature_per_m=0.0, tree_density_per_m2=0.0, bush_density_per_m2=0.0, low_branches_per_10m=0.0,
    rocks_per_10m=0.0, dirt_patches_per_m2=0.0, trail_width_m=(1.0, 1.0),
)


def straight_world(**fields):
    """A straight 1 m trail along +x from x = -3 to 26 m, start at 0, goal at 20 m, nothing else unless given."""
    world = generate_world(STRAIGHT, 0)
    empty = {k: np.zeros((0, getattr(world, k).shape[1])) for k in ("trees", "bushes", "rocks", "logs", "roots")}
    return dataclasses.replace(world, **{**empty, **fields})


def test_difficulty_of_a_hand_built_world():
    rock = np.array([[10.0, 0.3, 0.2]])  # reaches from y = 0.1 to 0.5: into the trail (half width 0.5)
    tree = np.array([[15.0, 2.0, 0.2, 6.0]])  # 1.3 m off the edge: not in the trail
    k, amp = 2 * np.pi / 20.0, 0.5
    terrain = Terrain(amplitude=amp, key=0, wave_vectors=np.array([[k, 0.0]]), phases=np.zeros(1),
                      weights=np.array([amp]))
    branch = Trail(np.stack([np.linspace(8, 14, 61), np.linspace(0, 6, 61)], 1), np.full(61, 1.0), is_route=False)
    world = straight_world(rocks=rock, trees=tree, terrain=terrain, branches=[branch])
    d = difficulty(world)
    assert d["tortuosity"] == pytest.approx(1.0, abs=0.01)
    # Free lateral span at the rock: from the scan limit (edge + 0.3 = -0.8) up to the rock's near side (+0.1).
    assert d["min_free_width_m"] == pytest.approx(0.9, abs=0.05)
    assert d["obstacles_in_trail"] == 1
    assert d["max_slope_along_deg"] == pytest.approx(np.rad2deg(np.arctan(amp * k)), abs=0.3)
    assert d["max_slope_across_deg"] == pytest.approx(0.0, abs=0.1)
    assert d["forks"] == 1 and d["dead_ends"] == 1
    widths = free_widths(world)
    assert widths.max() == pytest.approx(1.6, abs=0.05)  # open trail: 1 m plus 0.3 m either side


def test_oracle_plans_around_an_obstacle_in_the_trail():
    rock = np.array([[10.0, 0.15, 0.25]])  # blocks the centre line and the left half
    world = straight_world(rocks=rock)
    plan = OraclePlanner(STRAIGHT).plan(world)
    assert plan["feasible"]
    assert plan["min_clearance_m"] >= 0.04 - 1e-9
    at_rock = plan["xy"][np.argmin(np.abs(plan["xy"][:, 0] - 10.0))]
    assert at_rock[1] < 0.15 - 0.25 - 0.3  # passes on the right, at least a footprint radius clear
    far = plan["xy"][np.abs(plan["xy"][:, 0] - 10.0) > 4.0]
    assert np.abs(far[:, 1]).max() < 0.1  # and keeps to the centre elsewhere


@pytest.mark.parametrize("map_name, seed", [("A", 300000), ("B", 300001), ("C", 300002)])
def test_oracle_reaches_the_goal_on_a_fixed_world(map_name, seed):
    torch.manual_seed(0)
    env = ForestTrailEnv(map=map_name, map_seeds=seed, camera_period=10_000, lighting_effects=False)
    env.set_seed(0)
    oracle = OraclePlanner(env.map_spec)
    td = env.reset()
    for step in range(450):  # 45 s for a 20 m route: the oracle needs about 30 s
        td = env.step(oracle(td))["next"]
        if td["done"].item():
            break
    assert td["privileged", "goal_reached"].item(), f"status {td['privileged', 'status'].item()} at step {step}"
    assert td["privileged", "collision_count"].item() == 0
    env.close()


def test_oracle_refuses_bad_parameters():
    with pytest.raises(ValueError, match="lookahead_m"):
        OraclePlanner(MAPS["A"], lookahead_m=0.0)
    with pytest.raises(TypeError, match="map_spec"):
        OraclePlanner("A")
