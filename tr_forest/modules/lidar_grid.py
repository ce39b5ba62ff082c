"""`LidarGridPlanner`: a LiDAR-only traversability-grid planner, the stand-in for the paper's reference [54].

[54] (ForestTrav) learns the traversability of forest terrain from 3D LiDAR and plans on it. This stand-in keeps
the shape of that pipeline with what our robot has: the 2D scan (``lidar``, the nearest non-ground return per
azimuth of the multi-beam LiDAR) and wheel odometry (``odom``, drifting). It learns nothing: a cell is
traversable when the LiDAR has seen through it and not blocked when no return lies near it. No camera, no trail,
no map of the world; ``goal_rel`` gives the goal (from odometry, as for every policy).

The method, once per control tick and per env:

1. **Grid** (``RollingGrid``): a square log-odds occupancy grid of ``grid_size_m`` with ``cell_size_m`` cells in
   the odometry frame, re-centred on the robot (shifted by whole cells, new cells unknown) when the robot is
   ``recenter_distance_m`` from its centre. Every beam adds ``log_odds_free`` to the cells it passes through (up
   to ``hit_free_margin_m`` short of its return, or to ``max_free_range_m`` when it has none) and
   ``log_odds_occupied`` to the cell of its return (a range below the LiDAR's maximum); each cell is updated at
   most once per scan. Before each scan every cell's log-odds is multiplied by ``decay_per_step`` (stale cells
   fade back to unknown, 0). A cell is occupied above ``occupied_threshold``, known free below
   ``free_threshold``, unknown in between.
2. **Costs**: d = distance of a cell's centre to the nearest occupied cell (Euclidean distance transform).
   Lethal when d < r = ``robot_half_width_m`` + ``inflation_margin_m`` (the grid inflated by the robot);
   otherwise the cost per metre driven through it is 1 + ``proximity_cost`` * exp(-(d - r) /
   ``proximity_decay_m``) (for d - r < ``proximity_range_m``) + ``unknown_cost`` (unknown cells). Near the
   robot (within r of it) a lethal cell at least as far from obstacles as the robot itself is passable at the
   highest proximity cost, so a robot already inside the inflation can leave it.
3. **Plan** (``astar``): A* over the 8-connected cells, octile heuristic, from the robot's cell to the goal's. A
   goal beyond the grid is projected onto it along the line from the robot, ``edge_margin_m`` inside its edge; a
   lethal goal cell moves to the nearest passable cell within ``goal_search_m``. An unreachable goal gives the
   path to the reached cell nearest to it, if that is ``min_progress_m`` nearer than the robot; else there is no
   path. Replanned every ``replan_period`` ticks, and at once when a cell of the path's next ``path_check_m``
   turned lethal or the robot is ``max_path_deviation_m`` off the path.
4. **Follow** (regulated pure pursuit, after Nav2's Regulated Pure Pursuit): the carrot lies on the path at the
   lookahead L_d = clamp(|v_measured| * ``lookahead_time_s``, ``min_lookahead_m``, ``max_lookahead_m``) beyond
   the path point nearest the robot; kappa = 2 y / d^2. Carrot bearing over ``rotate_to_heading_rad``: rotate in
   place toward it (omega = ``rotate_gain`` * bearing, at most ``rotate_speed_radps``). Otherwise v =
   ``desired_speed_mps``, scaled by r_k / ``curvature_min_radius_m`` on arcs of radius r_k below it, and by
   clamp((d_f - ``proximity_stop_m``) / (``proximity_slow_m`` - ``proximity_stop_m``), 0, 1) with d_f the nearest
   return within ``proximity_sector_rad`` of straight ahead, floored at ``regulated_min_speed_mps`` while the
   front is clear of ``proximity_stop_m``; omega = v kappa, and v lowered to keep kappa where omega saturates.
   Collision check: the arc (v, omega) is swept for ``collision_check_s`` (at least ``collision_check_min_m``);
   a pose on it nearer than ``robot_half_width_m`` + ``collision_margin_m`` to an occupied cell (and nearer than
   the robot is now) stops the robot (rotate toward the carrot) and replans at the next tick.
5. **No path**: rotate in place toward the goal at ``no_path_turn_radps``.
6. **Odometry drift at the goal**: the goal comes from odometry, so the robot can stand on it while the true goal
   is a metre away. Within ``goal_reached_m`` of it the target moves ``goal_overshoot_m`` on along the approach
   (the trail goes on past the goal), for the rest of the episode.

How it differs from [54]: our robot's 72-ray multi-beam LiDAR projected to 2D (with the simulator's ideal ground
segmentation, ``env.lidar_ground_clearance_m``) and its wheel odometry instead of a 3D LiDAR with SLAM; a 2D
log-odds grid instead of a voxel map; no learned traversability (vegetation is as hard as a trunk); A* and
regulated pure pursuit instead of their planner.

| parameter | default | unit | effect |
|---|---|---|---|
| ``lidar_angles_rad`` | (required) | rad | ray angles (``env.lidar_angles_rad``), 0 forward, CCW+ |
| ``lidar_max_range_m`` | 12.0 | m | the LiDAR's range (``env.lidar_max_range_m``): a ray reading this has no return |
| ``params`` | None → ``LidarGridPlannerParams()`` | – | the method's parameters (:class:`LidarGridPlannerParams`, whose table documents each one) |
| ``**overrides`` | – | – | fields of ``params`` to replace, by name (``LidarGridPlanner(angles, **yaml_block)``); an unknown name is a ``ValueError`` listing the allowed ones |
| ``out_key`` | "action" | – | it drives alone: no controller, no blend |

Keys read: ``lidar`` [..., N], ``odom`` [..., 3], ``goal_rel`` [..., 2], ``velocity`` [..., 2]; ``is_init``
[..., 1] when present (a new episode resets that env's grid and path; without it the first call and a jump of
the odometry back to the origin do). Writes ``out_key`` [..., 2] = (v m/s, omega rad/s), within
[0, ``max_linear_speed_mps``] x [-``max_angular_speed_radps``, ``max_angular_speed_radps``].
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
from scipy import ndimage
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from tr_forest import validation as V

SQRT2 = math.sqrt(2.0)
# the 8 neighbours of a cell: (row step, column step, length in cells)
NEIGHBOURS = ((0, 1, 1.0), (0, -1, 1.0), (1, 0, 1.0), (-1, 0, 1.0),
              (1, 1, SQRT2), (1, -1, SQRT2), (-1, 1, SQRT2), (-1, -1, SQRT2))


@dataclass(frozen=True)
class LidarGridPlannerParams:
    """The parameters of :class:`LidarGridPlanner`, checked on construction (``ValueError`` naming the parameter
    and what it allows). Frozen: ``dataclasses.replace(params, desired_speed_mps=0.5)`` gives a checked copy.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``cell_size_m`` | 0.1 | m | side of a grid cell: a 0.6 m trail between trunks is 9 cells wide |
    | ``grid_size_m`` | 16.0 | m | side of the square grid around the robot (8 m each way: the ~7 m the forest's first trunks leave visible) |
    | ``recenter_distance_m`` | 2.0 | m | the grid is shifted back onto the robot (by whole cells) when the robot is this far from its centre |
    | ``log_odds_free`` | -0.4 | – | added to every cell a beam passes through (once per scan) |
    | ``log_odds_occupied`` | 0.85 | – | added to the cell of a return; stronger than free, so a trunk that one beam hits and the next misses stays |
    | ``log_odds_min`` / ``log_odds_max`` | -2.0 / 3.5 | – | clamp of a cell's log-odds: how long evidence lasts once it stops coming |
    | ``occupied_threshold`` | 0.6 | – | log-odds above which a cell is occupied (p ~ 0.65): one return marks it |
    | ``free_threshold`` | -0.3 | – | log-odds below which a cell is known free (one beam through it); unknown in between |
    | ``decay_per_step`` | 0.995 | – | every cell's log-odds is multiplied by this each tick: a saturated cell out of sight fades to unknown in ~35 s at 10 Hz |
    | ``hit_free_margin_m`` | 0.15 | m | a beam frees cells up to this short of its return (the return's own cell and its neighbour stay) |
    | ``max_free_range_m`` | 8.0 | m | a beam without return frees cells out to this range (a ray between two trunks far away may still hide one) |
    | ``robot_half_width_m`` | 0.28 | m | the robot's half width over the wheels (0.56 m wide, 0.5 m long) |
    | ``inflation_margin_m`` | 0.08 | m | added to the half width for the lethal inflation r: a cell nearer than r to an occupied one is never planned through (covers most of the chassis corners, 0.37 m from the centre) |
    | ``proximity_cost`` | 4.0 | – | extra cost per metre right at the inflation edge, falling off exponentially: paths keep to the middle of the gaps |
    | ``proximity_decay_m`` | 0.25 | m | e-folding distance of the proximity cost beyond r |
    | ``proximity_range_m`` | 1.0 | m | beyond r + this the proximity cost is 0 |
    | ``unknown_cost`` | 2.0 | – | extra cost per metre through an unknown cell: the path keeps to what the LiDAR has seen free, and crosses the unseen only where it must (toward a goal beyond the grid) |
    | ``edge_margin_m`` | 0.3 | m | a goal beyond the grid is projected onto the square this far inside its edge, along the line from the robot |
    | ``goal_search_m`` | 1.5 | m | a lethal goal cell moves to the nearest passable cell within this distance |
    | ``min_progress_m`` | 0.5 | m | an unreachable goal: the path to the reached cell nearest the goal is taken if that cell is this much nearer to the goal than the robot |
    | ``replan_period`` | 5 | ticks | A* runs at least every this many ticks (0.5 s at 10 Hz) |
    | ``path_check_m`` | 3.0 | m | arc length of the path ahead checked every tick; a lethal cell on it replans at once |
    | ``max_path_deviation_m`` | 0.5 | m | the robot farther than this from its path replans at once |
    | ``lookahead_time_s`` | 1.2 | s | L_d = abs(v_measured) times this, clamped: ... |
    | ``min_lookahead_m`` | 0.6 | m | ... to at least this (at standstill) ... |
    | ``max_lookahead_m`` | 1.2 | m | ... and at most this |
    | ``desired_speed_mps`` | 0.7 | m/s | cruise v before regulation |
    | ``curvature_min_radius_m`` | 1.0 | m | arcs of a smaller radius r_k scale v by r_k / this |
    | ``regulated_min_speed_mps`` | 0.2 | m/s | floor of the regulated v (while the front is clear of ``proximity_stop_m``) |
    | ``proximity_slow_m`` | 1.0 | m | a return ahead nearer than this slows the robot ... |
    | ``proximity_stop_m`` | 0.35 | m | ... to 0 at this range (the chassis front is at 0.25 m) |
    | ``proximity_sector_rad`` | 0.35 | rad | half-angle of the sector ahead whose nearest return regulates the speed (+-20 deg) |
    | ``rotate_to_heading_rad`` | 0.8 | rad | carrot bearing above which the robot rotates in place first |
    | ``rotate_gain`` | 1.5 | 1/s | omega = gain times the bearing while rotating in place ... |
    | ``rotate_speed_radps`` | 1.2 | rad/s | ... at most this |
    | ``collision_check_s`` | 1.0 | s | time the commanded arc is swept ahead against the grid ... |
    | ``collision_check_min_m`` | 0.4 | m | ... and at least this distance |
    | ``collision_margin_m`` | 0.02 | m | a swept pose nearer than the half width plus this to an occupied cell blocks the arc |
    | ``no_path_turn_radps`` | 1.0 | rad/s | turn rate toward the goal when there is no path (it keeps its side while the goal is within 0.3 rad of straight behind) |
    | ``goal_reached_m`` | 1.0 | m | the odometry goal this near while the episode goes on (odometry drift: the true goal lies elsewhere) ... |
    | ``goal_overshoot_m`` | 3.0 | m | ... moves the target this far beyond the goal along the approach (from where the robot was 2 ``goal_reached_m`` from it), for the rest of the episode; the trail goes on past the goal. 0: the goal stays |
    | ``max_linear_speed_mps`` | 1.2 | m/s | v saturation (the factory passes the env's bound) |
    | ``max_angular_speed_radps`` | 2.0 | rad/s | omega saturation (the factory passes the env's bound) |
    """

    cell_size_m: float = 0.1
    grid_size_m: float = 16.0
    recenter_distance_m: float = 2.0
    log_odds_free: float = -0.4
    log_odds_occupied: float = 0.85
    log_odds_min: float = -2.0
    log_odds_max: float = 3.5
    occupied_threshold: float = 0.6
    free_threshold: float = -0.3
    decay_per_step: float = 0.995
    hit_free_margin_m: float = 0.15
    max_free_range_m: float = 8.0
    robot_half_width_m: float = 0.28
    inflation_margin_m: float = 0.08
    proximity_cost: float = 4.0
    proximity_decay_m: float = 0.25
    proximity_range_m: float = 1.0
    unknown_cost: float = 2.0
    edge_margin_m: float = 0.3
    goal_search_m: float = 1.5
    min_progress_m: float = 0.5
    replan_period: int = 5
    path_check_m: float = 3.0
    max_path_deviation_m: float = 0.5
    lookahead_time_s: float = 1.2
    min_lookahead_m: float = 0.6
    max_lookahead_m: float = 1.2
    desired_speed_mps: float = 0.7
    curvature_min_radius_m: float = 1.0
    regulated_min_speed_mps: float = 0.2
    proximity_slow_m: float = 1.0
    proximity_stop_m: float = 0.35
    proximity_sector_rad: float = 0.35
    rotate_to_heading_rad: float = 0.8
    rotate_gain: float = 1.5
    rotate_speed_radps: float = 1.2
    collision_check_s: float = 1.0
    collision_check_min_m: float = 0.4
    collision_margin_m: float = 0.02
    no_path_turn_radps: float = 1.0
    goal_reached_m: float = 1.0
    goal_overshoot_m: float = 3.0
    max_linear_speed_mps: float = 1.2
    max_angular_speed_radps: float = 2.0

    def __post_init__(self) -> None:
        V.check_float("cell_size_m", self.cell_size_m, 0.02, 1.0)
        V.check_float("grid_size_m", self.grid_size_m, 20 * self.cell_size_m, 100.0)
        V.check_float("recenter_distance_m", self.recenter_distance_m, self.cell_size_m, self.grid_size_m / 4)
        V.check_float("log_odds_free", self.log_odds_free, high=0.0, high_open=True)
        V.check_float("log_odds_occupied", self.log_odds_occupied, 0.0, low_open=True)
        V.check_float("log_odds_min", self.log_odds_min, high=self.free_threshold, high_open=True)
        V.check_float("log_odds_max", self.log_odds_max, self.occupied_threshold, low_open=True)
        V.check_float("occupied_threshold", self.occupied_threshold, 0.0, self.log_odds_occupied)
        V.check_float("free_threshold", self.free_threshold, self.log_odds_free, 0.0, high_open=True)
        V.check_float("decay_per_step", self.decay_per_step, 0.0, 1.0, low_open=True)
        V.check_int("replan_period", self.replan_period, 1)
        nonneg = ("hit_free_margin_m", "proximity_cost", "unknown_cost", "edge_margin_m", "goal_search_m",
                  "min_progress_m", "inflation_margin_m", "collision_margin_m", "proximity_stop_m",
                  "regulated_min_speed_mps", "goal_overshoot_m")
        for name in nonneg:
            V.check_float(name, getattr(self, name), 0.0)
        V.check_positive(**{name: getattr(self, name) for name in _POSITIVE})
        self._check_relations()
        V.canonical_fields(self)

    def _check_relations(self) -> None:
        v_max, w_max = self.max_linear_speed_mps, self.max_angular_speed_radps
        if self.min_lookahead_m > self.max_lookahead_m:
            raise V.ConfigError(f"min_lookahead_m ({self.min_lookahead_m}) must be <= max_lookahead_m "
                                f"({self.max_lookahead_m})")
        if not self.proximity_stop_m < self.proximity_slow_m:
            raise V.ConfigError(f"proximity_stop_m must be in [0, proximity_slow_m={self.proximity_slow_m}), "
                                f"got {self.proximity_stop_m}")
        for name in ("desired_speed_mps", "regulated_min_speed_mps"):
            if getattr(self, name) > v_max:
                raise V.ConfigError(f"{name} must be in [0, max_linear_speed_mps={v_max}], got {getattr(self, name)}")
        for name in ("rotate_speed_radps", "no_path_turn_radps"):
            if getattr(self, name) > w_max:
                raise V.ConfigError(f"{name} must be in (0, max_angular_speed_radps={w_max}], "
                                    f"got {getattr(self, name)}")
        if self.proximity_sector_rad > math.pi:
            raise V.ConfigError(f"proximity_sector_rad must be in (0, pi], got {self.proximity_sector_rad}")
        if self.edge_margin_m >= self.grid_size_m / 4:
            raise V.ConfigError(f"edge_margin_m must be in [0, grid_size_m / 4 = {self.grid_size_m / 4}), "
                                f"got {self.edge_margin_m}")

    @property
    def inflation_radius_m(self) -> float:
        return self.robot_half_width_m + self.inflation_margin_m


_POSITIVE = ("max_free_range_m", "robot_half_width_m", "proximity_decay_m", "proximity_range_m", "path_check_m",
             "max_path_deviation_m", "lookahead_time_s", "min_lookahead_m", "max_lookahead_m", "desired_speed_mps",
             "curvature_min_radius_m", "proximity_slow_m", "proximity_sector_rad", "rotate_to_heading_rad",
             "rotate_gain", "rotate_speed_radps", "collision_check_s", "collision_check_min_m", "no_path_turn_radps",
             "goal_reached_m",
             "max_linear_speed_mps", "max_angular_speed_radps")


# ---------------------------------------------------------------------------------------------------- the grid
class RollingGrid:
    """The log-odds grid of one env in the odometry frame: ``log_odds[row, col]``, row along y, column along x;
    cell (row, col) covers x in ``origin[0] + col * cell`` + [0, cell), y likewise with ``origin[1]``."""

    def __init__(self, params: LidarGridPlannerParams, centre_xy=(0.0, 0.0)):
        self.p = params
        self.n = round(params.grid_size_m / params.cell_size_m)
        self.log_odds = np.zeros((self.n, self.n), dtype=np.float32)
        self.origin = np.zeros(2)
        self._place(np.asarray(centre_xy, dtype=np.float64))

    def _place(self, centre_xy: np.ndarray) -> None:
        """Origin such that ``centre_xy`` lies in the middle cell (origins are whole cells apart)."""
        c = self.p.cell_size_m
        self.origin = (np.floor(centre_xy / c) - self.n // 2) * c

    @property
    def centre(self) -> np.ndarray:
        return self.origin + (self.n // 2 + 0.5) * self.p.cell_size_m

    def cell_of(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) int arrays of points ``xy`` [..., 2] (not clipped: check ``inside``)."""
        q = np.floor((np.asarray(xy, dtype=np.float64) - self.origin) / self.p.cell_size_m).astype(np.int64)
        return q[..., 1], q[..., 0]

    def inside(self, rows, cols) -> np.ndarray:
        return (rows >= 0) & (rows < self.n) & (cols >= 0) & (cols < self.n)

    def xy_of(self, rows, cols) -> np.ndarray:
        """Centres of cells [..., 2] (odometry frame)."""
        c = self.p.cell_size_m
        return np.stack([self.origin[0] + (np.asarray(cols) + 0.5) * c, self.origin[1] + (np.asarray(rows) + 0.5) * c], -1)

    def recentre(self, xy: np.ndarray) -> bool:
        """Shift the grid onto ``xy`` (whole cells, new cells unknown) once it is ``recenter_distance_m`` off."""
        if np.max(np.abs(np.asarray(xy) - self.centre)) < self.p.recenter_distance_m:
            return False
        old = self.origin.copy()
        self._place(np.asarray(xy, dtype=np.float64))
        dc, dr = np.round((self.origin - old) / self.p.cell_size_m).astype(int)
        shifted = np.zeros_like(self.log_odds)
        n = self.n
        src_r, dst_r = slice(max(dr, 0), n + min(dr, 0)), slice(max(-dr, 0), n + min(-dr, 0))
        src_c, dst_c = slice(max(dc, 0), n + min(dc, 0)), slice(max(-dc, 0), n + min(-dc, 0))
        if abs(dr) < n and abs(dc) < n:
            shifted[dst_r, dst_c] = self.log_odds[src_r, src_c]
        self.log_odds = shifted
        return True

    def integrate(self, pose: np.ndarray, angles: np.ndarray, ranges: np.ndarray, max_range_m: float) -> None:
        """Decay, then one scan from ``pose`` (x, y, theta): free along the beams, occupied at the returns."""
        p, c = self.p, self.p.cell_size_m
        if p.decay_per_step < 1.0:
            self.log_odds *= p.decay_per_step
        hit = ranges < max_range_m - 1e-3
        reach = np.where(hit, ranges - p.hit_free_margin_m, p.max_free_range_m)
        reach = np.minimum(reach, p.max_free_range_m)
        heading = angles + pose[2]
        steps = np.arange(0.0, float(reach.max(initial=0.0)) + 1e-9, 0.5 * c)
        if steps.size:
            along = steps[None, :] <= reach[:, None]  # [rays, samples]
            pts = pose[None, None, :2] + steps[None, :, None] * np.stack([np.cos(heading), np.sin(heading)], -1)[:, None]
            rows, cols = self.cell_of(pts[along])
            keep = self.inside(rows, cols)
            free = np.zeros(self.log_odds.shape, dtype=bool)
            free[rows[keep], cols[keep]] = True
        else:
            free = np.zeros(self.log_odds.shape, dtype=bool)
        ends = pose[None, :2] + ranges[hit, None] * np.stack([np.cos(heading[hit]), np.sin(heading[hit])], -1)
        rows, cols = self.cell_of(ends)
        keep = self.inside(rows, cols)
        occ = np.zeros(self.log_odds.shape, dtype=bool)
        occ[rows[keep], cols[keep]] = True
        free &= ~occ
        self.log_odds[free] += p.log_odds_free
        self.log_odds[occ] += p.log_odds_occupied
        np.clip(self.log_odds, p.log_odds_min, p.log_odds_max, out=self.log_odds)

    def occupied(self) -> np.ndarray:
        return self.log_odds > self.p.occupied_threshold

    def unknown(self) -> np.ndarray:
        return (self.log_odds >= self.p.free_threshold) & ~self.occupied()

    def clearance(self) -> np.ndarray:
        """Distance (m) of every cell's centre to the nearest occupied cell's centre (inf with none)."""
        occ = self.occupied()
        if not occ.any():
            return np.full(occ.shape, np.inf)
        return ndimage.distance_transform_edt(~occ) * self.p.cell_size_m


def cost_map(grid: RollingGrid, clearance: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """Cost per metre of every cell (inf: lethal), see the module docstring, step 2."""
    p = grid.p
    r = p.inflation_radius_m
    beyond = np.clip(clearance - r, 0.0, None)
    prox = np.where(beyond < p.proximity_range_m, p.proximity_cost * np.exp(-beyond / p.proximity_decay_m), 0.0)
    cost = 1.0 + prox + p.unknown_cost * grid.unknown()
    lethal = clearance < r
    # a robot inside the inflation may leave it, getting no nearer to the obstacles than it is
    rs, cs = start
    rows, cols = np.ogrid[: grid.n, : grid.n]
    near = (rows - rs) ** 2 + (cols - cs) ** 2 <= (r / p.cell_size_m + 1.0) ** 2
    escape = near & lethal & (clearance >= min(float(clearance[rs, cs]), r) - 1e-9)
    cost = np.where(lethal & ~escape, np.inf, cost)
    cost[escape] = 1.0 + p.proximity_cost + p.unknown_cost * grid.unknown()[escape]
    return cost


def astar(cost: np.ndarray, start: tuple[int, int], goal: tuple[int, int], cell_size_m: float = 1.0,
          min_progress_m: float = 0.0) -> list[tuple[int, int]] | None:
    """A* over the 8-connected cells of ``cost`` (cost per metre of each cell, inf: impassable, >= 1), from cell
    ``start`` to cell ``goal`` (row, col). A step from a to b costs its length times the mean of their costs; the
    heuristic is the octile distance (admissible for costs >= 1). Returns the cells from start to goal; when the
    goal is unreachable, the path to the reached cell nearest the goal if that is ``min_progress_m`` nearer than
    the start, else None."""
    n_r, n_c = cost.shape
    w = n_c + 2
    padded = np.full((n_r + 2, w), np.inf)
    padded[1:-1, 1:-1] = cost
    c = padded.ravel().tolist()
    s, g_idx = (start[0] + 1) * w + start[1] + 1, (goal[0] + 1) * w + goal[1] + 1
    if math.isinf(c[s]):
        c[s] = float(np.nanmax(np.where(np.isfinite(cost), cost, np.nan))) if np.isfinite(cost).any() else 1.0
    gr, gc = goal[0] + 1, goal[1] + 1
    steps = [(dr * w + dc, length * cell_size_m) for dr, dc, length in NEIGHBOURS]
    diag = SQRT2 - 2.0

    def h(i: int) -> float:
        dr, dc = abs(i // w - gr), abs(i % w - gc)
        return (dr + dc + diag * min(dr, dc)) * cell_size_m

    g = {s: 0.0}
    parent = {s: -1}
    best, best_h = s, h(s)
    heap = [(best_h, 0.0, s)]
    closed = set()
    while heap:
        _, g_i, i = heapq.heappop(heap)
        if i in closed:
            continue
        closed.add(i)
        if i == g_idx:
            best, best_h = i, 0.0
            break
        h_i = h(i)
        if h_i < best_h:
            best, best_h = i, h_i
        ci = c[i]
        for off, length in steps:
            j = i + off
            cj = c[j]
            if cj == math.inf or j in closed:
                continue
            g_j = g_i + length * 0.5 * (ci + cj)
            if g_j < g.get(j, math.inf):
                g[j], parent[j] = g_j, i
                heapq.heappush(heap, (g_j + h(j), g_j, j))
    if best != g_idx and h(s) - best_h < min_progress_m:
        return None
    path = []
    while best != -1:
        path.append((best // w - 1, best % w - 1))
        best = parent[best]
    return path[::-1]


# ------------------------------------------------------------------------------------------------- per env
@dataclass
class GridDecision:
    """What the planner decided on one tick (for tests and plots)."""

    v: float
    omega: float
    mode: str  # "follow", "rotate" (carrot behind: in place), "blocked" (arc check stopped it), "no_path"
    replanned: bool
    carrot_robot: np.ndarray | None  # carrot in the robot frame (m)
    path: np.ndarray | None  # planned path, odometry frame [M, 2]


@dataclass
class _EnvState:
    grid: RollingGrid
    path: np.ndarray | None = None  # [M, 2] odometry frame
    arc: np.ndarray | None = None  # cumulative arc length along path [M]
    index: int = 0  # path point nearest the robot last tick
    since_plan: int = 0
    replan_now: bool = True
    last_xy: np.ndarray = field(default_factory=lambda: np.zeros(2))
    approach: np.ndarray | None = None  # unit vector toward the goal, from 2 goal_reached_m away or farther
    target_xy: np.ndarray | None = None  # the goal moved on past itself (latched once the goal is reached)
    turn_sign: float = 0.0  # side of the last no-path turn


class LidarGridPlanner(TensorDictModuleBase):
    def __init__(
        self,
        lidar_angles_rad: Sequence[float] | torch.Tensor | np.ndarray,
        lidar_max_range_m: float = 12.0,
        params: LidarGridPlannerParams | None = None,
        *,
        out_key: str = "action",
        **overrides,
    ) -> None:
        super().__init__()
        angles = V.check_lidar_angles(lidar_angles_rad)
        self.lidar_max_range_m = V.check_float("lidar_max_range_m", lidar_max_range_m, 0.0, low_open=True)
        self.params = V.with_overrides(LidarGridPlannerParams, params, overrides, "LidarGridPlanner")
        self.angles = angles
        wrapped = np.arctan2(np.sin(angles), np.cos(angles))
        self.in_front = np.abs(wrapped) <= self.params.proximity_sector_rad
        self.in_keys = ["lidar", "odom", "goal_rel", "velocity"]
        self.out_keys = [out_key]
        self._states: list[_EnvState] = []

    # -------------------------------------------------------------------------------------------- state
    def new_state(self, xy=(0.0, 0.0)) -> _EnvState:
        return _EnvState(grid=RollingGrid(self.params, xy), last_xy=np.asarray(xy, dtype=np.float64))

    def reset(self) -> None:
        """Forget every env's grid and path (a new episode does it per env on its own)."""
        self._states = []

    # -------------------------------------------------------------------------------------------- planning
    def goal_cell(self, grid: RollingGrid, xy: np.ndarray, goal_xy: np.ndarray, cost: np.ndarray) -> tuple[int, int]:
        """The goal's cell: projected onto the grid along the line from the robot (``edge_margin_m`` inside its
        edge) when beyond it, moved to the nearest passable cell within ``goal_search_m`` when lethal."""
        p = self.params
        lo = grid.origin + p.edge_margin_m
        hi = grid.origin + grid.n * p.cell_size_m - p.edge_margin_m
        d = goal_xy - xy
        t = 1.0
        for k in range(2):
            if goal_xy[k] > hi[k]:
                t = min(t, (hi[k] - xy[k]) / d[k])
            elif goal_xy[k] < lo[k]:
                t = min(t, (lo[k] - xy[k]) / d[k])
        target = xy + max(t, 0.0) * d
        r, c = (int(v) for v in grid.cell_of(target))
        r, c = min(max(r, 0), grid.n - 1), min(max(c, 0), grid.n - 1)
        if np.isfinite(cost[r, c]):
            return r, c
        k = math.ceil(p.goal_search_m / p.cell_size_m)
        r0, r1, c0, c1 = max(r - k, 0), min(r + k + 1, grid.n), max(c - k, 0), min(c + k + 1, grid.n)
        window = np.isfinite(cost[r0:r1, c0:c1])
        if not window.any():
            return r, c
        rr, cc = np.nonzero(window)
        dist2 = (rr + r0 - r) ** 2 + (cc + c0 - c) ** 2
        i = int(np.argmin(dist2))
        if dist2[i] > k * k:
            return r, c
        return int(rr[i] + r0), int(cc[i] + c0)

    def plan(self, state: _EnvState, xy: np.ndarray, goal_xy: np.ndarray, clearance: np.ndarray) -> None:
        grid, p = state.grid, self.params
        start = tuple(int(v) for v in grid.cell_of(xy))
        cost = cost_map(grid, clearance, start)
        goal = self.goal_cell(grid, xy, goal_xy, cost)
        cells = astar(cost, start, goal, p.cell_size_m, p.min_progress_m)
        state.since_plan, state.replan_now, state.index = 0, False, 0
        if cells is None or len(cells) < 2:
            state.path = state.arc = None
            return
        rows, cols = np.array(cells).T
        path = grid.xy_of(rows, cols)
        path[0] = xy  # from the robot itself, not its cell's centre
        state.path = path
        state.arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])

    def _nearest_index(self, state: _EnvState, xy: np.ndarray) -> tuple[int, float]:
        """The path point nearest the robot, searched forward from last tick's over 2 m of path."""
        i0 = state.index
        stop = int(np.searchsorted(state.arc, state.arc[i0] + 2.0, side="right"))
        d = np.linalg.norm(state.path[i0:max(stop, i0 + 1)] - xy, axis=1)
        k = int(np.argmin(d))
        return i0 + k, float(d[k])

    def _path_blocked(self, state: _EnvState, clearance: np.ndarray) -> bool:
        """Whether a cell of the path's next ``path_check_m`` is lethal now (the robot's own surroundings aside)."""
        p, grid = self.params, state.grid
        i0 = state.index
        stop = int(np.searchsorted(state.arc, state.arc[i0] + p.path_check_m, side="right"))
        ahead = state.path[i0:stop]
        ahead = ahead[np.linalg.norm(ahead - ahead[0], axis=1) > p.inflation_radius_m]
        if not len(ahead):
            return False
        rows, cols = grid.cell_of(ahead)
        keep = grid.inside(rows, cols)
        return bool((clearance[rows[keep], cols[keep]] < p.inflation_radius_m).any())

    # -------------------------------------------------------------------------------------------- following
    def carrot(self, state: _EnvState, xy: np.ndarray, speed: float) -> np.ndarray:
        """The lookahead point on the path (odometry frame)."""
        p = self.params
        lookahead = min(max(abs(speed) * p.lookahead_time_s, p.min_lookahead_m), p.max_lookahead_m)
        path, i = state.path, state.index
        d = np.linalg.norm(path[i:] - xy, axis=1)
        beyond = np.flatnonzero(d >= lookahead)
        if not beyond.size:
            return path[-1]
        j = i + int(beyond[0])
        if j == i:
            return path[j]
        a, b = path[j - 1], path[j]
        da, db = d[j - 1 - i], d[j - i]
        t = (lookahead - da) / max(db - da, 1e-9)  # along the segment, by distance from the robot
        return a + min(max(t, 0.0), 1.0) * (b - a)

    def _arc_clear(self, state: _EnvState, clearance: np.ndarray, pose: np.ndarray, v: float, omega: float) -> bool:
        p, grid = self.params, state.grid
        length = max(abs(v) * p.collision_check_s, p.collision_check_min_m)
        s = np.arange(p.cell_size_m, length + 1e-9, 0.5 * p.cell_size_m)
        kappa = omega / v if abs(v) > 1e-6 else 0.0
        if abs(kappa) < 1e-6:
            local = np.stack([s, np.zeros_like(s)], -1)
        else:
            local = np.stack([np.sin(kappa * s) / kappa, (1.0 - np.cos(kappa * s)) / kappa], -1)
        c, sn = math.cos(pose[2]), math.sin(pose[2])
        pts = pose[:2] + local @ np.array([[c, sn], [-sn, c]])
        rows, cols = grid.cell_of(pts)
        keep = grid.inside(rows, cols)
        swept = clearance[rows[keep], cols[keep]]
        r0, c0 = grid.cell_of(pose[:2])
        here = float(clearance[r0, c0]) if grid.inside(r0, c0) else math.inf
        # blocked: a pose on the arc too near an occupied cell, and nearer than the robot is now (a robot already
        # that near may drive away from it)
        limit = min(p.robot_half_width_m + p.collision_margin_m, here - 0.5 * p.cell_size_m)
        return not bool((swept < limit).any())

    def follow(self, state: _EnvState, pose: np.ndarray, speed: float, front_m: float,
               clearance: np.ndarray) -> tuple[float, float, str, np.ndarray]:
        """Regulated pure pursuit of the path: (v, omega, mode, carrot in the robot frame)."""
        p = self.params
        c, s = math.cos(pose[2]), math.sin(pose[2])
        dx, dy = self.carrot(state, pose[:2], speed) - pose[:2]
        x, y = c * dx + s * dy, -s * dx + c * dy
        carrot = np.array([x, y])
        bearing = math.atan2(y, x)
        if abs(bearing) > p.rotate_to_heading_rad:
            return 0.0, self._rotate(bearing), "rotate", carrot
        kappa = 2.0 * y / max(x * x + y * y, 1e-6)
        v = p.desired_speed_mps
        if abs(kappa) > 1.0 / p.curvature_min_radius_m:
            v *= 1.0 / (abs(kappa) * p.curvature_min_radius_m)
        v *= min(max((front_m - p.proximity_stop_m) / (p.proximity_slow_m - p.proximity_stop_m), 0.0), 1.0)
        if front_m > p.proximity_stop_m:
            v = max(v, p.regulated_min_speed_mps)
        if abs(v * kappa) > p.max_angular_speed_radps:
            v = p.max_angular_speed_radps / abs(kappa)
        v = min(v, p.max_linear_speed_mps)
        omega = max(-p.max_angular_speed_radps, min(p.max_angular_speed_radps, v * kappa))
        if v > 0.0 and not self._arc_clear(state, clearance, pose, v, omega):
            state.replan_now = True
            return 0.0, self._rotate(bearing), "blocked", carrot
        return v, omega, "follow", carrot

    def _rotate(self, bearing: float) -> float:
        p = self.params
        return max(-p.rotate_speed_radps, min(p.rotate_speed_radps, p.rotate_gain * bearing))

    # -------------------------------------------------------------------------------------------- one tick
    def decide(self, state: _EnvState, ranges: np.ndarray, odom: np.ndarray, goal_rel: np.ndarray,
               speed: float = 0.0) -> GridDecision:
        """One tick for one env: update the grid with the scan ``ranges`` (N,) from ``odom`` (x, y, theta), (re)plan
        toward ``goal_rel`` (robot frame), follow the path. ``speed``: the measured v (m/s)."""
        p = self.params
        ranges = np.asarray(ranges, dtype=np.float64).reshape(-1)
        if ranges.size != self.angles.size:
            raise ValueError(f"lidar has {ranges.size} rays but lidar_angles_rad has {self.angles.size} angles")
        ranges = np.where(np.isfinite(ranges) & (ranges >= 0), ranges, self.lidar_max_range_m)
        pose = np.asarray(odom, dtype=np.float64).reshape(3)
        xy = pose[:2]
        c, s = math.cos(pose[2]), math.sin(pose[2])
        goal_xy = self._target(state, xy, xy + np.array([c * goal_rel[0] - s * goal_rel[1],
                                                           s * goal_rel[0] + c * goal_rel[1]]))
        state.grid.recentre(xy)
        state.grid.integrate(pose, self.angles, ranges, self.lidar_max_range_m)
        clearance = state.grid.clearance()
        state.since_plan += 1
        if state.path is not None:
            state.index, deviation = self._nearest_index(state, xy)
            if deviation > p.max_path_deviation_m or self._path_blocked(state, clearance):
                state.replan_now = True
        replanned = state.replan_now or state.path is None or state.since_plan >= p.replan_period
        if replanned:
            self.plan(state, xy, goal_xy, clearance)
        state.last_xy = xy.copy()
        if state.path is None:
            dx, dy = goal_xy - xy
            bearing = math.atan2(-s * dx + c * dy, c * dx + s * dy)
            if state.turn_sign == 0.0 or abs(bearing) < math.pi - 0.3:
                state.turn_sign = 1.0 if bearing >= 0.0 else -1.0
            return GridDecision(0.0, state.turn_sign * p.no_path_turn_radps, "no_path", replanned, None, None)
        front = float(ranges[self.in_front].min()) if self.in_front.any() else math.inf
        v, omega, mode, carrot = self.follow(state, pose, speed, front, clearance)
        return GridDecision(v, omega, mode, replanned, carrot, state.path)

    def _target(self, state: _EnvState, xy: np.ndarray, goal_xy: np.ndarray) -> np.ndarray:
        """The point planned to: the goal, or (once reached in odometry) the goal moved on along the approach."""
        p = self.params
        if state.target_xy is not None:
            return state.target_xy
        offset = goal_xy - xy
        dist = float(np.hypot(*offset))
        if dist >= 2.0 * p.goal_reached_m or state.approach is None:
            state.approach = offset / max(dist, 1e-9)
        if dist < p.goal_reached_m and p.goal_overshoot_m > 0.0:
            state.target_xy = goal_xy + p.goal_overshoot_m * state.approach
            state.replan_now = True
            return state.target_xy
        return goal_xy

    def command(self, lidar: torch.Tensor, odom: torch.Tensor, goal_rel: torch.Tensor, velocity: torch.Tensor,
                is_init: torch.Tensor | None = None) -> torch.Tensor:
        """(v, omega) [..., 2] for batched observations (any batch shape; one grid per env)."""
        batch = lidar.shape[:-1]
        n = int(np.prod(tuple(batch))) if len(batch) else 1
        scans = lidar.detach().cpu().to(torch.float64).reshape(n, -1).numpy()
        poses = odom.detach().cpu().to(torch.float64).reshape(n, 3).numpy()
        goals = goal_rel.detach().cpu().to(torch.float64).reshape(n, 2).numpy()
        speeds = velocity.detach().cpu().to(torch.float64).reshape(n, -1)[:, 0].numpy()
        init = (is_init.detach().cpu().reshape(n).numpy().astype(bool) if is_init is not None
                else np.zeros(n, dtype=bool))
        if len(self._states) != n:
            self._states = [self.new_state(poses[e, :2]) for e in range(n)]
            init[:] = False  # fresh already
        out = np.zeros((n, 2))
        for e in range(n):
            jumped = is_init is None and np.linalg.norm(poses[e, :2]) < 0.05 < np.linalg.norm(self._states[e].last_xy)
            if init[e] or jumped:
                self._states[e] = self.new_state(poses[e, :2])
            d = self.decide(self._states[e], scans[e], poses[e], goals[e], float(speeds[e]))
            out[e] = d.v, d.omega
        return torch.as_tensor(out, dtype=torch.float32, device=lidar.device).reshape(*batch, 2)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.command(tensordict.get("lidar"), tensordict.get("odom"), tensordict.get("goal_rel"),
                              tensordict.get("velocity"), tensordict.get("is_init", None))
        tensordict.set(self.out_keys[0], action)
        return tensordict
