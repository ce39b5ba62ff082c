"""Repeatable episodes: the same (map, map seed, env seed) gives a bit-identical episode, whether the env is fresh
or ran other episodes before, in TorchRL, through gymnasium's ``reset(seed=...)``, and in a collector worker."""

import functools

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.collectors import Collector, MultiSyncCollector

from tr_forest.envs import ForestTrailEnv

torch.set_num_threads(1)


def episode(env, seed, steps=40):
    """Pose, LiDAR and pixels of every step of one episode under a fixed, time-varying command."""
    env.set_seed(seed)
    td = env.reset()
    out = [td["privileged", "pose"].clone(), td["lidar"].clone(), td["pixels"].clone()]
    for i in range(steps):
        td["action"] = torch.tensor([0.9, 1.5 * np.sin(i / 4)], dtype=torch.float32)
        td = env.step(td)["next"]
        out += [td["privileged", "pose"].clone(), td["lidar"].clone(), td["pixels"].clone()]
        if td["done"].item():
            break
    return out


def assert_identical(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert torch.equal(x, y), (x - y).abs().max()


def test_episode_does_not_depend_on_the_episodes_before_it():
    env = ForestTrailEnv(map="B", map_seeds=[11, 12], max_episode_s=2.5)
    first = episode(env, 7)
    again = episode(env, 7)  # the last command of the previous episode used to keep driving the wheels
    episode(env, 8)
    episode(env, 9)
    after_others = episode(env, 7)
    env.close()
    fresh = ForestTrailEnv(map="B", map_seeds=[11, 12], max_episode_s=2.5)
    from_fresh = episode(fresh, 7)
    fresh.close()
    assert_identical(first, again)
    assert_identical(first, after_others)
    assert_identical(first, from_fresh)


def test_a_world_renders_and_drives_the_same_whoever_built_the_worlds_before():
    """Nothing the robot senses may depend on the worlds built before in the process. With bodies pooled across
    worlds in one client, the same Map B world driven for 6 s ended 8 mm apart (world 500005 after 500001 against
    a fresh env); every world now gets a client of its own (ForestSim.build)."""
    env = ForestTrailEnv(map="B", map_seeds=[500001], max_episode_s=6.0, start_noise=False)
    episode(env, 7, steps=60)
    env.set_map_seeds([500005])
    after_world_1 = episode(env, 7, steps=60)
    env.close()
    fresh = ForestTrailEnv(map="B", map_seeds=[500005], max_episode_s=6.0, start_noise=False)
    from_fresh = episode(fresh, 7, steps=60)
    fresh.close()
    assert len(after_world_1) > 3 * 40  # the robot drove at least 4 s, long enough for contacts to reorder
    assert_identical(after_world_1, from_fresh)


def test_gymnasium_reset_with_a_seed_repeats_the_episode():
    import gymnasium

    import tr_forest.envs  # noqa: F401  (registers the gymnasium ids)

    env = gymnasium.make("tr_forest/MapA-v0", map_seeds=[3, 4], max_episode_s=3.0, disable_env_checker=True)

    def run(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["lidar"].copy(), obs["pixels"].copy()]
        for i in range(20):
            obs, reward, terminated, truncated, _ = env.step(np.array([0.9, np.sin(i / 3)], dtype=np.float32))
            out += [obs["lidar"].copy(), obs["odom"].copy(), np.asarray(reward).copy()]
            if np.any(terminated) or np.any(truncated):
                break
        return out

    a = run(0)
    b = run(0)
    run(1)
    c = run(0)
    env.close()
    for x, y, z in zip(a, b, c, strict=True):
        assert np.array_equal(x, y) and np.array_equal(x, z)


def seeded_env(seed: int) -> ForestTrailEnv:
    torch.set_num_threads(1)
    env = ForestTrailEnv(map="C", map_seeds=[5, 6], max_episode_s=1.5, action_out_of_range="clip")
    env.set_seed(seed)
    return env


def lidar_policy() -> TensorDictModule:
    torch.manual_seed(0)
    net = nn.Sequential(nn.Linear(72, 2), nn.Tanh())
    return TensorDictModule(net, in_keys=["lidar"], out_keys=["action"])


def test_collector_worker_gives_the_same_frames_as_the_main_process():
    make = functools.partial(seeded_env, 3)
    policy = lidar_policy()
    kw = {"frames_per_batch": 40, "total_frames": 40}
    local = Collector(make(), policy, **kw)
    try:
        [local_batch] = list(local)
    finally:
        local.shutdown()
    remote = MultiSyncCollector([make], policy, **kw)
    try:
        [remote_batch] = list(remote)
    finally:
        remote.shutdown()
    remote_batch = remote_batch.reshape(-1)
    assert local_batch["next", "done"].any()  # the 40 frames span several episodes (15 steps each)
    for key in ("action", ("next", "lidar"), ("next", "pixels"), ("next", "privileged", "pose"),
                ("next", "privileged", "map_seed")):
        assert torch.equal(local_batch[key], remote_batch[key]), key
