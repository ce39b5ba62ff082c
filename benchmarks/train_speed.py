"""Training speed of ``recipes/train_sac.py``: frames and updates per second of its loop, and where the time goes.

A frame is one SAC decision (``policy.decision_period`` control ticks, 2 by default); compare runs at
other rates per control tick. Runs the recipe as a user does (a subprocess, ``--frames`` frames, UTD 1, full SAC updates from the first frame:
``optim.actor_delay_frames=0``), once per ``--modes`` entry (``collector.mode``), and prints one JSON line:

| field | unit | meaning |
|---|---|---|
| ``frames_per_s`` | 1/s | frames / the loop's wall time (``timings_s.loop_s`` in history.json: start-up excluded) |
| ``updates_per_s`` | 1/s | gradient updates / the loop's wall time |
| ``s_per_frame.collect`` | s | waiting for the next batch, per frame (sync: the whole env + perception + policy step; async: only what the update phase did not hide) |
| ``s_per_frame.update`` | s | SAC updates (+ replay sampling and extend), per frame |
| ``s_per_frame.eval`` | s | evaluation episodes, per frame (0 unless ``--eval-every`` is within ``--frames``) |
| ``perception_ms_per_frame`` | ms | what the perception chain (segmenter, centerline, carry-over, features, reward) adds to one env step, measured in this process: transformed env step minus bare env step over the same actions |
| ``cpu_s`` | s | CPU seconds (user + system) of the whole train_sac.py process, start-up included: unlike the wall times, barely moved by other loads on the box |
| ``load_1min`` | – | ``os.getloadavg()[0]`` at the start and the end: the box is shared, read the numbers with it |

    python benchmarks/train_speed.py [--frames 3000] [--modes sync,async] [--segmenter gt] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def run_train_sac(overrides: list[str], ckpt: Path, label: str) -> dict:
    """Run ``recipes/train_sac.py`` with ``overrides`` (its ``checkpoint.dir`` is ``ckpt``), 1 thread, wandb
    offline; return its ``history.json``."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([sys.executable, str(ROOT / "recipes/train_sac.py"), *overrides], cwd=ROOT, env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"train_sac.py ({label}) failed:\n{proc.stderr[-3000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    history = json.loads((ckpt / "history.json").read_text())
    history["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return history


def train(mode: str, args, out_dir: Path) -> dict:
    ckpt = out_dir / f"run_{mode}"
    overrides = [f"collector.mode={mode}", f"collector.total_frames={args.frames}",
                 f"collector.frames_per_batch={args.frames_per_batch}", "optim.utd_ratio=1",
                 "optim.actor_delay_frames=0", f"perception.segmenter={args.segmenter}", f"env.map={args.map}",
                 f"logger.eval_every_frames={args.eval_every}", "logger.eval_episodes=2", "logger.backend=",
                 "logger.video=false", f"checkpoint.every_frames={args.frames}", "checkpoint.save_replay_buffer=false",
                 f"checkpoint.dir={ckpt}", f"hydra.run.dir={out_dir / ('hydra_' + mode)}", *args.set]
    history = run_train_sac(overrides, ckpt, mode)
    t = history["timings_s"]
    frames, loop_s = history["frames_total"], t["loop_s"]
    updates = sum(e["updates"] for e in history["train"])
    update_s = t.get("update", 0.0) + t.get("rb_sample", 0.0) + t.get("rb_extend", 0.0)
    return {"frames": frames, "updates": updates, "loop_s": round(loop_s, 1), "cpu_s": round(history["cpu_s"], 1),
            "frames_per_s": round(frames / loop_s, 2), "updates_per_s": round(updates / loop_s, 2),
            "s_per_frame": {"collect": round(t.get("collect", 0.0) / frames, 4), "update": round(update_s / frames, 4),
                            "eval": round(t.get("eval", 0.0) / frames, 4)}}


def perception_ms(args, steps: int = 100) -> float:
    """Transformed env step minus bare env step, same worlds and actions (the chain train_sac builds)."""
    from tr_forest.training import factories as F

    cfg = F.compose_config("train_sac", [f"perception.segmenter={args.segmenter}", f"env.map={args.map}",
                                         "env.map_seeds=[21]", *[s for s in args.set if s.lstrip("+~").startswith("perception.")]])
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    base = env.base_env

    def timed(e) -> float:
        e.set_seed(0)
        td = e.reset()
        total = 0.0
        for _ in range(steps):
            td["action"] = torch.as_tensor(base.route_follow_action())
            t0 = time.process_time()
            td = e.step_and_maybe_reset(td)[1]
            total += time.process_time() - t0
        return total / steps

    chain, bare = timed(env), timed(base)
    env.close()
    return round((chain - bare) * 1e3, 2)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--frames", type=int, default=3000, help="frames per training run (default: %(default)s)")
    ap.add_argument("--frames-per-batch", type=int, default=500, help="collector.frames_per_batch (default: %(default)s)")
    ap.add_argument("--modes", default="sync,async", help="collector.mode values to run (default: %(default)s)")
    ap.add_argument("--segmenter", default="gt", help="perception.segmenter (default: %(default)s)")
    ap.add_argument("--map", default="A", help="env.map (default: %(default)s)")
    ap.add_argument("--eval-every", type=int, default=10**9, help="logger.eval_every_frames (default: no eval)")
    ap.add_argument("--set", nargs="*", default=[], help="more train_sac overrides, key=value")
    args = ap.parse_args()
    torch.set_num_threads(1)
    out = {"benchmark": "train_speed", "segmenter": args.segmenter, "map": args.map, "utd_ratio": 1,
           "frames_per_batch": args.frames_per_batch, "overrides": args.set,
           "load_1min": [round(os.getloadavg()[0], 2)]}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in args.modes.split(","):
            out[mode] = train(mode, args, Path(tmp))
    out["perception_ms_per_frame"] = perception_ms(args)
    out["load_1min"].append(round(os.getloadavg()[0], 2))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
