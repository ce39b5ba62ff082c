"""recipes/eval_centerline.py scores the measured centerline: ForkChoice is left out unless asked for."""

import importlib.util
from pathlib import Path

import torch

from tr_forest.transforms import CenterlineCarryOver, ForkChoice

torch.set_num_threads(1)
RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "eval_centerline.py"


def _recipe():
    spec = importlib.util.spec_from_file_location("eval_centerline", RECIPE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _kinds(env) -> list[type]:
    return [type(t) for t in env.transform]


def test_route_follower_env_drops_the_fork_rule_unless_overridden():
    recipe = _recipe()
    env = recipe.route_follower_env("C", [200000], [])
    kinds = _kinds(env)
    carry = next(t for t in env.transform if isinstance(t, CenterlineCarryOver))
    assert ForkChoice not in kinds
    assert carry.smoothing_gain == 0.1  # the recipes' carry-over, as Pure Pursuit sees it
    env.close()
    env = recipe.route_follower_env("C", [200000], ["perception.fork={}"])
    assert ForkChoice in _kinds(env)
    env.close()
