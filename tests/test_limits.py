"""The robot's physical limits (tr_forest.envs.limits): it passes just under each and fails just over it, and
Map B's generator keeps its roots and slopes under them."""

import pytest

from tr_forest.envs import limits
from tr_forest.envs.difficulty import difficulty
from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import MAPS


@pytest.mark.parametrize("height_m, passes", [(0.09, True), (0.13, False)])
def test_step_climb_limit(height_m, passes):
    assert limits.climb_step(height_m) is passes


@pytest.mark.parametrize("radius_m, passes", [(0.03, True), (0.05, False)])
def test_root_on_steepest_uphill_limit(radius_m, passes):
    assert limits.climb_root(radius_m, uphill_deg=11.0) is passes


@pytest.mark.parametrize("direction, under, over", [("up", 30.0, 38.0), ("down", 33.0, 40.0), ("across", 14.0, 18.0)])
def test_slope_limits(direction, under, over):
    assert limits.drive_slope(under, direction) is True
    assert limits.drive_slope(over, direction) is False


def test_no_flip_within_action_limits():
    assert limits.turn_flip(1.2, 2.0) is False
    assert limits.turn_flip(1.2, -2.0) is False


def test_map_b_stays_under_the_limits_with_a_margin():
    spec = MAPS["B"]
    assert spec.terrain_max_slope_deg <= 15.9 - 4.0  # cross-slope limit 15.9° (the binding one)
    for seed in range(5):
        world = generate_world(spec, seed)
        d = difficulty(world)
        assert d["max_slope_along_deg"] <= spec.terrain_max_slope_deg + 0.5
        assert d["max_slope_across_deg"] <= spec.terrain_max_slope_deg + 0.5
        # Roots: radius <= 3 cm, under the 3.5 cm passed on an 11° uphill.
        assert world.roots[:, 4].max() <= 0.03 + 1e-9
        assert d["min_free_width_m"] >= 0.8 - 1e-9


def test_limit_probes_refuse_bad_input():
    with pytest.raises(ValueError, match="height_m"):
        limits.climb_step(-0.1)
    with pytest.raises(ValueError, match="direction"):
        limits.drive_slope(10.0, "sideways")
