"""No leaks: create/close cycles and resets over many worlds keep RSS flat, a garbage-collected env releases its
pybullet client, and a world's client is freed when the next world is built."""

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
    # 1,200 different worlds, each built in a client of its own: the client of the world before is freed.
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
    from tr_forest.envs.generator import generate_world
    from tr_forest.envs.maps import get_map_spec
    from tr_forest.envs.sim import ForestSim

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


def test_each_world_gets_a_client_of_its_own_and_memory_stays_flat():
    """ForestSim.build replaces the client with the world: the bodies of earlier worlds are gone, and ten Map A
    worlds after two warm-up worlds add under 10 MiB. (Map B's 16 terrain meshes stay loaded once seen: a B worker
    grows about 14 MiB over its first 40 worlds, then is flat; benchmarks/memory.py.)"""
    env = ForestTrailEnv(map="A", map_seeds=list(range(12)), seed_mode="cycle")
    for _ in range(2):
        env.reset()
    before = rss_mib()
    for _ in range(10):
        env.reset()
    growth = rss_mib() - before
    bodies = p.getNumBodies(physicsClientId=env.sim.client)
    last_world = env.world.seed
    env.close()
    fresh = ForestTrailEnv(map="A", map_seeds=[last_world])
    fresh.reset()
    assert bodies == p.getNumBodies(physicsClientId=fresh.sim.client)  # only the current world's bodies
    fresh.close()
    assert growth < 10.0, growth
