"""Figures: the map preview (top-down map, camera, ground-truth mask, LiDAR) and trajectory plots."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Circle

from tr_forest import validation as V
from tr_forest.io import save_figure

# Colours of the map drawing, shared by draw_map and the legend so that the two always agree
MAP_COLOURS = {
    "route": "#c8a173",        # the trail from the start to the goal (its surface)
    "route_line": "#7a5a32",   # its centreline, dashed
    "side_trail": "#d9b98f",   # side trails and dead ends (surface; dirt patches in the same colour, faint)
    "side_line": "#b08a5a",
    "trunk": "#3b2a1a",
    "bush": "#4f8a3a",
    "rock": "#8a8a8a",
    "log": "#5a3d22",
    "root": "#6b4a2b",
}


def draw_map(ax, world, trajectories=None) -> None:
    """Top-down map of ``world`` on ``ax``: trails with their widths, obstacles, start, goal, optional paths."""
    c = MAP_COLOURS
    for trail in world.trails:
        pts = trail.points
        d = np.gradient(pts, axis=0)
        n = np.stack([-d[:, 1], d[:, 0]], 1)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        left, right = pts + n * trail.widths[:, None] / 2, pts - n * trail.widths[:, None] / 2
        poly = np.concatenate([left, right[::-1]])
        ax.fill(poly[:, 0], poly[:, 1], color=c["route"] if trail.is_route else c["side_trail"], zorder=1)
        ax.plot(pts[:, 0], pts[:, 1], "--", color=c["route_line"] if trail.is_route else c["side_line"], lw=0.8,
                zorder=2)
    for x, y, _, r in world.dirt_patches:
        ax.add_patch(Circle((x, y), r, color=c["side_trail"], alpha=0.45, zorder=1))
    for x, y, r, _ in world.trees:
        ax.add_patch(Circle((x, y), r, color=c["trunk"], zorder=3))
    for x, y, r in world.bushes:
        ax.add_patch(Circle((x, y), r, color=c["bush"], alpha=0.8, zorder=3))
    for x, y, r in world.rocks:
        ax.add_patch(Circle((x, y), r, color=c["rock"], zorder=3))
    for cx, cy, yaw, length, r in world.logs:
        d = np.array([np.cos(yaw), np.sin(yaw)]) * length / 2
        ax.plot([cx - d[0], cx + d[0]], [cy - d[1], cy + d[1]], color=c["log"], lw=4, zorder=3)
    for cx, cy, yaw, length, r in world.roots:
        d = np.array([np.cos(yaw), np.sin(yaw)]) * length / 2
        ax.plot([cx - d[0], cx + d[0]], [cy - d[1], cy + d[1]], color=c["root"], lw=1, zorder=3)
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


def map_legend_handles() -> list:
    """Legend entries for what ``draw_map`` draws besides start, goal and paths, in the same colours and marks:
    trail (the surface of the trail from start to goal), side trail, route (its dashed centreline), trunk, bush,
    rock, log, root."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    c = MAP_COLOURS
    dot = {"marker": "o", "linestyle": "none", "markersize": 7}
    return [
        Patch(facecolor=c["route"], label="trail"),
        Patch(facecolor=c["side_trail"], label="side trail"),
        Line2D([], [], linestyle="--", color=c["route_line"], lw=0.8, label="route"),
        Line2D([], [], color=c["trunk"], label="trunk", **dot),
        Line2D([], [], color=c["bush"], alpha=0.8, label="bush", **dot),
        Line2D([], [], color=c["rock"], label="rock", **dot),
        Line2D([], [], color=c["log"], lw=4, label="log"),
        Line2D([], [], color=c["root"], lw=1, label="root"),
    ]


def mask_overlay(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The camera image (H, W, 3) uint8 as floats in [0, 1], with the trail ``mask`` (H, W) tinted magenta."""
    overlay = rgb.astype(float) / 255
    overlay[mask] = 0.45 * overlay[mask] + 0.55 * np.array([1.0, 0.1, 0.8])
    return overlay


def preview_figure(env, td, path: str) -> None:
    """One PNG: top-down map, camera image, ground-truth mask over it, LiDAR scan.

    The layout follows the map's aspect ratio: a wide map (Map B's long trail) takes the full top row with the
    three small panels below it; a squarer one sits on the left with the panels on the right. The legend (start,
    goal, trail, side trail, route and the obstacles, in the map's colours) goes below the map's axes, so it
    never covers the trail."""
    world = env.world
    lo, hi = world.bounds(3.0)
    aspect = float((hi - lo)[0] / (hi - lo)[1])  # width / height of the map
    wide = aspect > 1.6
    if wide:
        map_w = 15.0
        map_h = map_w / aspect
        fig = plt.figure(figsize=(map_w, map_h + 4.6))
        gs = fig.add_gridspec(2, 3, height_ratios=[map_h, 3.6], hspace=0.35)
        ax_map = fig.add_subplot(gs[0, :])
        ax_cam, ax_mask = fig.add_subplot(gs[1, 0]), fig.add_subplot(gs[1, 1])
        ax_lidar = fig.add_subplot(gs[1, 2], projection="polar")
    else:
        map_h = 7.0
        map_w = min(max(map_h * aspect, 5.0), 10.0)
        fig = plt.figure(figsize=(map_w + 7.0, map_h + 0.8))
        gs = fig.add_gridspec(2, 3, width_ratios=[map_w, 3.5, 3.5])
        ax_map = fig.add_subplot(gs[:, 0])
        ax_cam, ax_mask = fig.add_subplot(gs[0, 1]), fig.add_subplot(gs[0, 2])
        ax_lidar = fig.add_subplot(gs[1, 1:], projection="polar")
    draw_map(ax_map, world)
    handles, _ = ax_map.get_legend_handles_labels()  # start, goal
    ax_map.legend(handles=handles + map_legend_handles(), loc="upper left",
                  bbox_to_anchor=(0.0, -0.12 if wide else -0.09), fontsize=8, ncol=5, frameon=False)
    ax_map.set_title(f"Map {world.spec.name}, seed {world.seed}: {len(world.branches)} side trails, "
                     f"{len(world.trees)} trees, {len(world.logs)} logs")
    rgb = td["pixels"].numpy()
    mask = td["trail_mask_gt"].numpy()
    ax_cam.imshow(rgb)
    ax_cam.set_title("camera")
    ax_cam.axis("off")
    ax_mask.imshow(mask_overlay(rgb, mask))
    ax_mask.set_title("ground-truth trail mask")
    ax_mask.axis("off")
    ax_lidar.plot(np.r_[env.lidar_angles_rad, env.lidar_angles_rad[:1]],
                  np.r_[td["lidar"].numpy(), td["lidar"].numpy()[:1]], ".-", ms=3)
    ax_lidar.set_theta_zero_location("N")
    ax_lidar.set_rmax(env.lidar_max_range_m)
    ax_lidar.set_title("LiDAR (m), forward up")
    save_figure(fig, path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def trajectory_figure(world, trajectories, path: str, title: str = "") -> None:
    fig, ax = plt.subplots(figsize=(7, 7))
    draw_map(ax, world, trajectories)
    ax.set_title(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=90)
    plt.close(fig)


# ------------------------------------------------------------------------------------------------- video frames
# Colours are RGB uint8 (the frames are RGB; cv2 draws whatever triplet it is given).
_ROUTE, _BRANCH, _GROUND = (200, 161, 115), (217, 185, 143), (70, 105, 55)
_PATH, _ROBOT, _GOAL, _START = (30, 120, 255), (255, 255, 255), (230, 40, 40), (40, 90, 230)


class TopDownRenderer:
    """A fast top-down raster of a ``World`` (cv2, no matplotlib), the map drawn once, then the robot's path and
    pose on a copy per frame: the ``render_view="top_down"`` of the gymnasium env and the inset of the videos.

    The map keeps its aspect ratio inside ``width_px`` x ``height_px`` (letterboxed); ``height_px=None`` makes
    the image as tall as the map's aspect needs for ``width_px``."""

    def __init__(self, world, width_px: int = 240, height_px: int | None = None, margin_m: float = 3.0):
        import cv2

        self.world = world
        lo, hi = world.bounds(margin_m)
        span = hi - lo
        if height_px is None:
            height_px = max(16, round(width_px * span[1] / span[0]))
        self.width_px, self.height_px = int(width_px), int(height_px)
        self.scale = min(self.width_px / span[0], self.height_px / span[1])  # px per metre
        self._offset = np.array([(self.width_px - span[0] * self.scale) / 2, (self.height_px - span[1] * self.scale) / 2])
        self._lo = lo
        img = np.empty((self.height_px, self.width_px, 3), np.uint8)
        img[:] = _GROUND
        for trail in world.trails:
            pts = trail.points
            d = np.gradient(pts, axis=0)
            n = np.stack([-d[:, 1], d[:, 0]], 1)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            poly = np.concatenate([pts + n * trail.widths[:, None] / 2, (pts - n * trail.widths[:, None] / 2)[::-1]])
            cv2.fillPoly(img, [self.px(poly)], _ROUTE if trail.is_route else _BRANCH, lineType=cv2.LINE_AA)
        for x, y, r, *_ in world.trees:
            cv2.circle(img, tuple(self.px(np.array([x, y]))), max(1, int(r * self.scale)), (59, 42, 26), -1)
        for x, y, r in world.rocks:
            cv2.circle(img, tuple(self.px(np.array([x, y]))), max(1, int(r * self.scale)), (138, 138, 138), -1)
        for cx, cy, yaw, length, _ in world.logs:
            d = np.array([np.cos(yaw), np.sin(yaw)]) * length / 2
            cv2.line(img, tuple(self.px(np.array([cx, cy]) - d)), tuple(self.px(np.array([cx, cy]) + d)),
                     (90, 61, 34), max(1, int(0.3 * self.scale)))
        cv2.circle(img, tuple(self.px(world.start_pose[:2])), 4, _START, -1)
        cv2.drawMarker(img, tuple(self.px(world.goal_xy)), _GOAL, cv2.MARKER_STAR, 12, 2)
        self.background = img

    def px(self, xy) -> np.ndarray:
        """World metres (..., 2) to integer pixel coordinates (..., 2) (column, row), y up."""
        xy = np.asarray(xy, dtype=np.float64)
        u = (xy[..., 0] - self._lo[0]) * self.scale + self._offset[0]
        v = self.height_px - ((xy[..., 1] - self._lo[1]) * self.scale + self._offset[1])
        return np.stack([u, v], -1).round().astype(np.int32)

    def draw(self, path=None, pose=None) -> np.ndarray:
        """The map with ``path`` (T, 2) and the robot at ``pose`` (x, y, yaw), (H, W, 3) uint8."""
        import cv2

        img = self.background.copy()
        if path is not None and len(path) > 1:
            cv2.polylines(img, [self.px(np.asarray(path)[:, :2])], False, _PATH, 2, cv2.LINE_AA)
        if pose is not None:
            x, y, yaw = (float(v) for v in np.asarray(pose).reshape(-1)[:3])
            tip = np.array([x, y]) + 0.9 * np.array([np.cos(yaw), np.sin(yaw)])
            cv2.circle(img, tuple(self.px(np.array([x, y]))), 4, _ROBOT, -1)
            cv2.line(img, tuple(self.px(np.array([x, y]))), tuple(self.px(tip)), _ROBOT, 2)
        return img


def _project_polyline(camera, pts_xy: np.ndarray, scale: float) -> np.ndarray | None:
    pts_xy = np.asarray(pts_xy, dtype=np.float64).reshape(-1, 2)
    pts_xy = pts_xy[np.isfinite(pts_xy).all(1)]
    if len(pts_xy) == 0:
        return None
    uv, front = camera.project(np.concatenate([pts_xy, np.zeros((len(pts_xy), 1))], 1))
    uv = uv[front]
    return (uv * scale).round().astype(np.int32) if len(uv) else None


# Keys a fork-aware centerline may write to say which branch it chose (read when present, otherwise slot 0 of
# ``centerline_branches`` is the chosen one, as docs/KEYS.md says).
FORK_CHOICE_KEYS = ("centerline_chosen_branch", "centerline_branch_index", "fork_choice", "branch_choice")
GOAL_DOT_RGB = (255, 60, 0)  # the overlay's dot at the point Pure Pursuit steered at


def _get(td, key):
    if key in td.keys(include_nested=True):
        v = td.get(key)
        return v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)
    return None


def overlay_goal_point(td) -> np.ndarray | None:
    """The goal point the video overlay draws, robot frame (m), shape (2,): ``pp_goal_point``, the point Pure
    Pursuit steered at (on the path obstacle avoidance shifted, see ``PurePursuit``), when ``td`` has it; for
    rollouts without that key, the lookahead point at ``pp_lookahead_m`` on the unshifted ``centerline``. None
    without a valid centerline, or without either key."""
    cl, cl_valid = _get(td, "centerline"), _get(td, "centerline_valid")
    if cl is None or (cl_valid is not None and not bool(np.asarray(cl_valid).reshape(-1)[0])):
        return None
    steered = _get(td, "pp_goal_point")
    if steered is not None:
        return np.asarray(steered, dtype=np.float64).reshape(2)
    look = _get(td, "pp_lookahead_m")
    if look is None:
        return None
    import torch

    from tr_forest.modules.pure_pursuit import lookahead_point

    goal = lookahead_point(torch.as_tensor(cl, dtype=torch.float32), torch.as_tensor(look, dtype=torch.float32).reshape(1))
    return goal.numpy().astype(np.float64)


def _chosen_branch(td) -> int | None:
    for key in FORK_CHOICE_KEYS:
        c = _get(td, key)
        if c is not None:
            return int(np.asarray(c).reshape(-1)[0])
    return None


def _draw_trail(cam: np.ndarray, td, camera, chosen: int | None, scale: int) -> None:
    """On the upscaled camera image ``cam``: the other fork branches (thin), the centerline (bold) and the goal
    point of ``overlay_goal_point``."""
    import cv2

    branches, bvalid = _get(td, "centerline_branches"), _get(td, "centerline_branches_valid")
    if branches is not None:
        valid = bvalid.reshape(-1).astype(bool) if bvalid is not None else np.ones(len(branches), bool)
        for i, br in enumerate(branches):
            if valid[i] and i != (chosen if chosen is not None else 0):
                uv = _project_polyline(camera, br, scale)
                if uv is not None:
                    cv2.polylines(cam, [uv], False, (255, 220, 0), 1, cv2.LINE_AA)
    cl, cl_valid = _get(td, "centerline"), _get(td, "centerline_valid")
    if cl is None or (cl_valid is not None and not bool(np.asarray(cl_valid).reshape(-1)[0])):
        return
    uv = _project_polyline(camera, cl, scale)
    if uv is not None:
        cv2.polylines(cam, [uv], False, (0, 255, 255), 2, cv2.LINE_AA)
    goal = overlay_goal_point(td)
    uv = None if goal is None else _project_polyline(camera, goal, scale)
    if uv is not None:
        cv2.circle(cam, tuple(uv[0]), 5, GOAL_DOT_RGB, -1, cv2.LINE_AA)
        cv2.circle(cam, tuple(uv[0]), 5, (255, 255, 255), 1, cv2.LINE_AA)


def _text_panel(td, chosen: int | None, width: int) -> np.ndarray:
    """lambda, the fork branch and (v, omega) of SAC, PP and the blend, one line each."""
    import cv2

    lines = []
    lam = _get(td, "blend_lambda")
    lines.append("lambda " + (f"{float(lam.reshape(-1)[0]):.2f}" if lam is not None else "-")
                 + (f"   fork: branch {chosen}" if chosen is not None else ""))
    for name, key in (("SAC", "sac_action"), ("PP", "pp_action"), ("blend", "action")):
        a = _get(td, key)
        if a is not None:
            a = a.reshape(-1)
            lines.append(f"{name:5s} v {a[0]:+.2f} m/s  w {a[1]:+.2f} rad/s")
    panel = np.full((14 * len(lines) + 6, width, 3), 20, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(panel, text, (4, 14 * (i + 1)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (235, 235, 235), 1, cv2.LINE_AA)
    return panel


def overlay_frame(td, camera, top_down: TopDownRenderer | None = None, path=None, scale: int = 2) -> np.ndarray:
    """One video frame from the root tensordict of one step (what the policy saw and did): the camera
    (upscaled by ``scale``) with the predicted mask tinted, the centerline (bold) and the other fork branches
    (thin), the chosen branch at forks, the point Pure Pursuit steered at (``overlay_goal_point``); a text panel
    with lambda and (v, omega) of SAC, PP and the blend; beside it, the top-down inset with the robot's path (when
    ``top_down`` is given). Missing keys are skipped, so it works on any stage of the chain. RGB uint8."""
    import cv2

    rgb = _get(td, "pixels")
    h, w = rgb.shape[:2]
    cam = cv2.resize(rgb, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    mask = _get(td, "trail_mask")
    if mask is not None:
        m = cv2.resize(mask.astype(np.uint8), (w * scale, h * scale), interpolation=cv2.INTER_NEAREST).astype(bool)
        cam[m] = (0.7 * cam[m] + 0.3 * np.array([255, 40, 200])).astype(np.uint8)
    chosen = _chosen_branch(td)
    _draw_trail(cam, td, camera, chosen, scale)
    left = np.concatenate([cam, _text_panel(td, chosen, cam.shape[1])], 0)
    if top_down is None:
        return left
    pose = _get(td, ("privileged", "pose"))
    inset = top_down.draw(path, pose)
    out = np.zeros((max(left.shape[0], inset.shape[0]), left.shape[1] + inset.shape[1], 3), np.uint8)
    out[: left.shape[0], : left.shape[1]] = left
    out[: inset.shape[0], left.shape[1]:] = inset
    return out


def episode_frames(td, camera, world, scale: int = 2) -> list[np.ndarray]:
    """Overlay frames of one ``env.rollout`` episode (root keys: what the policy saw and did at each step).
    The inset is as tall as the camera panel; its width follows the map's aspect ratio (capped)."""
    first = overlay_frame(td[0], camera, None, scale=scale)
    height = first.shape[0]
    lo, hi = world.bounds(3.0)
    width = int(np.clip(height * (hi - lo)[0] / (hi - lo)[1], height * 0.6, height * 2.5))
    top_down = TopDownRenderer(world, width_px=width, height_px=height)
    path = td["privileged", "pose"][:, :2].numpy()
    frames = [overlay_frame(td[t], camera, top_down, path=path[: t + 1], scale=scale) for t in range(td.shape[0])]
    # even sizes for mp4 encoders
    return [f[: f.shape[0] // 2 * 2, : f.shape[1] // 2 * 2] for f in frames]


MP4_CODEC = "libx264"  # H.264 in yuv420p: what browsers, wandb and every player decode (mp4v plays in few)


def write_mp4(frames, path, fps: float) -> Path:
    """Frames (a sequence of (H, W, 3) RGB uint8 arrays of one size) to an H.264 mp4 at ``fps`` frames per second,
    with the FFmpeg that imageio-ffmpeg bundles, written atomically (``tr_forest.io.atomic_write_file``: a
    failure mid-video leaves the previous file or none, never a partial one). 4:2:0 chroma needs even sizes, so an
    odd height or width loses its last row or column. Returns the path."""
    import imageio_ffmpeg

    from tr_forest.io import atomic_write_file

    fps = V.check_float("fps", fps, 0.0, low_open=True)
    if len(frames) == 0:
        raise ValueError("frames must hold at least one (H, W, 3) uint8 frame, got none")
    first = np.asarray(frames[0])
    if first.ndim != 3 or first.shape[2] != 3 or first.shape[0] < 2 or first.shape[1] < 2:
        raise ValueError(f"frames must be (H, W, 3) RGB arrays with H, W >= 2, got frames[0] of shape {first.shape}")
    h, w = first.shape[0] // 2 * 2, first.shape[1] // 2 * 2

    def write(name: str) -> None:
        writer = imageio_ffmpeg.write_frames(
            name, (w, h), fps=fps, codec=MP4_CODEC, pix_fmt_in="rgb24", pix_fmt_out="yuv420p",
            macro_block_size=1,  # the size as given (already even), not rounded up to 16 by rescaling
            ffmpeg_log_level="error", output_params=["-movflags", "+faststart"])  # playable while downloading
        writer.send(None)
        try:
            for i, frame in enumerate(frames):
                frame = np.asarray(frame)
                if frame.shape != first.shape or frame.dtype != np.uint8:
                    raise ValueError(f"frames must all be {first.shape} uint8 like frames[0], got frames[{i}] of "
                                     f"shape {frame.shape}, dtype {frame.dtype}")
                writer.send(np.ascontiguousarray(frame[:h, :w]))
        finally:
            writer.close()

    return atomic_write_file(path, write)
