"""`GapFollower`: a LiDAR-only reactive baseline (follow-the-gap), the "LiDAR alone" row of Tables 3-4.

It sees the 2D scan (``lidar``) and the goal direction (``goal_rel``, from odometry) and nothing else: no camera,
no trail, no map. It answers "how far does obstacle avoidance toward the goal get on a forest trail?", the
question the paper's vision pipeline is measured against (a trail is not an obstacle, so the LiDAR cannot see it).

The method (Sezer & Gokasan 2012, "A novel obstacle avoidance algorithm: Follow the Gap Method", with the safety
bubble of the F1TENTH variant), on the rays within ``fov_rad`` of straight ahead:

1. Bubble: the nearest return, at range d_min and angle a_min, blocks every ray within asin(``bubble_radius_m``
   / d_min) of a_min (the robot must not pass nearer to it than the bubble radius).
2. Gaps: maximal runs of consecutive rays that are not blocked and read beyond ``clearance_m``. A run of n rays
   spans n times the angular resolution; gaps whose chord at ``clearance_m`` is narrower than
   ``min_gap_width_m`` are refused (the robot does not fit through).
3. Choice: the gap whose angular interval is closest to the goal bearing phi_goal (0 when the goal bearing lies
   inside it); ties go to the wider gap.
4. Heading: the goal bearing clamped into the chosen gap, kept asin(``bubble_radius_m`` / r) from a return at
   range r that bounds the gap (phi_goal'), blended with the gap's centre phi_gap as in Sezer's method:
   phi = (alpha / d_min * phi_gap + phi_goal') / (alpha / d_min + 1), alpha = ``obstacle_weight_m``. Near
   obstacles the robot steers to the middle of the gap; in the open it heads for the goal. Both terms lie in the
   gap, so phi does too.
5. Command: omega = ``heading_gain`` * phi; v = ``cruise_speed_mps`` * f_front * f_turn, where f_front falls
   linearly from 1 at ``slow_distance_m`` to 0 at ``stop_distance_m`` (nearest range within ``front_sector_rad``
   of straight ahead), and f_turn = max(0, 1 - |phi| / ``turn_in_place_rad``) (a gap to the side or behind:
   turn on the spot first). No gap at all: v = 0, omega = +-``blocked_turn_radps`` toward the side of the
   farthest return. The command is saturated at the env's bounds (``max_linear_speed_mps``,
   ``max_angular_speed_radps``): a steering law's output limit, not an input clip.

| parameter | default | unit | effect |
|---|---|---|---|
| ``lidar_angles_rad`` | (required) | rad | ray angles (``env.lidar_angles_rad``), 0 forward, CCW+, ascending |
| ``fov_rad`` | 1.75 | rad | half-angle of the scan the gaps are searched in (+-100 deg); rays behind are ignored |
| ``clearance_m`` | 1.5 | m | a ray reading beyond this is free; the gaps are runs of free rays |
| ``bubble_radius_m`` | 0.45 | m | safety bubble around the nearest return (0.28 m half width over the wheels + margin) |
| ``min_gap_width_m`` | 0.6 | m | narrowest gap (chord at ``clearance_m``) the robot tries; the robot is 0.56 m wide |
| ``obstacle_weight_m`` | 1.0 | m | alpha of the heading blend: at d_min = alpha the gap centre and the goal weigh the same |
| ``heading_gain`` | 1.5 | 1/s | omega per rad of heading to the chosen direction |
| ``cruise_speed_mps`` | 0.6 | m/s | v with nothing ahead and the heading straight (the rule-based policy's cruise speed) |
| ``front_sector_rad`` | 0.35 | rad | half-angle of the sector whose nearest return sets the speed (+-20 deg) |
| ``slow_distance_m`` | 1.5 | m | below this range ahead, v falls linearly ... |
| ``stop_distance_m`` | 0.45 | m | ... to 0 here (rays start 0.34 m from the centre; the chassis front is at 0.25 m) |
| ``turn_in_place_rad`` | 1.2 | rad | heading at which v reaches 0 (turn on the spot) |
| ``blocked_turn_radps`` | 1.0 | rad/s | turn rate when no gap is found |
| ``max_linear_speed_mps`` | 1.2 | m/s | v saturation (the factory passes the env's bound) |
| ``max_angular_speed_radps`` | 2.0 | rad/s | omega saturation (the factory passes the env's bound) |
| ``out_key`` | "action" | – | it drives alone: no controller, no blend |

Keys read: ``lidar`` [..., N] (non-finite ranges count as "no return"), ``goal_rel`` [..., 2]. Writes
``out_key`` [..., 2] = (v m/s, omega rad/s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from tr_forest import validation as V


@dataclass
class GapDecision:
    """What the follower decided on one scan (for tests and plots): the command and how it got there."""

    v: float
    omega: float
    heading_rad: float | None  # phi, None when no gap was found
    gaps: list[tuple[float, float]]  # (first, last) ray angle of every admissible gap, rad
    chosen: int | None  # index into gaps
    nearest_m: float  # d_min within the field of view
    front_m: float  # nearest return within front_sector_rad


class GapFollower(TensorDictModuleBase):
    def __init__(
        self,
        lidar_angles_rad: Sequence[float] | torch.Tensor | np.ndarray,
        fov_rad: float = 1.75,
        clearance_m: float = 1.5,
        bubble_radius_m: float = 0.45,
        min_gap_width_m: float = 0.6,
        obstacle_weight_m: float = 1.0,
        heading_gain: float = 1.5,
        cruise_speed_mps: float = 0.6,
        front_sector_rad: float = 0.35,
        slow_distance_m: float = 1.5,
        stop_distance_m: float = 0.45,
        turn_in_place_rad: float = 1.2,
        blocked_turn_radps: float = 1.0,
        max_linear_speed_mps: float = 1.2,
        max_angular_speed_radps: float = 2.0,
        out_key: str = "action",
    ) -> None:
        super().__init__()
        angles = V.check_lidar_angles(lidar_angles_rad, ascending=True)
        self.fov_rad = V.check_float("fov_rad", fov_rad, 0.0, math.pi, low_open=True, high_open=True)
        positive = dict(clearance_m=clearance_m, bubble_radius_m=bubble_radius_m, min_gap_width_m=min_gap_width_m,
                        obstacle_weight_m=obstacle_weight_m, heading_gain=heading_gain,
                        front_sector_rad=front_sector_rad, slow_distance_m=slow_distance_m,
                        turn_in_place_rad=turn_in_place_rad, blocked_turn_radps=blocked_turn_radps,
                        max_linear_speed_mps=max_linear_speed_mps, max_angular_speed_radps=max_angular_speed_radps)
        for name, value in positive.items():
            setattr(self, name, V.check_float(name, value, 0.0, low_open=True))
        self.stop_distance_m = V.check_float("stop_distance_m", stop_distance_m, 0.0)
        if self.stop_distance_m >= self.slow_distance_m:
            raise ValueError(f"stop_distance_m ({stop_distance_m}) must be < slow_distance_m ({slow_distance_m})")
        self.cruise_speed_mps = V.check_float("cruise_speed_mps", cruise_speed_mps, 0.0, self.max_linear_speed_mps,
                                              low_open=True)
        if self.blocked_turn_radps > self.max_angular_speed_radps:
            raise ValueError(f"blocked_turn_radps ({blocked_turn_radps}) must be <= max_angular_speed_radps "
                             f"({max_angular_speed_radps})")
        if self.front_sector_rad > self.fov_rad:
            raise ValueError(f"front_sector_rad ({front_sector_rad}) must be <= fov_rad ({fov_rad})")
        self.angles = angles
        self.in_view = np.abs(angles) <= self.fov_rad
        self.in_front = np.abs(angles) <= self.front_sector_rad
        if self.in_view.sum() < 2:
            raise ValueError(f"fov_rad ({fov_rad}) holds fewer than 2 of the {angles.size} rays")
        # Each ray covers one angular step of the scan: a run of n rays spans n steps.
        self.ray_step_rad = float(np.median(np.diff(angles)))
        self.in_keys = ["lidar", "goal_rel"]
        self.out_keys = [out_key]

    # ------------------------------------------------------------------------------------------------ the method
    def gaps(self, ranges: np.ndarray) -> tuple[list[tuple[int, int]], float, int]:
        """Admissible gaps of one scan as (first, last) ray indices, with the nearest range in view and its ray."""
        view = np.flatnonzero(self.in_view)
        nearest_ray = int(view[np.argmin(ranges[view])])
        nearest = float(ranges[nearest_ray])
        bubble = math.asin(min(1.0, self.bubble_radius_m / max(nearest, 1e-6)))
        free = self.in_view & (ranges > self.clearance_m)
        free &= np.abs(self.angles - self.angles[nearest_ray]) > bubble
        edges = np.diff(np.concatenate([[0], free.astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
        admissible = []
        for first, last in zip(starts, stops):
            span = (last - first + 1) * self.ray_step_rad
            if 2.0 * self.clearance_m * math.sin(min(span, math.pi) / 2.0) >= self.min_gap_width_m:
                admissible.append((int(first), int(last)))
        return admissible, nearest, nearest_ray

    def _clear_of_edges(self, ranges: np.ndarray, first: int, last: int) -> tuple[float, float]:
        """The part of gap (first, last) that passes ``bubble_radius_m`` clear of the returns bounding it: a return
        at range r on the ray beside an edge pushes that edge asin(bubble / r) away from the return's angle. An
        edge bounded by the bubble (its neighbour reads beyond ``clearance_m``) or by the field of view stays."""
        def bound(edge: int, outside: int, sign: float) -> float:
            if not (0 <= outside < ranges.size and self.in_view[outside] and ranges[outside] <= self.clearance_m):
                return float(self.angles[edge])
            pushed = self.angles[outside] + sign * math.asin(min(1.0, self.bubble_radius_m / max(ranges[outside], 1e-6)))
            return float(max(pushed, self.angles[edge]) if sign > 0 else min(pushed, self.angles[edge]))

        return bound(first, first - 1, 1.0), bound(last, last + 1, -1.0)

    def decide(self, ranges: np.ndarray, goal_rel: np.ndarray) -> GapDecision:
        """The command for one scan ``ranges`` (N,) and goal ``goal_rel`` (2,) in the robot frame."""
        ranges = np.asarray(ranges, dtype=np.float64).reshape(-1)
        if ranges.size != self.angles.size:
            raise ValueError(f"lidar has {ranges.size} rays but lidar_angles_rad has {self.angles.size} angles")
        ranges = np.where(np.isfinite(ranges) & (ranges >= 0), ranges, np.inf)
        goal_bearing = math.atan2(float(goal_rel[1]), float(goal_rel[0]))
        gaps, nearest, _ = self.gaps(ranges)
        front = float(ranges[self.in_front].min()) if self.in_front.any() else math.inf
        intervals = [(float(self.angles[a]), float(self.angles[b])) for a, b in gaps]
        if not gaps:
            view = np.flatnonzero(self.in_view)
            farthest = float(self.angles[view[np.argmax(ranges[view])]])
            omega = math.copysign(self.blocked_turn_radps, farthest if farthest != 0.0 else 1.0)
            return GapDecision(0.0, omega, None, intervals, None, nearest, front)
        # Distance of the goal bearing to each gap's interval (0 inside); ties: the wider gap.
        miss = [max(lo - goal_bearing, 0.0, goal_bearing - hi) for lo, hi in intervals]
        chosen = min(range(len(gaps)), key=lambda i: (miss[i], -(intervals[i][1] - intervals[i][0])))
        lo, hi = intervals[chosen]
        centre = 0.5 * (lo + hi)
        inner_lo, inner_hi = self._clear_of_edges(ranges, *gaps[chosen])
        toward_goal = min(max(goal_bearing, inner_lo), inner_hi) if inner_lo <= inner_hi else centre
        w_gap = self.obstacle_weight_m / max(nearest, 1e-6)
        heading = (w_gap * centre + toward_goal) / (w_gap + 1.0)
        f_front = min(max((front - self.stop_distance_m) / (self.slow_distance_m - self.stop_distance_m), 0.0), 1.0)
        f_turn = max(0.0, 1.0 - abs(heading) / self.turn_in_place_rad)
        v = self.cruise_speed_mps * f_front * f_turn  # <= cruise_speed_mps <= max_linear_speed_mps
        omega = min(max(self.heading_gain * heading, -self.max_angular_speed_radps), self.max_angular_speed_radps)
        return GapDecision(v, omega, heading, intervals, chosen, nearest, front)

    def command(self, lidar: torch.Tensor, goal_rel: torch.Tensor) -> torch.Tensor:
        """(v, omega) [..., 2] for scans [..., N] and goals [..., 2] (any batch shape)."""
        batch = lidar.shape[:-1]
        scans = lidar.detach().cpu().to(torch.float64).reshape(-1, lidar.shape[-1]).numpy()
        goals = goal_rel.detach().cpu().to(torch.float64).reshape(-1, 2).numpy()
        if goals.shape[0] != scans.shape[0]:
            raise ValueError(f"goal_rel has batch shape {tuple(goal_rel.shape[:-1])}, lidar {tuple(batch)}")
        out = [(d.v, d.omega) for d in (self.decide(s, g) for s, g in zip(scans, goals))]
        return torch.tensor(out, dtype=torch.float32, device=lidar.device).reshape(*batch, 2)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.command(tensordict.get("lidar"), tensordict.get("goal_rel")))
        return tensordict
