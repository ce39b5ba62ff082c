"""CPU milliseconds per control step of what sees and steers around obstacles, before and after the recipes'
Map B defaults; ONE JSON line.

    python benchmarks/obstacle_stack_speed.py [--steps 150] [--map B]

* ``env_step``: the whole `ForestTrailEnv` step (physics, camera, LiDAR, odometry, the contact audit) with the
  2D scan plane (``lidar_beams_deg=[0]``) and with the recipes' LiDAR (``configs/train_sac.yaml``'s env block),
  the robot driving Pure Pursuit on the ground-truth trail;
* ``lidar``: the scan alone, both ways;
* ``audit``: the camera half of the contact audit (`trail_obstacles_in_view`) on one frame;
* ``stuck_recovery``: one step of the wheel-slip check (`tr_forest.transforms.recovery.SlipMonitor`: the scan of
  1 s ago matched to this one, as moved by the odometry and unmoved), on the drive's own scans;
* ``pure_pursuit_b1`` / ``pure_pursuit_b128``: `PurePursuit` on one observation (the control loop) and on a batch
  of 128 (what the residual actor's SAC update runs twice per step), with the avoidance of the class defaults and
  with the recipes' avoidance block (obstacle avoidance and the arc check, `tr_forest.modules.arc_check`).

CPU time of this process (``time.process_time``), median over the steps; the two cores are shared, so the load
average is printed too.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch
from omegaconf import OmegaConf

from tr_forest.envs import ForestTrailEnv
from tr_forest.envs.audit import trail_obstacles_in_view
from tr_forest.modules import PurePursuit
from tr_forest.transforms.recovery import SlipMonitor


def _cpu_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.process_time()
        fn()
        times.append((time.process_time() - t) * 1e3)
    return statistics.median(times)


def _env_numbers(map_name: str, steps: int, env_kw: dict, pp_kw: dict) -> dict:
    env = ForestTrailEnv(map=map_name, map_seeds=[300000], **env_kw)
    pp = PurePursuit(**pp_kw, lidar_angles_rad=env.lidar_angles_rad)
    td = env.reset()
    step_ms, lidar_ms, audit_ms, slip_ms = [], [], [], []
    slip = SlipMonitor(env.lidar_angles_rad)
    for _ in range(steps):
        # the ground-truth centerline of the route, as the controller would get it from perfect perception
        xy, yaw = td["privileged", "pose"][:2].double().numpy(), float(td["privileged", "pose"][2])
        route = env.world.route.points
        i = int(np.argmin(np.linalg.norm(route - xy, axis=1)))
        ahead = route[i:i + 35] - xy
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.stack([c * ahead[:, 0] + s * ahead[:, 1], -s * ahead[:, 0] + c * ahead[:, 1]], -1)
        obs = td.clone()
        obs["centerline"] = torch.as_tensor(local, dtype=torch.float32)
        obs["centerline_valid"] = torch.tensor([len(local) >= 2])
        td["action"] = pp(obs)["pp_action"].clamp(torch.tensor([0.0, -2.0]), torch.tensor([1.2, 2.0]))
        t = time.process_time()
        out = env.step(td)
        step_ms.append((time.process_time() - t) * 1e3)
        lidar_ms.append(_cpu_ms(lambda: env.sim.lidar(), 1))
        seg, mask = env.sim.camera_sensor.last_segmentation, env._mask
        audit_ms.append(_cpu_ms(lambda: trail_obstacles_in_view(seg, mask, env.sim.scene.obstacle_ids, 12), 1))
        td = out["next"]
        lidar, odom = td["lidar"].numpy(), td["odom"].double().numpy()
        slip_ms.append(_cpu_ms(lambda: slip.step(lidar, odom), 1))
        if bool(td["done"]):
            td = env.reset()
    env.close()
    return {"env_step": statistics.median(step_ms), "lidar": statistics.median(lidar_ms),
            "audit": statistics.median(audit_ms), "stuck_recovery": statistics.median(slip_ms)}


def _pp_numbers(pp_kw: dict, batch: int, repeats: int) -> float:
    angles = torch.linspace(-np.pi, np.pi, 73)[:-1]
    pp = PurePursuit(**pp_kw, lidar_angles_rad=angles)
    g = torch.Generator().manual_seed(0)
    xs = torch.linspace(0.0, 3.5, 20)
    line = torch.stack([xs, 0.1 * torch.sin(xs)], -1).expand(batch, 20, 2).contiguous()
    lidar = torch.full((batch, 72), 12.0)
    lidar[:, 30:42] = 1.0 + 2.0 * torch.rand(batch, 12, generator=g)  # something ahead on every sample
    valid = torch.ones(batch, 1, dtype=torch.bool)
    return _cpu_ms(lambda: pp.command(line, valid, lidar=lidar), repeats)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=150, help="env steps per LiDAR configuration")
    parser.add_argument("--map", default="B", help="map family of the env steps")
    args = parser.parse_args()
    torch.set_num_threads(1)
    from tr_forest.training.factories import compose_config

    cfg = compose_config("train_sac")  # the composed recipe: the controller block lives in its config group
    recipe_env = {k: OmegaConf.to_container(cfg.env)[k] for k in ("lidar_beams_deg", "lidar_ground_clearance_m")}
    recipe_pp = {k: v for k, v in OmegaConf.to_container(cfg.controller.pure_pursuit).items()
                 if k.startswith(("avoid", "arc")) or k in ("use_obstacle_avoidance", "use_arc_check")} | {
        "invalid_behavior": "creep"}
    class_pp = {"use_obstacle_avoidance": True, "invalid_behavior": "creep"}
    result = {
        "benchmark": "obstacle_stack_speed", "map": args.map, "steps": args.steps,
        "recipe_env": recipe_env, "recipe_avoidance": recipe_pp,
        "plane": _env_numbers(args.map, args.steps, {"lidar_beams_deg": [0.0]}, class_pp),
        "recipe": _env_numbers(args.map, args.steps, recipe_env, recipe_pp),
        "pure_pursuit_b1": {"class_defaults": _pp_numbers(class_pp, 1, 200), "recipe": _pp_numbers(recipe_pp, 1, 200)},
        "pure_pursuit_b128": {"class_defaults": _pp_numbers(class_pp, 128, 20),
                              "recipe": _pp_numbers(recipe_pp, 128, 20)},
        "unit": "CPU ms (median)", "load_average": list(os.getloadavg()),
    }
    print(json.dumps(result))


if __name__ == "__main__":
    main()
