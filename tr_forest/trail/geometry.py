"""Polyline and ground-plane geometry in the robot frame (metres, x forward, y left), pure numpy.

Shared by the centerline extractor, the carry-over, the fork choice and the features: arc length, resampling
and curvature of a polyline, the robot's foot on it, distances to it and its straight continuation, and moving
robot-frame points with the odometry (into the odometry frame and back).
"""

from __future__ import annotations

import numpy as np


def arc_length(points: np.ndarray) -> np.ndarray:
    """Cumulative arc length (n,) along a polyline (n, 2), starting at 0."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def resample_polyline(points: np.ndarray, num_points: int) -> np.ndarray:
    """``num_points`` points equally spaced in arc length along a polyline (n, 2); first and last are kept."""
    points = np.asarray(points, dtype=np.float64)
    s = arc_length(points)
    if len(points) < 2 or s[-1] <= 1e-9:
        return np.repeat(points[:1], num_points, axis=0)
    keep = np.concatenate([[True], np.diff(s) > 1e-12])  # np.interp needs increasing abscissae
    s, points = s[keep], points[keep]
    target = np.linspace(0.0, s[-1], num_points)
    return np.column_stack([np.interp(target, s, points[:, 0]), np.interp(target, s, points[:, 1])])


def path_curvature(points: np.ndarray) -> float:
    """Signed curvature (1/m, left turn positive) of the circle that best fits points ordered along a path.

    Algebraic fit of ``a (x² + y²) + d x + e y + f = 0`` by SVD: exact for points on a circle, and a straight line
    is the case ``a = 0``, so nearly straight paths give ~0 instead of an ill-conditioned huge radius."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return 0.0
    centred = points - points.mean(axis=0)
    scale = np.abs(centred).max()
    if scale < 1e-9:
        return 0.0
    p = centred / scale
    design = np.column_stack([(p**2).sum(axis=1), p[:, 0], p[:, 1], np.ones(len(p))])
    a, d, e, f = np.linalg.svd(design, full_matrices=False)[2][-1]
    disc = d * d + e * e - 4.0 * a * f
    if disc <= 1e-18:
        return 0.0
    kappa = 2.0 * abs(a) / np.sqrt(disc) / scale
    # the side of the turn: sign of the cross product chord(first -> middle) x chord(middle -> last)
    mid = len(p) // 2
    u, v = p[mid] - p[0], p[-1] - p[mid]
    return float(np.sign(u[0] * v[1] - u[1] * v[0]) * kappa)


def nearest_on_polyline(points: np.ndarray) -> tuple[int, float, np.ndarray] | None:
    """The point of a polyline (n >= 2, 2) nearest the origin (the robot): ``(k, t, foot)`` with ``foot =
    points[k] + t * (points[k + 1] - points[k])``, the exact projection onto the nearest segment. Zero-length
    segments are skipped; None when all are."""
    a, b = points[:-1], points[1:]
    ab = b - a
    length2 = (ab * ab).sum(axis=1)
    live = length2 > 1e-12
    if not live.any():
        return None
    t = np.clip(-(a * ab).sum(axis=1) / np.maximum(length2, 1e-12), 0.0, 1.0)
    feet = a + t[:, None] * ab
    k = int(np.argmin(np.where(live, (feet**2).sum(axis=1), np.inf)))
    return k, float(t[k]), feet[k]


def trim_to_foot(points: np.ndarray) -> np.ndarray:
    """Drop the part of a polyline before the point nearest the origin (the robot), so it starts at the robot's
    foot on the curve."""
    nearest = nearest_on_polyline(points)
    if nearest is None:
        return points
    k, _, foot = nearest
    return np.vstack([foot, points[k + 1 :]])


def move_points(points: np.ndarray, pose_then: np.ndarray, pose_now: np.ndarray) -> np.ndarray:
    """Points (..., 2) in the robot frame at odometry pose ``pose_then`` (x, y, theta in the start frame), expressed
    in the robot frame at ``pose_now``."""
    x0, y0, t0 = (float(v) for v in pose_then)
    x1, y1, t1 = (float(v) for v in pose_now)
    c0, s0 = np.cos(t0), np.sin(t0)
    world = np.stack(
        [x0 + c0 * points[..., 0] - s0 * points[..., 1], y0 + s0 * points[..., 0] + c0 * points[..., 1]], axis=-1
    )
    c1, s1 = np.cos(t1), np.sin(t1)
    dx, dy = world[..., 0] - x1, world[..., 1] - y1
    return np.stack([c1 * dx + s1 * dy, -s1 * dx + c1 * dy], axis=-1)


def robot_to_odom(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Robot-frame points (..., 2) at odometry pose ``pose`` → odometry (start) frame."""
    return move_points(points, pose, np.zeros(3))


def odom_to_robot(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Odometry-frame points (..., 2) → the robot frame at odometry pose ``pose``."""
    return move_points(points, np.zeros(3), pose)


def polyline_length(points: np.ndarray) -> float:
    """Total length of a polyline (n, 2); 0 for fewer than two points."""
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def segment_distances(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (n, m-1) from each point to each segment of a polyline (m >= 2, 2), and the unclipped position
    (n, m-1) of the point's projection along each segment (0 at its start, 1 at its end)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    l2 = np.maximum((ab * ab).sum(-1), 1e-12)
    ap = points[:, None, :] - a[None]
    t_raw = (ap * ab[None]).sum(-1) / l2[None]
    d = ap - np.clip(t_raw, 0.0, 1.0)[..., None] * ab[None]
    return np.sqrt((d * d).sum(-1)), t_raw


def polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (n,) from each point to a polyline (m >= 2, 2)."""
    return segment_distances(points, line)[0].min(axis=1)


def extend_straight(line: np.ndarray, length_m: float, chord_m: float = 0.0) -> np.ndarray:
    """The polyline continued straight by ``length_m`` along the chord of its last ``chord_m`` of arc (0: its last
    segment; the last segment of an arm cut by the image border often hooks back, so arms use 1 m)."""
    if len(line) < 2 or length_m <= 0:
        return line
    s = arc_length(line)
    j = int(np.searchsorted(s, s[-1] - chord_m, side="right")) - 1
    tail = line[-1] - line[max(min(j, len(line) - 2), 0)]
    n = np.linalg.norm(tail)
    if n < 1e-9:
        return line
    return np.vstack([line, line[-1] + tail / n * length_m])
