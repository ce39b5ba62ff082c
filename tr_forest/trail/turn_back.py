"""Planning and tracking a turn-back of the fork rule: :class:`TurnBack` and the planners that make one.

Pure numpy, no TorchRL. :class:`~tr_forest.trail.fork_decider.ForkDecider` turns back when the trail it follows
ends short of the goal (a dead end) or leads away from it (the wrong way). A turn-back is a path in the odometry
frame: first the way back to a fork point, then the other branch there. Each planner here reads only explicit
inputs: the robot's own path (``track``: odometry-frame points ``TRACK_STEP_M`` apart, oldest first), the
:class:`~tr_forest.trail.trail_map.TrailMap` of the trail seen so far, the odometry pose ``odom`` and the branches.

Why back along the robot's own path rather than straight to the fork point: a straight line to a fork remembered
10 m back cuts through the trees beside a bending side trail, and a fork point half a metre beside the path the
robot drove is circled rather than reached; the path it drove is neither.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
from scipy.spatial import cKDTree

from tr_forest.trail.geometry import (
    arc_length,
    extend_straight,
    nearest_on_polyline,
    odom_to_robot,
    polyline_distance,
    polyline_length,
    resample_polyline,
    robot_to_odom,
    trim_to_foot,
)
from tr_forest.trail.trail_map import TrailMap

__all__ = [
    "STEM_M",
    "TRACK_STEP_M",
    "Progress",
    "TurnBack",
    "along_track",
    "missed_branch",
    "path_ahead",
    "plan",
    "to_fork",
    "turn_around",
    "wrong_way_start",
]

TRACK_STEP_M = 0.1  # spacing of the remembered robot path
STEM_M = 5.0  # how much of the path before a junction is rejected after a turn-back to it
GIVE_UP_M = 1.0  # a turn-back that gets this much farther from the fork point than it has been is abandoned
# the other branch counts as reached only this near the fork point, where the way back cuts the corner onto it;
# farther out, the arm's straight continuation or a missed branch's chord (junction to its farthest cell) can
# pass right beside the robot, and a turn-back "reached" where it starts is a turn-back never driven
ARM_NEAR_M = 2.0


class Progress(Enum):
    """What one step of a turn-back found (:meth:`TurnBack.advance`)."""

    DRIVING = "driving"  # still on the way back
    AT_FORK = "at_fork"  # at the fork point, on the other branch, or past the fork point along the path
    ABANDONED = "abandoned"  # not getting there: too many steps, or farther from the fork again


@dataclass
class TurnBack:
    """A turn-back being driven, odometry frame."""

    path: np.ndarray  # the way back, then the other branch (resampled)
    branch: np.ndarray  # the other branch, from its point nearest the fork point
    fork_point: np.ndarray  # (2,): where the way back ends
    fork_s: float  # arc length of the fork point along ``path``
    best: float  # nearest the robot has come to the fork point
    stem: np.ndarray | None = None  # the robot's path before the junction, junction first: rejected once back there
    steps: int = 0

    def advance(self, odom: np.ndarray, max_steps: int, reached_m: float) -> Progress:
        """Count one control step at pose ``odom`` and say where the turn-back stands. At the fork means within
        ``reached_m`` of the fork point, or of the other branch within ``ARM_NEAR_M`` of the fork point, or that far
        past the fork point along the path (a way back that loops past the arm is not circled)."""
        self.steps += 1
        gap = float(np.linalg.norm(odom[:2] - self.fork_point))
        self.best = min(self.best, gap)
        if self.steps > max_steps or gap > self.best + GIVE_UP_M:
            return Progress.ABANDONED
        path = odom_to_robot(self.path, odom)
        foot = nearest_on_polyline(path)
        s_path = arc_length(path)
        s_foot = s_path[foot[0]] + foot[1] * (s_path[foot[0] + 1] - s_path[foot[0]]) if foot else 0.0
        on_arm = gap < ARM_NEAR_M and float(polyline_distance(odom[:2][None], self.branch)[0]) < reached_m
        if s_foot > self.fork_s + reached_m or gap < reached_m or on_arm:
            return Progress.AT_FORK
        return Progress.DRIVING

    def ahead(self, odom: np.ndarray, k: int, max_range_m: float) -> np.ndarray:
        """The next ``max_range_m`` of the path from the robot's foot on it, robot frame, K points (float32)."""
        return path_ahead(odom_to_robot(self.path, odom), k, max_range_m)


def path_ahead(path: np.ndarray, k: int, max_range_m: float) -> np.ndarray:
    """The next ``max_range_m`` of a long path (robot frame, from the robot's foot on it) as K points: the same
    reach and spacing as a centerline, so Pure Pursuit's lookahead sees the same kind of line."""
    path = trim_to_foot(path)
    s = arc_length(path)
    cut = int(np.searchsorted(s, max_range_m, side="right"))
    return resample_polyline(path[: max(cut, 2)], k).astype(np.float32)


def plan(back: np.ndarray, other: np.ndarray, odom: np.ndarray, k: int, stem: np.ndarray | None = None) -> TurnBack:
    """The turn-back that drives ``back`` (odometry frame, from the robot; its last point becomes the fork point),
    then onto ``other`` from its point nearest the fork: what every turn-back shares."""
    fork_point = back[-1].copy()
    other = other[min(int(np.argmin(np.linalg.norm(other - fork_point, axis=1))), len(other) - 2) :]
    path = resample_polyline(np.vstack([back, other]), max(4 * k, 40, 2 * len(back)))
    return TurnBack(path=path, branch=other, fork_point=fork_point, fork_s=float(arc_length(back)[-1]),
                    best=float(np.linalg.norm(odom[:2] - fork_point)), stem=stem)


def _track_back(track: list, junction: int, odom: np.ndarray) -> np.ndarray:
    """The robot's position, then its own path back to track index ``junction`` (odometry frame)."""
    return np.vstack([odom[:2][None], np.array(track[junction:])[::-1]])


def _stem(track: list, junction: int) -> np.ndarray | None:
    """The robot's path over the ``STEM_M`` before track index ``junction``, junction first (None: too little of
    it): the way the robot came to the fork, rejected once it is back there."""
    stem = np.array(track[max(0, junction - int(STEM_M / TRACK_STEP_M)) : junction + 1])[::-1]
    return stem if polyline_length(stem) >= 1.0 else None


def to_fork(track: list, fork_point: np.ndarray, other: np.ndarray, odom: np.ndarray, k: int, *,
            extension_m: float, near_m: float) -> TurnBack:
    """Back to a remembered fork point and onto ``other`` (a remembered arm, extended straight by
    ``extension_m``: its trail goes on). Back along the robot's path to where it passed nearest the fork point;
    straight to it when the remembered path never came within ``near_m`` of it."""
    other = extend_straight(other, extension_m, chord_m=1.0)
    if len(track) >= 2:
        d = np.linalg.norm(np.array(track) - fork_point, axis=1)
        j = int(np.argmin(d))
        if d[j] <= near_m:
            return plan(_track_back(track, j, odom), other, odom, k, stem=_stem(track, j))
    return plan(np.vstack([odom[:2][None], fork_point[None]]), other, odom, k)


def along_track(track: list, junction: int, branch: np.ndarray, odom: np.ndarray, k: int, *,
                extension_m: float) -> TurnBack:
    """Back along the robot's own path to track index ``junction``, then onto ``branch`` (extended straight by
    ``extension_m``): the turn-back to a fork found in the trail map."""
    return plan(_track_back(track, junction, odom), extend_straight(branch, extension_m), odom, k,
                stem=_stem(track, junction))


def missed_branch(trail_map: TrailMap | None, track: list, dead_line: np.ndarray, *, reach_m: float,
                  area_m2: float) -> tuple[int, np.ndarray] | None:
    """The trail seen (``trail_map``) but not driven, nearest back along the robot's path: the index on the track
    where it leaves it (the junction) and the branch (odometry frame, junction → its farthest cell), or None.

    Often the arm not taken at a junction was never resolved as a branch beside the one taken (it left at a sharp
    angle, was seen only at the border of the view, or the arms had not parted within the centerline's reach),
    but its pixels were seen. Trail cells farther than ``reach_m`` from everything the robot drove (its track;
    trail edges lie within about a half width plus the robot's offset of it) and from ``dead_line``, but within
    2 ``reach_m`` of the track (connected to it, not a trail glimpsed through the trees), are grouped by their
    nearest track point; the most recent group of at least ``area_m2`` is the branch not taken at the junction that
    led here (side trails do not fork again)."""
    if trail_map is None or len(track) < 10:
        return None
    cells = trail_map.trail_cells()
    if len(cells) == 0:
        return None
    points = np.array(track)
    d_track, seg = cKDTree(points).query(cells)  # track points are TRACK_STEP_M apart: near enough a polyline
    d_dead = polyline_distance(cells, extend_straight(dead_line, 1.0))
    off = (d_track > reach_m) & (d_track < 2 * reach_m) & (d_dead > reach_m)
    if not off.any():
        return None
    at, off_cells = seg[off], cells[off]  # each cell off the driven trail, and its nearest track point
    min_cells = area_m2 / trail_map.resolution_m**2
    # groups of cells whose nearest track points lie within 2 m of each other, most recent first
    order = np.unique(at)[::-1]
    groups = np.split(order, np.nonzero(-np.diff(order) > int(2.0 / TRACK_STEP_M))[0] + 1)
    for group in groups:
        members = np.isin(at, group)
        if members.sum() < min_cells:
            continue
        junction = int(group.min())  # where the branch starts to leave the driven trail
        branch_cells = off_cells[members]
        far = branch_cells[np.argmax(np.linalg.norm(branch_cells - points[junction], axis=1))]
        return junction, np.linspace(points[junction], far, 10)
    return None


def wrong_way_start(track: list, goal_rel: np.ndarray, odom: np.ndarray, *, length_m: float,
                    ratio: float) -> int | None:
    """Track index where the last ``length_m`` of the robot's path began, if over it the (odometry) goal got
    farther by more than ``ratio`` of its length; else None (also with ``length_m`` 0, or less path).

    A correct route never does this: the goal gets farther along it by at most 0.3 of any 3 m of it on the
    held-out worlds of every map. What it catches is the robot taking the trail back towards the start after a
    turn-back."""
    if length_m <= 0 or len(track) < 2:
        return None
    pts = np.array(track)
    back = np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1)[::-1])  # path length back to each point
    n = int(np.searchsorted(back, length_m))
    if n >= len(back):
        return None
    j = len(pts) - 2 - n
    goal = robot_to_odom(goal_rel.astype(np.float64), odom)
    gained = float(np.linalg.norm(goal - pts[-1]) - np.linalg.norm(goal - pts[j]))
    return j if gained > ratio * float(back[n]) else None


def turn_around(track: list, start: int, trail_map: TrailMap | None, odom: np.ndarray, k: int, *,
                extension_m: float, max_range_m: float, reach_m: float,
                area_m2: float) -> tuple[np.ndarray, TurnBack]:
    """The path driven since track index ``start`` (it leads away from the goal: to be rejected) and the turn-back
    from it. Where the trail map holds an arm seen but not driven near the path (not the trail ahead, in view up
    to ``max_range_m``, which is the wrong way on), back along the path to where that arm leaves it and onto it:
    usually the arm the robot should have taken where it went wrong. Otherwise the stretch back, then straight on
    from where it began (what is in view decides from there); no stem is rejected then, the stretch itself is.

    Straight on from the way back alone is not enough: at a junction whose arm leaves at a sharp angle it leads
    down the way the robot came, and the robot turns around there, back up the wrong trail."""
    stretch = np.array(track[start:])
    missed = missed_branch(trail_map, track, extend_straight(stretch, max_range_m), reach_m=reach_m,
                           area_m2=area_m2)
    if missed is not None:
        return stretch, along_track(track, *missed, odom, k, extension_m=extension_m)
    back = _track_back(track, start, odom)
    tip = extend_straight(back, extension_m, chord_m=1.0)[-1]
    onward = back[-1] + np.outer([0.1, 1.0], tip - back[-1])  # straight on from the end of the way back
    return stretch, plan(back, onward, odom, k)
