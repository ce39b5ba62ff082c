"""Obstacle geometry and per-world difficulty metrics, in the spirit of the BARN benchmark's world metrics.

Pure numpy over a `World` (no pybullet), so the generator can check its own worlds and the oracle can plan.

Obstacles in plan view: trunks, bushes and rocks are discs (x, y, r); logs are capsules (a segment and a radius).
Roots and low branches are not obstacles (the robot drives over roots and under branches).

| metric (`difficulty`) | unit | meaning |
|---|---|---|
| ``tortuosity`` | – | route arc length from start to goal over the straight start-goal distance (1 = straight) |
| ``min_free_width_m`` | m | narrowest obstacle-free lateral gap along the route (start to goal), measured on the trail's normal lines, within the trail edges ± ``EDGE_ALLOWANCE_M`` |
| ``obstacles_in_trail`` | – | obstacles (discs or logs) that reach over the trail edge, onto the trail surface, between start and goal |
| ``max_slope_along_deg`` / ``max_slope_across_deg`` | ° | steepest ground gradient along / across the route heading, start to goal |
| ``forks`` / ``dead_ends`` | – | side trails leaving the route, and how many of them end in the forest (here: all of them) |
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # world.py uses these functions to check its own worlds, so no import at run time
    from tr_forest.envs.world import World

EDGE_ALLOWANCE_M = 0.3  # how far past the trail edge the free-width scan and the oracle may put the robot centre
STATION_STEP_M = 0.25
MIN_PASSAGE_M = 0.8  # the robot is 0.56 m wide over its wheels; the generator keeps every gap at least this wide


def obstacle_discs(world: World) -> np.ndarray:
    """(n, 3) x, y, radius of every disc obstacle (trunks, bushes, rocks)."""
    parts = [world.trees[:, :3], world.bushes[:, :3], world.rocks[:, :3]]
    return np.concatenate([p.reshape(-1, 3) for p in parts]).astype(np.float64)


def log_segments(world: World) -> np.ndarray:
    """(n, 5) x0, y0, x1, y1, radius of every log, in plan view."""
    logs = world.logs.reshape(-1, 5)
    c, yaw, half = logs[:, :2], logs[:, 2], logs[:, 3] / 2
    axis = np.stack([np.cos(yaw), np.sin(yaw)], 1) * half[:, None]
    return np.concatenate([c - axis, c + axis, logs[:, 4:5]], 1)


def clearance(world: World, xy: np.ndarray, discs: np.ndarray | None = None,
              segments: np.ndarray | None = None) -> np.ndarray:
    """Distance (m) from each point ``xy`` (..., 2) to the nearest obstacle surface (negative inside one)."""
    discs = obstacle_discs(world) if discs is None else discs
    segments = log_segments(world) if segments is None else segments
    pts = np.asarray(xy, dtype=np.float64)
    flat = pts.reshape(-1, 2)
    out = np.full(len(flat), np.inf)
    if len(discs):
        d = np.linalg.norm(flat[:, None, :] - discs[None, :, :2], axis=-1) - discs[None, :, 2]
        out = np.minimum(out, d.min(1))
    if len(segments):
        a, b, r = segments[:, :2], segments[:, 2:4], segments[:, 4]
        ab = b - a
        t = np.clip(((flat[:, None, :] - a) * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        closest = a + t[..., None] * ab
        d = np.linalg.norm(flat[:, None, :] - closest, axis=-1) - r
        out = np.minimum(out, d.min(1))
    return out.reshape(pts.shape[:-1])


def route_stations(world: World, step_m: float = STATION_STEP_M, s_from: float | None = None,
                   s_to: float | None = None):
    """Stations along the route: (s (n,), xy (n, 2), tangent angle (n,), half width (n,))."""
    s = world.route.arc_length
    lo = world.start_s if s_from is None else s_from
    hi = world.goal_s if s_to is None else s_to
    st = np.arange(lo, min(hi, s[-1]) + 1e-9, step_m)
    x = np.interp(st, s, world.route.points[:, 0])
    y = np.interp(st, s, world.route.points[:, 1])
    psi = np.unwrap(world.route.tangents)
    return st, np.stack([x, y], 1), np.interp(st, s, psi), np.interp(st, s, world.route.widths) / 2


def free_widths(world: World, step_m: float = STATION_STEP_M, lateral_step_m: float = 0.02) -> np.ndarray:
    """At each station from start to goal, the widest obstacle-free interval (m) on the normal line through it,
    within the trail edges ± ``EDGE_ALLOWANCE_M``."""
    _, xy, psi, hw = route_stations(world, step_m)
    normal = np.stack([-np.sin(psi), np.cos(psi)], 1)
    reach = hw.max() + EDGE_ALLOWANCE_M
    offs = np.arange(-reach, reach + 1e-9, lateral_step_m)
    pts = xy[:, None, :] + offs[None, :, None] * normal[:, None, :]
    free = clearance(world, pts) > 0.0
    free &= np.abs(offs)[None, :] <= (hw + EDGE_ALLOWANCE_M)[:, None]
    widths = np.zeros(len(xy))
    for i, row in enumerate(free):
        run, best = 0, 0
        for f in row:
            run = run + 1 if f else 0
            best = max(best, run)
        widths[i] = best * lateral_step_m
    return widths


def _slopes(world: World) -> tuple[float, float]:
    if world.terrain.amplitude == 0:
        return 0.0, 0.0
    _, xy, psi, _ = route_stations(world, 0.5)
    e = 0.25
    fwd = np.stack([np.cos(psi), np.sin(psi)], 1)
    left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
    h = world.terrain.height
    along = (h(xy + e * fwd) - h(xy - e * fwd)) / (2 * e)
    across = (h(xy + e * left) - h(xy - e * left)) / (2 * e)
    return float(np.rad2deg(np.arctan(np.abs(along).max()))), float(np.rad2deg(np.arctan(np.abs(across).max())))


def obstacles_in_trail(world: World) -> int:
    """Obstacles that reach onto the trail surface between start and goal."""
    _, xy, _, hw = route_stations(world, 0.1)
    count = 0
    for disc in obstacle_discs(world):
        d = np.linalg.norm(xy - disc[:2], axis=1) - disc[2]
        count += bool(np.any(d < hw))
    for seg in log_segments(world):
        c = clearance(world, xy, discs=np.zeros((0, 3)), segments=seg[None])
        count += bool(np.any(c < hw))
    return count


def difficulty(world: World) -> dict:
    """The metrics of the module docstring for one world (about 50 ms)."""
    s = world.route.arc_length
    i0, i1 = np.searchsorted(s, [world.start_s, world.goal_s])
    chord = float(np.linalg.norm(world.route.points[min(i1, len(s) - 1)] - world.route.points[i0]))
    along, across = _slopes(world)
    return {
        "tortuosity": float((world.goal_s - world.start_s) / max(chord, 1e-6)),
        "min_free_width_m": float(free_widths(world).min()),
        "obstacles_in_trail": int(obstacles_in_trail(world)),
        "max_slope_along_deg": along,
        "max_slope_across_deg": across,
        "forks": len(world.branches),
        "dead_ends": len(world.branches),  # every side trail of the generator ends in the forest
    }
