"""collector.backend=ray (tr_forest.training.distributed): the config checks (fast, no Ray needed), and, with Ray
installed, a local loopback cluster whose workers collect exactly what in-process collectors collect and a
2,000-frame recipes/train_sac.py run on two Ray workers (slow)."""

from __future__ import annotations

import copy
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType

from tr_forest.training import distributed as D
from tr_forest.training import factories as F
from tr_forest.training.collection import make_collector

ROOT = Path(__file__).resolve().parents[1]
needs_ray = pytest.mark.skipif(not D.ray_available(), reason="ray is not installed: pip install -e '.[distributed]'")


def ray_cfg(*overrides: str):
    return F.compose_config("train_sac", ["collector.backend=ray", *overrides])


def test_yaml_defaults_are_local_and_name_every_ray_key():
    cfg = F.compose_config("train_sac")
    assert cfg.collector.backend == "local"
    assert tuple(cfg.collector.ray) == D.RAY_KEYS
    assert D.check_backend(OmegaConf.to_container(cfg.collector)) == "local"


@pytest.mark.parametrize("overrides, message", [
    (["collector.backend=rey"], "collector.backend"),
    (["collector.backend=null"], "collector.backend"),
    (["collector.ray.num_collectors=0"], "collector.ray.num_collectors"),
    (["collector.ray.num_collectors=1.5"], "collector.ray.num_collectors"),
    (["collector.ray.remote_cpus=0"], "collector.ray.remote_cpus"),
    (["collector.ray.remote_memory_gib=-1"], "collector.ray.remote_memory_gib"),
    (["collector.ray.local_num_cpus=0"], "collector.ray.local_num_cpus"),
    (["collector.ray.sync=yes"], "collector.ray.sync"),
    (["collector.ray.ray_init_config=ray://head:10001"], "collector.ray.ray_init_config"),
    (["+collector.ray.num_cpus=4"], "unknown keys ['num_cpus']"),
    (["~collector.ray.sync"], "missing keys ['sync']"),
    (["collector.ray=4"], "collector.ray must be a mapping"),
    (["collector.num_workers=2"], "collector.ray.num_collectors"),
    (["collector.ray.sync=true", "collector.frames_per_batch=501"], "multiple of collector.ray.num_collectors=2"),
    (["collector.init_random_frames=100"], "collector.init_random_frames must be 0"),
    (["collector.mode=async"], "collector.mode='async' is for collector.backend=local"),
])
def test_make_collector_rejects_bad_ray_config_before_building_anything(overrides, message):
    with pytest.raises(ValueError) as err:  # policy and env factory are never touched
        make_collector(ray_cfg(*overrides), policy=None, make_train_env=None)
    assert message in str(err.value)


def test_worker_seeds_are_distinct_and_reproducible():
    seeds = [D.worker_seed(7, i) for i in range(4)]
    assert len(set(seeds)) == 4
    assert seeds == [D.worker_seed(7, i) for i in range(4)]
    assert D.worker_seed(8, 0) != seeds[0]


def test_local_cluster_is_loopback_only_unless_a_cluster_is_given():
    r = OmegaConf.to_container(F.compose_config("train_sac").collector.ray)
    local = D.ray_init_kwargs(r)
    assert local["_node_ip_address"] == "127.0.0.1" and local["include_dashboard"] is False
    assert local["num_cpus"] == 2  # num_collectors x remote_cpus
    assert D.ray_init_kwargs({**r, "remote_cpus": 0.5, "num_collectors": 3})["num_cpus"] == 2  # rounded up
    assert D.ray_init_kwargs({**r, "local_num_cpus": 5})["num_cpus"] == 5
    assert D.ray_init_kwargs({**r, "ray_init_config": {"address": "ray://head:10001"}}) == {
        "address": "ray://head:10001"}


def _nudge(actor) -> None:
    """A deterministic stand-in for one update phase."""
    with torch.no_grad():
        for i, p in enumerate(actor.parameters()):
            p.add_(0.05 * torch.cos(torch.arange(p.numel(), dtype=torch.float32) + i).view_as(p))


@pytest.mark.slow
@needs_ray
def test_ray_workers_collect_what_in_process_collectors_collect():
    """Two Ray workers on a loopback cluster started here, sync mode, two batches with a weight update between:
    worker i's frames equal those of an in-process SeededCollector seeded with worker_seed(seed, i) and given the
    same weights (observations, actions, rewards, worlds): the weights reach the workers, the seeding is explicit."""
    import ray

    per_worker, seed = 60, 11
    cfg = ray_cfg("env.max_episode_s=2.0", f"collector.frames_per_batch={2 * per_worker}",
                  f"collector.total_frames={4 * per_worker}", "collector.ray.sync=true",
                  "collector.ray.remote_memory_gib=1.0")
    make_train_env = F.env_factory(cfg.env, cfg.perception, cfg.reward)
    env = make_train_env()
    probe = env.fake_tensordict()
    actor, policy = F.make_policy_parts(cfg, env)
    policy(probe)
    initial = copy.deepcopy(actor.state_dict())

    collector = make_collector(cfg, policy, make_train_env)
    batches = []
    try:
        assert ray.nodes()[0]["NodeManagerAddress"] == "127.0.0.1"
        collector.set_seed(seed)  # what collection.restart_envs does, with a seed of our choosing
        collector.reset()
        for data in collector:
            batches.append(data)
            _nudge(actor)
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert not ray.is_initialized()  # the collector started the cluster, so it shut it down
    assert len(batches) == 2 and batches[0].shape == (2, per_worker)

    for i in range(2):
        actor_i, policy_i = F.make_policy_parts(cfg, env)
        policy_i(probe)
        actor_i.load_state_dict(initial)
        ref = D.SeededCollector(make_train_env(), policy_i, frames_per_batch=per_worker, total_frames=2 * per_worker,
                                exploration_type=ExplorationType.RANDOM)
        ref.set_seed(D.worker_seed(seed, i))
        ref.reset()
        for b, expected in enumerate(ref):
            got = batches[b][i]
            for key in ("observation", "action", ("next", "reward"), ("next", "privileged", "map_seed")):
                torch.testing.assert_close(got[key], expected[key], rtol=0, atol=0,
                                           msg=lambda m, i=i, b=b, key=key: f"worker {i} batch {b} {key}: {m}")
            _nudge(actor_i)
        ref.shutdown()
    worlds = [batches[0][i]["next", "privileged", "map_seed"].flatten().unique().tolist() for i in range(2)]
    assert len(worlds[0]) >= 2 and worlds[0] != worlds[1]  # episodes ended, and each worker has its own worlds
    env.close()


@pytest.mark.slow
@needs_ray
def test_train_sac_runs_2k_frames_on_two_ray_workers(tmp_path):
    """recipes/train_sac.py, unchanged, with collector.backend=ray: a local loopback cluster of two async workers,
    a checkpoint (and env restart) halfway, to completion."""
    cmd = [sys.executable, str(ROOT / "recipes/train_sac.py"), "collector.backend=ray", "collector.total_frames=2000",
           "collector.frames_per_batch=250", "env.max_episode_s=10.0", "logger.backend=", "logger.video=false",
           "logger.eval_every_frames=1000000", "checkpoint.every_frames=1000", f"checkpoint.dir={tmp_path / 'ckpt'}",
           "replay_buffer.size=5000", "optim.actor_delay_frames=1000", "collector.ray.remote_memory_gib=1.0",
           f"hydra.run.dir={tmp_path / 'hydra'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=3000, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    history = json.loads((tmp_path / "ckpt/history.json").read_text())
    assert history["frames_total"] == 2000
    assert history["actor_updates"] == 1000  # UTD 1 after the 1,000-frame critic warm-up
    assert [t["frames"] for t in history["train"]] == list(range(250, 2001, 250))
    assert history["episodes_total"] >= 2  # 100-step episodes, two workers
    state = torch.load(tmp_path / "ckpt/last.pt", map_location="cpu", weights_only=True)
    assert state["frames"] == 2000
