"""Ablation stand-ins: bounded, finite, deterministic commands; the rules do what they say; they compose."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from tr_forest.modules import (
    ActionBlend,
    NaiveWaypointController,
    PurePursuit,
    RuleBasedPolicy,
    make_policy,
    make_sac_actor,
)

torch.set_num_threads(1)

ANGLES = torch.linspace(-math.pi, math.pi, 73)[:-1]
ENV_SPEC = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))


def random_inputs(n: int, seed: int = 0) -> TensorDict:
    """Random trails (curved, offset, some NaN, some invalid) and LiDAR scans with close and missing returns."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0, 6, 20)
    kappa = 2 * torch.randn(n, 1, generator=g)
    heading = kappa * s + torch.randn(n, 1, generator=g)
    step = torch.stack([torch.cos(heading), torch.sin(heading)], -1) * (6 / 19)
    centerline = torch.cumsum(step, dim=-2) + torch.randn(n, 1, 2, generator=g)
    centerline[::7, 3] = float("nan")
    lidar = 12 * torch.rand(n, 72, generator=g) ** 3
    lidar[::5, ::9] = float("nan")
    return TensorDict(
        {
            "centerline": centerline,
            "centerline_valid": torch.rand(n, 1, generator=g) > 0.2,
            "lidar": lidar,
            "goal_rel": 20 * torch.randn(n, 2, generator=g),
        },
        [n],
    )


@pytest.mark.parametrize("module", [RuleBasedPolicy(ANGLES), NaiveWaypointController()])
def test_bounded_finite_deterministic_over_random_inputs(module):
    td = random_inputs(2000)
    a = module(td.clone())[module.out_keys[0]]
    assert a.shape == (2000, 2)
    assert torch.isfinite(a).all()
    assert (a[:, 0] >= 0).all() and (a[:, 0] <= 1.2).all()
    assert (a[:, 1].abs() <= 2.0).all()
    assert torch.equal(a, module(td.clone())[module.out_keys[0]])


def test_keys_make_each_ablation_a_swap():
    assert RuleBasedPolicy(ANGLES).out_keys == ["sac_action"]  # replaces the SAC actor
    assert NaiveWaypointController().out_keys == ["pp_action"]  # replaces PurePursuit
    assert "goal_rel" not in NaiveWaypointController(invalid_behavior="stop").in_keys


def clear_lidar() -> torch.Tensor:
    return torch.full((72,), 12.0)


def straight(offset_m: float) -> torch.Tensor:
    x = torch.linspace(0, 6, 20)
    return torch.stack([x, torch.full_like(x, offset_m)], -1)


def test_rule_based_steers_back_to_the_trail():
    rules = RuleBasedPolicy(ANGLES)
    v, omega = rules.command(straight(0.2), torch.tensor([True]), clear_lidar()).tolist()
    assert v == pytest.approx(0.6)
    assert omega == pytest.approx(2.0 * 0.2)  # offset_gain * e, no heading error
    _, omega = rules.command(straight(-0.2), torch.tensor([True]), clear_lidar()).tolist()
    assert omega < 0


def test_rule_based_stops_and_turns_to_the_open_side():
    rules = RuleBasedPolicy(ANGLES)
    lidar = clear_lidar()
    lidar[36] = 0.3  # straight ahead, inside front_stop_m
    lidar[(ANGLES - 1.0).abs() < 0.3] = 2.0  # left is more cluttered than right
    assert rules.command(straight(0.0), torch.tensor([True]), lidar).tolist() == pytest.approx([0.0, -1.0])
    lidar[36] = 0.9  # inside front_slow_m only
    v, _ = rules.command(straight(0.0), torch.tensor([True]), lidar).tolist()
    assert v == pytest.approx(0.3)


def test_rule_based_side_clearance_pushes_away():
    rules = RuleBasedPolicy(ANGLES)
    lidar = clear_lidar()
    lidar[(ANGLES - 1.2).abs() < 0.05] = 0.25  # something close on the left
    _, omega = rules.command(straight(0.0), torch.tensor([True]), lidar).tolist()
    assert omega == pytest.approx(-1.0)


def test_naive_waypoint_law_is_proportional_bearing_at_constant_speed():
    naive = NaiveWaypointController()
    line = torch.tensor([[0.1, 0.1], [0.6, 0.4], [1.2, 0.9]])  # first vertex is within reach (0.14 m < 0.3 m)
    v, omega = naive.command(line, torch.tensor([True]), torch.zeros(2)).tolist()
    assert v == pytest.approx(0.8)
    assert omega == pytest.approx(1.5 * math.atan2(0.4, 0.6))


def test_naive_shares_pure_pursuit_fallback_when_no_trail():
    td = TensorDict(
        {
            "centerline": straight(0.3),
            "centerline_valid": torch.tensor([False]),
            "goal_rel": torch.tensor([2.0, 2.0]),
        },
        [],
    )
    torch.testing.assert_close(
        NaiveWaypointController()(td.clone())["pp_action"], PurePursuit()(td)["pp_action"]
    )


@pytest.mark.parametrize("ablation", ["full", "without_sac", "without_pure_pursuit"])
def test_ablations_compose_into_a_policy_within_env_bounds(ablation):
    actor = (
        RuleBasedPolicy(ANGLES) if ablation == "without_sac" else make_sac_actor(8, ENV_SPEC, hidden=(16,))
    )
    controller = NaiveWaypointController() if ablation == "without_pure_pursuit" else PurePursuit()
    policy = make_policy(actor, controller, ActionBlend(lambda_static=0.5))
    td = random_inputs(256)
    td["observation"] = torch.randn(256, 8)
    a = policy(td)["action"]
    assert torch.isfinite(a).all()
    assert ((a >= ENV_SPEC.space.low) & (a <= ENV_SPEC.space.high)).all()


def test_bad_config_names_the_parameter():
    with pytest.raises(ValueError, match="lidar_angles_rad"):
        RuleBasedPolicy(None)
    with pytest.raises(ValueError, match="front_stop_m"):
        RuleBasedPolicy(ANGLES, front_stop_m=2.0)
    with pytest.raises(ValueError, match="speed_mps"):
        NaiveWaypointController(speed_mps=3.0)
    with pytest.raises(ValueError, match="lidar"):
        RuleBasedPolicy(ANGLES).command(straight(0.0), torch.tensor([True]), torch.ones(10))
