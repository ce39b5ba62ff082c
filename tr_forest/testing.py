"""Fixtures for tests, benchmarks and dataset checks: synthetic trail masks drawn exactly by the camera model."""

from __future__ import annotations

import numpy as np

from tr_forest.trail.camera import CameraModel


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
