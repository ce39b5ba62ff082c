"""Stand-ins for the paper's ablations (Table 2), each a drop-in replacement for one module of the chain.

``make_policy(actor, controller, blend)`` chains actor -> controller -> blend, so each ablation is a pure
config composition:

* "without SAC": ``RuleBasedPolicy`` writes ``sac_action`` and takes the actor's place; Pure Pursuit and the
  blend are unchanged, so only the decision layer differs (nothing to train: run it with ``init_random_frames=0``
  and no optimiser).
* "without Pure Pursuit": ``NaiveWaypointController`` writes ``pp_action`` and takes the controller's place;
  SAC and the blend are unchanged, so only the tracking law differs. It shares ``fallback_command`` with
  ``PurePursuit`` so both behave the same when no trail is seen.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from tr_forest.modules.pure_pursuit import clean_centerline, fallback_command, gather_point
from tr_forest.validation import check_fallback, check_positive

_EPS = 1e-6


class RuleBasedPolicy(TensorDictModuleBase):
    """Hand-coded reactive navigation: the paper's "without SAC" stand-in. Writes ``sac_action`` (v, omega).

    Deterministic rules on the trail geometry and three LiDAR sectors, later rules overriding earlier ones:

    1. Follow the trail. From the centerline vertex nearest the robot: lateral offset e of the trail (m, left
       positive) and heading error psi (trail direction minus robot heading, rad).
       omega = ``heading_gain`` * psi + ``offset_gain`` * e, v = ``cruise_speed_mps``. Linearised on a
       straight trail this is e'' + k_psi e' + v k_e e = 0: with the defaults, natural frequency 1.1 rad/s and
       damping 0.68, i.e. it settles in ~4 s without overshooting the trail edge. No trail seen: v =
       ``slow_speed_mps``, omega = 0, and the LiDAR rules steer.
    2. Side clearance: an obstacle nearer than ``side_clearance_m`` in the left sector adds
       -``avoid_turn_radps`` (turn right); in the right sector adds +``avoid_turn_radps``.
    3. Front: an obstacle in the front sector nearer than ``front_slow_m`` sets v = ``slow_speed_mps``;
       nearer than ``front_stop_m`` sets v = 0 and omega = +-``avoid_turn_radps`` toward the side whose
       nearest obstacle is farther.

    The command is clipped to v in [0, ``max_linear_speed_mps``], omega in +-``max_angular_speed_radps``.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``lidar_angles_rad`` | (required) | rad | ray angles (``env.lidar_angles_rad``), 0 forward, CCW+. |
    | ``cruise_speed_mps`` | 0.6 | m/s | v on a clear trail; below PP's 0.8 because the rules have no preview of the bend ahead. |
    | ``slow_speed_mps`` | 0.3 | m/s | v with no trail or an obstacle ahead. |
    | ``heading_gain`` | 1.5 | 1/s | omega per rad of heading error. |
    | ``offset_gain`` | 2.0 | rad/(m s) | omega per m of lateral offset. |
    | ``front_sector_rad`` | 0.35 | rad | front sector: abs(angle) <= this (+-20 deg). |
    | ``side_sector_rad`` | 1.57 | rad | side sectors: front_sector_rad < abs(angle) <= this. |
    | ``front_slow_m`` | 1.2 | m | slow down for obstacles ahead nearer than this. |
    | ``front_stop_m`` | 0.5 | m | stop and turn away nearer than this (0.25 m half chassis + one 0.1 s step at cruise + margin). |
    | ``side_clearance_m`` | 0.35 | m | sidestep obstacles nearer than this (0.2 m half width + 15 cm). |
    | ``avoid_turn_radps`` | 1.0 | rad/s | turn rate of the avoidance rules. |
    | ``max_linear_speed_mps`` | 1.2 | m/s | v clip. |
    | ``max_angular_speed_radps`` | 2.0 | rad/s | omega clip. |
    | ``out_key`` | "sac_action" | - | replaces the SAC actor in the chain. |

    Keys read: ``centerline`` [..., K, 2], ``centerline_valid`` [..., 1], ``lidar`` [..., N]. Non-finite
    ranges count as "no return"; non-finite or empty centerlines count as "no trail".
    """

    def __init__(
        self,
        lidar_angles_rad: Sequence[float] | torch.Tensor,
        cruise_speed_mps: float = 0.6,
        slow_speed_mps: float = 0.3,
        heading_gain: float = 1.5,
        offset_gain: float = 2.0,
        front_sector_rad: float = 0.35,
        side_sector_rad: float = 1.57,
        front_slow_m: float = 1.2,
        front_stop_m: float = 0.5,
        side_clearance_m: float = 0.35,
        avoid_turn_radps: float = 1.0,
        max_linear_speed_mps: float = 1.2,
        max_angular_speed_radps: float = 2.0,
        out_key: str = "sac_action",
    ) -> None:
        super().__init__()
        if lidar_angles_rad is None:
            raise ValueError("lidar_angles_rad is required (pass env.lidar_angles_rad)")
        check_positive(
            cruise_speed_mps=cruise_speed_mps,
            slow_speed_mps=slow_speed_mps,
            heading_gain=heading_gain,
            offset_gain=offset_gain,
            front_sector_rad=front_sector_rad,
            side_sector_rad=side_sector_rad,
            front_slow_m=front_slow_m,
            front_stop_m=front_stop_m,
            side_clearance_m=side_clearance_m,
            avoid_turn_radps=avoid_turn_radps,
            max_linear_speed_mps=max_linear_speed_mps,
            max_angular_speed_radps=max_angular_speed_radps,
        )
        if front_sector_rad >= side_sector_rad:
            raise ValueError(
                f"front_sector_rad ({front_sector_rad}) must be < side_sector_rad ({side_sector_rad})"
            )
        if front_stop_m >= front_slow_m:
            raise ValueError(f"front_stop_m ({front_stop_m}) must be < front_slow_m ({front_slow_m})")
        angles = torch.as_tensor(lidar_angles_rad, dtype=torch.float32).flatten()
        if angles.numel() == 0:
            raise ValueError("lidar_angles_rad must hold at least one angle")
        self.register_buffer("front_mask", angles.abs() <= front_sector_rad)
        self.register_buffer("left_mask", (angles > front_sector_rad) & (angles <= side_sector_rad))
        self.register_buffer("right_mask", (angles < -front_sector_rad) & (angles >= -side_sector_rad))
        self.cruise_speed_mps = float(cruise_speed_mps)
        self.slow_speed_mps = float(slow_speed_mps)
        self.heading_gain = float(heading_gain)
        self.offset_gain = float(offset_gain)
        self.front_slow_m = float(front_slow_m)
        self.front_stop_m = float(front_stop_m)
        self.side_clearance_m = float(side_clearance_m)
        self.avoid_turn_radps = float(avoid_turn_radps)
        self.max_linear_speed_mps = float(max_linear_speed_mps)
        self.max_angular_speed_radps = float(max_angular_speed_radps)
        self.in_keys = ["centerline", "centerline_valid", "lidar"]
        self.out_keys = [out_key]

    def _sector_min(self, ranges: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return torch.where(mask, ranges, torch.full_like(ranges, math.inf)).amin(dim=-1, keepdim=True)

    def command(
        self, centerline: torch.Tensor, centerline_valid: torch.Tensor, lidar: torch.Tensor
    ) -> torch.Tensor:
        """The rules on tensors: returns (v, omega) [..., 2]."""
        points, valid = clean_centerline(centerline, centerline_valid)
        like = valid.to(points.dtype)
        if lidar.shape[-1] != self.front_mask.numel():
            raise ValueError(
                f"lidar has {lidar.shape[-1]} rays but lidar_angles_rad has {self.front_mask.numel()} angles"
            )
        ranges = torch.nan_to_num(lidar.to(like), nan=math.inf, neginf=math.inf)

        if points.shape[-2] > 0:
            nearest = points.norm(dim=-1).argmin(dim=-1, keepdim=True)
            last = points.shape[-2] - 1
            # Tangent from the nearest vertex to the next one (the previous one for the last vertex).
            ahead = (nearest + 1).clamp_max(last)
            behind = torch.where(nearest == last, (nearest - 1).clamp_min(0), nearest)
            p = gather_point(points, nearest)
            tangent = gather_point(points, ahead) - gather_point(points, behind)
            length = tangent.norm(dim=-1, keepdim=True)
            unit = torch.where(
                length > _EPS, tangent / length.clamp_min(_EPS), torch.tensor([1.0, 0.0]).to(like)
            )
            heading_error = torch.atan2(unit[..., 1:2], unit[..., 0:1])
            # Signed offset of the trail line from the robot, perpendicular to the trail (left positive).
            offset = unit[..., 0:1] * p[..., 1:2] - unit[..., 1:2] * p[..., 0:1]
            omega_trail = self.heading_gain * heading_error + self.offset_gain * offset
        else:
            omega_trail = torch.zeros_like(like)
        zero = torch.zeros_like(like)
        v = torch.where(
            valid, torch.full_like(like, self.cruise_speed_mps), torch.full_like(like, self.slow_speed_mps)
        )
        omega = torch.where(valid, omega_trail, zero)

        front = self._sector_min(ranges, self.front_mask)
        left = self._sector_min(ranges, self.left_mask)
        right = self._sector_min(ranges, self.right_mask)
        omega = omega - self.avoid_turn_radps * (left < self.side_clearance_m).to(like)
        omega = omega + self.avoid_turn_radps * (right < self.side_clearance_m).to(like)
        v = torch.where(
            front < self.front_slow_m, torch.minimum(v, torch.full_like(v, self.slow_speed_mps)), v
        )
        blocked = front < self.front_stop_m
        toward_open = torch.where(left >= right, 1.0, -1.0).to(like) * self.avoid_turn_radps
        v = torch.where(blocked, zero, v)
        omega = torch.where(blocked, toward_open, omega)

        v = v.clamp(0.0, self.max_linear_speed_mps)
        omega = omega.clamp(-self.max_angular_speed_radps, self.max_angular_speed_radps)
        return torch.cat([v, omega], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.command(
            tensordict.get("centerline"), tensordict.get("centerline_valid"), tensordict.get("lidar")
        )
        tensordict.set(self.out_keys[0], action)
        return tensordict


class NaiveWaypointController(TensorDictModuleBase):
    """Pose-to-velocity toward the next waypoint: the paper's "without Pure Pursuit" stand-in.

    The next waypoint w is the first centerline vertex farther than ``waypoint_reach_m`` from the robot (the
    last vertex if none is). Then omega = ``heading_gain`` * atan2(y_w, x_w), v = ``speed_mps``: a
    proportional heading law with constant speed, no curvature (the arc to w is never computed), no lookahead
    distance (w is simply the next vertex, so its distance depends on the centerline's vertex spacing) and
    no speed regulation. With no trail seen it behaves exactly as ``PurePursuit`` (shared
    ``fallback_command``), so the ablation changes only the tracking law.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``speed_mps`` | 0.8 | m/s | constant v; PP's cruise speed, for a fair ablation. |
    | ``heading_gain`` | 1.5 | 1/s | omega per rad of bearing to the waypoint. |
    | ``waypoint_reach_m`` | 0.3 | m | vertices nearer than this count as reached. |
    | ``max_linear_speed_mps`` | 1.2 | m/s | v clip. |
    | ``max_angular_speed_radps`` | 2.0 | rad/s | omega clip. |
    | ``invalid_behavior`` | "creep_to_goal" | - | as in ``PurePursuit``. |
    | ``creep_speed_mps`` | 0.2 | m/s | as in ``PurePursuit``. |
    | ``goal_heading_gain`` | 1.0 | 1/s | as in ``PurePursuit``. |
    | ``out_key`` | "pp_action" | - | replaces ``PurePursuit`` in the chain. |

    Keys read: ``centerline`` [..., K, 2], ``centerline_valid`` [..., 1], and ``goal_rel`` [..., 2] for the
    "*_to_goal" behaviours. Writes ``out_key`` [..., 2] only (no ``pp_curvature``: this controller has none,
    so ``ActionBlend(mode="curvature")`` cannot run with it).
    """

    def __init__(
        self,
        speed_mps: float = 0.8,
        heading_gain: float = 1.5,
        waypoint_reach_m: float = 0.3,
        max_linear_speed_mps: float = 1.2,
        max_angular_speed_radps: float = 2.0,
        invalid_behavior: str = "creep_to_goal",
        creep_speed_mps: float = 0.2,
        goal_heading_gain: float = 1.0,
        out_key: str = "pp_action",
    ) -> None:
        super().__init__()
        check_positive(
            heading_gain=heading_gain,
            waypoint_reach_m=waypoint_reach_m,
            max_linear_speed_mps=max_linear_speed_mps,
            max_angular_speed_radps=max_angular_speed_radps,
            goal_heading_gain=goal_heading_gain,
        )
        if not 0.0 <= speed_mps <= max_linear_speed_mps:
            raise ValueError(
                f"speed_mps must be in [0, max_linear_speed_mps={max_linear_speed_mps}], got {speed_mps}"
            )
        check_fallback(invalid_behavior, creep_speed_mps, max_linear_speed_mps)
        self.speed_mps = float(speed_mps)
        self.heading_gain = float(heading_gain)
        self.waypoint_reach_m = float(waypoint_reach_m)
        self.max_linear_speed_mps = float(max_linear_speed_mps)
        self.max_angular_speed_radps = float(max_angular_speed_radps)
        self.invalid_behavior = invalid_behavior
        self.creep_speed_mps = float(creep_speed_mps)
        self.goal_heading_gain = float(goal_heading_gain)
        self.in_keys = ["centerline", "centerline_valid"]
        if invalid_behavior.endswith("_to_goal"):
            self.in_keys.append("goal_rel")
        self.out_keys = [out_key]

    def command(
        self,
        centerline: torch.Tensor,
        centerline_valid: torch.Tensor,
        goal_rel: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """The law on tensors: returns (v, omega) [..., 2]."""
        points, valid = clean_centerline(centerline, centerline_valid)
        like = valid.to(points.dtype)
        if points.shape[-2] > 0:
            beyond = points.norm(dim=-1) >= self.waypoint_reach_m
            first = beyond.to(torch.uint8).argmax(dim=-1, keepdim=True)
            index = torch.where(
                beyond.any(dim=-1, keepdim=True), first, torch.full_like(first, points.shape[-2] - 1)
            )
            waypoint = gather_point(points, index)
            omega = self.heading_gain * torch.atan2(waypoint[..., 1:2], waypoint[..., 0:1])
        else:
            omega = torch.zeros_like(like)
        v = torch.full_like(like, self.speed_mps)
        v_fb, omega_fb = fallback_command(
            self.invalid_behavior,
            torch.full_like(like, self.creep_speed_mps),
            None if goal_rel is None else torch.nan_to_num(goal_rel.to(like)),
            self.goal_heading_gain,
            self.max_angular_speed_radps,
        )
        v = torch.where(valid, v, v_fb).clamp(0.0, self.max_linear_speed_mps)
        omega = torch.where(valid, omega, omega_fb).clamp(
            -self.max_angular_speed_radps, self.max_angular_speed_radps
        )
        return torch.cat([v, omega], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.command(
            tensordict.get("centerline"),
            tensordict.get("centerline_valid"),
            goal_rel=tensordict.get("goal_rel", None),
        )
        tensordict.set(self.out_keys[0], action)
        return tensordict
