"""The forest world, the robot and the TorchRL environment."""

# first, before any module below imports pybullet: it loads here without printing its build-time banner
from tr_forest.envs._pybullet import import_pybullet

import_pybullet()

from tr_forest.envs.forest_env import STATUS_NAMES, ForestTrailEnv, base_env
from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import MAP_A, MAP_B, MAP_C, MAPS, MapSpec, get_map_spec
from tr_forest.envs.sim import ForestSim
from tr_forest.envs.world import World

__all__ = [
    "MAPS",
    "MAP_A",
    "MAP_B",
    "MAP_C",
    "STATUS_NAMES",
    "ForestSim",
    "ForestTrailEnv",
    "MapSpec",
    "World",
    "base_env",
    "generate_world",
    "get_map_spec",
]
