"""Figures: the map preview (top-down map, camera, ground-truth mask, LiDAR) and trajectory plots."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from tr_forest.io import save_figure


def draw_map(ax, world, trajectories=None) -> None:
    """Top-down map of ``world`` on ``ax``: trails with their widths, obstacles, start, goal, optional paths."""
    for trail in world.trails:
        pts = trail.points
        d = np.gradient(pts, axis=0)
        n = np.stack([-d[:, 1], d[:, 0]], 1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        left, right = pts + n * trail.widths[:, None] / 2, pts - n * trail.widths[:, None] / 2
        poly = np.concatenate([left, right[::-1]])
        ax.fill(poly[:, 0], poly[:, 1], color="#c8a173" if trail.is_route else "#d9b98f", zorder=1)
        ax.plot(pts[:, 0], pts[:, 1], "--", color="#7a5a32" if trail.is_route else "#b08a5a", lw=0.8, zorder=2)
    for x, y, _, r in world.dirt_patches:
        ax.add_patch(Circle((x, y), r, color="#d9b98f", alpha=0.45, zorder=1))
    for x, y, r, _ in world.trees:
        ax.add_patch(Circle((x, y), r, color="#3b2a1a", zorder=3))
    for x, y, r in world.bushes:
        ax.add_patch(Circle((x, y), r, color="#4f8a3a", alpha=0.8, zorder=3))
    for x, y, r in world.rocks:
        ax.add_patch(Circle((x, y), r, color="#8a8a8a", zorder=3))
    for cx, cy, yaw, length, r in world.logs:
        d = np.array([np.cos(yaw), np.sin(yaw)]) * length / 2
        ax.plot([cx - d[0], cx + d[0]], [cy - d[1], cy + d[1]], color="#5a3d22", lw=4, zorder=3)
    for cx, cy, yaw, length, r in world.roots:
        d = np.array([np.cos(yaw), np.sin(yaw)]) * length / 2
        ax.plot([cx - d[0], cx + d[0]], [cy - d[1], cy + d[1]], color="#6b4a2b", lw=1, zorder=3)
    sx, sy, syaw = world.start_pose
    ax.plot(sx, sy, "o", color="tab:blue", ms=8, zorder=5, label="start")
    ax.arrow(sx, sy, np.cos(syaw), np.sin(syaw), width=0.08, color="tab:blue", zorder=5)
    ax.plot(*world.goal_xy, "*", color="tab:red", ms=14, zorder=5, label="goal")
    for k, traj in enumerate(trajectories or []):
        traj = np.asarray(traj)
        ax.plot(traj[:, 0], traj[:, 1], "-", lw=1.5, zorder=6, label="robot" if k == 0 else None)
    lo, hi = world.bounds(3.0)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best", fontsize=7)


def preview_figure(env, td, path: str) -> None:
    """One PNG: top-down map, camera image, ground-truth mask over it, LiDAR scan."""
    world = env.world
    fig = plt.figure(figsize=(13, 7))
    ax_map = fig.add_subplot(1, 2, 1)
    draw_map(ax_map, world)
    ax_map.set_title(f"Map {world.spec.name}, seed {world.seed}: {len(world.branches)} side trails, "
                     f"{len(world.trees)} trees, {len(world.logs)} logs")
    rgb = td["pixels"].numpy()
    mask = td["trail_mask_gt"].numpy()
    ax_cam = fig.add_subplot(2, 4, 3)
    ax_cam.imshow(rgb)
    ax_cam.set_title("camera")
    ax_cam.axis("off")
    ax_mask = fig.add_subplot(2, 4, 4)
    overlay = rgb.astype(float) / 255
    overlay[mask] = 0.45 * overlay[mask] + 0.55 * np.array([1.0, 0.1, 0.8])
    ax_mask.imshow(overlay)
    ax_mask.set_title("ground-truth trail mask")
    ax_mask.axis("off")
    ax_lidar = fig.add_subplot(2, 2, 4, projection="polar")
    ax_lidar.plot(np.r_[env.lidar_angles_rad, env.lidar_angles_rad[:1]],
                  np.r_[td["lidar"].numpy(), td["lidar"].numpy()[:1]], ".-", ms=3)
    ax_lidar.set_theta_zero_location("N")
    ax_lidar.set_rmax(env.lidar_max_range_m)
    ax_lidar.set_title("LiDAR (m), forward up")
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


def trajectory_figure(world, trajectories, path: str, title: str = "") -> None:
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_map(ax, world, trajectories)
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)
