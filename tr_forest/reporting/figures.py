"""The figures of the report (``tr_forest.reporting.report``): every row's path on one world per map (the paper's Fig. 5),
the training curves of the rows' checkpoints (Fig. 6) and the segmentation of one frame per map by each
perception option (Fig. 4)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import get_map_spec
from tr_forest.io import save_figure
from tr_forest.reporting.viz import draw_map, mask_overlay


def _world_of(doc: dict, map_seed: int):
    overrides = doc["config"]["env"].get("map_overrides") or {}
    return generate_world(get_map_spec(doc["map"]).with_overrides(**overrides), map_seed)


def trajectory_figures(results: dict, rows: list[str], maps: list[str], labels: dict, fig_dir: Path) -> list:
    """Per map, the paths of every row of ``rows`` evaluated there, on the world of its first episode (every
    row drove the same worlds). Returns ``[(map, path, world seed, rows drawn)]``."""
    out = []
    for m in maps:
        docs = [(row, results[(row, m)]) for row in rows if (row, m) in results]
        if not docs:
            continue
        seed = docs[0][1]["episodes"][0]["map_seed"]
        fig, ax = plt.subplots(figsize=(8, 8))
        draw_map(ax, _world_of(docs[0][1], seed))
        drawn = []
        for k, (row, doc) in enumerate(docs):
            ep = next((e for e in doc["episodes"] if e["map_seed"] == seed and e.get("trajectory_xy")), None)
            if ep is None:
                continue
            xy = np.asarray(ep["trajectory_xy"])
            ax.plot(xy[:, 0], xy[:, 1], "-", lw=1.6, color=plt.cm.tab10(k % 10), zorder=6,
                    label=f"{labels.get(row, row)}: {ep['status']}, {ep['collisions']} coll.")
            drawn.append(row)
        ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=8, frameon=False)
        ax.set_title(f"Map {m}, world {seed}: every row from the same start")
        path = fig_dir / f"trajectories_map{m}.png"
        save_figure(fig, path, dpi=90, bbox_inches="tight")
        plt.close(fig)
        out.append((m, path, seed, drawn))
    return out


def training_curves(results: dict, rows: list[str], fig_dir: Path, report_dir: Path, curve_cfg: dict) -> list:
    """Per checkpoint directory of ``rows``: its ``training_curve.png`` (linked), or one plotted from its
    ``history.json``; and the convergence frame and frames to 90 % success the run recorded. Returns ``[(rows,
    image or None, converged at frames or None, directory, frames to 90 % success by map or None)]``."""
    from tr_forest.training.curves import plot_training_curve

    by_dir: dict[Path, list[str]] = {}
    for row in rows:
        ckpt = next((d["checkpoint"] for (r, _), d in sorted(results.items())
                     if r == row and d["checkpoint"]), None)
        if ckpt:
            by_dir.setdefault(Path(ckpt).parent, []).append(row)
    out = []
    for run_dir, run_rows in by_dir.items():
        history_file = run_dir / "history.json"
        history = json.loads(history_file.read_text()) if history_file.is_file() else None
        image = run_dir / "training_curve.png"
        if not image.is_file():
            image = None
            if history and history.get("frames"):
                image = fig_dir / f"training_{run_rows[0]}.png"
                plot_training_curve(history["frames"], history["episode_reward"], str(image), **curve_cfg,
                                    title=f"{', '.join(run_rows)}: {run_dir.name}")
        rel = None if image is None else Path(os.path.relpath(image, report_dir))
        history = history or {}
        out.append((run_rows, rel, history.get("converged_at_frames"), run_dir,
                    frames_to_90(history, run_dir, curve_cfg.get("ma_window", 20))))
    return out


def frames_to_90(history: dict, run_dir: Path, window: int) -> dict | None:
    """Frames to a 90 % trailing success rate per map, as the run recorded it, else computed from its per-episode
    history (runs from before ``frames_to_90pct_success`` was recorded) with the maps of its ``config.yaml``;
    None without either."""
    from omegaconf import OmegaConf

    from tr_forest.envs.forest_env import map_families
    from tr_forest.training.curves import frames_to_success_rate

    if history.get("frames_to_90pct_success") is not None:
        return history["frames_to_90pct_success"]
    config = run_dir / "config.yaml"
    if not history.get("success") or not config.is_file():
        return None
    env_map = OmegaConf.load(config).env.map
    names = [str(m) for m in map_families(env_map if isinstance(env_map, str) else OmegaConf.to_container(env_map))]
    index = history.get("map_index")
    return frames_to_success_rate(history["frames"], history["success"],
                                  index if index and len(index) == len(history["success"]) else None,
                                  target=0.9, window=window, map_names=names)


def segmentation_examples(perception: dict, segmenters: list[str], maps: list[str], world_seed: int,
                          path: Path) -> dict:
    """One camera frame per map (the start of world ``world_seed``), its true trail mask and each segmenter's
    mask, in one figure. Returns the per-frame IoU of each segmenter by map."""
    import torch

    from tr_forest.envs import ForestTrailEnv
    from tr_forest.segmenters.metrics import iou
    from tr_forest.training.factories import make_segmenter

    built = {name: make_segmenter({**perception, "segmenter": name}) for name in segmenters}
    fig, axes = plt.subplots(len(maps), 2 + len(built), figsize=(3.2 * (2 + len(built)), 2.6 * len(maps)),
                             squeeze=False)
    ious = {}
    for i, m in enumerate(maps):
        env = ForestTrailEnv(map=m, map_seeds=[world_seed], start_noise=False)
        env.set_seed(world_seed)
        td = env.reset()
        env.close()
        rgb, gt = td["pixels"].numpy(), td["trail_mask_gt"].numpy()
        panels = [("camera", rgb), ("true mask", mask_overlay(rgb, gt))]
        ious[m] = {}
        for name, seg in built.items():
            mask, _ = seg(td[seg.input_key].unsqueeze(0))
            mask = mask[0]
            ious[m][name] = float(iou(mask, torch.from_numpy(gt)))
            panels.append((f"{name} (IoU {ious[m][name]:.2f})", mask_overlay(rgb, mask.numpy())))
        for ax, (title, img) in zip(axes[i], panels):
            ax.imshow(img)
            ax.set_title(f"map {m}: {title}", fontsize=9)
            ax.axis("off")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)
    return ious
