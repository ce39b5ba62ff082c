"""Drive the forest env from the exported ONNX models alone (recipes/export_policy.py copies this file beside them).

    python drive_onnx.py [--dir .] [--episodes 1] [--map-seed 100000] [--max-steps 600]

The loop of a deployment: camera frame -> ONNX Mask R-CNN (onnxruntime) -> centerline -> carry-over ->
features -> ONNX policy chain (actor, Pure Pursuit, blend) -> (v, omega) to the robot. No torch network runs;
the simulator and the perception transforms (not networks) come from tr_forest. ``export.json`` beside the
models holds the env and perception settings they were exported with. Prints one JSON line per episode.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import torch

from tr_forest.envs.forest_env import STATUS_GOAL
from tr_forest.export import OnnxPolicy
from tr_forest.training import factories as F


def make_onnx_env(export_dir: str | Path, map_seeds=None, threads: int = 1):
    """The env of ``export.json`` with the exported segmenter in its perception chain, and the ONNX policy."""
    export_dir = Path(export_dir)
    manifest = json.loads((export_dir / "export.json").read_text())
    env_cfg = dict(manifest["env"])
    if map_seeds is not None:
        env_cfg.update(map_seeds=map_seeds, seed_mode="cycle")
    h, w = env_cfg.get("camera", {}).get("height_px", 120), env_cfg.get("camera", {}).get("width_px", 160)
    segmenter = manifest["segmenters"][f"{h}x{w}"]
    perception = {**manifest["perception"], "segmenter": "onnx",
                  "onnx": {**segmenter["options"], "model": str(export_dir / segmenter["file"]), "threads": threads}}
    env = F.make_env(env_cfg, perception, manifest.get("reward"))
    return env, OnnxPolicy(export_dir / manifest["policy"]["file"], threads=threads)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", default=str(Path(__file__).resolve().parent),
                        help="folder with export.json and the .onnx files (default: this file's folder)")
    parser.add_argument("--episodes", type=int, default=1, help="episodes, one world each (default: %(default)s)")
    parser.add_argument("--map-seed", type=int, default=100000, help="first world (default: %(default)s, held out)")
    parser.add_argument("--max-steps", type=int, default=600, help="control steps per episode (default: %(default)s)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    env, policy = make_onnx_env(args.dir, list(range(args.map_seed, args.map_seed + args.episodes)))
    for episode in range(args.episodes):
        with torch.no_grad():
            traj = env.rollout(args.max_steps, policy, break_when_any_done=True)
        last = traj[-1]["next"]
        print(json.dumps({"episode": episode, "map_seed": args.map_seed + episode, "steps": traj.shape[0],
                          "reached_goal": bool(last["privileged", "status"].item() == STATUS_GOAL),
                          "collisions": int(last["privileged", "collision_count"].item()),
                          "reward": round(float(traj["next", "reward"].sum()), 2)}))
    env.close()


if __name__ == "__main__":
    main()
