"""``tr-forest`` console script.

    tr-forest preview --map C --seed 3 [--out preview.png]
    tr-forest drive --map A --seed 3 [--episodes 2]   # privileged route follower: checks the world, prints metrics
    tr-forest difficulty --map B --first 0 --count 100  # distribution of the world difficulty metrics
"""

from __future__ import annotations

import argparse
import sys

DIFFICULTY_DECIMALS = 3  # decimals of the numbers `tr-forest difficulty` prints


def _preview(args) -> int:
    import torch

    from tr_forest.envs import ForestTrailEnv
    from tr_forest.reporting.viz import preview_figure

    torch.set_num_threads(1)
    env = ForestTrailEnv(map=args.map, map_seeds=args.seed, start_noise=False)
    env.set_seed(args.seed)
    td = env.reset()
    out = args.out or f"preview_map{args.map.upper()}_seed{args.seed}.png"
    preview_figure(env, td, out)
    print(f"wrote {out}")
    from tr_forest.envs.difficulty import difficulty

    print("difficulty: " + ", ".join(f"{k} {v:.3g}" for k, v in difficulty(env.world).items()))
    env.close()
    return 0


def _drive(args) -> int:
    import torch

    from tr_forest.envs import STATUS_NAMES, ForestTrailEnv

    torch.set_num_threads(1)
    env = ForestTrailEnv(map=args.map, map_seeds=list(range(args.seed, args.seed + args.episodes)), seed_mode="cycle")
    env.set_seed(args.seed)
    for _ in range(args.episodes):
        td = env.reset()
        steps = 0
        while True:
            td["action"] = env.route_follow_action()
            td = env.step(td)["next"]
            steps += 1
            if td["done"].item():
                break
        priv = td["privileged"]
        print(f"map {args.map} seed {int(priv['map_seed'])}: {STATUS_NAMES[int(priv['status'])]} after "
              f"{steps * env.control_dt_s:.1f} s, goal distance {float(priv['goal_distance']):.2f} m, "
              f"collisions {int(priv['collision_count'])}")
    env.close()
    return 0


def _difficulty(args) -> int:
    import json

    import numpy as np

    from tr_forest.envs.difficulty import difficulty
    from tr_forest.envs.generator import generate_world
    from tr_forest.envs.maps import get_map_spec

    spec = get_map_spec(args.map)
    rows = [difficulty(generate_world(spec, s)) for s in range(args.first, args.first + args.count)]
    # 3 decimals: a millimetre of width, a thousandth of tortuosity, well below what tells worlds apart
    stats = {k: {q: round(float(np.percentile([r[k] for r in rows], p)), DIFFICULTY_DECIMALS) for q, p in
                 (("min", 0), ("p10", 10), ("median", 50), ("p90", 90), ("max", 100))} for k in rows[0]}
    print(json.dumps({"map": spec.name, "seeds": [args.first, args.first + args.count - 1], "metrics": stats}))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tr-forest", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    maps = ["A", "B", "C", "a", "b", "c"]
    map_help = "map family: A narrow winding trail, B rugged terrain, C forks and dead ends (default: %(default)s)"
    pv = sub.add_parser("preview", help="write a PNG of one map: top-down, camera, mask, LiDAR",
                        description="Write a PNG of one world: the top-down map (trails, obstacles, start, goal), "
                                    "the robot's first camera frame, the ground-truth trail mask and the LiDAR scan.")
    pv.add_argument("--map", default="A", choices=maps, help=map_help)
    pv.add_argument("--seed", type=int, default=0,
                    help="map seed: the world's layout (>= 0; 0-9999 is the training pool, >= 100000 the held-out "
                         "evaluation worlds) (default: %(default)s)")
    pv.add_argument("--out", default=None,
                    help="output PNG path (default: preview_map<MAP>_seed<SEED>.png in the current directory)")
    dr = sub.add_parser("drive", help="drive the privileged route follower and print episode metrics",
                        description="Drive a pure-pursuit follower of the true route (simulator truth, not a "
                                    "policy) on consecutive map seeds and print each episode's outcome: a quick "
                                    "check that a world is drivable.")
    dr.add_argument("--map", default="A", choices=maps, help=map_help)
    dr.add_argument("--seed", type=int, default=0,
                    help="first map seed; episode i drives seed SEED + i (>= 0) (default: %(default)s)")
    dr.add_argument("--episodes", type=int, default=1, help="number of episodes (worlds) (default: %(default)s)")
    df = sub.add_parser("difficulty", help="print the distribution of the world difficulty metrics over seeds (JSON)",
                        description="Generate consecutive worlds of one map and print the minimum, 10th percentile, "
                                    "median, 90th percentile and maximum of each difficulty metric "
                                    "(tr_forest.envs.difficulty) as one JSON line.")
    df.add_argument("--map", default="A", choices=maps, help=map_help)
    df.add_argument("--first", type=int, default=0,
                    help="first map seed (0-9999 is the training pool) (default: %(default)s)")
    df.add_argument("--count", type=int, default=100, help="number of consecutive seeds (default: %(default)s)")
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command == "difficulty" and (args.first < 0 or args.count < 1):
        parser.error("--first must be >= 0 and --count >= 1")
    if getattr(args, "seed", 0) < 0:
        parser.error("--seed must be >= 0")
    return {"preview": _preview, "drive": _drive, "difficulty": _difficulty}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
