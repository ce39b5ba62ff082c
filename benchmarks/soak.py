"""Soak test: many steps with resets on every map, watching memory, the body pool and step time.

    python benchmarks/soak.py                  # 10,000 steps per map (A, B, C), a new world at every reset
    python benchmarks/soak.py --steps 500      # shorter

Drives the privileged route follower (``ForestTrailEnv.route_follow_action``) through episodes of at most
``--episode-s`` seconds; every reset draws a new training world. Prints one JSON line: per map the RSS (MiB),
pybullet body count and mean step time (ms, resets included) over the first and the last ``--window`` steps,
and the worlds seen. Needs psutil (``pip install -e '.[bench]'``).
"""

from __future__ import annotations

import argparse
import json
import time

import torch

try:
    import psutil
except ImportError as e:  # psutil is in the bench extra, not a core dependency
    raise SystemExit("benchmarks/soak.py reads the process's memory with psutil: pip install -e '.[bench]' "
                     "(or pip install psutil)") from e


def soak_map(map_name: str, steps: int, window: int, episode_s: float, seed: int) -> dict:
    from tr_forest.envs import ForestTrailEnv
    from tr_forest.envs._pybullet import import_pybullet

    p = import_pybullet()  # without the build-time banner

    proc = psutil.Process()
    env = ForestTrailEnv(map=map_name, max_episode_s=episode_s)
    env.set_seed(seed)
    td = env.reset()
    worlds, resets, times = {env.world.seed}, 1, []
    start = end = None
    for i in range(steps):
        td["action"] = env.route_follow_action()
        t = time.perf_counter()
        td = env.step(td)["next"]
        if td["done"].item():
            td = env.reset()
            resets += 1
            worlds.add(env.world.seed)
        times.append(time.perf_counter() - t)
        if i + 1 == min(window, steps):
            start = {"rss_mib": proc.memory_info().rss / 2**20,
                     "bodies": p.getNumBodies(physicsClientId=env.sim.client),
                     "step_ms": 1e3 * sum(times) / len(times)}
    end = {"rss_mib": proc.memory_info().rss / 2**20, "bodies": p.getNumBodies(physicsClientId=env.sim.client),
           "step_ms": 1e3 * sum(times[-window:]) / len(times[-window:])}
    env.close()
    r = lambda d: {k: round(v, 2) for k, v in d.items()}
    return {"start": r(start), "end": r(end), "rss_growth_mib": round(end["rss_mib"] - start["rss_mib"], 1),
            "body_growth": end["bodies"] - start["bodies"], "resets": resets, "worlds": len(worlds)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=10_000, help="steps per map")
    ap.add_argument("--maps", default="A,B,C", help="comma-separated map families to soak")
    ap.add_argument("--window", type=int, default=200, help="steps averaged at the start and at the end")
    ap.add_argument("--episode-s", type=float, default=20.0, help="episode time limit (s): shorter = more resets")
    ap.add_argument("--seed", type=int, default=0, help="env seed (map seeds are drawn from it)")
    args = ap.parse_args()
    if args.steps < 1 or args.window < 1:
        ap.error("--steps and --window must be >= 1")
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    out = {"benchmark": "soak", "steps_per_map": args.steps, "episode_s": args.episode_s,
           "maps": {m: soak_map(m, args.steps, min(args.window, args.steps), args.episode_s, args.seed)
                    for m in args.maps.split(",")}}
    out["wall_s"] = round(time.perf_counter() - t0, 1)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
