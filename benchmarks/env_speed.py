"""Env speed: control steps per second for each map at the default 160x120, camera every step and every 2nd.

Prints one JSON line. ``steps_per_s`` is wall-clock; ``cpu_steps_per_s`` uses this process's CPU time, which
stays honest when other jobs share the two cores. ``ms_per_step`` splits one step into physics, render, lidar
and the rest (odometry, ground truth, TensorDict packing), measured with the camera every step.

    python benchmarks/env_speed.py [--steps 150]
"""

import argparse
import json
import time

import numpy as np
import torch

from tr_forest.envs import ForestTrailEnv


def run(map_name: str, camera_period: int, steps: int) -> dict:
    env = ForestTrailEnv(map=map_name, map_seeds=[21, 22, 23], camera_period=camera_period)
    env.set_seed(0)
    td = env.reset()
    for _ in range(5):  # warm-up
        td["action"] = env.route_follow_action()
        td = env.step_and_maybe_reset(td)[1]
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    for _ in range(steps):
        td["action"] = env.route_follow_action()
        td = env.step_and_maybe_reset(td)[1]
    wall, cpu = time.perf_counter() - t_wall, time.process_time() - t_cpu
    parts = {}
    if camera_period == 1:
        sim = env.sim
        for name, fn in (("physics", lambda: sim.step(0.5, 0.0)), ("render", sim.render),
                         ("lidar", lambda: sim.lidar(np.random.default_rng(0)))):
            t = time.process_time()
            for _ in range(20):
                fn()
            parts[name] = round((time.process_time() - t) / 20 * 1e3, 2)
        parts["other"] = round(cpu / steps * 1e3 - sum(parts.values()), 2)
    env.close()
    return {"steps_per_s": round(steps / wall, 1), "cpu_steps_per_s": round(steps / cpu, 1),
            **({"ms_per_step": parts} if parts else {})}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--steps", type=int, default=150,
                    help="env steps timed per map and camera rate (default: %(default)s)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {"benchmark": "env_speed", "resolution": "160x120", "steps": args.steps}
    for m in "ABC":
        out[f"map{m}"] = {"camera_every_step": run(m, 1, args.steps), "camera_half_rate": run(m, 2, args.steps)}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
