"""gymnasium registration: ``import tr_forest`` then ``gymnasium.make("tr_forest/MapA-v0")`` (or MapB, MapC).

The gymnasium env is TorchRL's own bridge (`EnvBase.register_gym`) over ``ForestTrailEnv`` with the paper's
reward computed from privileged truth (`TrailReward(source="privileged")`), so a plain gymnasium user gets a
meaningful reward without building the perception chain. Observations are a dict of numpy arrays; the
``privileged`` entries are moved to ``info``. Extra keyword arguments of ``gymnasium.make`` go to
``ForestTrailEnv``.
"""

from __future__ import annotations

GYM_IDS = {"A": "tr_forest/MapA-v0", "B": "tr_forest/MapB-v0", "C": "tr_forest/MapC-v0"}


def make_env_for_gym(map: str = "A", **kwargs):
    from torchrl.envs import TransformedEnv

    from tr_forest.envs.forest_env import ForestTrailEnv
    from tr_forest.transforms import TrailReward

    return TransformedEnv(ForestTrailEnv(map=map, **kwargs), TrailReward(source="privileged"))


def register_gym_envs() -> None:
    import gymnasium

    from tr_forest.envs.forest_env import ForestTrailEnv

    for map_name, env_id in GYM_IDS.items():
        if env_id in gymnasium.registry:
            continue
        ForestTrailEnv.register_gym(env_id, entry_point=make_env_for_gym, map=map_name, backend="gymnasium",
                                    to_numpy=True, info_keys=["privileged"])
