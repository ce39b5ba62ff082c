"""The trail seen so far, in the odometry frame: :class:`TrailMap`. Pure numpy and OpenCV, no TorchRL.

:class:`~tr_forest.trail.fork_decider.ForkDecider` keeps one per env. Each fresh camera frame's trail mask is warped onto
the flat ground (the same homography as :class:`~tr_forest.trail.camera.GroundGrid`) and every trail cell is counted
in a fixed grid centred on the odometry origin. It answers one question at a dead end: *which trail has been
seen that the robot has not driven?* At a junction whose two arms were never both resolved as branches of one
image (an arm leaving at a sharp angle, seen only at the border of the view, or cut short by the centerline's
reach), the arm the robot did not take was still seen as trail pixels, and the map keeps them.

Inputs, and only these: ``trail_mask`` (the segmenter's output, not the simulator's truth) and the odometry pose.

| parameter | default | unit | effect |
|---|---|---|---|
| ``camera`` | - | - | the camera model whose flat-ground homography maps mask pixels onto the ground. |
| ``resolution_m`` | 0.1 | m | cell size of the map (and of the robot-frame grid the mask is warped onto). |
| ``size_m`` | 100 | m | side of the square map, centred on the odometry origin; trail seen farther than half of it is not kept (a Map C route is about 25 m long). |
| ``max_range_m`` | 5.0 | m | how far ahead the mask is mapped (beyond it a pixel covers tens of centimetres of ground). |
| ``lateral_range_m`` | 4.0 | m | how far to each side the mask is mapped. |
"""

from __future__ import annotations

import numpy as np

from tr_forest import validation as V
from tr_forest.trail.camera import CameraModel, GroundGrid
from tr_forest.trail.geometry import move_points

__all__ = ["TrailMap"]


class TrailMap:
    """Counts, per odometry-frame cell, the fresh frames that saw it as trail (see the module doc)."""

    def __init__(self, camera: CameraModel, *, resolution_m: float = 0.1, size_m: float = 100.0,
                 max_range_m: float = 5.0, lateral_range_m: float = 4.0):
        self.resolution_m = float(V.check_float("resolution_m", resolution_m, 0, 1, low_open=True))
        size_m = V.check_float("size_m", size_m, 0, low_open=True)
        self.grid = GroundGrid(camera, max_range_m, lateral_range_m, self.resolution_m)
        self.cells_per_side = int(np.ceil(size_m / self.resolution_m))
        self.counts = np.zeros((self.cells_per_side, self.cells_per_side), np.uint8)

    def reset(self) -> None:
        self.counts[:] = 0

    def _index(self, xy: np.ndarray) -> np.ndarray:
        return np.floor(xy / self.resolution_m + self.cells_per_side / 2).astype(np.int64)

    def add(self, mask: np.ndarray, odom: np.ndarray) -> None:
        """Count the trail of one fresh frame (mask (H, W), odometry pose (3,)); each cell at most once."""
        ground = self.grid.warp(np.asarray(mask, dtype=np.uint8))
        ii, jj = np.nonzero(ground)
        if len(ii) == 0:
            return
        xy = move_points(self.grid.cells_to_xy(ii, jj), np.asarray(odom, np.float64), np.zeros(3))
        idx = self._index(xy)
        n = self.cells_per_side
        inside = ((idx >= 0) & (idx < n)).all(axis=1)
        flat = np.unique(idx[inside, 0] * n + idx[inside, 1])
        view = self.counts.reshape(-1)
        view[flat] = np.minimum(view[flat].astype(np.int64) + 1, 255).astype(np.uint8)

    def trail_cells(self, min_frames: int = 2) -> np.ndarray:
        """Odometry-frame centres (M, 2) of the cells seen as trail on at least ``min_frames`` frames (one frame
        of a noisy segmenter is not a trail)."""
        rows, cols = np.nonzero(self.counts >= min_frames)
        return (np.column_stack([rows, cols]) + 0.5 - self.cells_per_side / 2) * self.resolution_m
