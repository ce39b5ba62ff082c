"""Learning curves of ``recipes/train_sac.py`` with ``collector.mode=sync`` and ``async``, seed for seed: does
overlapping collection and learning (async: every batch collected with the weights of one update phase earlier)
change what is learned at equal frames?

Runs the recipe as a user does (subprocesses, ``--parallel`` at a time) for every (mode, seed) and prints one
JSON line. Per run, per window of ``--window`` frames: the mean training episode reward and success of the
episodes that ended in it, and the mean critic and actor losses of the updates in it; then, per window, each
mode's mean over seeds and the gap between the modes next to the spread between seeds within a mode:

| field | meaning |
|---|---|
| ``runs[mode][seed].windows`` | per frame window: ``episode_reward``, ``success``, ``loss_qvalue``, ``loss_actor`` (null: nothing in it) |
| ``runs[mode][seed].frames_per_s`` | the run's frames / loop wall time (the box's load shows here, not in the curves) |
| ``compare[metric]`` | per window: ``sync`` and ``async`` means over seeds, ``gap`` = async - sync, ``seed_spread`` = the larger of the two modes' seed ranges (max - min) |
| ``within_seed_noise[metric]`` | windows where ``abs(gap) <= seed_spread``, out of those with data in both modes |

The default is the paper's "SAC alone" (an MLP actor of the observation, static blend at lambda 1, actor trained
from the first frame) on Map A with ground truth: the configuration whose curve depends most on what SAC learns.

    python benchmarks/collector_curves.py [--frames 8000] [--seeds 0,1] [--parallel 2] [--out-dir DIR]
        [--set key=value ...]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from train_speed import run_train_sac  # benchmarks/ is the script's directory, first on sys.path

SAC_ALONE = ["network.controller_prior=false", "blend.mode=static", "blend.lambda_static=1.0",
             "optim.actor_delay_frames=0"]
METRICS = ("episode_reward", "success", "loss_qvalue", "loss_actor")


def train(mode: str, seed: int, args, out_dir: Path) -> dict:
    ckpt = out_dir / f"run_{mode}_{seed}"
    overrides = [f"seed={seed}", f"collector.mode={mode}", f"collector.total_frames={args.frames}",
                 f"collector.frames_per_batch={args.frames_per_batch}", f"env.map={args.map}",
                 f"perception.segmenter={args.segmenter}", f"logger.eval_every_frames={10**9}", "logger.backend=",
                 "logger.video=false", f"checkpoint.every_frames={args.frames}", "checkpoint.save_replay_buffer=false",
                 f"checkpoint.dir={ckpt}", f"hydra.run.dir={out_dir / ('hydra_' + ckpt.name)}",
                 *(SAC_ALONE if not args.no_sac_alone else []), *args.set]
    history = run_train_sac(overrides, ckpt, f"{mode}, seed {seed}")
    return {"frames_per_s": round(history["frames_total"] / history["timings_s"]["loop_s"], 2),
            "windows": windows(history, args.frames, args.window)}


def windows(history: dict, frames: int, window: int) -> list[dict]:
    """Per ``window`` frames: means of the episodes that ended and the updates logged in it (None: none)."""
    ep_frames = np.asarray(history["frames"])
    out = []
    for lo in range(0, frames, window):
        hi = lo + window
        row = {"frames": [lo, hi]}
        in_w = (ep_frames > lo) & (ep_frames <= hi)
        for key in ("episode_reward", "success"):
            v = np.asarray(history[key], dtype=np.float64)[in_w]
            row[key] = round(float(v.mean()), 4) if len(v) else None
        train = [e for e in history["train"] if lo < e["frames"] <= hi]
        for key in ("loss_qvalue", "loss_actor"):
            v = [e[key] for e in train if key in e]
            row[key] = round(float(np.mean(v)), 4) if v else None
        out.append(row)
    return out


def compare(runs: dict, modes: tuple[str, str] = ("sync", "async")) -> tuple[dict, dict]:
    comp, verdict = {}, {}
    n_windows = len(next(iter(runs[modes[0]].values()))["windows"])
    for m in METRICS:
        rows, ok, counted = [], 0, 0
        for w in range(n_windows):
            vals = {mode: [r["windows"][w][m] for r in runs[mode].values() if r["windows"][w][m] is not None]
                    for mode in modes}
            if not all(vals.values()):
                rows.append(None)
                continue
            means = {mode: float(np.mean(v)) for mode, v in vals.items()}
            spread = max(float(np.ptp(v)) for v in vals.values())
            gap = means[modes[1]] - means[modes[0]]
            rows.append({**{k: round(v, 4) for k, v in means.items()}, "gap": round(gap, 4),
                         "seed_spread": round(spread, 4)})
            counted += 1
            ok += abs(gap) <= spread
        comp[m] = rows
        verdict[m] = f"{ok}/{counted}"
    return comp, verdict


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    ap.add_argument("--frames", type=int, default=8000, help="frames per training run (default: %(default)s)")
    ap.add_argument("--frames-per-batch", type=int, default=500, help="collector.frames_per_batch (default: %(default)s)")
    ap.add_argument("--window", type=int, default=1000, help="frames per curve window (default: %(default)s)")
    ap.add_argument("--seeds", default="0,1", help="comma-separated seeds, each run in both modes (default: %(default)s)")
    ap.add_argument("--parallel", type=int, default=2, help="runs at once (default: %(default)s)")
    ap.add_argument("--map", default="A", help="env.map (default: %(default)s)")
    ap.add_argument("--segmenter", default="gt", help="perception.segmenter (default: %(default)s)")
    ap.add_argument("--no-sac-alone", action="store_true", help="train the recipe's defaults, not SAC alone")
    ap.add_argument("--set", nargs="*", default=[], help="more train_sac overrides, key=value")
    ap.add_argument("--out-dir", default=None,
                    help="keep each run's checkpoint folder (history.json) here, so finished runs survive an "
                         "interrupted benchmark (default: a temporary folder, removed at the end)")
    args = ap.parse_args()
    for name in ("frames", "frames_per_batch", "window", "parallel"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    seeds = [int(s) for s in args.seeds.split(",")]
    jobs = [(mode, seed) for seed in seeds for mode in ("sync", "async")]
    load = [round(os.getloadavg()[0], 2)]
    with tempfile.TemporaryDirectory() as tmp, ThreadPoolExecutor(args.parallel) as pool:
        out_dir = Path(args.out_dir) if args.out_dir else Path(tmp)
        out_dir.mkdir(parents=True, exist_ok=True)
        results = list(pool.map(lambda job: train(*job, args, out_dir), jobs))
    runs = {"sync": {}, "async": {}}
    for (mode, seed), r in zip(jobs, results):
        runs[mode][str(seed)] = r
    comp, verdict = compare(runs)
    load.append(round(os.getloadavg()[0], 2))
    print(json.dumps({"benchmark": "collector_curves", "map": args.map, "segmenter": args.segmenter,
                      "frames": args.frames, "frames_per_batch": args.frames_per_batch, "window": args.window,
                      "seeds": seeds, "overrides": ([] if args.no_sac_alone else SAC_ALONE) + args.set,
                      "load_1min": load, "within_seed_noise": verdict, "compare": comp, "runs": runs}))


if __name__ == "__main__":
    main()
