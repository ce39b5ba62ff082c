"""Score ``CenterlineCarryOver`` settings on recorded perception, without re-rendering the worlds.

    python recipes/carry_over_replay.py record --map A --first-seed 200000 --episodes 10 --rec runs/replay/A.pkl
    python recipes/carry_over_replay.py score --rec runs/replay/A.pkl [--set smoothing_gain=0.4 ...] [--out A.json]

``record`` drives the privileged route follower exactly as ``recipes/eval_centerline.py`` does, with the
perception chain of ``configs/train_sac.yaml`` less the carry-over (``perception.carry_over=null``; it does not
change the trajectories: the route follower drives), and stores per step the raw ``TrailCenterline`` output, the
odometry, the IMU and the true pose (for scoring only), plus the true trails of each world. ``score`` runs a
``CenterlineCarryOver`` (its defaults, or ``--set`` keyword overrides) over the recording and scores ``lateral_m``
as ``eval_centerline.py`` does (same valid steps, same truth). With the same settings it reproduces
``eval_centerline.py``'s lateral error exactly (checked on Maps A and C, worlds 200000-200009), in seconds.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import pickle
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import torch
import yaml
from scipy.spatial import cKDTree
from tensordict import TensorDict

KEYS = ("centerline_branches", "centerline_branches_valid", "centerline_valid", "centerline_half_width",
        "centerline_age", "odom", "imu", "camera_fresh")


def _eval_module():
    spec = importlib.util.spec_from_file_location("eval_centerline", Path(__file__).with_name("eval_centerline.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _step_record(td) -> dict:
    return {**{k: td[k].numpy().copy() for k in KEYS}, "pose": td["privileged", "pose"].numpy().copy()}


def record(args) -> None:
    seeds = list(range(args.first_seed, args.first_seed + args.episodes))
    env = _eval_module().route_follower_env(args.map, seeds, ["perception.carry_over=null"])
    base, episodes = env.base_env, []
    with torch.no_grad():
        for _ in range(args.episodes):
            td = env.reset()
            steps = [_step_record(td)]
            for _ in range(base.max_steps):
                td["action"] = base.route_follow_action()
                td = env.step(td)["next"]
                steps.append(_step_record(td))
                if td["done"].item():
                    break
            episodes.append({"seed": int(base.world.seed), "trails": [t.points.copy() for t in base.world.trails],
                             "steps": steps})
    env.close()
    Path(args.rec).parent.mkdir(parents=True, exist_ok=True)
    Path(args.rec).write_bytes(pickle.dumps({"map": args.map, "map_seeds": [seeds[0], seeds[-1]], "episodes": episodes}))


def score(args) -> dict:
    from tr_forest.transforms import CenterlineCarryOver
    from tr_forest.transforms.features import trail_geometry

    ev = _eval_module()
    rec = pickle.loads(Path(args.rec).read_bytes())
    kwargs = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    lateral = []
    for ep in rec["episodes"]:
        trails = [SimpleNamespace(points=p) for p in ep["trails"]]  # what true_lateral reads of a Trail
        trees = [cKDTree(p) for p in ep["trails"]]
        carry = CenterlineCarryOver(**kwargs)
        for i, step in enumerate(ep["steps"]):
            td = TensorDict({k: torch.as_tensor(v) for k, v in step.items() if k != "pose"}, batch_size=[])
            td["centerline"] = td["centerline_branches"][0].clone()
            td = carry._reset(TensorDict({}, []), td) if i == 0 else carry._call(td)
            if i == 0 or not bool(td["centerline_valid"].item()):
                continue  # eval_centerline.py scores the steps after the reset, where a centerline is valid
            line = td["centerline"].numpy().astype(np.float64)
            x, y, yaw = (float(v) for v in step["pose"])
            truth = ev.true_lateral(np.array([x, y]), yaw, trails, trees)
            lateral.append(abs(trail_geometry(line, (1.0,), 1.0)[1] - truth))
    result = {"map": rec["map"], "map_seeds": rec["map_seeds"], "episodes": len(rec["episodes"]),
              "method": "recipes/carry_over_replay.py score", "carry_over": kwargs,
              "lateral_m": ev.stats(lateral), "scored_steps": len(lateral)}
    print(json.dumps(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=1))
    return result


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("mode", choices=["record", "score"],
                    help="record: drive and store the perception; score: run a carry-over over a recording")
    ap.add_argument("--map", default="B", help="record: map family A, B or C")
    ap.add_argument("--first-seed", type=int, default=200000, help="record: first held-out map seed")
    ap.add_argument("--episodes", type=int, default=10, help="record: episodes, one world each")
    ap.add_argument("--rec", required=True, help="the recording (pickle) to write or to score")
    ap.add_argument("--set", nargs="*", default=[], help="score: CenterlineCarryOver keyword overrides, key=value")
    ap.add_argument("--out", default=None, help="score: JSON file for the result")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    record(args) if args.mode == "record" else score(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
