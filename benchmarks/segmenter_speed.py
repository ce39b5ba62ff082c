"""Milliseconds per frame of the trail segmenters on the CPU, printed as ONE JSON line.

    python benchmarks/segmenter_speed.py [--realtime-ckpt best.pt] [--paper-ckpt best.pt] [--iters 10]

Mask R-CNN configs ``realtime`` and ``paper`` (and ``HSVSegmenter`` when the package has it) at 160x120 and
320x240, with 1 and 2 torch threads; median over ``--iters`` calls (the paper model gets a third of them, at
least 2) after one warm-up call. Without checkpoints the models are randomly initialised (seed 0): every
proposal then scores about 0.5, so nearly ``box_detections_per_img`` masks go through the mask head and get
pasted, an upper bound on what a trained model costs. Also reports parameter counts, fp16 checkpoint sizes and
the load average (2-thread numbers mean little on a machine whose other core is busy).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from tr_forest.segmenters.dataset import synthetic_trail_frame
from tr_forest.segmenters.maskrcnn import (
    MaskRCNNSegmenter,
    build_maskrcnn,
    count_parameters,
    load_maskrcnn_checkpoint,
    save_maskrcnn_checkpoint,
)

SIZES = ((160, 120), (320, 240))
THREADS = (1, 2)


def _ms_per_call(segmenter, pixels: torch.Tensor, iters: int) -> float:
    segmenter(pixels)  # warm-up: allocator, lazy init
    times = []
    for _ in range(iters):
        t0 = time.perf_counter()
        segmenter(pixels)
        times.append(time.perf_counter() - t0)
    return round(1000.0 * statistics.median(times), 2)


def _fp16_megabytes(model) -> float:
    with tempfile.TemporaryDirectory() as d:
        return round(save_maskrcnn_checkpoint(Path(d) / "m.pt", model, half=True).stat().st_size / 1e6, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--realtime-ckpt", default=None,
                    help="a trained realtime best.pt (default: randomly initialised weights; same speed)")
    ap.add_argument("--paper-ckpt", default=None, help="a trained paper-config best.pt (default: random weights)")
    ap.add_argument("--iters", type=int, default=10, help="timed forward passes per model (default: %(default)s)")
    args = ap.parse_args()
    cv2.setNumThreads(1)

    segmenters, info = {}, {}
    for name, ckpt in (("realtime", args.realtime_ckpt), ("paper", args.paper_ckpt)):
        torch.manual_seed(0)
        model = (
            load_maskrcnn_checkpoint(ckpt, expected_config=name)[0] if ckpt else build_maskrcnn(name).eval()
        )
        segmenters[name] = MaskRCNNSegmenter(model)
        info[name] = {
            "params": count_parameters(model),
            "fp16_checkpoint_mb": _fp16_megabytes(model),
            "weights": ckpt or "random(seed=0)",
        }
    try:
        from tr_forest.segmenters import HSVSegmenter

        segmenters["hsv"] = HSVSegmenter()
    except ImportError:
        info["hsv"] = "tr_forest.segmenters.HSVSegmenter not available"

    frames = {
        f"{w}x{h}": torch.from_numpy(synthetic_trail_frame(np.random.default_rng(0), h, w)[0])
        for w, h in SIZES
    }
    ms: dict[str, dict[str, dict[str, float]]] = {}
    for threads in THREADS:
        torch.set_num_threads(threads)
        for name, seg in segmenters.items():
            iters = max(2, args.iters // 3) if name == "paper" else args.iters
            for size, pixels in frames.items():
                ms.setdefault(name, {}).setdefault(size, {})[f"threads_{threads}"] = _ms_per_call(
                    seg, pixels, iters
                )
    # The load average tells a reader whether other processes held the cores: with one core busy, 2 OpenMP
    # threads wait on each other at every op and run far slower than 1.
    print(
        json.dumps(
            {
                "benchmark": "segmenter_speed",
                "unit": "ms_per_frame",
                "ms": ms,
                "models": info,
                "cpus": os.cpu_count(),
                "load_avg_1min": round(os.getloadavg()[0], 2),
                "torch": torch.__version__,
            }
        )
    )


if __name__ == "__main__":
    main()
