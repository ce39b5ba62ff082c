"""Pinhole model of the robot's forward camera, shared by the simulator and the perception transforms.

Frames
------
* **Robot frame** (metres): origin on the ground under the chassis centre, ``x`` forward, ``y`` left, ``z`` up.
* **Camera frame** (OpenCV convention): ``z`` along the optical axis, ``x`` right, ``y`` down in the image.
* **Pixels**: ``u`` to the right, ``v`` down; pixel column ``j`` covers ``[j, j + 1)``, so its centre is ``j + 0.5``.

The simulator renders with exactly this model (:meth:`CameraModel.view_target_up` gives pybullet's eye/target/up),
so a point projected here lands on the pixel pybullet draws it in. The perception side uses
:meth:`CameraModel.pixels_to_ground` (flat-ground assumption) to turn trail pixels into metres in the robot frame.

Parameters:

| parameter | default | unit | effect |
|---|---|---|---|
| ``width_px`` / ``height_px`` | 160 / 120 | px | Image size. The paper's camera is 640 x 480; 160 x 120 keeps rendering fast enough to train on two cores. |
| ``fov_deg`` | 70 | ° | *Vertical* field of view (pybullet's convention), degrees. |
| ``mount_height_m`` | 0.45 | m | Height of the optical centre above the ground, metres (the 0.3 m chassis plus a small mast). |
| ``mount_forward_m`` | 0.2 | m | Forward offset of the optical centre from the chassis centre, metres. |
| ``pitch_deg`` | 20 | ° | Downward tilt of the optical axis, degrees: more shows the near trail, less shows further ahead. |
| ``near_m`` / ``far_m`` | 0.05 / 30 | m | Clipping planes for rendering, metres. |
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class CameraModel:
    width_px: int = 160
    height_px: int = 120
    fov_deg: float = 70.0
    mount_height_m: float = 0.45
    mount_forward_m: float = 0.2
    pitch_deg: float = 20.0
    near_m: float = 0.05
    far_m: float = 30.0

    def __post_init__(self):
        from tr_forest.validation import check_float, check_int

        check_int("width_px", self.width_px, 16, 1920)
        check_int("height_px", self.height_px, 16, 1080)
        for name in ("fov_deg", "mount_height_m", "mount_forward_m", "pitch_deg", "near_m", "far_m"):
            check_float(name, getattr(self, name))
        if not (16 <= self.width_px <= 1920 and 16 <= self.height_px <= 1080):
            raise ValueError(
                f"width_px/height_px must be within 16..1920 x 16..1080, got {self.width_px}x{self.height_px}"
            )
        if not 10.0 <= self.fov_deg <= 150.0:
            raise ValueError(f"fov_deg must be within [10, 150] degrees, got {self.fov_deg}")
        if not 0.05 <= self.mount_height_m <= 3.0:
            raise ValueError(f"mount_height_m must be within [0.05, 3] m, got {self.mount_height_m}")
        if not 0.0 <= self.pitch_deg < 89.0:
            raise ValueError(f"pitch_deg must be within [0, 89) degrees, got {self.pitch_deg}")
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"need 0 < near_m < far_m, got near_m={self.near_m}, far_m={self.far_m}")

    # ------------------------------------------------------------------ intrinsics
    @property
    def focal_px(self) -> float:
        """Focal length in pixels (square pixels: fx = fy)."""
        return 0.5 * self.height_px / np.tan(np.deg2rad(self.fov_deg) / 2.0)

    @property
    def principal_point(self) -> tuple[float, float]:
        return 0.5 * self.width_px, 0.5 * self.height_px

    # ------------------------------------------------------------------ extrinsics (robot frame)
    @property
    def position_robot(self) -> np.ndarray:
        """Optical centre in the robot frame."""
        return np.array([self.mount_forward_m, 0.0, self.mount_height_m])

    @property
    def rotation_robot_from_camera(self) -> np.ndarray:
        """3x3 matrix whose columns are the camera's x (right), y (down), z (optical axis) in the robot frame."""
        p = np.deg2rad(self.pitch_deg)
        s, c = np.sin(p), np.cos(p)
        x_cam = np.array([0.0, -1.0, 0.0])
        z_cam = np.array([c, 0.0, -s])
        y_cam = np.cross(z_cam, x_cam)
        return np.stack([x_cam, y_cam, z_cam], axis=1)

    # ------------------------------------------------------------------ projections
    def project(self, points_robot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project robot-frame points (..., 3) to pixels (..., 2). Returns (uv, in_front) where ``in_front``
        marks points with positive depth."""
        pts = np.asarray(points_robot, dtype=np.float64)
        rel = pts - self.position_robot
        cam = rel @ self.rotation_robot_from_camera  # (..., 3) in camera coordinates
        depth = cam[..., 2]
        in_front = depth > 1e-6
        safe = np.where(in_front, depth, 1.0)
        cx, cy = self.principal_point
        f = self.focal_px
        uv = np.stack([f * cam[..., 0] / safe + cx, f * cam[..., 1] / safe + cy], axis=-1)
        return uv, in_front

    def pixels_to_ground(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Intersect the rays through pixels (..., 2) with the flat ground z = 0.

        Returns (xy, valid): robot-frame ground points (..., 2) in metres, and a mask of rays that hit the ground
        within ``far_m`` (rays at or above the horizon do not)."""
        uv = np.asarray(uv, dtype=np.float64)
        cx, cy = self.principal_point
        f = self.focal_px
        rays_cam = np.stack([(uv[..., 0] - cx) / f, (uv[..., 1] - cy) / f, np.ones(uv.shape[:-1])], axis=-1)
        rays = rays_cam @ self.rotation_robot_from_camera.T
        down = rays[..., 2]
        valid = down < -1e-9
        t = np.where(valid, -self.mount_height_m / np.where(valid, down, -1.0), 0.0)
        pts = self.position_robot + t[..., None] * rays
        dist = np.linalg.norm(pts[..., :2] - self.position_robot[:2], axis=-1)
        valid &= dist <= self.far_m
        return pts[..., :2], valid

    def horizon_row(self) -> float:
        """Image row (v) of the horizon of the flat ground plane; rows below it see the ground."""
        cy = self.principal_point[1]
        return cy - self.focal_px * np.tan(np.deg2rad(self.pitch_deg))

    # ------------------------------------------------------------------ rendering (world frame)
    def view_target_up(self, base_position_world: np.ndarray, base_rotation_world: np.ndarray):
        """pybullet ``computeViewMatrix`` arguments for a robot at ``base_position_world`` (ground point under the
        chassis centre) with orientation ``base_rotation_world`` (3x3, robot frame to world)."""
        rot = np.asarray(base_rotation_world, dtype=np.float64)
        eye = np.asarray(base_position_world, dtype=np.float64) + rot @ self.position_robot
        cam_axes = rot @ self.rotation_robot_from_camera
        target = eye + cam_axes[:, 2]
        up = -cam_axes[:, 1]
        return eye, target, up

    @property
    def aspect(self) -> float:
        return self.width_px / self.height_px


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
