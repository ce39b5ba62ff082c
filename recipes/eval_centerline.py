"""Error of the perceived centerline against the true trail centerline, per map, on held-out worlds.

    python recipes/eval_centerline.py --map B --first-seed 200000 --episodes 100 [--segmenter gt|hsv|maskrcnn]
        [--set perception.centerline.max_range_m=5.0 ...] [--out runs/centerline/B.json]

The privileged route follower (``ForestTrailEnv.route_follow_action``) drives, so every perception variant is
scored on the same trajectories; the perception chain of ``configs/train_sac.yaml`` (with ``--set`` overrides,
OmegaConf dotlist) runs on every step, less ``ForkChoice`` (``perception.fork=null``; ``--set 'perception.fork={}'``
puts it back): the route follower, not the fork rule, picks the way, so what is scored is the measured
centerline, ``TrailCenterline`` and the carry-over. On each step with a valid centerline, with the true pose:

* ``lateral_m``: the **centerline lateral error**, |perceived - true| signed lateral offset of the robot from the
  trail (``trail_lateral_offset`` against the offset from the nearest true trail centerline, route or branch);
* ``points_m``: mean distance of the centerline points within ``--range`` metres of arc from the robot to the
  nearest true trail centerline (route or branch: on Map C a side trail is a trail too).

Prints one JSON line with the median, 90th percentile and mean of both over all valid steps of all episodes, and
the fraction of steps with a valid centerline.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf
from scipy.spatial import cKDTree

from tr_forest.trail.geometry import arc_length
from tr_forest.training import factories as F


def true_lateral(xy: np.ndarray, yaw: float, trails, trees) -> float:
    """Signed lateral offset (left positive) of the robot at ``xy`` from the nearest true trail centerline, in the
    convention of ``trail_lateral_offset`` (robot relative to the trail, w.r.t. the trail's direction of travel as
    seen by the robot: the tangent is flipped to point the way the robot faces)."""
    best = None
    for trail, tree in zip(trails, trees):
        d, i = tree.query(xy)
        if best is None or d < best[0]:
            best = (d, trail, i)
    _, trail, i = best
    pts = trail.points
    j = min(i + 1, len(pts) - 1)
    k = max(j - 1, 0)
    tangent = pts[j] - pts[k]
    tangent /= max(np.linalg.norm(tangent), 1e-9)
    if tangent @ np.array([np.cos(yaw), np.sin(yaw)]) < 0:
        tangent = -tangent
    seg = pts[j] - pts[k]
    t = np.clip((xy - pts[k]) @ seg / max(seg @ seg, 1e-12), 0.0, 1.0)
    foot = pts[k] + t * seg
    rel = xy - foot
    return float(tangent[0] * rel[1] - tangent[1] * rel[0])


def route_follower_env(map_name: str, seeds: list[int], overrides, segmenter: str = "gt"):
    """The env of this evaluation: ``configs/train_sac.yaml`` with the OmegaConf dotlist ``overrides``, the worlds
    ``seeds`` in order, env seed 0 (the route follower drives it; ``recipes/carry_over_replay.py`` records on it
    too)."""
    # without ForkChoice unless an override asks for it: the route follower, not the fork rule, picks the way here,
    # so a turn-back path the rule would write (and Pure Pursuit would follow) is not a centerline of the trail
    cfg = OmegaConf.merge(F.compose_config("train_sac"), {"perception": {"fork": None}},
                          OmegaConf.from_dotlist(list(overrides)))
    cfg.perception.segmenter = segmenter
    env_cfg = {**OmegaConf.to_container(cfg.env, resolve=True), "map": map_name, "map_seeds": seeds,
               "seed_mode": "cycle"}
    env = F.make_env(env_cfg, cfg.perception, None)
    env.set_seed(0)
    return env


def stats(values) -> dict:
    v = np.asarray(values)
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)), "mean": float(v.mean())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--map", default="B", help="map family A, B or C")
    ap.add_argument("--first-seed", type=int, default=200000, help="first held-out map seed (>= 100000)")
    ap.add_argument("--episodes", type=int, default=100, help="episodes, one world each")
    ap.add_argument("--segmenter", default="gt", help="gt, hsv or maskrcnn")
    ap.add_argument("--range", type=float, default=3.0, help="arc length (m) of the centerline scored by points_m")
    ap.add_argument("--max-steps", type=int, default=None, help="step cap per episode (default: the env's)")
    ap.add_argument("--set", nargs="*", default=[], help="OmegaConf dotlist overrides of configs/train_sac.yaml")
    ap.add_argument("--out", default=None, help="JSON file for the per-map errors (default: print only)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)

    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    env = route_follower_env(args.map, seeds, args.set, args.segmenter)
    base = env.base_env
    lateral, points, valid_steps, steps = [], [], 0, 0
    per_episode = []
    t0 = time.time()
    with torch.no_grad():
        for _ in range(args.episodes):
            td = env.reset()
            trails = base.world.trails
            trees = [cKDTree(t.points) for t in trails]
            ep_lat = []
            for _ in range(args.max_steps or base.max_steps):
                td["action"] = base.route_follow_action()
                td = env.step(td)["next"]
                steps += 1
                if bool(td["centerline_valid"].item()):
                    valid_steps += 1
                    x, y, yaw = (float(v) for v in td["privileged", "pose"])
                    xy = np.array([x, y])
                    err = abs(float(td["trail_lateral_offset"].item()) - true_lateral(xy, yaw, trails, trees))
                    lateral.append(err)
                    ep_lat.append(err)
                    line = td["centerline"].numpy().astype(np.float64)
                    line = line[arc_length(line) <= args.range]
                    c, s = np.cos(yaw), np.sin(yaw)
                    world = np.column_stack([x + c * line[:, 0] - s * line[:, 1], y + s * line[:, 0] + c * line[:, 1]])
                    d = np.min([tree.query(world)[0] for tree in trees], axis=0)
                    points.append(float(d.mean()))
                if td["done"].item():
                    break
            per_episode.append({"map_seed": int(base.world.seed),
                                "lateral_median_m": float(np.median(ep_lat)) if ep_lat else None})
    env.close()

    result = {"map": args.map, "segmenter": args.segmenter, "map_seeds": [seeds[0], seeds[-1]],
              "episodes": args.episodes, "steps": steps, "valid_fraction": valid_steps / max(steps, 1),
              "lateral_m": stats(lateral), "points_m": stats(points), "overrides": args.set,
              "wall_s": round(time.time() - t0, 1)}
    print(json.dumps(result))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps({**result, "per_episode": per_episode}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
