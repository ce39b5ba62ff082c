"""Milliseconds per frame of each perception transform on the CPU (1 torch thread), printed as ONE JSON line.

    python benchmarks/perception_speed.py [--frames 40]

At 160x120 and 320x240: ``TrailSegmentation`` with the ground-truth and the HSV segmenter, ``TrailCenterline``,
``CenterlineCarryOver`` (on a step that has to carry, the costly case), ``TrailFeatures``, ``TrailReward`` and the
whole chain (HSV). Frames are synthetic forest images (brown trail on noisy green, with ``render_trail_mask``): a
cycle of straight, curved, offset, forked and empty trails, so the numbers cover the centerline's branches and its
early exit. Median over ``--frames`` frames after one warm-up pass; also the load average, because the machine's
two cores are shared.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import Compose

from tr_forest.segmenters import GroundTruthSegmenter, HSVSegmenter
from tr_forest.testing import render_trail_mask
from tr_forest.trail.camera import CameraModel
from tr_forest.transforms import (
    CenterlineCarryOver,
    TrailCenterline,
    TrailFeatures,
    TrailReward,
    TrailSegmentation,
    make_perception_chain,
)

SIZES = ((160, 120), (320, 240))


def _trail(radius_m=np.inf, offset_m=0.0, heading_rad=0.0, start=(-2.0, 0.0)):
    s = np.arange(0.0, 14.0, 0.02)
    if np.isinf(radius_m):
        local = np.column_stack([s, np.zeros_like(s)])
    else:
        local = np.column_stack([radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m))])
    c, sn = np.cos(heading_rad), np.sin(heading_rad)
    return local @ np.array([[c, sn], [-sn, c]]) + np.array([start[0], start[1] + offset_m])


def frames(camera: CameraModel, n: int, seed: int = 0) -> list[TensorDict]:
    rng = np.random.default_rng(seed)
    stem = _trail()[:175]  # 3.5 m, to x = 1.5
    scenes = [
        [_trail()],
        [_trail(radius_m=5.0)],
        [_trail(radius_m=-4.0, offset_m=0.3)],
        [_trail(heading_rad=0.3, offset_m=-0.2)],
        [np.vstack([stem, _trail(radius_m=5.0, start=(1.5, 0.0))]),
         np.vstack([stem, _trail(radius_m=-5.0, start=(1.5, 0.0))])],
        [],
    ]
    out = []
    for k in range(n):
        lines = scenes[k % len(scenes)]
        mask = render_trail_mask(camera, lines, 0.4) if lines else np.zeros((camera.height_px, camera.width_px), bool)
        img = np.empty((*mask.shape, 3))
        img[:] = (60, 110, 40)
        img[mask] = (140, 110, 80)
        img = np.clip(img + rng.normal(0.0, 8.0, img.shape), 0, 255).astype(np.uint8)
        lidar = torch.full((72,), 12.0)
        lidar[rng.integers(72)] = float(rng.uniform(0.4, 3.0))
        out.append(
            TensorDict(
                {
                    "pixels": torch.from_numpy(img),
                    "trail_mask_gt": torch.from_numpy(mask),
                    "camera_fresh": torch.tensor([True]),
                    "odom": torch.tensor([0.1 * k, 0.0, 0.0]),
                    "goal_rel": torch.tensor([15.0, 2.0]),
                    "velocity": torch.tensor([0.8, 0.1]),
                    "lidar": lidar,
                    "privileged": {
                        "on_trail": torch.tensor([True]),
                        "speed": torch.tensor([0.8]),
                        "heading_error": torch.tensor([0.05]),
                        "goal_reached": torch.tensor([False]),
                        "lateral_offset": torch.tensor([0.1]),
                    },
                },
                batch_size=[],
            )
        )
    return out


def _ms_per_frame(transforms, inputs: list[TensorDict], prepare=None) -> float:
    """Median ms of one step of ``transforms`` (a ``PerceptionTransform`` or a chain of them, in order) over the
    frames, after one warm-up pass; each pass starts from a reset."""
    chain = list(transforms) if isinstance(transforms, Compose) else [transforms]
    times = []
    for warm in (True, False):
        td = inputs[0].clone()
        for transform in chain:
            td = transform.transform_reset(td)
        for td in inputs:
            td = td.clone()
            if prepare is not None:
                td = prepare(td)
            t0 = time.perf_counter()
            for transform in chain:
                td = transform.transform_step(td)
            if not warm:
                times.append(time.perf_counter() - t0)
    return round(1000.0 * statistics.median(times), 3)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=40, help="frames timed per configuration (default: %(default)s)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    result: dict = {"benchmark": "perception_speed", "unit": "ms/frame", "torch_threads": 1, "frames": args.frames}
    for w, h in SIZES:
        camera = CameraModel(width_px=w, height_px=h)
        inputs = frames(camera, args.frames)
        # the downstream transforms get their inputs from the upstream ones, computed once, outside the timing
        seg = TrailSegmentation(GroundTruthSegmenter())
        centerline = TrailCenterline(camera)
        masked = [seg.transform_step(td.clone()) for td in inputs]
        with_centerline = [centerline.transform_step(td.clone()) for td in masked]
        carry = CenterlineCarryOver()
        carried = [carry.transform_step(td.clone()) for td in with_centerline]
        features = TrailFeatures(lidar_max_range_m=12.0)
        with_features = [features.transform_step(td.clone()) for td in carried]

        def stale(td):  # a step between camera frames: the carry-over moves the stored centerline
            td["centerline_age"] = torch.ones(1)
            return td

        result[f"{w}x{h}"] = {
            "segmentation_gt": _ms_per_frame(TrailSegmentation(GroundTruthSegmenter()), inputs),
            "segmentation_hsv": _ms_per_frame(TrailSegmentation(HSVSegmenter()), inputs),
            "centerline": _ms_per_frame(TrailCenterline(camera), masked),
            "carry_over": _ms_per_frame(CenterlineCarryOver(max_age_steps=10**6), with_centerline, prepare=stale),
            "features": _ms_per_frame(TrailFeatures(lidar_max_range_m=12.0), carried),
            "reward": _ms_per_frame(TrailReward(goal_radius_m=0.75), with_features),
            "chain_hsv": _ms_per_frame(
                make_perception_chain(
                    HSVSegmenter(), camera=camera, fork=False, features_kwargs={"lidar_max_range_m": 12.0},
                    reward_kwargs={"goal_radius_m": 0.75},
                ),
                inputs,
            ),
        }
    result["loadavg_1min"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
