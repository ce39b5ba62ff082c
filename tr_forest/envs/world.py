"""The types of a procedural forest: `Trail`, `Terrain`, `World` and the `TrailIndex` over its trails. Pure
numpy, no pybullet. `tr_forest.envs.generator.generate_world` makes a `World` from a `MapSpec` and a seed.

The world frame is the start frame of the route: the trail starts ``trail_before_start_m`` behind the origin and
the robot starts at the origin facing +x.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from tr_forest.envs.maps import MapSpec

TRAIL_STEP_M = 0.1  # spacing of the trail polylines; nearest-point queries are exact to ~5 mm
TRAIL_WIDTH_STEP_M = 0.05  # widths are quantised so the rendered surface pieces (one shape per size) match exactly
MIN_TRAIL_OBSTACLE_SPACING_M = 3.5  # along the route, between obstacles that reach into the trail (map B)
TERRAIN_VARIANTS = 16  # map B draws its heightfield from this many variants: pybullet cannot free a mesh, so the
# simulator keeps one ground mesh per variant; the trail, obstacles and lighting still vary with every seed.


@dataclass
class Trail:
    """A trail polyline with a width per point. ``points`` (M, 2) metres, ``widths`` (M,) metres."""

    points: np.ndarray
    widths: np.ndarray
    is_route: bool

    @property
    def arc_length(self) -> np.ndarray:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def tangents(self) -> np.ndarray:
        """Unit tangent angle psi (rad) at each point."""
        d = np.gradient(self.points, axis=0)
        return np.arctan2(d[:, 1], d[:, 0])


@dataclass
class Terrain:
    """Height field h(x, y) = sum of sinusoids plus fine roughness; flat when ``amplitude == 0``."""

    amplitude: float
    key: int = -1  # terrain variant (-1: flat); worlds with the same key share one ground mesh
    wave_vectors: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    phases: np.ndarray = field(default_factory=lambda: np.zeros(0))
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def height(self, xy: np.ndarray) -> np.ndarray:
        xy = np.asarray(xy, dtype=np.float64)
        if self.amplitude == 0.0:
            return np.zeros(xy.shape[:-1])
        arg = xy @ self.wave_vectors.T + self.phases
        return (np.sin(arg) * self.weights).sum(-1)


@dataclass
class World:
    spec: MapSpec
    seed: int
    route: Trail
    branches: list[Trail]
    start_pose: np.ndarray  # (3,) x, y, yaw
    goal_xy: np.ndarray  # (2,)
    start_s: float
    goal_s: float
    terrain: Terrain
    trees: np.ndarray  # (n, 4) x, y, radius, height
    bushes: np.ndarray  # (n, 3) x, y, radius
    rocks: np.ndarray  # (n, 3) x, y, radius
    logs: np.ndarray  # (n, 5) cx, cy, yaw, length, radius
    roots: np.ndarray  # (n, 5) cx, cy, yaw, length, radius
    low_branches: np.ndarray  # (n, 6) cx, cy, yaw, length, radius, height above ground
    dirt_patches: np.ndarray  # (n, 4) cx, cy, yaw, radius: bare-earth patches off the trail that look like it
    palette: dict[str, np.ndarray]

    @property
    def trails(self) -> list[Trail]:
        return [self.route, *self.branches]

    def bounds(self, margin: float) -> tuple[np.ndarray, np.ndarray]:
        pts = np.concatenate([t.points for t in self.trails])
        return pts.min(0) - margin, pts.max(0) + margin


class TrailIndex:
    """Nearest-trail queries over all trails of a world: distance to the centerline and the half width there."""

    def __init__(self, trails: list[Trail]):
        self.points = np.concatenate([t.points for t in trails])
        self.half_widths = np.concatenate([t.widths for t in trails]) / 2.0
        self._tree = cKDTree(self.points)

    def query(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        d, i = self._tree.query(np.asarray(xy, dtype=np.float64))
        return d, self.half_widths[i]

    def edge_distance(self, xy: np.ndarray) -> np.ndarray:
        """Signed distance from the trail edge: negative on the trail surface."""
        d, hw = self.query(xy)
        return d - hw


def terrain_half_extent_m(spec: MapSpec) -> float:
    """Half side of the square ground mesh: covers every route the spec can draw plus its forest corridor."""
    half = spec.trail_before_start_m + spec.goal_distance_m + spec.trail_after_goal_m + spec.corridor_half_width_m + 2
    return float(np.ceil(half))
