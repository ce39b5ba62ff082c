"""`TrailFeatures`: centerline + odometry + LiDAR + goal → trail geometry features and the policy's ``observation``."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded

from tr_forest.trail.geometry import arc_length, nearest_on_polyline, path_curvature
from tr_forest.transforms._common import PerceptionTransform, base_env_attribute

__all__ = ["TrailFeatures", "trail_geometry"]


def trail_geometry(
    centerline: np.ndarray, lookahead_m: Sequence[float], curvature_window_m: float
) -> tuple[float, float, float, np.ndarray]:
    """Geometry of a robot-frame centerline (K, 2) relative to the robot at the origin, heading +x.

    Returns ``(heading_error, lateral_offset, distance, curvatures)``:

    * ``distance`` (m): min over the polyline of the distance to the robot (paper eq. 3);
    * ``heading_error`` (rad): robot heading minus the trail tangent angle psi at that closest point, in [-pi, pi]
      (the same convention as ``("privileged", "heading_error")``);
    * ``lateral_offset`` (m): signed, positive when the robot is left of the trail (same as
      ``("privileged", "lateral_offset")``);
    * ``curvatures`` (1/m, left turn positive): curvature of the circle fitted to the centerline over arc lengths
      ``[c - w, c + w]``, ``c`` = closest point + lookahead, ``w = curvature_window_m``; the window is slid back
      inside the visible centerline when it would run past its end (so a lookahead beyond the visible trail gives
      the curvature of its far part) and the whole centerline is used when it is shorter than ``2 w``.
    """
    pts = np.asarray(centerline, dtype=np.float64)
    nearest = nearest_on_polyline(pts)
    if nearest is None:
        return 0.0, 0.0, float(np.linalg.norm(pts[0])), np.zeros(len(lookahead_m))
    k, t, foot = nearest
    segment = pts[k + 1] - pts[k]
    tangent = segment / np.linalg.norm(segment)
    heading_error = float(-np.arctan2(tangent[1], tangent[0]))
    # robot (origin) relative to the foot, crossed with the tangent: > 0 when the robot is on the left
    lateral = float(tangent[0] * (-foot[1]) - tangent[1] * (-foot[0]))
    distance = float(np.linalg.norm(foot))

    s = arc_length(pts)
    s_foot = s[k] + t * np.linalg.norm(segment)
    w, total = float(curvature_window_m), float(s[-1])
    curvatures = np.zeros(len(lookahead_m))
    for i, la in enumerate(lookahead_m):
        if total < 2 * w:
            lo, hi = 0.0, total
        else:
            c = float(np.clip(s_foot + la, w, total - w))
            lo, hi = c - w, c + w
        window = pts[(s >= lo - 1e-9) & (s <= hi + 1e-9)]
        curvatures[i] = path_curvature(window)
    return heading_error, lateral, distance, curvatures


class TrailFeatures(PerceptionTransform):
    """Trail geometry + proprioception → per-feature keys and one flat float32 ``observation``.

    Keys read: ``centerline`` [*B, K, 2], ``centerline_valid`` [*B, 1], ``centerline_age`` [*B, 1] (optional, 0 if
    absent), ``centerline_half_width`` [*B, 1] (optional, 0 if absent), ``odom`` [*B, 3], ``goal_rel`` [*B, 2],
    ``velocity`` [*B, 2], ``lidar`` [*B, N].

    Keys written: ``trail_heading_error`` [*B, 1] (rad), ``trail_lateral_offset`` [*B, 1] (m, left of the trail
    positive), ``trail_distance`` [*B, 1] (m), ``trail_curvature`` [*B, L] (1/m, left positive), ``trail_visible``
    [*B, 1] bool, ``observation`` [*B, D] float32. When ``centerline_valid`` is False the geometry features are 0 and
    ``trail_visible`` is False ("trail not visible" is a valid observation; nothing is ever NaN).

    ``observation`` layout (L = ``len(lookahead_m)``, S = ``lidar_sectors``; D = 14 + L + S, 33 by default). The
    first entries are the paper's state vector (eq. 3) in its order, pose from odometry:

    | index | value | unit / scaling |
    |---|---|---|
    | 0, 1 | odometry x, y (start frame) | m / ``pose_scale_m`` |
    | 2 | odometry theta | rad, wrapped to [-pi, pi] |
    | 3 | heading error Δθ = θ − ψ | rad |
    | 4 | distance to the centerline (eq. 3) | m |
    | 5 | signed lateral offset (left +) | m |
    | 6 .. 5+L | curvature at ``lookahead_m`` | 1/m (left +) |
    | 6+L | goal distance ‖goal_rel‖ | m / ``goal_scale_m`` |
    | 7+L | goal bearing atan2(y, x) of goal_rel | rad |
    | 8+L, 9+L | measured v, ω (``velocity``) | m/s, rad/s |
    | 10+L | trail visible (``centerline_valid``) | 0 / 1 |
    | 11+L | centerline age | min(age, ``max_age_steps``) / ``max_age_steps`` |
    | 12+L | trail half width (``centerline_half_width`` | ) m |
    | 13+L | trail confidence (``trail_confidence``) | [0, 1], 0 if absent |
    | 14+L .. 13+L+S | LiDAR sector minima | min range in sector / ``lidar_max_range_m`` |

    With the defaults: 0-2 pose, 3 Δθ, 4 distance, 5 lateral, 6-8 curvature at 1/2/3 m, 9 goal distance,
    10 goal bearing, 11 v, 12 ω, 13 visible, 14 age, 15 half width, 16 confidence, 17-32 LiDAR (16 sectors): D = 33.

    LiDAR sectors: the rays, sorted by angle, are split into S contiguous groups of (nearly) equal size
    (``np.array_split``), so every sector has rays whatever the scan's field of view; sector 0 starts at the
    smallest angle (straight behind for the env's 360° scan, going counter-clockwise). Non-finite ranges read as
    ``lidar_max_range_m``; the result is clipped to [0, 1].

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``lookahead_m`` | (1.0, 2.0, 3.0) | m | arc lengths ahead of the closest point where curvature is measured. |
    | ``curvature_window_m`` | 1.0 | m | half length of the arc the curvature circle is fitted on. Longer is smoother, shorter reacts to tighter bends. |
    | ``lidar_sectors`` | 16 | - | S, number of LiDAR sectors. |
    | ``lidar_max_range_m`` | None → ``parent.base_env.lidar_max_range_m``, else 12.0 | m | normalisation range. |
    | ``lidar_angles_rad`` | None → ``parent.base_env.lidar_angles_rad``, else evenly spaced from -pi | rad | ray angles, only used to sort rays into sectors. |
    | ``pose_scale_m`` / ``goal_scale_m`` | 10.0 / 10.0 | m | divide odometry x, y / goal distance, so that the observation stays of order 1 over a 20 m route. 1.0 gives raw metres. |
    | ``max_age_steps`` | 10 | steps | age normalisation (match ``CenterlineCarryOver.max_age_steps``). |
    | ``observation_key`` | "observation" | - | where the feature vector is written. |
    """

    def __init__(
        self,
        *,
        lookahead_m: Sequence[float] = (1.0, 2.0, 3.0),
        curvature_window_m: float = 1.0,
        lidar_sectors: int = 16,
        lidar_max_range_m: float | None = None,
        lidar_angles_rad: Sequence[float] | None = None,
        pose_scale_m: float = 10.0,
        goal_scale_m: float = 10.0,
        max_age_steps: int = 10,
        observation_key: str = "observation",
    ):
        lookahead = tuple(float(v) for v in lookahead_m)
        if not lookahead or any(not np.isfinite(v) or v < 0 for v in lookahead):
            raise ValueError(f"lookahead_m must be a non-empty sequence of finite distances >= 0, got {lookahead_m!r}")
        if not (np.isfinite(curvature_window_m) and curvature_window_m > 0):
            raise ValueError(f"curvature_window_m must be > 0, got {curvature_window_m!r}")
        if isinstance(lidar_sectors, bool) or not isinstance(lidar_sectors, (int, np.integer)) or lidar_sectors < 1:
            raise ValueError(f"lidar_sectors must be an integer >= 1, got {lidar_sectors!r}")
        if lidar_max_range_m is not None and not lidar_max_range_m > 0:
            raise ValueError(f"lidar_max_range_m must be None or > 0, got {lidar_max_range_m!r}")
        for name, value in (("pose_scale_m", pose_scale_m), ("goal_scale_m", goal_scale_m)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value!r}")
        if isinstance(max_age_steps, bool) or not isinstance(max_age_steps, (int, np.integer)) or max_age_steps < 1:
            raise ValueError(f"max_age_steps must be an integer >= 1, got {max_age_steps!r}")
        super().__init__(
            in_keys=["centerline", "centerline_valid", "odom", "goal_rel", "velocity", "lidar"],
            out_keys=[*self.FEATURE_KEYS, observation_key],
        )
        self.lookahead_m = lookahead
        self.curvature_window_m = float(curvature_window_m)
        self.lidar_sectors = int(lidar_sectors)
        self._lidar_max_range_m = lidar_max_range_m
        self._lidar_angles_rad = None if lidar_angles_rad is None else np.asarray(lidar_angles_rad, np.float64)
        self.pose_scale_m, self.goal_scale_m = float(pose_scale_m), float(goal_scale_m)
        self.max_age_steps = int(max_age_steps)
        self.observation_key = observation_key
        self._sector_index: torch.Tensor | None = None

    FEATURE_KEYS = ("trail_heading_error", "trail_lateral_offset", "trail_distance", "trail_curvature", "trail_visible")

    @property
    def observation_dim(self) -> int:
        return 14 + len(self.lookahead_m) + self.lidar_sectors

    @property
    def lidar_max_range_m(self) -> float:
        if self._lidar_max_range_m is None:
            self._lidar_max_range_m = float(base_env_attribute(self, "lidar_max_range_m") or 12.0)
        return self._lidar_max_range_m

    def _sectors(self, num_rays: int, device) -> torch.Tensor:
        """Sector id of each ray [N] (rays sorted by angle, split in contiguous near-equal groups)."""
        if self._sector_index is None or self._sector_index.numel() != num_rays:
            angles = self._lidar_angles_rad
            if angles is None:
                angles = base_env_attribute(self, "lidar_angles_rad")
            if angles is None or len(angles) != num_rays:
                angles = -np.pi + np.arange(num_rays) * (2 * np.pi / num_rays)
            if num_rays < self.lidar_sectors:
                raise ValueError(f"lidar_sectors={self.lidar_sectors} exceeds the number of LiDAR rays ({num_rays})")
            order = np.argsort(np.asarray(angles, np.float64), kind="stable")
            sector = np.empty(num_rays, np.int64)
            for i, group in enumerate(np.array_split(order, self.lidar_sectors)):
                sector[group] = i
            self._sector_index = torch.as_tensor(sector)
        return self._sector_index.to(device)

    def _geometry(self, td: TensorDictBase, n: int) -> tuple[torch.Tensor, np.ndarray]:
        """``(geometry [n, 3 + len(lookahead_m)], valid [n])``: heading error, lateral offset, distance and the
        curvatures of each env's centerline (zeros where it is not valid)."""
        centerline = td.get("centerline")
        pts = torch.nan_to_num(centerline.detach().to(torch.float64), nan=0.0, posinf=0.0, neginf=0.0)
        pts = pts.reshape(n, *centerline.shape[-2:]).cpu().numpy()
        valid = td.get("centerline_valid").reshape(n, -1).any(-1).cpu().numpy()
        geom = np.zeros((n, 3 + len(self.lookahead_m)))
        for k in range(n):
            if valid[k] and pts.shape[1] >= 2:
                he, lat, dist, curv = trail_geometry(pts[k], self.lookahead_m, self.curvature_window_m)
                geom[k] = [he, lat, dist, *curv]
        return torch.as_tensor(geom, dtype=torch.float32, device=centerline.device), valid

    def _lidar_sectors(self, td: TensorDictBase, n: int, device) -> torch.Tensor:
        """The nearest LiDAR range per sector over ``lidar_max_range_m``, in [0, 1]."""
        lidar = td.get("lidar").reshape(n, -1).to(torch.float32)
        max_range = self.lidar_max_range_m
        lidar = torch.nan_to_num(lidar, nan=max_range, posinf=max_range, neginf=0.0).clamp(0.0, max_range)
        sector = self._sectors(lidar.shape[-1], device)
        sectors = torch.full((n, self.lidar_sectors), max_range, dtype=torch.float32, device=device)
        sectors = sectors.scatter_reduce(1, sector.expand(n, -1), lidar, reduce="amin", include_self=True)
        return (sectors / max_range).clamp(0.0, 1.0)

    def _features(self, td: TensorDictBase) -> TensorDictBase:
        centerline = td.get("centerline")
        batch_shape = centerline.shape[:-2]
        device = centerline.device
        n = int(np.prod(tuple(batch_shape))) if len(batch_shape) else 1
        geom, valid = self._geometry(td, n)
        heading, lateral, distance, curvature = geom[:, 0:1], geom[:, 1:2], geom[:, 2:3], geom[:, 3:]

        def get(key, width):
            value = td.get(key, None)
            if value is None:
                return torch.zeros(n, width, dtype=torch.float32, device=device)
            return torch.nan_to_num(value.reshape(n, -1).to(torch.float32), nan=0.0, posinf=0.0, neginf=0.0)

        odom, goal, vel = get("odom", 3), get("goal_rel", 2), get("velocity", 2)
        visible = torch.as_tensor(valid, dtype=torch.bool, device=device).reshape(n, 1)
        age = get("centerline_age", 1)
        half_width = get("centerline_half_width", 1) * visible
        confidence = get("trail_confidence", 1).clamp(0.0, 1.0)

        sectors = self._lidar_sectors(td, n, device)

        theta = torch.remainder(odom[:, 2:3] + np.pi, 2 * np.pi) - np.pi
        obs = torch.cat(
            [
                odom[:, 0:2] / self.pose_scale_m,
                theta,
                heading,
                distance,
                lateral,
                curvature,
                goal.norm(dim=-1, keepdim=True) / self.goal_scale_m,
                torch.atan2(goal[:, 1:2], goal[:, 0:1]),
                vel,
                visible.to(torch.float32),
                age.clamp(0.0, self.max_age_steps) / self.max_age_steps,
                half_width,
                confidence,
                sectors,
            ],
            dim=-1,
        )

        td.set("trail_heading_error", heading.reshape(*batch_shape, 1))
        td.set("trail_lateral_offset", lateral.reshape(*batch_shape, 1))
        td.set("trail_distance", distance.reshape(*batch_shape, 1))
        td.set("trail_curvature", curvature.reshape(*batch_shape, len(self.lookahead_m)))
        td.set("trail_visible", visible.reshape(*batch_shape, 1))
        td.set(self.observation_key, obs.reshape(*batch_shape, -1))
        return td

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._features(next_tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._features(tensordict_reset)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._features(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        missing = [k for k in self.in_keys if k not in observation_spec.keys(True)]
        if missing:
            raise KeyError(f"TrailFeatures needs {missing} in the observation spec (after TrailCenterline)")
        b, dev = observation_spec.shape, observation_spec.device
        f32 = torch.float32
        for key in ("trail_heading_error", "trail_lateral_offset", "trail_distance"):
            observation_spec[key] = Unbounded(shape=(*b, 1), dtype=f32, device=dev)
        observation_spec["trail_curvature"] = Unbounded(shape=(*b, len(self.lookahead_m)), dtype=f32, device=dev)
        observation_spec["trail_visible"] = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=dev)
        observation_spec[self.observation_key] = Unbounded(shape=(*b, self.observation_dim), dtype=f32, device=dev)
        return observation_spec
