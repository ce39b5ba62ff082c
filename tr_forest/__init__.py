"""tr-forest: a TorchRL stack for vision-guided robot navigation on forest trails.

``import tr_forest`` registers the gymnasium ids ``tr_forest/Map{A,B,C}-v0`` and
``tr_forest/Map{A,B,C}-Perception-v0`` (see ``tr_forest.gym_envs``); the import stays light: the env classes load
when ``gymnasium.make`` builds one.
"""

__version__ = "0.1.0"

from tr_forest.gym_envs import register_gym_envs as _register_gym_envs

_register_gym_envs()
