"""The forest world, the robot and the TorchRL environment."""

from tr_forest.envs.forest_env import STATUS_NAMES, ForestTrailEnv
from tr_forest.envs.maps import MAP_A, MAP_B, MAP_C, MAPS, MapSpec, get_map_spec
from tr_forest.envs.sim import ForestSim
from tr_forest.envs.world import World, generate_world
from tr_forest.envs.gym_api import GYM_IDS, register_gym_envs

__all__ = [
    "ForestTrailEnv", "ForestSim", "MapSpec", "MAPS", "MAP_A", "MAP_B", "MAP_C", "World", "generate_world",
    "get_map_spec", "STATUS_NAMES", "GYM_IDS", "register_gym_envs",
]

register_gym_envs()
