"""The robot and its sensors in one pybullet client: skid-steer drive, wheel encoders and gyro (`Robot`), the
camera (`CameraSensor`) and the 2D LiDAR (`Lidar`). Each sensor reads the robot's pose and the `Scene`; none
steps the physics (`ForestSim` does).

Robot (the paper's platform): chassis 0.5 x 0.4 x 0.3 m overall (box 0.5 x 0.4 x 0.21 m over 9 cm ground clearance),
four 0.1 m-radius wheels, skid-steer: the (v, omega) command becomes left/right wheel velocity targets.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from tr_forest.envs.scene import Scene
from tr_forest.trail.camera import CameraModel

WHEEL_RADIUS_M = 0.1
WHEEL_WIDTH_M = 0.08
CHASSIS_HALF_EXTENTS = (0.25, 0.2, 0.105)
CHASSIS_CENTRE_HEIGHT_M = 0.09 + 0.105  # ground clearance + half box height, at rest on flat ground
WHEEL_OFFSETS = [(0.17, 0.24), (-0.17, 0.24), (0.17, -0.24), (-0.17, -0.24)]  # FL, RL, FR, RR (x, y)
TRACK_M = 0.48
WHEEL_JOINTS = [0, 1, 2, 3]


def _quat_to_matrix(q) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)


class Robot:
    """The chassis and four wheel motors (body ``body_id``); ``drive`` sets wheel targets from (v, omega)."""

    def __init__(self, client: int, wheel_force_n: float, track_scale: float, wheel_axle_friction: float):
        self._p = dict(physicsClientId=client)
        self.wheel_force_n, self.track_scale = float(wheel_force_n), float(track_scale)
        self.wheel_axle_friction = float(wheel_axle_friction)
        self.body_id = self._make_body()

    def _make_body(self) -> int:
        chassis_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=CHASSIS_HALF_EXTENTS, **self._p)
        chassis_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=CHASSIS_HALF_EXTENTS,
                                          rgbaColor=[0.85, 0.45, 0.1, 1], **self._p)
        wheel_orn = p.getQuaternionFromEuler([np.pi / 2, 0, 0])
        wheel_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=WHEEL_RADIUS_M, height=WHEEL_WIDTH_M,
                                           collisionFrameOrientation=wheel_orn, **self._p)
        wheel_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=WHEEL_RADIUS_M, length=WHEEL_WIDTH_M,
                                        visualFrameOrientation=wheel_orn, rgbaColor=[0.1, 0.1, 0.1, 1], **self._p)
        z_wheel = WHEEL_RADIUS_M - CHASSIS_CENTRE_HEIGHT_M
        robot = p.createMultiBody(
            baseMass=8.0, baseCollisionShapeIndex=chassis_col, baseVisualShapeIndex=chassis_vis,
            basePosition=[0, 0, CHASSIS_CENTRE_HEIGHT_M],
            linkMasses=[0.5] * 4, linkCollisionShapeIndices=[wheel_col] * 4, linkVisualShapeIndices=[wheel_vis] * 4,
            linkPositions=[[x, y, z_wheel] for x, y in WHEEL_OFFSETS], linkOrientations=[[0, 0, 0, 1]] * 4,
            linkInertialFramePositions=[[0, 0, 0]] * 4, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0] * 4, linkJointTypes=[p.JOINT_REVOLUTE] * 4, linkJointAxis=[[0, 1, 0]] * 4,
            **self._p,
        )
        for j in WHEEL_JOINTS:
            p.changeDynamics(robot, j, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0,
                             anisotropicFriction=[1.0, self.wheel_axle_friction, 1.0], **self._p)
            p.setJointMotorControl2(robot, j, p.VELOCITY_CONTROL, targetVelocity=0, force=0, **self._p)
        p.changeDynamics(robot, -1, lateralFriction=0.5, **self._p)
        return robot

    def place(self, pose_xy_yaw, ground_z: float) -> None:
        """Put the robot at rest just above the ground at (x, y, yaw), wheels still and motors off."""
        x, y, yaw = (float(v) for v in pose_xy_yaw)
        z = ground_z + CHASSIS_CENTRE_HEIGHT_M + 0.01
        p.resetBasePositionAndOrientation(self.body_id, [x, y, z], p.getQuaternionFromEuler([0, 0, yaw]), **self._p)
        p.resetBaseVelocity(self.body_id, [0, 0, 0], [0, 0, 0], **self._p)
        for j in WHEEL_JOINTS:
            p.resetJointState(self.body_id, j, 0.0, 0.0, **self._p)
        # The motors keep the last command of the previous episode unless told otherwise: send them what a fresh
        # robot has (zero target, no torque), so an episode never depends on the one before it.
        p.setJointMotorControlArray(self.body_id, WHEEL_JOINTS, p.VELOCITY_CONTROL, targetVelocities=[0.0] * 4,
                                    forces=[0.0] * 4, **self._p)

    def drive(self, v: float, omega: float) -> None:
        """Wheel velocity targets from the (v, omega) command, each motor limited to ``wheel_force_n``."""
        half_track = 0.5 * TRACK_M * self.track_scale
        w_left = (v - omega * half_track) / WHEEL_RADIUS_M
        w_right = (v + omega * half_track) / WHEEL_RADIUS_M
        targets = [w_left, w_left, w_right, w_right]
        p.setJointMotorControlArray(self.body_id, WHEEL_JOINTS, p.VELOCITY_CONTROL, targetVelocities=targets,
                                    forces=[self.wheel_force_n] * 4, **self._p)

    def base_state(self):
        """(ground point under the chassis centre (3,), rotation robot->world (3, 3), linear vel (3,), angular vel (3,)):
        the pose, and what the gyro measures."""
        pos, orn = p.getBasePositionAndOrientation(self.body_id, **self._p)
        lin, ang = p.getBaseVelocity(self.body_id, **self._p)
        rot = _quat_to_matrix(orn)
        ground = np.asarray(pos) - rot @ np.array([0.0, 0.0, CHASSIS_CENTRE_HEIGHT_M])
        return ground, rot, np.asarray(lin), np.asarray(ang)

    def wheel_speeds(self) -> np.ndarray:
        """Wheel angular velocities (rad/s), FL, RL, FR, RR: what the wheel encoders measure."""
        return np.array([s[1] for s in p.getJointStates(self.body_id, WHEEL_JOINTS, **self._p)])

    def contacts(self, body_ids: set[int]) -> set[int]:
        """Those of ``body_ids`` touching the robot now."""
        return {c[2] for c in p.getContactPoints(bodyA=self.body_id, **self._p) if c[2] in body_ids}


class CameraSensor:
    """The forward camera: pybullet's TinyRenderer image, the exact trail mask, and the lighting layer over it."""

    def __init__(self, client: int, camera: CameraModel):
        self._p = dict(physicsClientId=client)
        self.camera = camera
        cx, cy = camera.principal_point
        u, v = np.meshgrid(np.arange(camera.width_px) + 0.5, np.arange(camera.height_px) + 0.5)
        f = camera.focal_px
        self._pixel_rays = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], -1)  # camera frame, z = 1
        self._proj = p.computeProjectionMatrixFOV(camera.fov_deg, camera.aspect, camera.near_m, camera.far_m)
        self.last_segmentation = np.full((camera.height_px, camera.width_px), -1, dtype=np.int64)

    def render(self, scene: Scene, ground: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera image (H, W, 3) uint8 and the exact trail mask (H, W) bool from the segmentation buffer, for a
        robot whose ground point is ``ground`` and rotation robot->world ``rot``."""
        eye, target, up = self.camera.view_target_up(ground, rot)
        view = p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
        w, h = self.camera.width_px, self.camera.height_px
        _, _, rgba, depth, seg = p.getCameraImage(w, h, view, self._proj, renderer=p.ER_TINY_RENDERER,
                                                  **scene.light, **self._p)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
        seg = np.asarray(seg).reshape(h, w)
        self.last_segmentation = seg  # body ids per pixel (for the obstacle audit of tr_forest.envs.forest_env)
        # Segmentation values are objectUid + (linkIndex + 1) << 24; world bodies have no links.
        mask = np.isin(seg, scene.trail_ids)
        if scene.lighting.enabled:
            rgb = self._light_frame(scene, rgb, mask, np.asarray(depth, dtype=np.float64).reshape(h, w), seg, eye,
                                    rot, ground)
        return rgb, mask

    def _light_frame(self, scene: Scene, rgb, mask, depth_buffer, seg, eye, rot, ground) -> np.ndarray:
        """World points of every pixel from the depth buffer, then the lighting layer."""
        cam = self.camera
        near, far = cam.near_m, cam.far_m
        # TinyRenderer now and then leaves NaN in the depth of a few hundred pixels of a surface (seen on the
        # Map C ground): those pixels get no ground lighting (as the sky) instead of NaN, which turned them black.
        depth_ok = np.isfinite(depth_buffer)
        depth_buffer = np.where(depth_ok, depth_buffer, 1.0)
        z = far * near / (far - (far - near) * depth_buffer)  # linear depth along the optical axis
        axes = rot @ cam.rotation_robot_from_camera
        points = eye + (self._pixel_rays * z[..., None]) @ axes.T
        hit = (seg >= 0) & depth_ok
        terrain = scene.world.terrain
        ground_h = terrain.height(points[..., :2]) if terrain.amplitude else np.zeros(z.shape)
        return scene.lighting.apply(rgb, mask, points, hit, ground_h, ground[:2])


class Lidar:
    """A scanning LiDAR on the chassis: ``rays`` azimuths evenly over 360°, starting straight behind, each cast at
    every elevation of ``beams_deg`` (a multi-beam LiDAR; ``(0,)`` is a 2D scanner), projected to one 2D scan.

    With ``ground_clearance_m`` set, a return whose hit point lies less than that above the ground is the ground
    (a real multi-beam LiDAR's ground segmentation; here the simulator's terrain height, so an ideal one) and
    is dropped: the downward beams then see a rock below the scan plane, and no beam reads an uphill slope as an
    obstacle. Each azimuth reports the nearest remaining return's horizontal range (m) from the LiDAR origin, or
    ``max_range_m`` for none. ``last_hit_ids`` holds the body id behind each azimuth's range (-1: none).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``rays`` | 72 | - | azimuths over 360° (5° apart) |
    | ``max_range_m`` | 12 | m | range along each ray; no return reads as this |
    | ``height_m`` | 0.22 | m | height of the LiDAR origin above the chassis' ground point |
    | ``noise_std_m`` | 0.005 | m | Gaussian range noise on every return |
    | ``beams_deg`` | (0,) | deg | elevation of each beam (negative: down) |
    | ``ground_clearance_m`` | None | m | returns less than this above the ground are dropped; None keeps every return (a 2D scanner on flat ground) |
    """

    START_RADIUS_M = 0.34  # outside the chassis box, so rays never hit the robot itself

    def __init__(self, client: int, rays: int, max_range_m: float, height_m: float, noise_std_m: float,
                 beams_deg=(0.0,), ground_clearance_m: float | None = None):
        self._p = dict(physicsClientId=client)
        self.rays, self.max_range_m = int(rays), float(max_range_m)
        self.height_m, self.noise_std_m = float(height_m), float(noise_std_m)
        self.beams_rad = np.deg2rad(np.asarray(beams_deg, dtype=np.float64).reshape(-1))
        self.ground_clearance_m = None if ground_clearance_m is None else float(ground_clearance_m)
        self.angles_rad = -np.pi + np.arange(self.rays) * (2 * np.pi / self.rays)
        self.last_hit_ids = np.full(self.rays, -1, dtype=np.int64)

    def scan(self, ground: np.ndarray, rot: np.ndarray, rng=None, ground_height=None) -> np.ndarray:
        """Ranges (m) from the robot at ``ground``/``rot``; with ``rng``, Gaussian noise on every return.
        ``ground_height(xy [n, 2]) -> [n]`` is the ground's height, needed with ``ground_clearance_m``."""
        origin = ground + rot @ np.array([0.0, 0.0, self.height_m])
        az, el = np.meshgrid(self.angles_rad, self.beams_rad)  # [beams, rays]
        dirs_robot = np.stack([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)], -1).reshape(-1, 3)
        dirs = dirs_robot @ rot.T
        r0 = self.START_RADIUS_M
        starts, ends = origin + r0 * dirs, origin + self.max_range_m * dirs
        hits = p.rayTestBatch(starts.tolist(), ends.tolist(), **self._p)
        ids = np.array([h[0] for h in hits], dtype=np.int64)
        frac = np.array([h[2] if h[0] >= 0 else 1.0 for h in hits])
        if self.ground_clearance_m is not None:
            if ground_height is None:
                raise ValueError("Lidar.scan with ground_clearance_m needs ground_height")
            points = starts + frac[:, None] * (ends - starts)
            is_ground = (ids >= 0) & (points[:, 2] - ground_height(points[:, :2]) < self.ground_clearance_m)
            ids = np.where(is_ground, -1, ids)
            frac = np.where(is_ground, 1.0, frac)
        ranges = r0 + frac * (self.max_range_m - r0)
        hit = frac < 1.0
        ranges = np.where(hit, ranges * np.cos(np.broadcast_to(el, (len(self.beams_rad), self.rays)).reshape(-1)),
                          self.max_range_m)
        if rng is not None and self.noise_std_m > 0:
            ranges[hit] += rng.normal(0.0, self.noise_std_m, hit.sum())
        ranges, ids = ranges.reshape(len(self.beams_rad), self.rays), ids.reshape(len(self.beams_rad), self.rays)
        nearest = ranges.argmin(0)
        cols = np.arange(self.rays)
        self.last_hit_ids = ids[nearest, cols]
        return np.clip(ranges[nearest, cols], 0.0, self.max_range_m)
