"""What the robot touched, and whether its sensors showed it before: the contact record of an episode.

`ObstacleAudit` is fed by `ForestTrailEnv` at every step: the robot's true position, the obstacle bodies behind
the LiDAR's returns (`Lidar.last_hit_ids`) and, on fresh camera frames, the obstacle bodies that cover trail
pixels in the camera image (`trail_obstacles_in_view`). At each contact onset it writes a `ContactEvent`:
the body's kind, where it was, the robot's speed, and for each sensor the largest distance the robot drove
between a sighting and the contact (within ``lookback_s``): "shown 1.5 m before" is that distance >= 1.5 m.

What "showed" means, per sensor:

* **lidar**: at least one LiDAR azimuth reported its range from this body;
* **camera**: the body covers at least ``min_pixels`` pixels of the trail region of the camera frame (pixels
  between the leftmost and rightmost trail pixels of their image row): the hole a perfect trail mask shows
  there. Whether a learned mask shows the same hole is the segmenter's IoU, measured elsewhere.

The path check (did the centerline or Pure Pursuit's path pass within the robot's half-width of the body) needs
the policy's keys, so it is made from the rollout afterwards (`tr_forest.evaluation.episodes.contact_path_checks`).
Pure numpy; no TorchRL.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from tr_forest.envs.scene import Obstacle


@dataclass
class ContactEvent:
    step: int  # control step of the onset (1 = after the first action)
    body: int
    kind: str  # one of tr_forest.envs.scene.OBSTACLE_KINDS
    obstacle_xy: tuple[float, float]  # the footprint's centre (m, world frame)
    robot_xy: tuple[float, float]
    speed_mps: float  # the robot's forward speed at the onset
    lidar_shown_m: float | None  # largest distance driven since the LiDAR saw the body (None: not seen)
    camera_shown_m: float | None  # the same for the camera's view of it over the trail

    def shown_m(self) -> float | None:
        """The larger of the sensors' distances (None: no sensor showed the body)."""
        seen = [d for d in (self.lidar_shown_m, self.camera_shown_m) if d is not None]
        return max(seen) if seen else None

    def to_json(self) -> dict:
        return asdict(self)


def trail_obstacles_in_view(segmentation: np.ndarray, trail_mask: np.ndarray, obstacle_ids, min_pixels: int) -> set[int]:
    """Obstacle bodies covering at least ``min_pixels`` pixels of the trail region of one frame.
    ``segmentation`` (H, W) body ids per pixel (pybullet's buffer, -1 for none), ``trail_mask`` (H, W) bool."""
    if not obstacle_ids:
        return set()
    cols = np.arange(trail_mask.shape[1])
    any_trail = trail_mask.any(1)
    left = np.where(any_trail, np.argmax(trail_mask, 1), trail_mask.shape[1])
    right = np.where(any_trail, trail_mask.shape[1] - 1 - np.argmax(trail_mask[:, ::-1], 1), -1)
    inside = (cols[None, :] > left[:, None]) & (cols[None, :] < right[:, None]) & ~trail_mask
    ids, counts = np.unique(segmentation[inside], return_counts=True)
    return {int(i) for i, n in zip(ids, counts) if n >= min_pixels and int(i) in obstacle_ids}


class ObstacleAudit:
    """The contact record of one episode (see the module docstring).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``lookback_s`` | 5.0 | s | how far back a sighting counts (at 0.8 m/s: 4 m of driving) |
    | ``min_pixels`` | 12 | px | camera: trail-region pixels a body must cover to count as shown (0.06 % of 160x120) |
    """

    def __init__(self, control_dt_s: float, lookback_s: float = 5.0, min_pixels: int = 12):
        self.lookback_steps = max(1, int(round(lookback_s / control_dt_s)))
        self.min_pixels = int(min_pixels)
        self.reset()

    def reset(self) -> None:
        self.events: list[ContactEvent] = []
        self._path_m: list[float] = []  # distance driven up to each step
        self._xy: np.ndarray | None = None
        self._lidar: list[set[int]] = []
        self._camera: list[set[int]] = []

    def observe(self, xy: np.ndarray, lidar_ids: np.ndarray, camera_ids: set[int] | None) -> None:
        """One step's sightings; ``camera_ids`` None when the frame is not fresh (the last one still holds)."""
        step_m = 0.0 if self._xy is None else float(np.linalg.norm(xy - self._xy))
        self._path_m.append((self._path_m[-1] if self._path_m else 0.0) + step_m)
        self._xy = np.asarray(xy, dtype=np.float64).copy()
        self._lidar.append({int(i) for i in np.unique(lidar_ids) if i >= 0})
        self._camera.append(camera_ids if camera_ids is not None else (self._camera[-1] if self._camera else set()))

    def _shown_m(self, sightings: list[set[int]], body: int) -> float | None:
        now = len(self._path_m) - 1  # this step's sightings come after the onset: not counted
        for k in range(max(0, now - self.lookback_steps), now):  # oldest first: the largest distance
            if body in sightings[k]:
                return self._path_m[now] - self._path_m[k]
        return None

    def contact(self, step: int, body: int, obstacle: Obstacle | None, robot_xy: np.ndarray, speed_mps: float) -> None:
        """A contact onset with ``body`` at this step (after this step's ``observe``)."""
        centre = (0.5 * (np.asarray(obstacle.a) + np.asarray(obstacle.b))) if obstacle else np.full(2, np.nan)
        self.events.append(ContactEvent(
            step=int(step), body=int(body), kind=obstacle.kind if obstacle else "unknown",
            obstacle_xy=(round(float(centre[0]), 3), round(float(centre[1]), 3)),
            robot_xy=(round(float(robot_xy[0]), 3), round(float(robot_xy[1]), 3)), speed_mps=round(float(speed_mps), 3),
            lidar_shown_m=self._shown_m(self._lidar, body), camera_shown_m=self._shown_m(self._camera, body),
        ))
