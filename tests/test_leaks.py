"""No leaks: create/close cycles and resets over many worlds keep RSS flat, a garbage-collected env releases its
pybullet client, and the body pool stops growing."""

import gc

import psutil
import pybullet as p
import pytest
import torch

from tr_forest.envs import ForestTrailEnv

torch.set_num_threads(1)


def rss_mib() -> float:
    gc.collect()
    return psutil.Process().memory_info().rss / 2**20


def test_garbage_collected_env_releases_its_client():
    env = ForestTrailEnv(map="A", map_seeds=1)
    env.reset()
    cid = env.sim.client
    sim = env.sim
    del env, sim
    gc.collect()
    assert not p.isConnected(cid)
    closed = ForestTrailEnv(map="A", map_seeds=1)
    sim = closed.sim
    closed.close()
    assert sim.client is None and sim._p["physicsClientId"] == -1  # pybullet reuses client ids: never touch it
    closed.close(raise_if_closed=False)  # a second close is harmless


def create_close_growth(cycles: int) -> float:
    def cycle():
        env = ForestTrailEnv(map="A", map_seeds=1)
        env.reset()
        env.close()

    for _ in range(2):
        cycle()
    before = rss_mib()
    for _ in range(cycles):
        cycle()
    return rss_mib() - before


@pytest.mark.slow
def test_50_create_close_cycles_grow_rss_by_under_20_mib():
    # pybullet never frees a mesh passed in memory (6 MiB per ground grid, kept after disconnect): meshes go
    # through OBJ files (assets.MeshFiles). Measured 0.1-0.17 MiB per cycle on A, B and C.
    growth = create_close_growth(50)
    assert growth < 20.0, growth


@pytest.mark.slow
def test_1000_resets_across_worlds_grow_rss_by_under_30_mib():
    # 1,200 different worlds: the first 200 fill the body pool to about its size, the next 1,000 are all new
    # (measured: +21 MiB and +335 bodies over 800 new worlds, about 0.3 s per reset).
    env = ForestTrailEnv(map="A", map_seeds=list(range(1200)), seed_mode="cycle")
    for _ in range(200):
        env.reset()
    before = rss_mib()
    bodies = p.getNumBodies(physicsClientId=env.sim.client)
    for _ in range(1000):
        env.reset()
    growth = rss_mib() - before
    grown = p.getNumBodies(physicsClientId=env.sim.client) - bodies
    env.close()
    assert growth < 30.0, (growth, grown)


def test_meshes_go_through_shared_files_and_a_rebuilt_sim_frees_them():
    from tr_forest.envs.assets import MeshFiles
    from tr_forest.envs.maps import get_map_spec
    from tr_forest.envs.sim import ForestSim
    from tr_forest.envs.world import generate_world

    tri = {"vertices": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "indices": [0, 1, 2], "uvs": [[0, 0], [1, 0], [0, 1]],
           "normals": [[0, 0, 1]] * 3}
    assert MeshFiles.path(**tri) == MeshFiles.path(**tri)  # identical meshes share one file
    with pytest.raises(ValueError, match="mesh arrays disagree"):
        MeshFiles.path(**{**tri, "indices": [0, 1, 3]})
    world = generate_world(get_map_spec("B"), 3)  # the largest meshes: a 1-m-grid heightfield, visual + collision

    def cycle():
        sim = ForestSim(lighting_effects=False)
        sim.build(world)
        sim.close()

    cycle()
    before = rss_mib()
    for _ in range(4):
        cycle()
    assert (rss_mib() - before) / 4 < 1.5  # 5.4 MiB per cycle while meshes were passed in memory


def test_bounded_pool_evicts_least_recently_used_shapes_and_keeps_worlds_identical():
    """pool_max_bodies only caches: a world built after evictions senses exactly what a fresh env senses."""
    from test_determinism import assert_identical, episode

    env = ForestTrailEnv(map="B", map_seeds=[11], max_episode_s=1.5)
    scene = env.sim.scene
    scene.pool_max_bodies = 60  # far below one world's bodies: every build evicts everything stale
    episode(env, 7, steps=1)
    for seed in (12, 13):
        env.set_map_seeds([seed])
        episode(env, 7, steps=1)
        in_use = sum(scene._in_use.values())
        assert scene.pooled_bodies == max(60, in_use)  # the current world's bodies always stay
        assert p.getNumBodies(physicsClientId=env.sim.client) == scene.pooled_bodies + 1  # + the robot
    assert scene.evicted_bodies > 0
    env.set_map_seeds([11])
    after_evictions = episode(env, 7, steps=12)
    env.close()
    fresh = ForestTrailEnv(map="B", map_seeds=[11], max_episode_s=1.5)
    fresh.sim.scene.pool_max_bodies = None
    assert_identical(after_evictions, episode(fresh, 7, steps=12))
    fresh.close()


def test_pool_eviction_order_is_least_recently_used():
    from tr_forest.envs.scene import Scene

    with pytest.raises(ValueError, match=r"^pool_max_bodies must be an int >= 1, got 0$"):
        Scene(0, pool_max_bodies=0)
    env = ForestTrailEnv(map="A", map_seeds=[1], max_episode_s=1.0)
    scene = env.sim.scene
    scene.pool_max_bodies = None
    for seed in (1, 2, 3):
        env.set_map_seeds([seed])
        env.reset()
    used_now = {k for k, n in scene._in_use.items() if n}
    last = dict(scene._last_used)
    stale = sorted((k for k in scene._pool if k not in used_now), key=lambda k: last[k])
    oldest, newest = [k for k in stale if last[k] == 1], [k for k in stale if last[k] == 2]
    assert oldest and newest
    n_oldest = sum(len(scene._pool[k]) for k in oldest)
    scene._evict(scene.pooled_bodies - n_oldest)  # exactly the shapes last used by world 1
    assert not set(oldest) & set(scene._pool) and set(newest) <= set(scene._pool)
    assert used_now <= set(scene._pool)
    env.close()
