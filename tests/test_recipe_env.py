"""The library builds the recipes' robot: make_recipe_env and the chain's defaults match configs/train_sac.yaml."""

import numpy as np
import torch

from tr_forest.training.factories import make_recipe_env
from tr_forest.transforms import CenterlineCarryOver, ForkChoice


def test_make_recipe_env_is_the_recipes_stack():
    env = make_recipe_env("C", ["env.map_seeds=[3]", "env.max_episode_s=1.0"])
    transforms = list(env.transform)
    carry = next(t for t in transforms if isinstance(t, CenterlineCarryOver))
    assert carry.smoothing_gain == 0.1 and any(isinstance(t, ForkChoice) for t in transforms)
    assert np.allclose(np.rad2deg(env.base_env.sim.lidar_sensor.beams_rad), [0, -4, -8, -15])
    assert env.base_env.world is None or env.base_env.map_spec.name.startswith("C")
    td = env.reset()
    assert td["observation"].shape == (33,) and td["fork_choice"].shape == (1,)
    td["action"] = torch.tensor([0.5, 0.0])
    assert env.step(td)["next", "step_count"].item() == 1
    env.close()
