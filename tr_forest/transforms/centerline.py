"""Trail mask → centerline in the robot frame: :class:`TrailCenterline` and the geometry it is built from.

Pipeline, one image at a time (numpy, OpenCV, scikit-image, scipy):

1. **Denoise** the mask in the image: morphological opening (removes salt) then closing (fills pepper and thin
   occluders such as roots and branches), OpenCV.
2. **Bird's-eye view.** Warp the mask onto a metric ground grid in the robot frame through the flat-ground
   homography of :class:`~tr_forest.camera.CameraModel` (``cv2.warpPerspective``). The geometry is taken *here*,
   not in the image: the medial axis of the perspective image of a trail is not the image of the trail's
   centerline (perspective does not preserve distances), on the metric grid it is. A closing on the grid bridges
   small gaps; the trail component nearest the robot is kept.
3. **Skeleton** (``skimage.morphology.skeletonize``) and its **graph**: 8-neighbour skeleton cells, edges weighted
   by their length, shortest paths from the skeleton cell nearest the robot (``scipy.sparse.csgraph.dijkstra``).
   Where the trail leaves the view the skeleton bends towards the corners of the cut, so cells closer to the edge
   of the view than about a half width are dropped first. Every leaf of the shortest-path tree ends a candidate
   path; leaves are taken farthest first, and one becomes a **branch** only if its own part, beyond where it leaves
   the branches already kept, is at least ``min_branch_length_m`` long: skeleton spurs are dropped, the arms of a
   fork are kept.
4. **Edge probing.** The skeleton gives topology and a first guess; the centerline is *measured* from the trail's
   edges: from points along a stiff spline of each branch (extended 1 m towards the robot), the region is probed
   along the normal on both sides. Two seen edges give their midpoint (and the half width); one seen edge, the
   other side leaving the view, gives the point one half width inside it (half width from this image, else from
   an earlier frame, else from the distance transform); points where the edges are too far apart (a fork, a
   widening) are not used. Rugged trails: where the two edges are much closer than the local width (a bite out
   of an edge, a notch from a log or a rock, an occluder's boundary: all only ever make the trail look narrower)
   the centre is one local half width inside the *farther* edge; centres far from a stiff spline through them are
   dropped; where many centres came from one edge (wide trails, an edge out of view) the edges are probed a second
   time along the normals of a spline through the first centres (the skeleton's normals are tilted there). The
   half width is averaged over frames (``TrailCenterline``), and ``CenterlineCarryOver`` smooths the near part of
   each fresh centerline with the previous one moved by odometry.
5. **Spline fit** of the measured centres (``scipy.interpolate.splprep``, smoothing from ``spline_rms_m``). The
   near end is extended back to the robot (the first ~0.5 m under the camera are never in view) along the circle
   fitted to the first ``near_curvature_window_m`` of the fit, then the curve is resampled to ``num_points``
   points equally spaced in arc length.
6. **Branch choice**: the branch whose far end points most nearly along ``goal_rel`` (largest cosine between
   robot → branch end and robot → goal) becomes ``centerline``; with no goal (zero vector) the longest one does.

Output convention: metres, robot frame (x forward, y left). Point 0 is the foot of the robot on the centerline (its
distance to the robot is the lateral offset), the last point is the far end of the visible trail. With no trail
``centerline_valid`` is False and the points are all 0: never NaN.

Accuracy (tests/test_centerline.py, 160x120 camera): lateral error < 5 cm along straight trails and R = 5 m arcs,
curvature within 10 %. Known limits, all from the mask alone: the flat-ground assumption (map B's slopes), wide
trails whose edges stay out of view near the robot (only extrapolated there), occluders that cut the visible trail
(their boundary looks like a trail edge), and a trail seen along one edge only (its width is a guess).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch
from scipy import ndimage
from scipy.interpolate import splev, splprep
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from skimage.morphology import skeletonize
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded
from torchrl.envs import Transform

from tr_forest.camera import CameraModel
from tr_forest.transforms.carry_over import CENTERLINE_KEYS, base_env_attribute, batch_reset_mask

__all__ = [
    "CenterlineExtractor",
    "CenterlineResult",
    "GroundGrid",
    "TrailCenterline",
    "path_curvature",
    "render_trail_mask",
    "resample_polyline",
]


# ---------------------------------------------------------------------------------------------------------------
# ground grid (bird's-eye view)
# ---------------------------------------------------------------------------------------------------------------
class GroundGrid:
    """A metric grid on the flat ground in the robot frame, and the warp of camera pixels onto it.

    Cell ``(i, j)`` is centred on ``x = max_range_m - (i + 0.5) * resolution_m`` (row 0 is the farthest) and
    ``y = lateral_range_m - (j + 0.5) * resolution_m`` (column 0 is the leftmost): a map seen from above with the
    robot at the bottom centre.
    """

    def __init__(self, camera: CameraModel, max_range_m: float, lateral_range_m: float, resolution_m: float):
        self.camera = camera
        self.max_range_m = float(max_range_m)
        self.lateral_range_m = float(lateral_range_m)
        self.resolution_m = float(resolution_m)
        self.rows = round(self.max_range_m / self.resolution_m)
        self.cols = round(2 * self.lateral_range_m / self.resolution_m)

        res, xm, ym = self.resolution_m, self.max_range_m, self.lateral_range_m
        # grid pixel (cv2 convention: integer coordinates are cell centres) -> ground (x, y, 1)
        grid_to_ground = np.array([[0.0, -res, xm - 0.5 * res], [-res, 0.0, ym - 0.5 * res], [0.0, 0.0, 1.0]])
        robot_to_cam = camera.rotation_robot_from_camera.T
        ground_to_cam = np.column_stack(
            [robot_to_cam[:, 0], robot_to_cam[:, 1], -robot_to_cam @ camera.position_robot]
        )
        f = camera.focal_px
        cx, cy = camera.principal_point
        # CameraModel puts the centre of pixel column j at j + 0.5, cv2 puts it at j.
        intrinsics = np.array([[f, 0.0, cx - 0.5], [0.0, f, cy - 0.5], [0.0, 0.0, 1.0]])
        self.grid_to_image = intrinsics @ ground_to_cam @ grid_to_ground

        # The cells the camera sees. Without this mask cv2 would also map ground *behind* the camera into the image
        # (the projective sign flip) and invent trail there.
        ii, jj = np.mgrid[0 : self.rows, 0 : self.cols]
        xy = self.cells_to_xy(ii.ravel(), jj.ravel())
        uv, in_front = camera.project(np.column_stack([xy, np.zeros(len(xy))]))
        inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width_px) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height_px)
        self.visible = (in_front & inside).reshape(self.rows, self.cols)
        self.range_m = np.linalg.norm(xy, axis=1).reshape(self.rows, self.cols)
        # distance (m) from each visible cell to the nearest unseen one (the grid border counts as unseen)
        padded = np.pad(self.visible, 1).astype(np.uint8)
        self.view_edge_m = cv2.distanceTransform(padded, cv2.DIST_L2, 5)[1:-1, 1:-1] * self.resolution_m

    def cells_to_xy(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Robot-frame ground coordinates (n, 2) of the cells with the given row and column indices."""
        x = self.max_range_m - (np.asarray(rows, dtype=np.float64) + 0.5) * self.resolution_m
        y = self.lateral_range_m - (np.asarray(cols, dtype=np.float64) + 0.5) * self.resolution_m
        return np.column_stack([x, y])

    def warp(self, mask_u8: np.ndarray) -> np.ndarray:
        """Image mask (H, W) in {0, 1} → bool grid. Bilinear sampling then a 0.5 threshold, so that far image rows
        (each tens of centimetres deep on the ground) give sloped, not stair-stepped, trail edges."""
        grid = cv2.warpPerspective(
            mask_u8.astype(np.float32),
            self.grid_to_image,
            (self.cols, self.rows),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0.0,
        )
        return (grid > 0.5) & self.visible


# ---------------------------------------------------------------------------------------------------------------
# polyline helpers (shared with TrailFeatures and the carry-over)
# ---------------------------------------------------------------------------------------------------------------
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


def _start_heading_curvature(points: np.ndarray) -> tuple[float, float]:
    """Heading (rad) and signed curvature (1/m) at the first of points ordered along a path, from a least-squares
    quadratic in the frame of the chord: steadier than a spline's end derivatives, and exact for lines."""
    chord = points[-1] - points[0]
    angle = float(np.arctan2(chord[1], chord[0]))
    c, s = np.cos(angle), np.sin(angle)
    rel = points - points[0]
    x, y = rel @ np.array([c, s]), rel @ np.array([-s, c])
    if len(points) < 3 or np.ptp(x) < 1e-6:
        return angle, 0.0
    c2, c1, _ = np.polyfit(x, y, 2)
    slope = c1  # dy/dx at x = 0, the first point
    return angle + float(np.arctan(slope)), float(2.0 * c2 / (1.0 + slope * slope) ** 1.5)


def _arc_points(start: np.ndarray, heading: float, curvature: float, s: np.ndarray) -> np.ndarray:
    """Points at signed arc lengths ``s`` along the circle (or line) through ``start`` with ``heading``."""
    if abs(curvature) < 1e-6:
        return start + np.outer(s, [np.cos(heading), np.sin(heading)])
    x = start[0] + (np.sin(heading + curvature * s) - np.sin(heading)) / curvature
    y = start[1] - (np.cos(heading + curvature * s) - np.cos(heading)) / curvature
    return np.column_stack([x, y])


def _cut_near_kink(path: np.ndarray, chord_m: float = 0.4, max_turn_rad: float = 0.7) -> np.ndarray:
    """Drop the start of a skeleton path up to its last kink within its first metre (or first half, if longer).

    A turn of more than ``max_turn_rad`` (40°) between consecutive ``chord_m`` chords is a curvature above ~1.7 1/m,
    far tighter than any trail of the maps (<= 0.35 1/m): it is a skeleton artefact (a spur into a notch of the
    trail edge, or the skeleton of the view where a wide trail fills the bottom of the image), not trail."""
    s = arc_length(path)
    if s[-1] < 3 * chord_m:
        return path
    idx = np.searchsorted(s, np.arange(0.0, s[-1], chord_m))
    chords = np.diff(path[idx], axis=0)
    heading = np.arctan2(chords[:, 1], chords[:, 0])
    turn = np.abs((np.diff(heading) + np.pi) % (2 * np.pi) - np.pi)
    near = s[idx[1:-1]] <= max(1.0, 0.5 * s[-1])
    kinks = np.nonzero((turn > max_turn_rad) & near)[0]
    if len(kinks) == 0:
        return path
    return path[idx[kinks[-1] + 1] :]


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


# ---------------------------------------------------------------------------------------------------------------
# extraction
# ---------------------------------------------------------------------------------------------------------------
@dataclass
class CenterlineResult:
    """What :class:`CenterlineExtractor` finds in one mask (robot frame, metres)."""

    centerline: np.ndarray  # (K, 2) float32, zeros when not valid
    valid: bool
    branches: np.ndarray  # (N, K, 2) float32; branches[0] is the centerline, unused slots are zeros
    branches_valid: np.ndarray  # (N,) bool
    half_width_m: float  # trail half width (m) used for the centerline; 0 if invalid
    half_width_measured: bool = False  # half_width_m measured between two seen edges in this image

    @classmethod
    def empty(cls, num_points: int, max_branches: int) -> CenterlineResult:
        return cls(
            centerline=np.zeros((num_points, 2), np.float32),
            valid=False,
            branches=np.zeros((max_branches, num_points, 2), np.float32),
            branches_valid=np.zeros(max_branches, bool),
            half_width_m=0.0,
        )


_NEIGHBOURS = ((0, 1, 1.0), (1, -1, np.sqrt(2.0)), (1, 0, 1.0), (1, 1, np.sqrt(2.0)))
# The trimmed skeleton stops about a half width short of where the trail enters the view; probing goes on this far
# towards the robot along its tangent, so the measured centerline reaches the bottom of the image.
_NEAR_PROBE_M = 1.0
# RMS smoothing of the spline through the first-pass centres whose normals the second pass probes along.
_REFIT_RMS_M = 0.15
# The second pass runs when at least this fraction of the first pass's centres came from one seen edge (the
# case a tilted normal spoils; two-edge midpoints hardly depend on it).
_SECOND_PASS_ONE_EDGE = 0.25
# A bite must take at least this much (m) off the local half width: smaller dents are measurement noise (far image
# rows are tens of centimetres deep on the ground).
_MIN_BITE_M = 0.08
# Edges farther than this from the probe point are not looked for (wider than any trail of the maps).
_MAX_PROBE_M = 3.0
# half_width_range_m="map": the map family's half-width range widened by this much, for the segmentation's blur
_WIDTH_MARGIN_M = 0.05


class CenterlineExtractor:
    """Mask → centerline and fork branches, for one image. The parameters are those of :class:`TrailCenterline`."""

    def __init__(
        self,
        camera: CameraModel,
        num_points: int = 20,
        max_branches: int = 3,
        max_range_m: float = 5.0,
        lateral_range_m: float = 4.0,
        resolution_m: float = 0.04,
        open_px: int = 3,
        close_px: int = 5,
        ground_close_m: float = 0.2,
        min_area_m2: float = 0.2,
        min_branch_length_m: float = 1.0,
        min_length_m: float = 0.5,
        spline_rms_m: float = 0.02,
        max_extension_m: float = 1.5,
        near_curvature_window_m: float = 1.5,
        max_abs_curvature: float = 0.5,
        narrow_ratio: float = 0.7,
        outlier_m: float = 0.05,
        bite_window_m: float = 0.75,
        bite_ratio: float = 0.9,
        second_pass: bool = True,
        half_width_range_m: tuple[float, float] | None = None,
    ):
        _check_int("num_points", num_points, 2)
        if half_width_range_m is not None:
            lo_hi = tuple(half_width_range_m) if isinstance(half_width_range_m, (list, tuple)) else ()
            if (len(lo_hi) != 2 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in lo_hi)
                    or not 0.0 < lo_hi[0] <= lo_hi[1] <= 5.0):
                raise ValueError(f"half_width_range_m must be null or [low, high] with 0 < low <= high <= 5 m, "
                                 f"got {half_width_range_m!r}")
            half_width_range_m = (float(lo_hi[0]), float(lo_hi[1]))
        self.half_width_range_m = half_width_range_m
        _check_int("max_branches", max_branches, 1)
        _check_int("open_px", open_px, 0)
        _check_int("close_px", close_px, 0)
        _check_positive("max_range_m", max_range_m)
        _check_positive("lateral_range_m", lateral_range_m)
        _check_positive("resolution_m", resolution_m)
        if resolution_m > min(max_range_m, lateral_range_m) / 10:
            raise ValueError(
                f"resolution_m={resolution_m} is too coarse for max_range_m={max_range_m} and "
                f"lateral_range_m={lateral_range_m}: need at least 10 cells along each side"
            )
        for name, value in (
            ("ground_close_m", ground_close_m),
            ("min_area_m2", min_area_m2),
            ("min_branch_length_m", min_branch_length_m),
            ("min_length_m", min_length_m),
            ("spline_rms_m", spline_rms_m),
            ("max_extension_m", max_extension_m),
            ("max_abs_curvature", max_abs_curvature),
            ("narrow_ratio", narrow_ratio),
            ("outlier_m", outlier_m),
            ("bite_window_m", bite_window_m),
            ("bite_ratio", bite_ratio),
        ):
            _check_non_negative(name, value)
        _check_positive("near_curvature_window_m", near_curvature_window_m)
        self.camera = camera
        self.num_points = int(num_points)
        self.max_branches = int(max_branches)
        self.grid = GroundGrid(camera, max_range_m, lateral_range_m, resolution_m)
        self.open_kernel = _disk(open_px)
        self.close_kernel = _disk(close_px)
        self.ground_close_kernel = _disk(2 * round((ground_close_m / resolution_m - 1) / 2) + 1)
        self.min_cells = min_area_m2 / resolution_m**2
        self.min_branch_length_m = float(min_branch_length_m)
        self.min_length_m = float(min_length_m)
        self.spline_rms_m = float(spline_rms_m)
        self.max_extension_m = float(max_extension_m)
        self.near_curvature_window_m = float(near_curvature_window_m)
        self.max_abs_curvature = float(max_abs_curvature)
        self.narrow_ratio = float(narrow_ratio)
        self.outlier_m = float(outlier_m)
        self.bite_window_m, self.bite_ratio = float(bite_window_m), float(bite_ratio)
        self.second_pass = bool(second_pass)
        self._probe_steps = int(np.ceil(_MAX_PROBE_M / (0.5 * resolution_m)))

    # -------------------------------------------------------------- steps
    def denoise(self, mask: np.ndarray) -> np.ndarray:
        """Image-space opening then closing; returns uint8 {0, 1}."""
        m = np.ascontiguousarray(mask, dtype=np.uint8)
        if self.open_kernel is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_OPEN, self.open_kernel)
        if self.close_kernel is not None:
            m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, self.close_kernel)
        return m

    def ground_region(self, mask: np.ndarray) -> np.ndarray | None:
        """Denoised mask → the trail region on the ground grid nearest the robot (bool), or None."""
        g = self.grid.warp(self.denoise(mask))
        if self.ground_close_kernel is not None:
            g = cv2.morphologyEx(g.astype(np.uint8), cv2.MORPH_CLOSE, self.ground_close_kernel).astype(bool)
            g &= self.grid.visible
        count, labels, stats, _ = cv2.connectedComponentsWithStats(g.astype(np.uint8), connectivity=8)
        big = [k for k in range(1, count) if stats[k, cv2.CC_STAT_AREA] >= self.min_cells]
        if not big:
            return None
        nearest = ndimage.minimum(self.grid.range_m, labels, index=big)
        return labels == big[int(np.argmin(nearest))]

    def skeleton_paths(self, region: np.ndarray) -> tuple[list[np.ndarray], float]:
        """Skeleton of the region → branch paths (robot-frame points ordered from the robot outwards, longest
        first) and a rough trail half width (m) from the distance transform, used where edges cannot be probed."""
        res = self.grid.resolution_m
        # Distance to the nearest *seen* non-trail cell: unseen cells count as trail here, so the near end, cut by
        # the bottom of the image, does not look narrower than it is.
        free = (region | ~self.grid.visible).astype(np.uint8)
        edge_m = cv2.distanceTransform(free, cv2.DIST_L2, 5) * res
        skel = skeletonize(region)
        if not skel.any():
            return [], 0.0
        inner = skel & (self.grid.view_edge_m > 1.0)
        half_width = float(np.median(edge_m[inner if inner.any() else skel]))
        # Where the trail leaves the view, thinning bends the skeleton towards the corners of the cut, and where
        # both edges are out of view (a wide trail filling the bottom of the image) the skeleton is that of the
        # view, not of the trail. Keep only skeleton cells whose disc to the nearest seen edge stays inside the view
        # and that lie farther from the edge of the view than about one trail half width. When that leaves too
        # little (a trail running along the edge of the view, a short glimpse of a sharp turn), trim less.
        for margin in (1.25, 0.75, 0.25):
            limit = np.maximum(margin * half_width, margin * edge_m) + res
            trimmed = skel & (self.grid.view_edge_m > limit)
            if trimmed.sum() * res >= self.min_length_m:
                skel = trimmed
                break
        ii, jj = np.nonzero(skel)
        n = len(ii)
        if n < 3:
            return [], half_width
        index = np.full(skel.shape, -1, dtype=np.int64)
        index[ii, jj] = np.arange(n)
        rows, cols, weights = [], [], []
        for di, dj, w in _NEIGHBOURS:
            ni, nj = ii + di, jj + dj
            ok = (ni < skel.shape[0]) & (nj >= 0) & (nj < skel.shape[1])
            ok[ok] = skel[ni[ok], nj[ok]]
            rows.append(index[ii[ok], jj[ok]])
            cols.append(index[ni[ok], nj[ok]])
            weights.append(np.full(int(ok.sum()), w * res))
        graph = coo_matrix(
            (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
        ).tocsr()
        xy = self.grid.cells_to_xy(ii, jj)
        # start from the robot's nearest cell of a skeleton piece long enough to be trail, not a trimmed remnant
        _, piece = connected_components(graph, directed=False)
        long_enough = np.bincount(piece)[piece] * res >= self.min_length_m
        if not long_enough.any():
            return [], half_width
        start = int(np.argmin(np.where(long_enough, (xy**2).sum(axis=1), np.inf)))
        dist, pred = dijkstra(graph, directed=False, indices=start, return_predecessors=True)
        is_parent = np.zeros(n, bool)
        is_parent[pred[pred >= 0]] = True
        leaves = np.nonzero(np.isfinite(dist) & ~is_parent)[0]
        leaves = leaves[np.argsort(-dist[leaves])]

        on_branch = np.zeros(n, bool)
        on_branch[start] = True
        paths: list[np.ndarray] = []
        for leaf in leaves:
            own, node = [], int(leaf)
            while node >= 0 and not on_branch[node]:
                own.append(node)
                node = int(pred[node])
            if paths and dist[leaf] - dist[node] < self.min_branch_length_m:
                continue
            on_branch[own] = True
            full, node = [], int(leaf)
            while node >= 0:
                full.append(node)
                node = int(pred[node])
            paths.append(xy[np.asarray(full[::-1])])
            if len(paths) == self.max_branches:
                break
        return paths, half_width

    def _probe(self, region: np.ndarray, points: np.ndarray, directions: np.ndarray):
        """March from each point along its direction to the first cell outside the region.

        Returns the distance to that boundary (m) and whether the cell beyond it was *seen* (a real trail edge) or
        not (the edge of the view: the trail goes on out of sight)."""
        step = 0.5 * self.grid.resolution_m
        t = (np.arange(self._probe_steps) + 1) * step
        q = points[:, None, :] + t[None, :, None] * directions[:, None, :]
        res, g = self.grid.resolution_m, self.grid
        i = np.floor((g.max_range_m - q[..., 0]) / res).astype(np.int64)
        j = np.floor((g.lateral_range_m - q[..., 1]) / res).astype(np.int64)
        in_grid = (i >= 0) & (i < g.rows) & (j >= 0) & (j < g.cols)
        ic, jc = np.clip(i, 0, g.rows - 1), np.clip(j, 0, g.cols - 1)
        inside = in_grid & region[ic, jc]
        seen = in_grid & g.visible[ic, jc]
        first_out = np.argmax(~inside, axis=1)
        exits = ~inside.all(axis=1)
        rows = np.arange(len(points))
        dist = np.where(exits, t[first_out] - 0.5 * step, np.inf)
        edge_seen = exits & seen[rows, first_out]
        return dist, edge_seen

    def _centres(self, tck, length: float, region: np.ndarray, half_width_guess: float,
                 half_width_prior: float | None, near_probe_m: float = _NEAR_PROBE_M):
        """Probe the edges along the normals of the spline ``tck`` (arc length 0 .. ``length``) and return the
        measured centres, their arc lengths, the half width and whether it was measured: (centres, sc, w,
        measured), or None."""
        res = self.grid.resolution_m
        spacing = 2 * res
        u = np.arange(-near_probe_m, length + 1e-9, spacing)
        inner = np.clip(u, 0.0, length)
        pts = np.column_stack(splev(inner, tck))
        tang = np.column_stack(splev(inner, tck, der=1))
        tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
        pts = pts + (u - inner)[:, None] * tang  # straight on towards the robot before the start
        normals = np.column_stack([-tang[:, 1], tang[:, 0]])  # to the left
        i = np.floor((self.grid.max_range_m - pts[:, 0]) / res).astype(np.int64)
        j = np.floor((self.grid.lateral_range_m - pts[:, 1]) / res).astype(np.int64)
        ok = (i >= 0) & (i < self.grid.rows) & (j >= 0) & (j < self.grid.cols)
        ok[ok] = region[i[ok], j[ok]]
        pts, normals = pts[ok], normals[ok]
        if len(pts) < 4:
            return None
        d_left, seen_left = self._probe(region, pts, normals)
        d_right, seen_right = self._probe(region, pts, -normals)
        both = seen_left & seen_right
        two_sided = 0.5 * (d_left + d_right)
        measured = both.sum() >= 3
        w = float(np.median(two_sided[both])) if measured else half_width_guess
        if measured and half_width_prior is not None and w < self.narrow_ratio * half_width_prior:
            # Much narrower than the trail was measured in earlier frames: an occluder (a log, a trunk, a rock)
            # cuts the region and its boundary looks like a trail edge. Keep the earlier width.
            w, measured = half_width_prior, False
        if self.half_width_range_m is not None:
            # The trail's known width range: a measured or guessed half width outside it is wrong (two "edges"
            # that are not the trail's, a widening, a junction); the one-edge centres then sit at a plausible width.
            w = float(np.clip(w, *self.half_width_range_m))
        if w <= 0.0:
            return None
        # Consistency with the width: where the edges are farther apart than 1.5 half widths from the centre (a
        # fork, a widening) the midpoint is not the trail's centre. With one seen edge, the trail goes on at least
        # to where the other side leaves the view; if that makes it much wider than 2 w, the region there is not
        # this trail (a wide patch whose other edges are out of view) and the point is not used either.
        regular = both & (two_sided < 1.5 * w)
        # Much narrower than the trail here: one of the two "edges" is a bite out of the trail or the boundary of an
        # occluder (a log, a rock, a trunk's shadow in the view). Both only ever make the trail look narrower, so
        # the farther edge is the real one: the centre is one half width inside it.
        # Compared with the local width (a high percentile over a window along the trail, so a bite shorter than
        # the window does not lower it; natural width changes are slow), not only the median.
        w_local = np.full(len(pts), w)
        if regular.sum() >= 3:
            idx = np.nonzero(regular)[0]  # forks and widenings (already not regular) must not inflate it
            window = max(3, round(2 * self.bite_window_m / spacing) | 1)
            w_local[idx] = ndimage.percentile_filter(two_sided[idx], 80, size=window, mode="nearest")
            w_local = np.minimum(w_local, 1.15 * w)  # junctions, where arms part, are wider still
        narrow = regular & ((two_sided < self.narrow_ratio * w) | (two_sided < np.minimum(self.bite_ratio * w_local, w_local - _MIN_BITE_M)))
        regular &= ~narrow
        left_only = seen_left & ~seen_right & (d_left + d_right < 2.5 * w)
        right_only = seen_right & ~seen_left & (d_left + d_right < 2.5 * w)
        offset = np.full(len(pts), np.nan)
        offset[regular] = 0.5 * (d_left[regular] - d_right[regular])
        offset[left_only] = d_left[left_only] - w
        offset[right_only] = w - d_right[right_only]
        far_left = narrow & (d_left >= d_right)
        far_right = narrow & (d_left < d_right)
        offset[far_left] = d_left[far_left] - w_local[far_left]
        offset[far_right] = w_local[far_right] - d_right[far_right]
        use = np.isfinite(offset)
        if use.sum() < 4:
            return None
        centres = pts[use] + offset[use, None] * normals[use]
        sc = arc_length(centres)
        keep = np.concatenate([[True], np.diff(sc) > 1e-6])
        centres, sc = centres[keep], sc[keep]
        if len(centres) < 4 or sc[-1] < self.min_length_m:
            return None
        if self.outlier_m > 0:
            # Robust to holes and bites: measured centres beside a notch, a log end or an occluder's shadow are
            # displaced sideways over a short stretch. A stiff spline through all of them hardly follows such a
            # stretch; centres farther than outlier_m from it are dropped before the final fit.
            stiff, _ = splprep(centres.T, u=sc, k=3, s=len(centres) * (2.0 * self.outlier_m) ** 2, quiet=1)
            resid = np.linalg.norm(centres - np.column_stack(splev(sc, stiff)), axis=1)
            inlier = resid <= max(self.outlier_m, 2.5 * float(np.median(resid)))
            if inlier.sum() >= max(4, len(centres) // 2):
                centres = centres[inlier]
                sc = arc_length(centres)
                keep = np.concatenate([[True], np.diff(sc) > 1e-6])
                centres, sc = centres[keep], sc[keep]
        return centres, sc, w, measured, float((left_only | right_only)[use].mean())

    def fit(
        self, path: np.ndarray, region: np.ndarray, half_width_guess: float, half_width_prior: float | None = None
    ) -> tuple[np.ndarray, float, bool] | None:
        """Skeleton path (robot outwards) → smooth polyline from the robot's foot to the far end, or None.

        Step 4 and 5 of the module doc: probe the edges from a stiff spline of the skeleton path, fit the measured
        centres, extend the near end back to the robot. Returns (curve, half width, whether the half width was
        measured between two seen edges)."""
        path = _cut_near_kink(path)
        s = arc_length(path)
        keep = np.concatenate([[True], np.diff(s) > 1e-9])
        path, s = path[keep], s[keep]
        if s[-1] < self.min_length_m or len(path) < 4:
            return None
        res = self.grid.resolution_m
        # first guess: a stiff spline through the skeleton (skeleton cells wobble by a cell or two)
        tck, _ = splprep(path.T, u=s, k=3, s=len(path) * (2 * res) ** 2, quiet=1)
        found = self._centres(tck, float(s[-1]), region, half_width_guess, half_width_prior)
        if found is None:
            return None
        # Second pass: probe again along the normals of a spline through the measured centres. The skeleton's
        # normals are tilted where the skeleton bends (a wide trail cut by the edge of the view, a bite), and a
        # tilted probe measures the edges too far away.
        centres, sc, w, measured, one_edge = found
        if not self.second_pass or one_edge < _SECOND_PASS_ONE_EDGE:
            return self._finish(centres, sc, w, measured)
        tck2, _ = splprep(centres.T, u=sc, k=3, s=len(centres) * _REFIT_RMS_M**2, quiet=1)
        # (the first pass already reached towards the robot: no further extension)
        again = self._centres(tck2, float(sc[-1]), region, half_width_guess, half_width_prior)
        if again is not None:
            centres, sc, w, measured = again[:4]
        return self._finish(centres, sc, w, measured)

    def _finish(self, centres: np.ndarray, sc: np.ndarray, w: float, measured: bool):
        """Measured centres → the final smooth curve, extended back to the robot (step 5 of the module doc)."""
        res = self.grid.resolution_m
        # Smoothing budget: the squared residuals may add up to n * rms^2, i.e. an RMS error of spline_rms_m,
        # about the quantisation of the grid.
        tck, _ = splprep(centres.T, u=sc, k=3, s=len(centres) * self.spline_rms_m**2, quiet=1)
        step = 0.5 * res
        u = np.linspace(0.0, sc[-1], max(int(np.ceil(sc[-1] / step)) + 1, 4))
        curve = np.column_stack(splev(u, tck))

        near = curve[arc_length(curve) <= self.near_curvature_window_m]
        heading, kappa = _start_heading_curvature(near)
        kappa = float(np.clip(kappa, -self.max_abs_curvature, self.max_abs_curvature))
        behind = float(curve[0] @ np.array([np.cos(heading), np.sin(heading)]))  # > 0: robot behind the start
        if behind > 0.0 and self.max_extension_m > 0.0:
            length = min(behind * 1.2 + 0.1, self.max_extension_m)  # overshoot, then trim at the exact foot
            s_back = -np.arange(np.ceil(length / step), 0, -1) * step
            curve = np.vstack([_arc_points(curve[0], heading, kappa, s_back), curve])
        return trim_to_foot(curve), w, measured

    # -------------------------------------------------------------- entry point
    def __call__(
        self, mask: np.ndarray, goal_rel: np.ndarray | None = None, half_width_prior_m: float | None = None
    ) -> CenterlineResult:
        """``goal_rel`` (robot frame, m) picks the branch; ``half_width_prior_m`` (e.g. measured in an earlier
        frame) replaces the distance-transform guess where no two edges are seen in this image."""
        result = CenterlineResult.empty(self.num_points, self.max_branches)
        region = self.ground_region(mask)
        if region is None:
            return result
        paths, half_width_guess = self.skeleton_paths(region)
        if half_width_prior_m is not None and half_width_prior_m > 0:
            half_width_guess = float(half_width_prior_m)
        prior = float(half_width_prior_m) if half_width_prior_m is not None and half_width_prior_m > 0 else None
        fits = [f for f in (self.fit(p, region, half_width_guess, prior) for p in paths) if f is not None]
        if not fits:
            return result
        curves = [f[0] for f in fits]
        ends = np.array([c[-1] for c in curves])
        if goal_rel is not None and np.linalg.norm(goal_rel) > 1e-6:
            g = np.asarray(goal_rel, dtype=np.float64) / np.linalg.norm(goal_rel)
            score = ends @ g / np.maximum(np.linalg.norm(ends, axis=1), 1e-9)
            order = np.argsort(-score, kind="stable")
        else:
            order = np.arange(len(curves))  # already longest first
        for slot, k in enumerate(order):
            result.branches[slot] = resample_polyline(curves[k], self.num_points)
            result.branches_valid[slot] = True
        result.centerline = result.branches[0].copy()
        result.valid = True
        result.half_width_m = float(fits[order[0]][1])
        result.half_width_measured = bool(fits[order[0]][2])
        return result


# ---------------------------------------------------------------------------------------------------------------
# the transform
# ---------------------------------------------------------------------------------------------------------------
class TrailCenterline(Transform):
    """``trail_mask`` → ``centerline`` and fork ``centerline_branches`` in the robot frame (see the module doc).

    Keys read: ``trail_mask`` (bool ``[*B, H, W]``), ``goal_rel`` (``[*B, 2]``, optional: branch choice),
    ``camera_fresh`` (bool ``[*B, 1]``, optional: on a stale frame the previous result is reused).

    Keys written (``*B`` = batch dims of the env):

    ============================== ===================== ==========================================================
    key                            shape / dtype         meaning
    ============================== ===================== ==========================================================
    ``centerline``                 ``[*B, K, 2]`` f32    chosen branch, K points equally spaced in arc length from
                                                         the robot's foot on it to the far visible end (m)
    ``centerline_valid``           ``[*B, 1]`` bool      a trail was found
    ``centerline_branches``        ``[*B, N, K, 2]`` f32 candidate branches at forks; ``[0]`` is ``centerline``
    ``centerline_branches_valid``  ``[*B, N]`` bool      which slots hold a branch
    ``centerline_half_width``      ``[*B, 1]`` f32       trail half width (m): median of the two-edge measurements
                                                         along the chosen branch, 0 if none
    ``centerline_age``             ``[*B, 1]`` f32       control steps since the camera frame the centerline was
                                                         measured in (0 on a fresh frame)
    ============================== ===================== ==========================================================

    Parameters (default, unit: effect):

    * ``camera`` (None → ``parent.base_env.camera``): the :class:`CameraModel` the mask was rendered with.
    * ``num_points`` (20): K, points per centerline.
    * ``max_branches`` (3): N, branch slots kept at forks.
    * ``max_range_m`` (5.0 m): forward extent of the ground grid. At 160x120 an image row covers ~0.5 m of ground
      at 5 m (0.8 m at 6 m); beyond 5 m the measured centerline degrades to ~10 cm errors.
    * ``lateral_range_m`` (4.0 m): half the sideways extent of the ground grid.
    * ``resolution_m`` (0.04 m): ground-grid cell size. Smaller is more precise and slower (cost ~ 1/res²).
    * ``open_px`` (3 px) / ``close_px`` (5 px): image-space opening / closing kernel diameters, 0 disables.
    * ``ground_close_m`` (0.2 m): closing on the ground grid; bridges gaps in the trail up to about this size.
    * ``min_area_m2`` (0.2 m²): smaller trail pieces on the ground are noise.
    * ``min_branch_length_m`` (1.0 m): how far a fork arm must reach beyond the fork to count as a branch (shorter
      ones are skeleton spurs or trail-edge bumps).
    * ``min_length_m`` (0.5 m): shorter visible trails are not valid.
    * ``spline_rms_m`` (0.02 m): RMS distance the smoothing spline may keep from the skeleton.
    * ``max_extension_m`` (1.5 m): longest extrapolation of the near end back to the robot.
    * ``near_curvature_window_m`` (1.5 m) / ``max_abs_curvature`` (0.5 1/m): the extrapolation follows the
      curvature of the first ``near_curvature_window_m`` of the fit, clipped to ``max_abs_curvature``.
    * ``half_width_range_m`` (None): the known range of the trail's half width, m, as ``[low, high]``, or ``"map"``
      for the env's map family (``MapSpec.trail_width_m`` / 2, +-5 cm, read at every reset): a measured or guessed
      half width outside it is clipped into it, so the centres of one-edge probes (a wide trail, an edge out of
      view) sit at a plausible width. None: no prior.
    * ``narrow_ratio`` (0.7): a two-edge half width below this fraction of the one measured in earlier frames is
      taken for an occluder cutting the trail (a log, a trunk): the earlier width is used instead.
    * ``bite_window_m`` (0.75 m) / ``bite_ratio`` (0.9): a two-edge width below ``bite_ratio`` times the local
      width (80th percentile over +-``bite_window_m`` along the trail) is a bite or a notch: the centre is taken
      one local half width inside the farther edge.
    * ``second_pass`` (True): probe the edges a second time along the normals of a spline through the first
      pass's centres (the skeleton's normals are tilted where it bends: wide trails cut by the view, bites).
    * ``outlier_m`` (0.05 m): measured centres farther than this from a stiff spline through them (beside a bite,
      a notch or an occluder) are dropped before the final fit; 0 keeps them all.
    * ``width_smoothing`` (0.3): weight of a new two-edge half width in the running (exponential) average kept
      across frames, the prior for one-edge frames and for ``narrow_ratio``; 1 keeps only the last measurement.
    * ``reuse_stale`` (True): when ``camera_fresh`` is False, reuse the last result instead of recomputing it from
      the same (stale) mask; ``centerline_age`` counts those steps either way.

    The transform keeps per-env state, cleared on reset for the envs being reset: the last result and its age, and
    the running average of the half widths measured between two seen edges (the prior for frames where only one
    edge is in view, or where an occluder narrows the trail).
    Batched envs with leading dims are handled by looping over the envs.
    """

    def __init__(
        self,
        camera: CameraModel | None = None,
        *,
        reuse_stale: bool = True,
        width_smoothing: float = 0.3,
        mask_key: str = "trail_mask",
        goal_key: str = "goal_rel",
        camera_fresh_key: str = "camera_fresh",
        **extractor_kwargs,
    ):
        # Every other keyword (num_points ... max_abs_curvature, listed above) is a CenterlineExtractor parameter,
        # with its default there; building one now (with a default camera if none is given) validates them, so a
        # bad config, or an unknown name, fails at construction rather than at the first step.
        super().__init__(in_keys=[mask_key], out_keys=list(self.OUT_KEYS))
        if camera is not None and not isinstance(camera, CameraModel):
            raise ValueError(f"camera must be a CameraModel or None, got {type(camera).__name__}")
        # half_width_range_m="map": the trail width range of the env's map family (MapSpec.trail_width_m), read
        # from the base env at every reset: prior knowledge of the kind of trail, not of this world's trail.
        self._width_range_from_map = extractor_kwargs.get("half_width_range_m") == "map"
        if self._width_range_from_map:
            extractor_kwargs = {**extractor_kwargs, "half_width_range_m": None}
        probe = CenterlineExtractor(camera or CameraModel(), **extractor_kwargs)
        self._extractor_kwargs = dict(extractor_kwargs)
        self.num_points = probe.num_points
        self.max_branches = probe.max_branches
        self.reuse_stale = bool(reuse_stale)
        if not (isinstance(width_smoothing, (int, float)) and 0.0 < width_smoothing <= 1.0):
            raise ValueError(f"width_smoothing must be in (0, 1], got {width_smoothing!r}")
        self.width_smoothing = float(width_smoothing)
        self.mask_key, self.goal_key, self.camera_fresh_key = mask_key, goal_key, camera_fresh_key
        self._camera = camera
        self._extractor: CenterlineExtractor | None = None
        self._last: list[CenterlineResult | None] = []
        self._age: np.ndarray = np.zeros(0)
        self._width: np.ndarray = np.zeros(0)  # last half width measured between two seen edges, per env

    OUT_KEYS = CENTERLINE_KEYS

    @property
    def extractor(self) -> CenterlineExtractor:
        if self._extractor is None:
            camera = self._camera
            if camera is None:
                camera = base_env_attribute(self, "camera")
                if not isinstance(camera, CameraModel):
                    raise ValueError(
                        "camera: pass a CameraModel, or use TrailCenterline inside a TransformedEnv whose base env "
                        "has a `camera` attribute"
                    )
            self._extractor = CenterlineExtractor(camera, **self._extractor_kwargs)
        return self._extractor

    # -------------------------------------------------------------- processing
    def _process(self, td: TensorDictBase, reset: torch.Tensor | None) -> TensorDictBase:
        """``reset``: None for a step, else a flat bool mask of the envs being reset."""
        mask = td.get(self.mask_key)
        batch_shape = mask.shape[:-2]
        masks = mask.reshape(-1, *mask.shape[-2:]).cpu().numpy()
        n = masks.shape[0]
        if len(self._last) != n:
            self._last, self._age, self._width = [None] * n, np.zeros(n), np.zeros(n)
        goal = td.get(self.goal_key, None)
        goals = goal.reshape(n, -1).detach().cpu().numpy().astype(np.float64) if goal is not None else None
        fresh = td.get(self.camera_fresh_key, None)
        fresh = fresh.reshape(n, -1).any(-1).cpu().numpy() if fresh is not None else np.ones(n, bool)

        if reset is not None and self._width_range_from_map:
            spec = base_env_attribute(self, "map_spec")
            widths = getattr(spec, "trail_width_m", None)
            if widths is None:
                raise ValueError("half_width_range_m='map' needs a base env with a map_spec (ForestTrailEnv); pass "
                                 "[low, high] in metres instead")
            self.extractor.half_width_range_m = (0.5 * widths[0] - _WIDTH_MARGIN_M, 0.5 * widths[1] + _WIDTH_MARGIN_M)
        results = []
        for k in range(n):
            if reset is not None:
                if not reset[k]:
                    # not reset: TorchRL keeps this env's current values; leave its state alone
                    results.append(self._last[k] or CenterlineResult.empty(self.num_points, self.max_branches))
                    continue
                self._last[k], self._age[k], self._width[k] = None, 0.0, 0.0
            if reset is None and not fresh[k] and self.reuse_stale and self._last[k] is not None:
                self._age[k] += 1.0
            else:
                result = self.extractor(
                    masks[k], goals[k] if goals is not None else None, half_width_prior_m=self._width[k] or None
                )
                if result.half_width_measured:
                    # smoothed over frames (the "known trail width" of one-edge frames and of narrowing occluders)
                    w_old = self._width[k]
                    self._width[k] = result.half_width_m if w_old <= 0 else (
                        (1.0 - self.width_smoothing) * w_old + self.width_smoothing * result.half_width_m)
                self._last[k] = result
                self._age[k] = 0.0 if (fresh[k] or reset is not None) else self._age[k] + 1.0
            results.append(self._last[k])

        device = mask.device

        def stack(values, dtype):
            return torch.as_tensor(np.stack(values), dtype=dtype, device=device)

        td.set("centerline", stack([r.centerline for r in results], torch.float32).reshape(*batch_shape, -1, 2))
        td.set("centerline_valid", stack([[r.valid] for r in results], torch.bool).reshape(*batch_shape, 1))
        td.set(
            "centerline_branches",
            stack([r.branches for r in results], torch.float32).reshape(
                *batch_shape, self.max_branches, self.num_points, 2
            ),
        )
        td.set(
            "centerline_branches_valid",
            stack([r.branches_valid for r in results], torch.bool).reshape(*batch_shape, self.max_branches),
        )
        td.set(
            "centerline_half_width",
            stack([[r.half_width_m] for r in results], torch.float32).reshape(*batch_shape, 1),
        )
        td.set("centerline_age", torch.as_tensor(self._age, dtype=torch.float32, device=device).reshape(*batch_shape, 1))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._process(next_tensordict, reset=None)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict_reset.get(self.mask_key).shape[:-2]
        return self._process(tensordict_reset, reset=batch_reset_mask(tensordict, batch_shape))

    # -------------------------------------------------------------- specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.mask_key not in observation_spec.keys(True):
            raise KeyError(f"TrailCenterline needs '{self.mask_key}' in the observation spec (add TrailSegmentation)")
        b, dev = observation_spec.shape, observation_spec.device
        k, n = self.num_points, self.max_branches
        observation_spec["centerline"] = Unbounded(shape=(*b, k, 2), dtype=torch.float32, device=dev)
        observation_spec["centerline_valid"] = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=dev)
        observation_spec["centerline_branches"] = Unbounded(shape=(*b, n, k, 2), dtype=torch.float32, device=dev)
        observation_spec["centerline_branches_valid"] = Binary(n=n, shape=(*b, n), dtype=torch.bool, device=dev)
        observation_spec["centerline_half_width"] = Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev)
        observation_spec["centerline_age"] = Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev)
        return observation_spec


# ---------------------------------------------------------------------------------------------------------------
# synthetic masks (tests, benchmarks, dataset checks)
# ---------------------------------------------------------------------------------------------------------------
def render_trail_mask(camera: CameraModel, centerlines: list[np.ndarray], half_width_m: float) -> np.ndarray:
    """Bool mask (H, W) of flat-ground trails seen by ``camera``, exact to the pixel centre.

    Each trail is the ground polygon of half width ``half_width_m`` around a dense robot-frame polyline (n, 2); a
    pixel is trail when the ray through its centre meets the ground (:meth:`CameraModel.pixels_to_ground`) inside
    one of the polygons (``matplotlib.path.Path.contains_points``)."""
    from matplotlib.path import Path  # only this helper needs it

    h, w = camera.height_px, camera.width_px
    v, u = np.mgrid[0:h, 0:w]
    ground, valid = camera.pixels_to_ground(np.column_stack([u.ravel() + 0.5, v.ravel() + 0.5]))
    mask = np.zeros(h * w, bool)
    for line in centerlines:
        line = np.asarray(line, dtype=np.float64)
        tangent = np.gradient(line, axis=0)
        tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
        normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
        polygon = np.vstack([line + half_width_m * normal, (line - half_width_m * normal)[::-1]])
        mask |= Path(polygon, closed=False).contains_points(ground)
    return (mask & valid).reshape(h, w)


# ---------------------------------------------------------------------------------------------------------------
def _disk(diameter: int) -> np.ndarray | None:
    return None if diameter <= 1 else cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (diameter, diameter))


def _check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _check_positive(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")


def _check_non_negative(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
