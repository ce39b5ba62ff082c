"""The picture of a failed episode's first contact: a top-down crop around it (map, the robot's path, the
obstacle touched, the path the controller followed one step before) beside the camera frame and the trail mask
from just before the contact (`recipes/rollout.py` writes one per failed episode with ``rollout.failure_figures``).
"""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from tr_forest.evaluation.episodes import EpisodeRecord, planned_path_world, row_of_tick
from tr_forest.io import save_figure
from tr_forest.reporting.viz import draw_map, mask_overlay

CROP_HALF_M = 3.0  # half the side of the top-down crop around the contact


def contact_figure(world, record: EpisodeRecord, td, path: str, frames_before: int = 3) -> bool:
    """Write the figure of ``record``'s first contact to ``path`` (PNG); False (nothing written) when the
    episode touched nothing. ``td`` is the episode's rollout (``tr_forest.evaluation.episodes.run_episode``), the world
    still loaded; the camera frame is ``frames_before`` steps before the onset."""
    contact = record.first_contact
    if contact is None:
        return False
    k_plan = max(0, row_of_tick(td, contact["step"]))
    k_cam = max(0, k_plan - frames_before)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4.2))
    ax = axes[0]
    draw_map(ax, world, [record.trajectory])
    planned = planned_path_world(td, k_plan)
    if planned is not None:
        ax.plot(planned[:, 0], planned[:, 1], "-", color="#1f77ff", lw=1.5, zorder=6, label="path followed")
    ox, oy = contact["obstacle_xy"]
    ax.plot([ox], [oy], "x", color="red", ms=10, mew=2, zorder=7, label=f"touched: {contact['kind']}")
    rx, ry = contact["robot_xy"]
    ax.set_xlim(rx - CROP_HALF_M, rx + CROP_HALF_M)
    ax.set_ylim(ry - CROP_HALF_M, ry + CROP_HALF_M)
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=7)
    shown = contact.get("shown_m")
    gap = contact.get("path_gap_m")
    ax.set_title(f"{contact['kind']} at {contact['speed_mps']:.2f} m/s; shown "
                 f"{'never' if shown is None else f'{shown:.1f} m before'}; path gap "
                 f"{'-' if gap is None else f'{gap:.2f} m'}", fontsize=8)
    pixels = td["pixels"][k_cam].numpy()
    axes[1].imshow(pixels)
    axes[1].set_title(f"camera, step {k_cam}", fontsize=8)
    mask_key = "trail_mask" if "trail_mask" in td.keys() else "trail_mask_gt"
    axes[2].imshow(mask_overlay(pixels, td[mask_key][k_cam].numpy().astype(bool)))
    axes[2].set_title(f"{mask_key}, step {k_cam}", fontsize=8)
    for a in axes[1:]:
        a.axis("off")
    fig.suptitle(f"Map {world.spec.name} world {record.map_seed}: {record.failure or record.status}", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return True
