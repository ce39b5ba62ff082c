"""ActionShield (tr_forest.modules.shield): Pure Pursuit's arc check and back-off on the blended command."""

import math

import pytest
import torch
from tensordict import TensorDict

from tr_forest.modules import ActionBlend, ActionShield, NaiveWaypointController, PurePursuit
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError

ANGLES = torch.linspace(-math.pi, math.pi, 73)[:-1]


def ranges_with_return(x: float, y: float) -> torch.Tensor:
    """A 72-ray scan with one return at (x, y) m in the robot's frame, nothing else in range."""
    ranges = torch.full((72,), math.inf)
    ranges[int(torch.argmin((ANGLES - math.atan2(y, x)).abs()))] = math.hypot(x, y)
    return ranges


def shielded(action, lidar, recovery=None):
    td = TensorDict({"action": torch.tensor(action), "lidar": lidar}, [])
    if recovery is not None:
        td["stuck_recovery"] = torch.tensor([recovery])
    return ActionShield(PurePursuit(use_arc_check=True, lidar_angles_rad=ANGLES))(td)


def test_a_blended_command_into_a_trunk_is_turned_away_and_a_clear_one_passes():
    """A return 0.6 m ahead, 0.1 m left: straight on at 0.8 m/s (SAC's share having undone Pure Pursuit's turn)
    would touch it; the shield drives the nearest clear curvature at the evade speed, 0.3 m/s, to the right."""
    td = shielded([0.8, 0.0], ranges_with_return(0.6, 0.1))
    v, omega = td["action"].tolist()
    assert v == pytest.approx(0.3) and omega < -0.1 and bool(td["shield_active"])
    clear = shielded([0.8, 0.0], ranges_with_return(0.6, 1.5))  # beside the arc: unchanged, bit for bit
    assert torch.equal(clear["action"], torch.tensor([0.8, 0.0])) and not bool(clear["shield_active"])


def test_a_back_off_holds_whatever_the_blend_says():
    td = shielded([0.6, 0.5], torch.full((72,), math.inf), recovery=True)
    assert td["action"].tolist() == pytest.approx([-0.25, 0.0]) and bool(td["shield_active"])
    assert torch.equal(shielded([0.6, 0.5], torch.full((72,), math.inf), recovery=False)["action"],
                       torch.tensor([0.6, 0.5]))


def test_the_shield_needs_pure_pursuits_checks():
    with pytest.raises(ConfigError, match="controller.name='pure_pursuit'"):
        ActionShield(NaiveWaypointController())
    with pytest.raises(ConfigError, match="use_arc_check=true"):
        ActionShield(PurePursuit(), arc_check=True)  # built without the LiDAR's ray angles
    plain = ActionShield(PurePursuit())  # Pure Pursuit without its arc check: the shield keeps only the back-off
    assert not plain.arc_check and plain.in_keys == ["action"]
    td = plain(TensorDict({"action": torch.tensor([0.8, 0.0]), "stuck_recovery": torch.tensor([True])}, []))
    assert td["action"].tolist() == pytest.approx([-0.25, 0.0])
    with pytest.raises(ConfigError, match="arc_check must be a bool"):
        ActionShield(PurePursuit(use_arc_check=True, lidar_angles_rad=ANGLES), arc_check=1)


def test_blend_shield_puts_the_shield_after_the_blend_and_off_is_the_plain_blend():
    pp = PurePursuit(use_arc_check=True, lidar_angles_rad=ANGLES)
    assert isinstance(F.make_blend({"mode": "static", "shield": False}, pp), ActionBlend)
    assert isinstance(F.make_blend({"mode": "static"}), ActionBlend)  # a run from before the key
    chain = F.make_blend({"mode": "static", "lambda_static": 1.0, "shield": True}, pp)
    td = TensorDict({"sac_action": torch.tensor([0.8, 0.0]), "pp_action": torch.tensor([0.3, -1.0]),
                     "lidar": ranges_with_return(0.6, 0.1)}, [])
    out = chain(td)
    assert out["action"][0].item() == pytest.approx(0.3) and out["action"][1].item() < -0.1
    with pytest.raises(ConfigError, match="blend.shield must be a bool"):
        F.make_blend({"shield": "yes"}, pp)
    with pytest.raises(ConfigError, match="needs the controller"):
        F.make_blend({"shield": True})
    # the naive waypoint controller has no checks to run: the plain blend
    assert isinstance(F.make_blend({"shield": True}, NaiveWaypointController()), ActionBlend)
