"""Trail mask → centerline in the robot frame, one image at a time: :class:`CenterlineExtractor`, its parameters
:class:`CenterlineExtractorParams`.

Pure numpy, no TorchRL: `tr_forest.transforms.TrailCenterline` runs it on every camera frame. One module because
the six steps below share one ground grid, its kernels and the tuned constants, and a reader follows one image
through them top to bottom; the polyline helpers it shares with others are in ``tr_forest.trail.geometry``.

Pipeline, one image at a time (numpy, OpenCV, scikit-image, scipy):

1. **Denoise** the mask in the image: morphological opening (removes salt) then closing (fills pepper and thin
   occluders such as roots and branches), OpenCV.
2. **Bird's-eye view.** Warp the mask onto a metric ground grid in the robot frame through the flat-ground
   homography of :class:`~tr_forest.trail.camera.CameraModel` (``cv2.warpPerspective``). The geometry is taken *here*,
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
6. **Branch choice**: the branch whose far end points most nearly along ``goal_rel`` (largest
   :func:`~tr_forest.trail.branch_score.goal_cosine` of robot → branch end and robot → goal) becomes
   ``centerline``; with no goal (zero vector) the longest one does.

Output convention: metres, robot frame (x forward, y left). Point 0 is the foot of the robot on the centerline (its
distance to the robot is the lateral offset), the last point is the far end of the visible trail. With no trail
``centerline_valid`` is False and the points are all 0: never NaN.

Accuracy (tests/test_centerline.py, 160x120 camera): lateral error < 5 cm along straight trails and R = 5 m arcs,
curvature within 10 %. Known limits, all from the mask alone: the flat-ground assumption (map B's slopes), wide
trails whose edges stay out of view near the robot (only extrapolated there), occluders that cut the visible trail
(their boundary looks like a trail edge), and a trail seen along one edge only (its width is a guess).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage
from scipy.interpolate import splev, splprep
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from skimage.morphology import skeletonize

from tr_forest import validation as V
from tr_forest.trail.branch_score import goal_cosine
from tr_forest.trail.camera import CameraModel, GroundGrid
from tr_forest.trail.geometry import (
    arc_length,
    resample_polyline,
    trim_to_foot,
)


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


@dataclass(frozen=True)
class CenterlineExtractorParams:
    """The parameters of :class:`CenterlineExtractor` (the steps of the module doc), checked on construction
    (``ValueError`` naming the parameter). Frozen: ``dataclasses.replace`` (or
    ``CenterlineExtractor(camera, params, num_points=30)``) gives a changed copy, checked again.
    :class:`~tr_forest.transforms.centerline.TrailCenterline` passes its other keyword arguments here.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``num_points`` | 20 | - | K, points per centerline. |
    | ``max_branches`` | 3 | - | N, branch slots kept at forks. |
    | ``max_range_m`` | 5.0 | m | forward extent of the ground grid. At 160x120 an image row covers ~0.5 m of ground at 5 m (0.8 m at 6 m); beyond 5 m the measured centerline degrades to ~10 cm errors. |
    | ``lateral_range_m`` | 4.0 | m | half the sideways extent of the ground grid. |
    | ``resolution_m`` | 0.04 | m | ground-grid cell size. Smaller is more precise and slower (cost ~ 1/res²); at least 10 cells along each side of the grid. |
    | ``open_px`` / ``close_px`` | 3 / 5 | px | image-space opening / closing kernel diameters, 0 disables. |
    | ``ground_close_m`` | 0.2 | m | closing on the ground grid; bridges gaps in the trail up to about this size. |
    | ``min_area_m2`` | 0.2 | m² | smaller trail pieces on the ground are noise. |
    | ``min_branch_length_m`` | 1.0 | m | how far a fork arm must reach beyond the fork to count as a branch (shorter ones are skeleton spurs or trail-edge bumps). |
    | ``min_length_m`` | 0.5 | m | shorter visible trails are not valid. |
    | ``spline_rms_m`` | 0.02 | m | RMS distance the smoothing spline may keep from the skeleton. |
    | ``max_extension_m`` | 1.5 | m | longest extrapolation of the near end back to the robot. |
    | ``near_curvature_window_m`` / ``max_abs_curvature`` | 1.5 / 0.5 | m / 1/m | the extrapolation follows the curvature of the first ``near_curvature_window_m`` of the fit, clipped to ``max_abs_curvature``. |
    | ``narrow_ratio`` | 0.7 | - | a two-edge half width below this fraction of the one measured in earlier frames is taken for an occluder cutting the trail (a log, a trunk): the earlier width is used instead. |
    | ``outlier_m`` | 0.05 | m | measured centres farther than this from a stiff spline through them (beside a bite, a notch or an occluder) are dropped before the final fit; 0 keeps them all. |
    | ``bite_window_m`` / ``bite_ratio`` | 0.75 / 0.9 | m / - | a two-edge width below ``bite_ratio`` times the local width (80th percentile over +-``bite_window_m`` along the trail) is a bite or a notch: the centre is taken one local half width inside the farther edge. |
    | ``second_pass`` | True | - | probe the edges a second time along the normals of a spline through the first pass's centres (the skeleton's normals are tilted where it bends: wide trails cut by the view, bites). |
    | ``half_width_range_m`` | None | m | the known range of the trail's half width as ``[low, high]`` (0 < low <= high <= 5): a measured or guessed half width outside it is clipped into it, so the centres of one-edge probes (a wide trail, an edge out of view) sit at a plausible width. None: no prior. |
    """

    num_points: int = 20
    max_branches: int = 3
    max_range_m: float = 5.0
    lateral_range_m: float = 4.0
    resolution_m: float = 0.04
    open_px: int = 3
    close_px: int = 5
    ground_close_m: float = 0.2
    min_area_m2: float = 0.2
    min_branch_length_m: float = 1.0
    min_length_m: float = 0.5
    spline_rms_m: float = 0.02
    max_extension_m: float = 1.5
    near_curvature_window_m: float = 1.5
    max_abs_curvature: float = 0.5
    narrow_ratio: float = 0.7
    outlier_m: float = 0.05
    bite_window_m: float = 0.75
    bite_ratio: float = 0.9
    second_pass: bool = True
    half_width_range_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        V.check_int("num_points", self.num_points, low=2)
        object.__setattr__(self, "half_width_range_m", V.check_interval(
            "half_width_range_m", self.half_width_range_m, 0, 5, low_open=True, allow_none=True))
        V.check_int("max_branches", self.max_branches, low=1)
        V.check_int("open_px", self.open_px, low=0)
        V.check_int("close_px", self.close_px, low=0)
        self._check_grid()
        for name in _NON_NEGATIVE_PARAMS:
            V.check_float(name, getattr(self, name), 0.0)
        V.check_float("near_curvature_window_m", self.near_curvature_window_m, 0.0, low_open=True)
        V.canonical_fields(self)

    def _check_grid(self) -> None:
        V.check_float("max_range_m", self.max_range_m, 0.0, low_open=True)
        V.check_float("lateral_range_m", self.lateral_range_m, 0.0, low_open=True)
        V.check_float("resolution_m", self.resolution_m, 0.0, low_open=True)
        if self.resolution_m > min(self.max_range_m, self.lateral_range_m) / 10:
            raise V.ConfigError(
                f"resolution_m={self.resolution_m} is too coarse for max_range_m={self.max_range_m} and "
                f"lateral_range_m={self.lateral_range_m}: need at least 10 cells along each side"
            )


# the fields of CenterlineExtractorParams that must be finite numbers >= 0
_NON_NEGATIVE_PARAMS = (
    "ground_close_m", "min_area_m2", "min_branch_length_m", "min_length_m", "spline_rms_m", "max_extension_m",
    "max_abs_curvature", "narrow_ratio", "outlier_m", "bite_window_m", "bite_ratio",
)


class CenterlineExtractor:
    """Mask → centerline and fork branches, for one image: ``CenterlineExtractor(camera)(mask, goal_rel)``.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``camera`` | (required) | - | the :class:`~tr_forest.trail.camera.CameraModel` the mask was rendered with (its flat-ground homography). |
    | ``params`` | None → ``CenterlineExtractorParams()`` | - | the extractor's parameters (:class:`CenterlineExtractorParams`, whose table documents each one). |
    | ``**overrides`` | - | - | fields of ``params`` to replace, by name (``CenterlineExtractor(camera, **yaml_block)``); an unknown name is a ``ValueError`` listing the allowed ones. |

    ``extractor.params`` is the :class:`CenterlineExtractorParams` it runs with; ``grid`` its ground grid.
    """

    def __init__(self, camera: CameraModel, params: CenterlineExtractorParams | None = None, **overrides):
        self.params = p = V.with_overrides(CenterlineExtractorParams, params, overrides, "CenterlineExtractor")
        self.camera = camera
        self.grid = GroundGrid(camera, p.max_range_m, p.lateral_range_m, p.resolution_m)
        self.open_kernel = _disk(p.open_px)
        self.close_kernel = _disk(p.close_px)
        self.ground_close_kernel = _disk(2 * round((p.ground_close_m / p.resolution_m - 1) / 2) + 1)
        self.min_cells = p.min_area_m2 / p.resolution_m**2
        self._probe_steps = int(np.ceil(_MAX_PROBE_M / (0.5 * p.resolution_m)))

    @property
    def half_width_range_m(self) -> tuple[float, float] | None:
        """``params.half_width_range_m``. Settable (checked): ``TrailCenterline(half_width_range_m="map")`` sets
        the map family's range at every reset; nothing else of the extractor is derived from it."""
        return self.params.half_width_range_m

    @half_width_range_m.setter
    def half_width_range_m(self, value: tuple[float, float] | None) -> None:
        self.params = dataclasses.replace(self.params, half_width_range_m=value)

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
        skel, half_width = self._skeleton(region)
        if skel is None:
            return [], 0.0
        ii, jj = np.nonzero(skel)
        if len(ii) < 3:
            return [], half_width
        graph = _skeleton_graph(skel, ii, jj, self.grid.resolution_m)
        return self._branch_paths(graph, self.grid.cells_to_xy(ii, jj)), half_width

    def _skeleton(self, region: np.ndarray) -> tuple[np.ndarray | None, float]:
        """The region's skeleton, trimmed near the edge of the view (None if empty), and the rough half width."""
        res = self.grid.resolution_m
        # Distance to the nearest *seen* non-trail cell: unseen cells count as trail here, so the near end, cut by
        # the bottom of the image, does not look narrower than it is.
        free = (region | ~self.grid.visible).astype(np.uint8)
        edge_m = cv2.distanceTransform(free, cv2.DIST_L2, 5) * res
        skel = skeletonize(region)
        if not skel.any():
            return None, 0.0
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
            if trimmed.sum() * res >= self.params.min_length_m:
                skel = trimmed
                break
        return skel, half_width

    def _branch_paths(self, graph, xy: np.ndarray) -> list[np.ndarray]:
        """Branches of the skeleton graph (cells at ``xy``): shortest paths from the cell nearest the robot, to
        the leaves farthest first, each kept if its own part is at least ``min_branch_length_m`` long."""
        n, res = len(xy), self.grid.resolution_m
        # start from the robot's nearest cell of a skeleton piece long enough to be trail, not a trimmed remnant
        _, piece = connected_components(graph, directed=False)
        long_enough = np.bincount(piece)[piece] * res >= self.params.min_length_m
        if not long_enough.any():
            return []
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
            if paths and dist[leaf] - dist[node] < self.params.min_branch_length_m:
                continue
            on_branch[own] = True
            paths.append(xy[_path_to_root(pred, int(leaf))[::-1]])
            if len(paths) == self.params.max_branches:
                break
        return paths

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
        measured centres, their arc lengths, the half width, whether it was measured and the fraction of the
        centres taken from one seen edge: (centres, sc, w, measured, one_edge), or None."""
        probe = self._probe_points(tck, length, region, near_probe_m)
        if probe is None:
            return None
        pts, normals = probe
        d_left, seen_left = self._probe(region, pts, normals)
        d_right, seen_right = self._probe(region, pts, -normals)
        both = seen_left & seen_right
        two_sided = 0.5 * (d_left + d_right)
        w, measured = self._half_width(two_sided, both, half_width_guess, half_width_prior)
        if w <= 0.0:
            return None
        offset, one_edge = self._centre_offsets(d_left, d_right, seen_left, seen_right, w)
        use = np.isfinite(offset)
        if use.sum() < 4:
            return None
        centres, sc = _distinct(pts[use] + offset[use, None] * normals[use])
        if len(centres) < 4 or sc[-1] < self.params.min_length_m:
            return None
        if self.params.outlier_m > 0:
            centres, sc = self._drop_outliers(centres, sc)
        return centres, sc, w, measured, float(one_edge[use].mean())

    def _probe_points(self, tck, length: float, region: np.ndarray, near_probe_m: float):
        """Points every two grid cells along the spline ``tck`` (straight on for ``near_probe_m`` before its start)
        that lie in the region, and their left normals: (points, normals), or None if fewer than 4."""
        res = self.grid.resolution_m
        u = np.arange(-near_probe_m, length + 1e-9, 2 * res)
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
        return None if len(pts) < 4 else (pts, normals)

    def _half_width(self, two_sided: np.ndarray, both: np.ndarray, half_width_guess: float,
                    half_width_prior: float | None) -> tuple[float, bool]:
        """The half width of this branch (median of the two-edge measurements ``two_sided`` where ``both`` edges
        were seen, else the guess) and whether it was measured."""
        measured = both.sum() >= 3
        w = float(np.median(two_sided[both])) if measured else half_width_guess
        if measured and half_width_prior is not None and w < self.params.narrow_ratio * half_width_prior:
            # Much narrower than the trail was measured in earlier frames: an occluder (a log, a trunk, a rock)
            # cuts the region and its boundary looks like a trail edge. Keep the earlier width.
            w, measured = half_width_prior, False
        if self.params.half_width_range_m is not None:
            # The trail's known width range: a measured or guessed half width outside it is wrong (two "edges"
            # that are not the trail's, a widening, a junction); the one-edge centres then sit at a plausible width.
            w = float(np.clip(w, *self.params.half_width_range_m))
        return w, measured

    def _centre_offsets(self, d_left: np.ndarray, d_right: np.ndarray, seen_left: np.ndarray,
                        seen_right: np.ndarray, w: float) -> tuple[np.ndarray, np.ndarray]:
        """The centre's offset along the left normal at each probe point (NaN where none is taken) from the edge
        distances ``d_left`` / ``d_right`` and whether each edge was seen, and where it came from one seen edge."""
        p = self.params
        both = seen_left & seen_right
        two_sided = 0.5 * (d_left + d_right)
        # Consistency with the width: where the edges are farther apart than 1.5 half widths from the centre (a
        # fork, a widening) the midpoint is not the trail's centre. With one seen edge, the trail goes on at least
        # to where the other side leaves the view; if that makes it much wider than 2 w, the region there is not
        # this trail (a wide patch whose other edges are out of view) and the point is not used either.
        regular = both & (two_sided < 1.5 * w)
        # Much narrower than the trail here: one of the two "edges" is a bite out of the trail or the boundary of an
        # occluder (a log, a rock, a trunk's shadow in the view). Both only ever make the trail look narrower, so
        # the farther edge is the real one: the centre is one half width inside it.
        w_local = self._local_width(two_sided, regular, w)
        narrow = regular & ((two_sided < p.narrow_ratio * w) | (two_sided < np.minimum(p.bite_ratio * w_local, w_local - _MIN_BITE_M)))
        regular &= ~narrow
        left_only = seen_left & ~seen_right & (d_left + d_right < 2.5 * w)
        right_only = seen_right & ~seen_left & (d_left + d_right < 2.5 * w)
        offset = np.full(len(d_left), np.nan)
        offset[regular] = 0.5 * (d_left[regular] - d_right[regular])
        offset[left_only] = d_left[left_only] - w
        offset[right_only] = w - d_right[right_only]
        far_left = narrow & (d_left >= d_right)
        far_right = narrow & (d_left < d_right)
        offset[far_left] = d_left[far_left] - w_local[far_left]
        offset[far_right] = w_local[far_right] - d_right[far_right]
        return offset, left_only | right_only

    def _local_width(self, two_sided: np.ndarray, regular: np.ndarray, w: float) -> np.ndarray:
        """The local half width at each probe point: a high percentile of the regular two-edge widths over a window
        along the trail, so a bite shorter than the window does not lower it (natural width changes are slow);
        ``w`` where fewer than 3 are regular."""
        w_local = np.full(len(two_sided), w)
        if regular.sum() >= 3:
            idx = np.nonzero(regular)[0]  # forks and widenings (already not regular) must not inflate it
            window = max(3, round(2 * self.params.bite_window_m / (2 * self.grid.resolution_m)) | 1)
            w_local[idx] = ndimage.percentile_filter(two_sided[idx], 80, size=window, mode="nearest")
            w_local = np.minimum(w_local, 1.15 * w)  # junctions, where arms part, are wider still
        return w_local

    def _drop_outliers(self, centres: np.ndarray, sc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Robust to holes and bites: measured centres beside a notch, a log end or an occluder's shadow are
        displaced sideways over a short stretch. A stiff spline through all of them hardly follows such a stretch;
        centres farther than ``outlier_m`` from it are dropped before the final fit (unless that drops most)."""
        outlier_m = self.params.outlier_m
        stiff, _ = splprep(centres.T, u=sc, k=3, s=len(centres) * (2.0 * outlier_m) ** 2, quiet=1)
        resid = np.linalg.norm(centres - np.column_stack(splev(sc, stiff)), axis=1)
        inlier = resid <= max(outlier_m, 2.5 * float(np.median(resid)))
        if inlier.sum() >= max(4, len(centres) // 2):
            return _distinct(centres[inlier])
        return centres, sc

    def fit(
        self, path: np.ndarray, region: np.ndarray, half_width_guess: float, half_width_prior: float | None = None
    ) -> tuple[np.ndarray, float, bool] | None:
        """Skeleton path (robot outwards) → smooth polyline from the robot's foot to the far end, or None.

        Step 4 and 5 of the module doc: probe the edges from a stiff spline of the skeleton path, fit the measured
        centres, extend the near end back to the robot. Returns (curve, half width, whether the half width was
        measured between two seen edges)."""
        path, s = _distinct(_cut_near_kink(path), 1e-9)
        if s[-1] < self.params.min_length_m or len(path) < 4:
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
        if not self.params.second_pass or one_edge < _SECOND_PASS_ONE_EDGE:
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
        tck, _ = splprep(centres.T, u=sc, k=3, s=len(centres) * self.params.spline_rms_m**2, quiet=1)
        step = 0.5 * res
        u = np.linspace(0.0, sc[-1], max(int(np.ceil(sc[-1] / step)) + 1, 4))
        curve = np.column_stack(splev(u, tck))

        near = curve[arc_length(curve) <= self.params.near_curvature_window_m]
        heading, kappa = _start_heading_curvature(near)
        kappa = float(np.clip(kappa, -self.params.max_abs_curvature, self.params.max_abs_curvature))
        behind = float(curve[0] @ np.array([np.cos(heading), np.sin(heading)]))  # > 0: robot behind the start
        if behind > 0.0 and self.params.max_extension_m > 0.0:
            length = min(behind * 1.2 + 0.1, self.params.max_extension_m)  # overshoot, then trim at the exact foot
            s_back = -np.arange(np.ceil(length / step), 0, -1) * step
            curve = np.vstack([_arc_points(curve[0], heading, kappa, s_back), curve])
        return trim_to_foot(curve), w, measured

    # -------------------------------------------------------------- entry point
    def __call__(
        self, mask: np.ndarray, goal_rel: np.ndarray | None = None, half_width_prior_m: float | None = None
    ) -> CenterlineResult:
        """``goal_rel`` (robot frame, m) picks the branch; ``half_width_prior_m`` (e.g. measured in an earlier
        frame) replaces the distance-transform guess where no two edges are seen in this image."""
        result = CenterlineResult.empty(self.params.num_points, self.params.max_branches)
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
            score = np.array([goal_cosine(end, g) for end in ends])
            order = np.argsort(-score, kind="stable")
        else:
            order = np.arange(len(curves))  # already longest first
        for slot, k in enumerate(order):
            result.branches[slot] = resample_polyline(curves[k], self.params.num_points)
            result.branches_valid[slot] = True
        result.centerline = result.branches[0].copy()
        result.valid = True
        result.half_width_m = float(fits[order[0]][1])
        result.half_width_measured = bool(fits[order[0]][2])
        return result


def _distinct(points: np.ndarray, min_step: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """``points`` without those less than ``min_step`` (arc length) after the previous one, and their arc lengths."""
    s = arc_length(points)
    keep = np.concatenate([[True], np.diff(s) > min_step])
    return points[keep], s[keep]


def _path_to_root(pred: np.ndarray, node: int) -> np.ndarray:
    """Node indices from ``node`` back to the root of the shortest-path tree ``pred`` (negative at the root)."""
    path = []
    while node >= 0:
        path.append(node)
        node = int(pred[node])
    return np.asarray(path)


def _skeleton_graph(skel: np.ndarray, ii: np.ndarray, jj: np.ndarray, res: float):
    """The 8-neighbour graph (CSR, edges weighted by their length in m) of the skeleton cells ``(ii, jj)``."""
    n = len(ii)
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
    return coo_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    ).tocsr()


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


def _disk(diameter: int) -> np.ndarray | None:
    return None if diameter <= 1 else cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (diameter, diameter))
