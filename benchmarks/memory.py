"""Memory of one env worker: RSS over many worlds (each built in a pybullet client of its own) and per
create/close cycle. One JSON line.

    python benchmarks/memory.py                                   # Map B, 100 worlds
    python benchmarks/memory.py --map A --worlds 200 --cycles 20

Each measurement runs in a fresh process (spawned), so none inherits another's heap. RSS is read after
``gc.collect()`` and glibc's ``malloc_trim(0)`` (memory freed but kept by the allocator is returned first), so
the numbers are what the process holds, not allocator slack. Per configuration: RSS after the first world and
after the last, the growth per world over the second half (the steady rate), pybullet's body count in the last
world's client and the seconds per reset. ``--cycles N``: RSS growth per create/reset/close cycle of a
``ForestTrailEnv`` of the same map, over N cycles after 2 warm-up cycles. Needs psutil
(``pip install -e '.[bench]'``).
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import multiprocessing as mp
import time

try:
    import psutil
except ImportError as e:  # psutil is in the bench extra, not a core dependency
    raise SystemExit("benchmarks/memory.py reads the process's memory with psutil: pip install -e '.[bench]' "
                     "(or pip install psutil)") from e


def rss_mib() -> float:
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):  # not glibc: plain RSS
        pass
    return psutil.Process().memory_info().rss / 2**20


def run_worlds(map_name: str, worlds: int) -> dict:
    import torch

    torch.set_num_threads(1)
    from tr_forest.envs import ForestTrailEnv
    from tr_forest.envs._pybullet import import_pybullet

    p = import_pybullet()
    env = ForestTrailEnv(map=map_name, map_seeds=list(range(worlds)), seed_mode="cycle")
    env.set_seed(0)
    env.reset()
    first = rss_mib()
    curve, t0 = [round(first, 1)], time.perf_counter()
    mid = None
    for i in range(1, worlds):
        env.reset()
        if i == worlds // 2:
            mid = rss_mib()
        if (i + 1) % 10 == 0:
            curve.append(round(rss_mib(), 1))
    last = rss_mib()
    out = {"rss_first_world_mib": round(first, 1),
           "rss_last_world_mib": round(last, 1), "growth_mib": round(last - first, 1),
           "steady_mib_per_world": round((last - mid) / (worlds - 1 - worlds // 2), 3),
           "bodies": p.getNumBodies(physicsClientId=env.sim.client), "s_per_reset": round((time.perf_counter() - t0) / (worlds - 1), 3),
           "rss_every_10_worlds_mib": curve}
    env.close()
    return out


def run_cycles(map_name: str, cycles: int) -> dict:
    import torch

    torch.set_num_threads(1)
    from tr_forest.envs import ForestTrailEnv

    def cycle():
        env = ForestTrailEnv(map=map_name, map_seeds=1)
        env.reset()
        env.close()

    for _ in range(2):
        cycle()
    before = rss_mib()
    for _ in range(cycles):
        cycle()
    return {"cycles": cycles, "mib_per_cycle": round((rss_mib() - before) / cycles, 3)}


def _in_fresh_process(fn, *args):
    with mp.get_context("spawn").Pool(1) as pool:
        return pool.apply(fn, args)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", default="B", help="map family (A, B or C)")
    ap.add_argument("--worlds", type=int, default=100, help="worlds built one after the other (>= 4)")
    ap.add_argument("--cycles", type=int, default=0, help="create/reset/close cycles to measure (0: skip)")
    args = ap.parse_args()
    if args.worlds < 4:
        ap.error("--worlds must be >= 4")
    out = {"map": args.map.upper(), "worlds": args.worlds, **_in_fresh_process(run_worlds, args.map, args.worlds)}
    if args.cycles:
        out["create_close"] = _in_fresh_process(run_cycles, args.map, args.cycles)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
