"""ForestTrailEnv in TorchRL's batched machinery: ParallelEnv and a 2-worker collector (spawned processes)."""

import functools

import torch
from torchrl.collectors import MultiSyncCollector
from torchrl.envs import EnvCreator, ParallelEnv
from torchrl.envs.utils import check_env_specs

from tr_forest.envs import ForestTrailEnv


def make_env(map_name: str, seed: int) -> ForestTrailEnv:
    torch.set_num_threads(1)
    return ForestTrailEnv(map=map_name, map_seeds=seed)


def test_parallel_env_runs_independent_worlds():
    env = ParallelEnv(2, [EnvCreator(functools.partial(make_env, "A", 1)),
                          EnvCreator(functools.partial(make_env, "C", 2))])
    try:
        check_env_specs(env, seed=0)
        td = env.rollout(5)
        assert td.batch_size == torch.Size([2, 5])
        assert td["next", "pixels"].shape == (2, 5, 120, 160, 3)
        seeds = td["next", "privileged", "map_seed"][:, 0, 0].tolist()
        assert seeds == [1, 2]
        assert not torch.equal(td["next", "pixels"][0], td["next", "pixels"][1])
    finally:
        env.close()


def test_two_worker_collector():
    env_fn = functools.partial(make_env, "B", 4)
    collector = MultiSyncCollector([env_fn, env_fn], policy=None, frames_per_batch=20, total_frames=40)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    assert batches[0].numel() == 20
    assert torch.isfinite(batches[0]["next", "lidar"]).all()
