"""Training throughput with collector.backend=ray: 1, 2, ... Ray workers feeding one SAC learner; ONE JSON line.

Each worker count runs recipes/train_sac.py's loop on a fresh local Ray cluster (loopback only): collect →
extend the learner's replay buffer → ``utd_ratio × frames`` SAC updates → ``update_policy_weights_()``, on
Map A with ground-truth segmentation (override with ``--set``). ``frames_per_s`` and ``updates_per_s`` are
wall-clock from the first request to the last batch's updates: cluster and worker start-up (``startup_s``)
and the end of an async run, where TorchRL waits for the batches still in flight (``tail_s``), are excluded.
``collect_s`` is the time the learner waited for a batch, ``update_s`` the updates plus the weight sync;
``--utd 0`` times collection alone. Worker CPU time is not this process's, so on a shared box only the
wall-clock numbers are comparable; the 1-minute load average before each run is recorded beside them.

    python benchmarks/ray_speed.py [--workers 1 2] [--frames 2000] [--frames-per-batch 250] [--utd 1.0]
        [--sync] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import json
import os
import time

import torch

from tr_forest.training import factories as F
from tr_forest.training.collection import make_collector, restart_envs


def run(workers: int, args) -> dict:
    cfg = F.compose_config("train_sac", [
        "collector.backend=ray", f"collector.ray.num_collectors={workers}", f"collector.ray.sync={args.sync}",
        f"collector.frames_per_batch={args.frames_per_batch}", f"collector.total_frames={args.frames}",
        "env.map=A", "perception.segmenter=gt", "optim.actor_delay_frames=0",
        f"replay_buffer.size={args.frames}", *args.set])
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    make_train_env = F.env_factory(*F.env_blocks(cfg))  # as train_sac.py: SAC at policy.decision_period
    env = make_train_env()
    actor, policy = F.make_policy_parts(cfg, env)
    policy(env.fake_tensordict())
    sac = F.make_sac_parts(cfg, env, actor)
    collector = make_collector(cfg, policy, make_train_env)
    restart_envs(collector, cfg.seed, 0)
    startup = time.perf_counter() - t0
    frames = updates = 0
    collect = update = 0.0
    it = iter(collector)
    t_loop = time.perf_counter()
    while True:
        t = time.perf_counter()
        data = next(it, None)
        if data is None:
            break
        collect += time.perf_counter() - t
        data = data.reshape(-1)
        frames += data.numel()
        t = time.perf_counter()
        sac.replay_buffer.extend(data.select(*sac.loss.in_keys))
        for _ in range(int(data.numel() * args.utd)):
            sac.update(sac.replay_buffer.sample(), True)
            updates += 1
        collector.update_policy_weights_()
        update += time.perf_counter() - t
        wall = time.perf_counter() - t_loop  # up to the last batch's updates: not the wait for in-flight batches
    tail = time.perf_counter() - t_loop - wall
    collector.shutdown()
    env.close()
    return {"frames": frames, "updates": updates, "frames_per_s": round(frames / wall, 2),
            "updates_per_s": round(updates / wall, 2), "wall_s": round(wall, 1), "collect_s": round(collect, 1),
            "update_s": round(update, 1), "startup_s": round(startup, 1),
            "tail_s": round(tail, 1), "load_avg_1min_before": round(load, 2)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="Ray worker counts (default: %(default)s)")
    ap.add_argument("--frames", type=int, default=2000, help="frames per worker count (default: %(default)s)")
    ap.add_argument("--frames-per-batch", type=int, default=250, help="collector.frames_per_batch (default: %(default)s)")
    ap.add_argument("--utd", type=float, default=1.0, help="updates per frame; 0: collection alone (default: %(default)s)")
    ap.add_argument("--sync", action="store_true", help="collector.ray.sync=true (default: async)")
    ap.add_argument("--set", nargs="*", default=[], help="more train_sac overrides, key=value")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {"benchmark": "ray_speed", "map": "A", "segmenter": "gt", "utd_ratio": args.utd, "sync": args.sync,
           "frames_per_batch": args.frames_per_batch, "cpu_count": os.cpu_count(), "overrides": args.set}
    out["workers"] = {str(n): run(n, args) for n in args.workers}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
