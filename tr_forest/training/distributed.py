"""Collection on Ray workers through TorchRL's ``RayCollector`` (``collector.backend: ray``).

Each Ray worker is an actor holding one TorchRL :class:`~torchrl.collectors.Collector` over its own env: the
env factory the recipe already has (``factories.env_factory``, a ``functools.partial`` of module-level
functions, so cloudpickle ships it by reference) builds the pybullet client and the perception chain inside
the worker. The policy is pickled to every worker once; after each update phase the recipe's
``collector.update_policy_weights_()`` sends the learner's weights through Ray's object store (TorchRL's
``RayWeightUpdater``; a worker applies them before its next batch, after the one it is collecting). The
learner extends its own, local replay buffer from the yielded batches: TorchRL's Ray collectors reject an
in-process buffer as ``replay_buffer=``, and the recipe keeps the same loop for both backends.

Seeding is explicit and per worker: ``set_seed(seed)`` gives worker ``i`` the env seed
:func:`worker_seed` ``(seed, i)`` and seeds that worker's torch RNG (the policy's exploration noise) with the same
number, so worker ``i`` collects exactly what an in-process :class:`SeededCollector` seeded with
``worker_seed(seed, i)`` collects with the same weights. ``restart_envs`` at a checkpoint therefore continues
exactly with ``sync: true``; with ``sync: false`` a reseed reaches each worker after the batch it is collecting
(Ray runs an actor's calls in order), and which worker delivers first depends on timing, so an async run is
not bit-reproducible and neither is its resume.

``collector.ray`` (configs/train_sac.yaml):

| name | default | unit | effect |
|---|---|---|---|
| ``ray_init_config`` | None | – | None: start a local Ray cluster for this run (loopback only, no dashboard, ``local_num_cpus`` logical CPUs), shut down with the collector; a mapping: ``ray.init(**mapping)``, e.g. ``{address: "ray://head:10001"}`` to join an existing cluster |
| ``num_collectors`` | 2 | workers | Ray actors, one env each |
| ``remote_cpus`` | 1.0 | CPUs | Ray ``num_cpus`` each worker reserves (Ray's scheduling unit; it does not pin cores) |
| ``remote_memory_gib`` | 2.0 | GiB | Ray ``memory`` each worker reserves |
| ``local_num_cpus`` | None | CPUs | logical CPUs of the local cluster; None: ``num_collectors × remote_cpus`` (ignored with a ``ray_init_config``) |
| ``sync`` | False | – | True: every iteration waits for all workers and yields ``frames_per_batch`` split evenly over them (stacked ``[num_collectors, frames_per_batch / num_collectors]``); False: each iteration yields the ``frames_per_batch`` of whichever worker is done first, the others keep collecting while the learner updates |
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from tensordict import TensorDict
from torchrl.collectors import Collector, RayWeightUpdater
from torchrl.collectors.distributed import RayCollector
from torchrl.envs.utils import ExplorationType

from tr_forest import validation as V

BACKENDS = ("local", "ray")
RAY_KEYS = ("ray_init_config", "num_collectors", "remote_cpus", "remote_memory_gib", "local_num_cpus", "sync")


def worker_seed(seed: int, worker: int) -> int:
    """The env and torch seed of Ray worker ``worker`` when the collector is seeded with ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(worker)]).generate_state(1)[0])


class SeededCollector(Collector):
    """A :class:`~torchrl.collectors.Collector` whose ``set_seed`` also seeds torch in its process: on a Ray worker
    the policy's exploration noise comes from that worker's torch RNG, which nothing else seeds."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        torch.manual_seed(seed)
        return super().set_seed(seed, static_seed=static_seed)

    def __repr__(self) -> str:  # Ray prefixes every line a worker prints with its actor's repr: keep it one line
        return f"{type(self).__name__}(worker={self.worker_idx})"


class SeededRayCollector(RayCollector):
    """``RayCollector`` with explicit per-worker seeds (:func:`worker_seed`) and a ``reset`` of every worker's env,
    the two calls ``collection.restart_envs`` makes at the start and at every checkpoint."""

    def set_seed(self, seed: int, static_seed: bool = False) -> int:
        import ray

        ray.get([c.set_seed.remote(worker_seed(seed, i), static_seed)
                 for i, c in enumerate(self.remote_collectors)])
        return seed

    def reset(self) -> None:
        import ray

        ray.get([c.reset.remote() for c in self.remote_collectors])


class ObjectStoreWeightUpdater(RayWeightUpdater):
    """TorchRL's ``RayWeightUpdater``: the learner's policy weights go through Ray's object store, and each worker
    applies them before its next batch (Ray runs an actor's calls in order). Used instead of ``RayCollector``'s
    default ``RayWeightSyncScheme``, which opens a torch.distributed (gloo) group on the host's network address,
    off loopback, and took from 23 s to minutes to connect here on a loaded box. It is made before the workers
    exist and bound to them after (:meth:`bind`), and passes the weights as TorchRL 0.14 names the argument."""

    def __init__(self, policy: torch.nn.Module):
        super().__init__(policy_weights=TensorDict.from_module(policy).data, remote_collectors=[])

    def bind(self, remote_collectors: list) -> None:
        self.remote_collectors = remote_collectors
        self._batches_since_weight_update = [0] * len(remote_collectors)

    def _sync_weights_with_worker(self, worker_id: int, server_weights) -> None:
        self.remote_collectors[worker_id].update_policy_weights_.remote(server_weights)
        self._batches_since_weight_update[worker_id] = 0


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


def check_backend(collector_cfg: Mapping) -> str:
    """``collector.backend`` and, for ``ray``, the ``collector.ray`` block; errors name the key and what is allowed."""
    backend = V.check_choice("collector.backend", collector_cfg.get("backend", "local"), BACKENDS)
    if backend != "ray":
        return backend
    r = collector_cfg.get("ray")
    if not isinstance(r, Mapping):  # a config value, so ValueError as every config check (tr_forest.validation)
        raise ValueError(f"collector.ray must be a mapping with keys {list(RAY_KEYS)} when collector.backend=ray, "  # noqa: TRY004
                         f"got {r!r}")
    unknown = sorted(set(r) - set(RAY_KEYS))
    if unknown:
        raise ValueError(f"collector.ray has unknown keys {unknown}; allowed: {list(RAY_KEYS)}")
    missing = [k for k in RAY_KEYS if k not in r]
    if missing:
        raise ValueError(f"collector.ray is missing keys {missing} (configs/train_sac.yaml lists them)")
    init = r["ray_init_config"]
    if init is not None and not isinstance(init, Mapping):
        raise ValueError("collector.ray.ray_init_config must be null (start a local cluster) or a mapping of "
                         f"ray.init keyword arguments such as {{address: 'ray://head:10001'}}, got {init!r}")
    n = V.check_int("collector.ray.num_collectors", r["num_collectors"], low=1)
    V.check_float("collector.ray.remote_cpus", r["remote_cpus"], 0.0, low_open=True)
    V.check_float("collector.ray.remote_memory_gib", r["remote_memory_gib"], 0.0, low_open=True)
    if r["local_num_cpus"] is not None:
        V.check_int("collector.ray.local_num_cpus", r["local_num_cpus"], low=1)
    sync = V.check_bool("collector.ray.sync", r["sync"])
    if collector_cfg.get("num_workers", 1) != 1:
        raise ValueError(f"collector.num_workers={collector_cfg['num_workers']} is for collector.backend=local; with "
                         "backend=ray set collector.ray.num_collectors (one env per Ray worker) and keep num_workers=1")
    if collector_cfg.get("mode", "sync") != "sync":
        raise ValueError(f"collector.mode={collector_cfg['mode']!r} is for collector.backend=local; with backend=ray "
                         "keep mode=sync and choose with collector.ray.sync (false: the workers collect during updates)")
    fpb = collector_cfg["frames_per_batch"]
    if sync and fpb % n:
        raise ValueError(f"collector.frames_per_batch={fpb} must be a multiple of collector.ray.num_collectors={n} "
                         "with collector.ray.sync=true (each worker collects an equal share)")
    if not sync and collector_cfg.get("init_random_frames", 0):
        raise ValueError("collector.init_random_frames must be 0 with collector.backend=ray and "
                         "collector.ray.sync=false: TorchRL cannot tell when every async worker left its random phase")
    if not ray_available():
        raise ImportError("collector.backend=ray needs ray: pip install -e '.[distributed]'")
    return backend


def keep_ray_on_loopback() -> None:
    """Make a Ray cluster started from this process bind 127.0.0.1 only. Ray's switch for that is the one it uses
    on macOS and Windows (``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``); Ray reads it when it is imported, so the
    module constant is set as well, and the variable is exported for the processes the cluster spawns."""
    from ray._private import ray_constants

    os.environ["RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False


def ray_init_kwargs(ray_cfg: Mapping) -> dict:
    """What ``ray.init`` receives: the given mapping, or a private local cluster bound to the loopback interface."""
    if ray_cfg["ray_init_config"] is not None:
        return dict(ray_cfg["ray_init_config"])
    num_cpus = ray_cfg["local_num_cpus"]
    if num_cpus is None:
        num_cpus = max(1, int(np.ceil(ray_cfg["num_collectors"] * ray_cfg["remote_cpus"])))
    # worker_niceness: Ray renices its workers by +15 by default; the learner waits on their batches, so they keep
    # the niceness of the process that started the cluster (at nice 19, behind the box's other nice-10 jobs,
    # two workers took minutes for a few hundred frames here)
    return {"num_cpus": num_cpus, "include_dashboard": False, "_node_ip_address": "127.0.0.1",
            "configure_logging": False, "_system_config": {"worker_niceness": 0}}


def make_ray_collector(collector_cfg: Mapping, policy, make_train_env,
                       total_frames: int | None = None) -> SeededRayCollector:
    """A :class:`SeededRayCollector` over ``collector.ray.num_collectors`` workers, each running a
    :class:`SeededCollector` over ``make_train_env()``; ``collector_cfg`` is the ``collector`` block (a
    DictConfig or a dict, checked by :func:`check_backend`), for ``total_frames`` frames (default ``collector.total_frames``)."""
    collector_cfg = OmegaConf.to_container(collector_cfg, resolve=True) if isinstance(
        collector_cfg, DictConfig) else dict(collector_cfg)
    check_backend(collector_cfg)
    if total_frames is not None:
        collector_cfg["total_frames"] = total_frames
    r = collector_cfg["ray"]
    if r["ray_init_config"] is None:
        keep_ray_on_loopback()
    remote = {"num_cpus": float(r["remote_cpus"]), "memory": int(r["remote_memory_gib"] * 1024**3)}
    updater = ObjectStoreWeightUpdater(policy)
    collector = SeededRayCollector(
        [make_train_env] * r["num_collectors"], policy, collector_class=SeededCollector,
        frames_per_batch=collector_cfg["frames_per_batch"], total_frames=collector_cfg["total_frames"],
        init_random_frames=collector_cfg["init_random_frames"], exploration_type=ExplorationType.RANDOM,
        device=collector_cfg["device"], sync=r["sync"], num_collectors=r["num_collectors"],
        ray_init_config=ray_init_kwargs(r), remote_configs=remote, weight_updater=updater)
    updater.bind(collector.remote_collectors)
    return collector
