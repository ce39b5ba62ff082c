"""The full control loop on one CPU thread, eager and with onnxruntime, at 160x120 and 320x240; ONE JSON line.

    python benchmarks/closed_loop.py [--steps 60] [--export-dir runs/export/<time>] [--map A]

One control step: the policy chain on the current observation (actor with Pure Pursuit inside, then the
blend), then the env step: physics, camera render (every step: ``camera_period=1``), LiDAR, then the
perception chain on the new frame: Mask R-CNN segmentation, centerline, carry-over, features, reward. The
``eager`` loop runs the torch modules (``MaskRCNNSegmenter``, the policy chain of ``make_policy_parts`` with
the committed actor); the ``onnx`` loop runs the exported models (``recipes/export_policy.py``; without
``--export-dir`` they are exported to a temporary folder first) through onnxruntime, the policy and the blend
as one graph.

For each loop: ``control_hz`` (wall clock), ``cpu_control_hz`` (this process's CPU time: what the loop costs
with a core to itself; the box's two cores are shared), and ``ms``, the mean CPU milliseconds per step of each
part: ``render``, ``sim_other`` (physics, LiDAR, odometry, TensorDict packing), ``segmenter``, ``centerline``,
``carry_over``, ``features``, ``reward``, ``policy`` (actor and Pure Pursuit; for onnx also the blend),
``blend`` and ``other`` (the rest: TorchRL's step bookkeeping). The target is 20 Hz at 160x120.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.export import OnnxPolicy, export_maskrcnn, export_policy
from tr_forest.segmenters.maskrcnn import load_maskrcnn_checkpoint
from tr_forest.training import factories as F

ROOT = Path(__file__).resolve().parents[1]
SIZES = ((120, 160), (240, 320))
TRANSFORM_PARTS = {"TrailSegmentation": "segmenter", "TrailCenterline": "centerline",
                   "CenterlineCarryOver": "carry_over", "TrailFeatures": "features", "TrailReward": "reward"}


class Timers:
    """CPU seconds per named part, accumulated by wrapping the callables that do the work."""

    def __init__(self):
        self.total: dict[str, float] = {}

    def wrap(self, obj, attr: str, name: str) -> None:
        inner = getattr(obj, attr)

        def timed(*args, **kwargs):
            start = time.process_time()
            try:
                return inner(*args, **kwargs)
            finally:
                self.total[name] = self.total.get(name, 0.0) + time.process_time() - start

        setattr(obj, attr, timed)


def build_loop(cfg, mode: str, hw: tuple[int, int], export_dir: Path):
    env_cfg = {**OmegaConf.to_container(cfg.env, resolve=True), "camera_period": 1, "map_seeds": [100000],
               "seed_mode": "cycle", "camera": {"height_px": hw[0], "width_px": hw[1]}}
    perception = OmegaConf.to_container(cfg.perception, resolve=True)
    perception["segmenter"] = "maskrcnn"
    perception["maskrcnn"]["model"] = str(ROOT / perception["maskrcnn"]["model"])
    if mode == "onnx":
        options = {k: v for k, v in perception["maskrcnn"].items() if k != "model"}
        perception.update(segmenter="onnx", onnx={**options, "model": str(export_dir / f"segmenter_{hw[0]}x{hw[1]}.onnx")})
    env = F.make_env(env_cfg, perception, cfg.reward)
    env.set_seed(0)
    actor, policy = F.make_policy_parts(cfg, env)
    policy(env.fake_tensordict())
    state = F.load_checkpoint(ROOT / "artifacts/sac_mapA_gt_prior_confidence/actor.pt")
    actor.load_state_dict(state.get("actor", state))
    return env, (OnnxPolicy(export_dir / "policy.onnx") if mode == "onnx" else policy), policy


def export_models(cfg, export_dir: Path) -> None:
    env, _, policy = build_loop(cfg, "eager", SIZES[0], export_dir)
    export_policy(policy, env.reset(), export_dir / "policy.onnx")
    env.close()
    model, _ = load_maskrcnn_checkpoint(ROOT / cfg.perception.maskrcnn.model)
    for hw in SIZES:
        export_maskrcnn(model, export_dir / f"segmenter_{hw[0]}x{hw[1]}.onnx", hw)


def run_loop(cfg, mode: str, hw: tuple[int, int], export_dir: Path, steps: int) -> dict:
    env, policy, eager_policy = build_loop(cfg, mode, hw, export_dir)
    timers = Timers()
    base = env.base_env
    timers.wrap(base.sim, "render", "render")
    timers.wrap(base, "_step", "sim")
    for t in env.transform:
        if type(t).__name__ in TRANSFORM_PARTS:
            timers.wrap(t, "_call", TRANSFORM_PARTS[type(t).__name__])
    if mode == "eager":
        timers.wrap(eager_policy.module[-1], "forward", "blend")
    timers.wrap(policy, "forward", "policy")
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        for _ in range(3):  # warm-up
            td = env.step_and_maybe_reset(policy(td))[1]
        timers.total.clear()
        wall, cpu = time.perf_counter(), time.process_time()
        for _ in range(steps):
            td = env.step_and_maybe_reset(policy(td))[1]
        wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    env.close()
    ms = {k: 1e3 * v / steps for k, v in timers.total.items()}
    ms["sim_other"] = ms.pop("sim") - ms["render"]
    ms["policy"] -= ms.get("blend", 0.0)
    ms["other"] = 1e3 * cpu / steps - sum(ms.values())
    order = ("render", "sim_other", "segmenter", "centerline", "carry_over", "features", "reward", "policy", "blend",
             "other")
    return {"control_hz": round(steps / wall, 1), "cpu_control_hz": round(steps / cpu, 1),
            "ms": {k: round(ms[k], 2) for k in order if k in ms}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=60, help="timed control steps per loop (default: %(default)s)")
    parser.add_argument("--export-dir", default=None,
                        help="folder of recipes/export_policy.py (policy.onnx, segmenter_<H>x<W>.onnx); "
                             "default: export to a temporary folder first")
    parser.add_argument("--map", default="A", help="map of the one world driven (default: %(default)s)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = F.compose_config("train_sac")
    cfg.env.map = args.map
    result = {"benchmark": "closed_loop", "torch": torch.__version__, "threads": torch.get_num_threads(),
              "map": args.map, "steps": args.steps, "target_hz_160x120": 20,
              "load_avg_1min_before": round(os.getloadavg()[0], 2), "loops": {}}
    with tempfile.TemporaryDirectory() as tmp:
        export_dir = Path(args.export_dir) if args.export_dir else Path(tmp)
        if not args.export_dir:
            start = time.perf_counter()
            export_models(cfg, export_dir)
            result["export_s"] = round(time.perf_counter() - start, 1)
        for h, w in SIZES:
            for mode in ("eager", "onnx"):
                result["loops"][f"{mode}_{w}x{h}"] = run_loop(cfg, mode, (h, w), export_dir, args.steps)
    result["load_avg_1min_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
