"""Pure Pursuit on the perceived trail centerline (paper eqs. 8-13), with Nav2 RPP-style options.

The whole controller is in this file: ``PurePursuitParams`` holds its parameters (checked, frozen),
``PurePursuit.command`` is the control law on plain tensors, ``PurePursuit.forward`` reads and writes the
tensordict keys, ``lookahead_point`` finds the goal point on the polyline, and ``fallback_command`` says what to
do when no trail is seen (shared with the naive baseline so the "without Pure Pursuit" ablation differs only in
the tracking law).

One module because the options (Regulated Pure Pursuit's lookahead, curvature and proximity regulation, the
LiDAR obstacle avoidance) each change one step of the one control law in ``PurePursuit.command``, and a reader
checks the controller against the paper's eqs. 8-13 in one place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from tr_forest import validation as V
from tr_forest.modules.arc_check import FOOTPRINT_HALF_LENGTH_M, FOOTPRINT_HALF_WIDTH_M, safe_command

INVALID_BEHAVIORS = V.INVALID_BEHAVIORS  # the no-trail behaviours of ``fallback_command``
_EPS = 1e-6


def clean_centerline(
    centerline: torch.Tensor, centerline_valid: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """NaN-free float points [..., K, 2] and a validity flag [..., 1], False for empty or non-finite lines.

    Perception may fill an unseen trail with NaN; treating it as "no trail" keeps NaN out of every command.
    """
    if centerline.ndim < 2 or centerline.shape[-1] != 2:
        raise ValueError(f"centerline must be [..., K, 2], got shape {tuple(centerline.shape)}")
    if not centerline.is_floating_point():
        centerline = centerline.float()
    flag_shape = (*centerline.shape[:-2], 1)
    finite = torch.isfinite(centerline).all(dim=-1).all(dim=-1, keepdim=True)
    valid = centerline_valid.to(torch.bool).reshape(flag_shape) & finite & (centerline.shape[-2] > 0)
    return torch.nan_to_num(centerline, nan=0.0, posinf=0.0, neginf=0.0), valid


def gather_point(points: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """points [..., K, 2] at integer index [..., 1] -> [..., 2]."""
    return points.gather(-2, index.unsqueeze(-1).expand(*index.shape, 2)).squeeze(-2)


def lookahead_point(centerline: torch.Tensor, lookahead_m: torch.Tensor) -> torch.Tensor:
    """The goal point g on the polyline ``centerline`` [..., K, 2] at Euclidean distance ``lookahead_m``.

    The paper (eq. 11) asks for ``||g - robot|| = L_d`` on the curve. Vertices are ordered from the robot
    outward, so:

    * Interpolated, not snapped: g is the exact intersection of the circle of radius L_d with the first
      segment that leaves it (first vertex ``j`` with ``|p_j| >= L_d``, segment ``p_{j-1} -> p_j``).
    * Centerline shorter than L_d (every vertex inside the circle): extrapolate along the last segment's
      direction until the circle. A forward camera sees a short trail in tight curves and occlusions;
      extrapolating keeps the distance at L_d (so eq. 8's kappa stays consistent) rather than steering at a
      point that gets ever closer. A degenerate last segment (zero length, or K = 1) gives the last vertex.
    * Trail starting beyond L_d (the vertex nearest the robot already outside: the robot is more than L_d off
      the trail, or a centerline that starts ahead of the robot): g is that vertex itself, the nearest trail
      point; the caller uses its real distance.
    * Searched from the vertex nearest the robot, not the first: a line carried over by odometry or extended to
      the robot may begin behind it (Map B world 500038, ground truth: the first vertex 1.1 m behind was steered
      at until the robot left the trail), and the part behind is not where the robot is going.

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``centerline`` | (required) | m | [..., K, 2] points (x forward, y left) in the robot frame, metres, K >= 1. |
    | ``lookahead_m`` | (required) | m | [..., 1] lookahead distance per batch element, > 0. |

    Returns:
        [..., 2] goal point in the robot frame.
    """
    num_points = centerline.shape[-2]
    dist = centerline.norm(dim=-1)
    # the search starts at the vertex nearest the robot (its foot on the path): a carried-over or extrapolated line
    # may begin behind the robot, and its first vertex, more than L_d back, would be steered at
    nearest = dist.argmin(dim=-1, keepdim=True)
    ahead = torch.arange(num_points, device=centerline.device) >= nearest
    outside = (dist >= lookahead_m) & ahead
    any_outside = outside.any(dim=-1, keepdim=True)
    # argmax returns the first maximum, i.e. the first vertex outside the circle.
    first_out = outside.to(torch.uint8).argmax(dim=-1, keepdim=True)
    end = torch.where(any_outside, first_out, torch.full_like(first_out, num_points - 1))
    start = torch.maximum(end - 1, nearest)
    a = gather_point(centerline, start)
    b = gather_point(centerline, end)
    direction = b - a
    # Segment case: ray from a (inside the circle) towards b; extrapolation case: ray from b onwards.
    origin = torch.where(any_outside, a, b)
    # Solve |origin + t * direction| = L for the root t >= 0. |origin| < L, so the discriminant is positive.
    dd = (direction * direction).sum(-1, keepdim=True)
    od = (origin * direction).sum(-1, keepdim=True)
    oo = (origin * origin).sum(-1, keepdim=True)
    disc = (od * od - dd * (oo - lookahead_m * lookahead_m)).clamp_min(0.0)
    t = (disc.sqrt() - od) / dd.clamp_min(_EPS)
    on_circle = origin + t * direction
    degenerate = dd < _EPS
    goal = torch.where(degenerate, b, on_circle)
    starts_outside = any_outside & (first_out == nearest)
    return torch.where(starts_outside, gather_point(centerline, nearest), goal)


def fallback_command(
    behavior: str,
    speed_mps: torch.Tensor,
    goal_rel: torch.Tensor | None,
    goal_heading_gain: float,
    max_angular_speed_radps: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """(v, omega), each [..., 1], when ``centerline_valid`` is False. ``behavior`` is one of:

    * ``"stop"``: (0, 0). Safest, but a robot that stops whenever the trail is occluded never finishes.
    * ``"creep"``: (speed, 0), straight ahead.
    * ``"creep_to_goal"``: (speed, clip(goal_heading_gain * bearing)): creep forward while turning toward the
      odometry goal, so a trail lost in a bend is found again on the goal's side.
    * ``"rotate_to_goal"``: (0, clip(goal_heading_gain * bearing)): turn in place to face the goal.

    ``speed_mps`` [..., 1] already includes any proximity scaling, so a creep still slows near obstacles.
    ``goal_rel`` [..., 2] is the goal in the robot frame (needed by the ``*_to_goal`` behaviours).
    """
    zero = torch.zeros_like(speed_mps)
    if behavior == "stop":
        return zero, zero
    if behavior == "creep":
        return speed_mps, zero
    if behavior not in INVALID_BEHAVIORS:
        raise ValueError(f"invalid_behavior must be one of {INVALID_BEHAVIORS}, got {behavior!r}")
    if goal_rel is None:
        raise ValueError(f"invalid_behavior={behavior!r} needs goal_rel")
    bearing = torch.atan2(goal_rel[..., 1:2], goal_rel[..., 0:1])
    omega = (goal_heading_gain * bearing).clamp(-max_angular_speed_radps, max_angular_speed_radps)
    return (speed_mps if behavior == "creep_to_goal" else zero), omega


def _normals(points: torch.Tensor) -> torch.Tensor:
    """Unit left normals [..., K, 2] of the polyline ``points`` [..., K, 2] (each vertex takes its outgoing
    segment's, the last its incoming one's); zero for a degenerate segment."""
    if points.shape[-2] < 2:
        return torch.zeros_like(points)
    seg = points[..., 1:, :] - points[..., :-1, :]
    seg = torch.cat([seg, seg[..., -1:, :]], dim=-2)
    unit = seg / seg.norm(dim=-1, keepdim=True).clamp_min(_EPS)
    return torch.stack([-unit[..., 1], unit[..., 0]], dim=-1)


def _segment_offsets(returns: torch.Tensor, path: torch.Tensor, normals: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Distance [..., N, S] of each point ``returns`` [..., N, 2] to each segment of ``path`` [..., K, 2]
    (S = K - 1), and the sign of its side (+1 left of the segment, along ``normals`` [..., K, 2])."""
    start, delta = path[..., :-1, :], path[..., 1:, :] - path[..., :-1, :]
    rel = returns[..., :, None, :] - start[..., None, :, :]  # [..., N, S, 2]
    d = delta[..., None, :, :]
    t = ((rel * d).sum(-1) / (d * d).sum(-1).clamp_min(_EPS)).clamp(0.0, 1.0)
    off = rel - t.unsqueeze(-1) * d
    return off.norm(dim=-1), torch.sign((off * normals[..., None, :-1, :]).sum(-1))


# the fields of PurePursuitParams that must be finite numbers > 0
_POSITIVE_PARAMS = (
    "lookahead_m", "max_linear_speed_mps", "max_angular_speed_radps", "lookahead_time_s", "min_lookahead_m",
    "max_lookahead_m", "curvature_min_radius_m", "proximity_slow_m", "proximity_sector_rad", "avoid_range_m",
    "avoid_clearance_m", "avoid_max_shift_m", "avoid_shift_step_m", "avoid_behind_m", "arc_check_m",
    "arc_evade_speed_mps", "arc_max_curvature", "goal_heading_gain", "turn_back_rotate_rad", "rotate_gain",
)


@dataclass(frozen=True)
class PurePursuitParams:
    """The parameters of :class:`PurePursuit`, checked on construction (``ValueError`` naming the parameter).

    Frozen: ``dataclasses.replace(params, lookahead_m=1.2)`` (or ``PurePursuit(params, lookahead_m=1.2)``)
    gives a changed copy, checked again. Defaults reproduce the paper's controller (see ``PurePursuit``).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``lookahead_m`` | 1.0 | m | L_d when velocity scaling is off. Trails are 0.6-1.2 m wide with bends of a few m radius: 1 m reaches past the ~0.5 m ahead of the robot the camera never sees (that part is extrapolated by TrailCenterline), damps the heading oscillation of shorter L_d, and entering a 2 m radius bend cuts the corner by about the chord's sagitta, L_d^2 / (8 R) ~ 6 cm. |
    | ``desired_speed_mps`` | 0.8 | m/s | cruise v before regulation: 2/3 of the robot's 1.2 m/s, leaving SAC room above; at 5 Hz perception the robot moves 16 cm per frame, under the 0.1-0.4 m lateral margin of a 0.4 m wide robot on the trail. |
    | ``max_linear_speed_mps`` | 1.2 | m/s | v clipped to [0, this] (robot v_max). |
    | ``max_angular_speed_radps`` | 2.0 | rad/s | abs(omega) limit (robot omega_max); v is reduced to keep kappa when it binds. |
    | ``use_velocity_scaled_lookahead`` | False | - | L_d = clamp(abs(v_measured) * ``lookahead_time_s``, min, max): look further when faster (reads ``velocity``). |
    | ``lookahead_time_s`` | 1.25 | s | at cruise speed gives 1.0 m, the fixed L_d. |
    | ``min_lookahead_m`` | 0.6 | m | floor of the scaled L_d (at standstill). |
    | ``max_lookahead_m`` | 1.5 | m | cap of the scaled L_d (at 1.2 m/s). |
    | ``use_curvature_regulation`` | False | - | if the arc radius r = 1/abs(kappa) is below ``curvature_min_radius_m``, v is scaled by r / r_min (slower in tight bends). |
    | ``curvature_min_radius_m`` | 1.0 | m | r_min: bends tighter than this slow down. |
    | ``regulated_min_speed_mps`` | 0.25 | m/s | floor of the curvature-regulated v (so a hairpin is not crawled at ~0 m/s). |
    | ``use_proximity_regulation`` | False | - | v (trail and creep) is scaled by clamp((d - stop) / (slow - stop), 0, 1), d = min LiDAR range in the forward sector (reads ``lidar``). |
    | ``proximity_slow_m`` | 1.0 | m | obstacles nearer than this start slowing. |
    | ``proximity_stop_m`` | 0.3 | m | v = 0 at this range: 0.25 m half-length of the chassis plus 5 cm. |
    | ``proximity_sector_rad`` | 0.35 | rad | half-width of the forward sector (+-20 deg: ~0.7 m wide at 1 m, the trail itself), so trees beside the trail do not slow it. |
    | ``use_obstacle_avoidance`` | False | - | LiDAR look-ahead around an obstacle on the trail (a rock, a log end): if a LiDAR return ahead of or beside the robot (x > -``avoid_behind_m``) lies within ``avoid_clearance_m`` of the centerline's first ``avoid_range_m``, the path is shifted sideways (along its normals) by the smallest multiple of ``avoid_shift_step_m`` up to ``avoid_max_shift_m`` that clears every return, and the goal point is taken on the shifted path; with no clear shift the path is left as it is (or, with ``avoid_best_effort``, shifted through the widest squeeze; proximity regulation, if on, then stops the robot). Reads ``lidar``. See ``avoidance_shift``. |
    | ``avoid_range_m`` | 1.5 | m | how far along the centerline (arc length) returns are checked: about 2 s at cruise speed; an obstacle further on is passed when it comes nearer. |
    | ``avoid_clearance_m`` | 0.35 | m | a return nearer the path than this blocks it: the robot's half width (0.28 m over the wheels) plus 7 cm. |
    | ``avoid_max_shift_m`` | 0.5 | m | largest sideways shift tried: trails are 0.6-1.2 m wide (Map B's on-trail rocks and logs leave >= 0.75 m to pass), so half a metre reaches the free side of any of them without leaving for the trees. |
    | ``avoid_shift_step_m`` | 0.1 | m | shifts tried: +-step, +-2 step, ...; at each size first on the side away from the blocking returns (their sum of sides, left on a tie). |
    | ``avoid_behind_m`` | 0.3 | m | returns count from this far behind the robot's centre (x > -avoid_behind_m): the shift holds until the obstacle is past the chassis' rear (0.25 m) by the difference, so the robot does not turn back into it. |
    | ``avoid_best_effort`` | False | - | when no tried shift clears every return, take the one whose nearest return is farthest from the path (the widest squeeze) instead of the unshifted path. |
    | ``avoid_speed_mps`` | None | m/s | while the unshifted path is blocked, v is capped at this (closer tracking of the shifted path, a softer touch when it fails); None: no cap. |
    | ``use_arc_check`` | False | - | DWA-style check of the final command against the LiDAR returns (``tr_forest.modules.arc_check``): the robot's footprint (0.27 m half length, 0.28 m half width, plus ``arc_margin_m``) is swept along the arc (v, omega) drives for ``arc_check_m``; if a return lies inside, the curvature nearest the commanded one whose arc is clear (of ``arc_curvature_samples`` in +-``arc_max_curvature``) is driven at ``arc_evade_speed_mps``, or, with none clear, the commanded arc at that speed. It checks where the robot will be, where obstacle avoidance checks the path: on rugged ground the robot slides off its path and cuts inside bends, and its rear corner swings out as it steers back. Rotations in place are not checked. Reads ``lidar``. |
    | ``arc_check_m`` | 0.6 | m | arc length checked: about 0.75 s at cruise speed, the time a 2 rad/s turn needs to change the heading enough to pass a rock; longer arcs flag the trees beside a bend. |
    | ``arc_margin_m`` | 0.05 | m | added to the footprint on every side (LiDAR noise, the time to the next command). |
    | ``arc_evade_speed_mps`` | 0.3 | m/s | speed while the commanded arc is blocked: a tight evasive arc the robot can follow, a soft touch when none is clear. |
    | ``arc_max_curvature`` / ``arc_curvature_samples`` | 2.5 / 11 | 1/m / - | curvatures tried when the commanded arc is blocked: evenly spaced in +-max (2.5 1/m at 0.3 m/s is 0.75 rad/s). |
    | ``arc_best_effort`` | False | - | when no arc is clear, drive (at ``arc_evade_speed_mps``) the one whose swept footprint stays farthest from the returns instead of the commanded one: beside a rock, the commanded slow turn back to the trail swings the rear corner into it (Map B, ground truth: the robot scraped along rocks for 1-2 s before the contact), where the straight arc holds the gap. |
    | ``invalid_behavior`` | "creep_to_goal" | - | when ``centerline_valid`` is False: one of "stop", "creep", "creep_to_goal", "rotate_to_goal" (see ``fallback_command``). Default: occlusions (logs, branches) are short, so keep moving slowly toward the odometry goal; stopping would stall episodes. |
    | ``creep_speed_mps`` | 0.2 | m/s | v of the creep behaviours. |
    | ``goal_heading_gain`` | 1.0 | 1/s | omega = gain * goal bearing (rad) in the "*_to_goal" behaviours, clipped. |
    | ``turn_back_rotate_rad`` | 0.6 | rad | dead-end fallback (``fork_turn_back`` True, written by ``ForkChoice``): rotate in place while the goal point's bearing is larger, then follow the path back to the fork. |
    | ``rotate_gain`` | 1.5 | 1/s | omega = gain * bearing while rotating. |
    | ``recovery_speed_mps`` | -0.25 | m/s | v while ``stuck_recovery`` is True (written by ``StuckRecovery`` when the wheels slip on the spot: a back-off), omega 0; read when the key is present. Negative: backwards, within the env's reverse limit (-0.3 m/s in the recipes). |
    """

    lookahead_m: float = 1.0
    desired_speed_mps: float = 0.8
    max_linear_speed_mps: float = 1.2
    max_angular_speed_radps: float = 2.0
    use_velocity_scaled_lookahead: bool = False
    lookahead_time_s: float = 1.25
    min_lookahead_m: float = 0.6
    max_lookahead_m: float = 1.5
    use_curvature_regulation: bool = False
    curvature_min_radius_m: float = 1.0
    regulated_min_speed_mps: float = 0.25
    use_proximity_regulation: bool = False
    proximity_slow_m: float = 1.0
    proximity_stop_m: float = 0.3
    proximity_sector_rad: float = 0.35
    use_obstacle_avoidance: bool = False
    avoid_range_m: float = 1.5
    avoid_clearance_m: float = 0.35
    avoid_max_shift_m: float = 0.5
    avoid_shift_step_m: float = 0.1
    avoid_behind_m: float = 0.3
    avoid_best_effort: bool = False
    avoid_speed_mps: float | None = None
    use_arc_check: bool = False
    arc_check_m: float = 0.6
    arc_margin_m: float = 0.05
    arc_evade_speed_mps: float = 0.3
    arc_max_curvature: float = 2.5
    arc_curvature_samples: int = 11
    arc_best_effort: bool = False
    invalid_behavior: str = "creep_to_goal"
    creep_speed_mps: float = 0.2
    goal_heading_gain: float = 1.0
    turn_back_rotate_rad: float = 0.6
    rotate_gain: float = 1.5
    recovery_speed_mps: float = -0.25

    def __post_init__(self) -> None:
        V.check_positive(**{name: getattr(self, name) for name in _POSITIVE_PARAMS})
        self._check_speeds_and_ranges()
        self._check_arc_check()
        V.check_fallback(self.invalid_behavior, self.creep_speed_mps, self.max_linear_speed_mps)
        V.canonical_fields(self)

    def _check_speeds_and_ranges(self) -> None:
        v_max = self.max_linear_speed_mps
        if not 0.0 <= self.desired_speed_mps <= v_max:
            raise V.ConfigError(f"desired_speed_mps must be in [0, max_linear_speed_mps={v_max}], "
                                f"got {self.desired_speed_mps}")
        if self.min_lookahead_m > self.max_lookahead_m:
            raise V.ConfigError(f"min_lookahead_m ({self.min_lookahead_m}) must be <= max_lookahead_m "
                                f"({self.max_lookahead_m})")
        if not 0.0 <= self.regulated_min_speed_mps <= v_max:
            raise V.ConfigError(f"regulated_min_speed_mps must be in [0, max_linear_speed_mps], "
                                f"got {self.regulated_min_speed_mps}")
        if not 0.0 <= self.proximity_stop_m < self.proximity_slow_m:
            raise V.ConfigError(f"proximity_stop_m must be in [0, proximity_slow_m={self.proximity_slow_m}), "
                                f"got {self.proximity_stop_m}")
        if self.avoid_shift_step_m > self.avoid_max_shift_m:
            raise V.ConfigError(f"avoid_shift_step_m ({self.avoid_shift_step_m}) must be <= avoid_max_shift_m "
                                f"({self.avoid_max_shift_m})")
        if not -v_max <= self.recovery_speed_mps < 0.0:
            raise V.ConfigError(f"recovery_speed_mps must be in [-max_linear_speed_mps={-v_max}, 0), "
                                f"got {self.recovery_speed_mps}")
        if self.avoid_speed_mps is not None and not 0.0 < self.avoid_speed_mps <= v_max:
            raise V.ConfigError(f"avoid_speed_mps must be None or in (0, max_linear_speed_mps={v_max}], "
                                f"got {self.avoid_speed_mps}")

    def _check_arc_check(self) -> None:
        V.check_bool("use_arc_check", self.use_arc_check)
        V.check_bool("arc_best_effort", self.arc_best_effort)
        V.check_float("arc_margin_m", self.arc_margin_m, 0.0, 0.5)
        if self.arc_evade_speed_mps > self.max_linear_speed_mps:
            raise V.ConfigError(f"arc_evade_speed_mps must be in (0, max_linear_speed_mps="
                                f"{self.max_linear_speed_mps}], got {self.arc_evade_speed_mps}")
        V.check_int("arc_curvature_samples", self.arc_curvature_samples, low=2)

    def avoid_shifts(self) -> list[float]:
        """The shifts obstacle avoidance tries, in order: 0, then +-step, +-2 step, ... up to ``avoid_max_shift_m``
        (the first clear one is the smallest detour)."""
        step = self.avoid_shift_step_m
        steps = math.floor(self.avoid_max_shift_m / step + 1e-9)
        return [0.0] + [sign * i * step for i in range(1, steps + 1) for sign in (1.0, -1.0)]


class PurePursuit(TensorDictModuleBase):
    """Pure Pursuit on the perceived trail centerline, writing ``pp_action`` = (v m/s, omega rad/s).

    Control law (paper eqs. 8-12): pick the goal point g on ``centerline`` at distance L_d (interpolated along
    the polyline, see ``lookahead_point``), curvature kappa = 2 y_g / d^2 with d = |g| the actual distance
    (= L_d except when the trail starts beyond L_d), commanded speed v (constant, optionally regulated), and
    omega = v * kappa. If |omega| would exceed ``max_angular_speed_radps``, v is lowered to
    ``max_angular_speed_radps / |kappa|`` so the robot still drives the arc through g (clipping omega alone
    would widen the turn and cut the trail). Finally v is clipped to [0, ``max_linear_speed_mps``] and omega
    to +-``max_angular_speed_radps``. v is never negative: reversing on a trail is left to SAC.

    Defaults reproduce the paper's controller: fixed L_d, constant speed. The Nav2 Regulated Pure Pursuit
    features are opt-in by name, so "full model vs ablation" compares against the paper's Pure Pursuit and each
    feature is one config switch.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``params`` | None → ``PurePursuitParams()`` | - | the control law's parameters (:class:`PurePursuitParams`, whose table documents each one). |
    | ``**overrides`` | - | - | fields of ``params`` to replace, by name (``PurePursuit(**yaml_block)``, ``PurePursuit(params, lookahead_m=1.2)``); an unknown name is a ``ValueError`` listing the allowed ones. |
    | ``lidar_angles_rad`` | None | rad | ray angles (``env.lidar_angles_rad``, 0 = forward, CCW+); None: all rays count for proximity regulation; obstacle avoidance and the arc check need them. |
    | ``out_key`` | "pp_action" | - | where (v, omega) is written. |

    ``pp.params`` is the :class:`PurePursuitParams` it runs with.

    Keys read (only those the configuration needs): ``centerline`` [..., K, 2] float (robot frame, metres,
    ordered from the robot outward), ``centerline_valid`` [..., 1] bool, ``velocity`` [..., 2] (with
    velocity-scaled lookahead), ``lidar`` [..., N] (with proximity regulation, obstacle avoidance or the arc
    check), ``goal_rel`` [..., 2] (with the "*_to_goal" behaviours), ``fork_turn_back`` [..., 1] (optional, read
    when present: the dead-end fallback; not in ``in_keys``, so envs without ``ForkChoice`` need not have it),
    ``stuck_recovery`` [..., 1] (optional the same way, written by ``StuckRecovery``: a back-off at
    ``recovery_speed_mps``).
    Keys written: ``out_key`` [..., 2], ``pp_curvature`` [..., 1] (kappa of the trail, 1/m, left positive, 0 when
    the centerline is invalid; read by ``ActionBlend(mode="curvature")``), ``pp_lookahead_m`` [..., 1] (L_d, for
    logging), ``pp_goal_point`` [..., 2] and ``pp_avoid_shift`` [..., 1] (below). Any leading batch dims;
    non-finite centerline points mark the centerline invalid, non-finite LiDAR ranges count as "no return", so
    the output never holds NaN.

    The goal point it steered at, ``pp_goal_point`` (robot frame, m): g of eq. 11 on the path Pure Pursuit
    tracked, i.e. the centerline moved by ``pp_avoid_shift`` along its normals (``_normals``) when obstacle
    avoidance shifts it, the centerline itself otherwise; the point at distance L_d, or the path's first point
    when the path starts beyond L_d (``lookahead_point``). kappa (``pp_curvature``) is the arc through it. It is
    the point of the Pure Pursuit law (the arc check may then drive another arc); the turn-back rotation aims at
    the point on the unshifted path. ``pp_avoid_shift`` (m, left positive) is the shift chosen by ``avoidance``: 0 without obstacle
    avoidance, with nothing on the path, with no clear shift (unless ``avoid_best_effort``), and on a centerline
    of fewer than 2 points. Both are 0 when ``centerline_valid`` is False (or the centerline has no points).
    """

    def __init__(
        self,
        params: PurePursuitParams | None = None,
        *,
        lidar_angles_rad: Sequence[float] | torch.Tensor | None = None,
        out_key: str = "pp_action",
        **overrides,
    ) -> None:
        super().__init__()
        self.params = p = V.with_overrides(PurePursuitParams, params, overrides, "PurePursuit")
        if p.use_obstacle_avoidance and lidar_angles_rad is None:
            raise V.ConfigError("use_obstacle_avoidance=True needs lidar_angles_rad (the env's env.lidar_angles_rad)")
        if p.use_arc_check and lidar_angles_rad is None:
            raise V.ConfigError("use_arc_check=True needs lidar_angles_rad (the env's env.lidar_angles_rad)")
        # not persistent: derived from the parameters and the env's ray angles, not learned, so a checkpoint of an
        # actor with Pure Pursuit inside loads whether or not the LiDAR options were on when it was saved
        self.register_buffer("avoid_shifts_m", torch.tensor(p.avoid_shifts(), dtype=torch.float32), persistent=False)
        self.register_buffer("arc_curvatures", torch.linspace(-p.arc_max_curvature, p.arc_max_curvature,
                                                              p.arc_curvature_samples), persistent=False)
        if lidar_angles_rad is None:
            self.lidar_angles_rad = None
        else:
            self.register_buffer(
                "lidar_angles_rad", torch.as_tensor(lidar_angles_rad, dtype=torch.float32).flatten(), persistent=False
            )
        self.in_keys = ["centerline", "centerline_valid"]
        if p.use_velocity_scaled_lookahead:
            self.in_keys.append("velocity")
        if p.use_proximity_regulation or p.use_obstacle_avoidance or p.use_arc_check:
            self.in_keys.append("lidar")
        if p.invalid_behavior.endswith("_to_goal"):
            self.in_keys.append("goal_rel")
        self.out_keys = [out_key, "pp_curvature", "pp_lookahead_m", "pp_goal_point", "pp_avoid_shift"]

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        state_dict.pop(prefix + "lidar_angles_rad", None)  # saved by versions that kept the ray angles persistent
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def _lookahead(self, velocity: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
        p = self.params
        if not p.use_velocity_scaled_lookahead:
            return torch.full_like(like, p.lookahead_m)
        if velocity is None:
            raise ValueError("use_velocity_scaled_lookahead=True needs velocity")
        speed = torch.nan_to_num(velocity[..., 0:1], nan=0.0, posinf=0.0, neginf=0.0).abs()
        return (speed * p.lookahead_time_s).clamp(p.min_lookahead_m, p.max_lookahead_m).to(like)

    def _ranges(self, lidar: torch.Tensor) -> torch.Tensor:
        """LiDAR ranges with non-finite values as "no return" (inf), checked against ``lidar_angles_rad``."""
        ranges = torch.nan_to_num(lidar, nan=math.inf, neginf=math.inf)
        if self.lidar_angles_rad is not None and self.lidar_angles_rad.numel() != ranges.shape[-1]:
            raise ValueError(
                f"lidar_angles_rad has {self.lidar_angles_rad.numel()} angles but lidar has {ranges.shape[-1]} rays"
            )
        return ranges

    def _return_points(self, ranges: torch.Tensor, reach_m: float) -> torch.Tensor:
        """The returns ``ranges`` [..., N] (cleaned by ``_ranges``) as robot-frame points [..., N, 2], each range
        clamped to ``reach_m`` (no return: a finite point out of reach, so no inf - inf downstream)."""
        ranges = ranges.clamp(max=reach_m)
        angles = self.lidar_angles_rad.to(ranges)
        return torch.stack([ranges * torch.cos(angles), ranges * torch.sin(angles)], dim=-1)

    def _proximity_scale(self, lidar: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
        p = self.params
        if not p.use_proximity_regulation:
            return torch.ones_like(like)
        if lidar is None:
            raise ValueError("use_proximity_regulation=True needs lidar")
        ranges = self._ranges(lidar.to(like))
        if self.lidar_angles_rad is not None:
            in_sector = self.lidar_angles_rad.abs() <= p.proximity_sector_rad
            ranges = torch.where(in_sector, ranges, torch.full_like(ranges, math.inf))
        nearest = ranges.amin(dim=-1, keepdim=True)
        scale = (nearest - p.proximity_stop_m) / (p.proximity_slow_m - p.proximity_stop_m)
        return scale.clamp(0.0, 1.0)

    def safety_checked(self, v: torch.Tensor, omega: torch.Tensor, lidar: torch.Tensor | None,
                       recovery: torch.Tensor | None, arc_check: bool | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(v, omega) [..., 1] after this controller's safety stage: the arc check (``use_arc_check``, or
        ``arc_check`` when given) against ``lidar``, then the back-off (``recovery_speed_mps``, 0) where
        ``recovery`` (``stuck_recovery``) is True. The last step of :meth:`command`, and what
        ``tr_forest.modules.ActionShield`` runs on a blended command."""
        if self.params.use_arc_check if arc_check is None else arc_check:
            v, omega = self._arc_checked(v, omega, lidar, v)
        if recovery is not None:
            back = recovery.to(torch.bool).reshape(v.shape)
            v = torch.where(back, torch.full_like(v, self.params.recovery_speed_mps), v)
            omega = torch.where(back, torch.zeros_like(omega), omega)
        return v, omega

    def _arc_checked(self, v: torch.Tensor, omega: torch.Tensor, lidar: torch.Tensor | None,
                     like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(v, omega) after the arc check (``use_arc_check``; ``tr_forest.modules.arc_check.safe_command``)."""
        p = self.params
        if lidar is None:
            raise ValueError("use_arc_check=True needs lidar")
        ranges = self._ranges(lidar.to(like))
        reach = p.arc_check_m + 1.0  # farther returns cannot touch a footprint swept over arc_check_m
        v, omega, _ = safe_command(
            v, omega, self._return_points(ranges, reach), ranges <= reach, half_length_m=FOOTPRINT_HALF_LENGTH_M + p.arc_margin_m,
            half_width_m=FOOTPRINT_HALF_WIDTH_M + p.arc_margin_m, check_m=p.arc_check_m,
            curvatures=self.arc_curvatures, evade_speed_mps=p.arc_evade_speed_mps, best_effort=p.arc_best_effort)
        return v, omega.clamp(-p.max_angular_speed_radps, p.max_angular_speed_radps)

    def avoidance_shift(self, points: torch.Tensor, lidar: torch.Tensor) -> torch.Tensor:
        """The sideways shift [..., 1] (m, left positive) of the path ``points`` [..., K, 2] that clears the LiDAR
        returns ``lidar`` [..., N]: 0 when nothing blocks it or no tried shift is clear (see ``avoidance``)."""
        return self.avoidance(points, lidar)[0]

    def avoidance(self, points: torch.Tensor, lidar: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(the shift [..., 1] of ``avoidance_shift``, whether the unshifted path is blocked [..., 1] bool).

        Returns ahead and beside the robot count (x > -``avoid_behind_m``; the chassis' rear is at -0.25 m): while the robot passes an
        obstacle the shift must hold, and the rays see nothing nearer than 0.34 m, so an obstacle counted only
        ahead would vanish before it is passed and the robot steer back into it. A path is the polyline up to
        ``avoid_range_m`` of arc, moved by the shift along its normals; it is clear when every counted return is at
        least ``avoid_clearance_m`` from each of its segments. The side tried first at each shift size is away
        from the returns blocking the unshifted path (the sum of their sides): a choice that does not flip as the
        view of the obstacle changes."""
        if points.shape[-2] < 2:
            zero = torch.zeros((*points.shape[:-2], 1), dtype=points.dtype, device=points.device)
            return zero, zero.to(torch.bool)
        p = self.params
        returns, counted, near = self._counted_returns(points, lidar)
        normals = _normals(points)
        # which side the blocking returns lie on, from the path as it is: pass on the other side (where a
        # trail centred on the path has more room); a tie (or nothing blocking) goes left
        dist0, side0 = _segment_offsets(returns, points, normals)  # [..., N, S] each
        blocking = (dist0 < p.avoid_clearance_m) & counted[..., :, None] & near[..., None, :]
        lean = torch.where(blocking, side0, torch.zeros_like(side0)).sum((-1, -2))  # [...]
        away = torch.where(lean > 0, -1.0, 1.0).to(points).unsqueeze(-1)  # [..., 1]
        # [..., M]: 0, away * step, -away * step, away * 2 step, ... (the buffer is 0, +step, -step, ...)
        shifts = self.avoid_shifts_m.to(points) * away
        moved = points.unsqueeze(-3) + shifts[..., :, None, None] * normals.unsqueeze(-3)  # [..., M, K, 2]
        dist, _ = _segment_offsets(returns.unsqueeze(-3), moved, normals.unsqueeze(-3))  # [..., M, N, S]
        counted_near = counted[..., None, :, None] & near[..., None, None, :]
        clear = ~((dist < p.avoid_clearance_m) & counted_near).flatten(-2).any(-1)  # [..., M]
        choice = clear.to(torch.int64).argmax(-1, keepdim=True)  # the first clear shift (0 when none is)
        if p.avoid_best_effort:
            # no clear shift: the one that keeps the nearest counted return farthest from the path (the widest
            # squeeze), rather than the unshifted path straight into the obstacle
            gap = torch.where(counted_near, dist, torch.full_like(dist, math.inf)).flatten(-2).amin(-1)  # [..., M]
            widest = gap.argmax(-1, keepdim=True)
            choice = torch.where(clear.any(-1, keepdim=True), choice, widest)
        return shifts.gather(-1, choice), ~clear[..., :1]

    def _counted_returns(self, points: torch.Tensor, lidar: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """For ``avoidance``: the LiDAR returns as points [..., N, 2], which of them count [..., N] (ahead of
        -``avoid_behind_m`` and within reach of the near path), and which segments of ``points`` are near [..., K-1]
        (arc length of their start below ``avoid_range_m``)."""
        p = self.params
        ranges = self._ranges(lidar)
        far = p.avoid_range_m + p.avoid_clearance_m
        returns = self._return_points(ranges, far + 1.0)  # [..., N, 2]
        counted = (returns[..., 0] > -p.avoid_behind_m) & (ranges <= far)  # [..., N]
        seg = points[..., 1:, :] - points[..., :-1, :]
        arc = torch.cat([torch.zeros_like(seg[..., :1, 0]), seg.norm(dim=-1).cumsum(-1)[..., :-1]], dim=-1)
        return returns, counted, arc < p.avoid_range_m

    def _goal(self, points: torch.Tensor, lookahead: torch.Tensor, lidar: torch.Tensor | None, like: torch.Tensor):
        """The goal point g [..., 2] on the tracked path, kappa [..., 1] of the arc through it, the avoidance shift
        [..., 1] the path was moved by, and whether the unshifted path is blocked [..., 1] (None without
        avoidance). ``points`` [..., K, 2] is the cleaned centerline; K = 0 gives g = 0, kappa = 0."""
        shift, blocked = torch.zeros_like(like), None
        if points.shape[-2] == 0:
            goal = torch.zeros((*like.shape[:-1], 2), dtype=like.dtype, device=like.device)
            return goal, torch.zeros_like(like), shift, blocked
        if self.params.use_obstacle_avoidance:
            if lidar is None:
                raise ValueError("use_obstacle_avoidance=True needs lidar")
            shift, blocked = self.avoidance(points, lidar.to(points))
            points = points + shift.unsqueeze(-1) * _normals(points)
        goal = lookahead_point(points, lookahead)
        dist_sq = (goal * goal).sum(-1, keepdim=True)
        return goal, 2.0 * goal[..., 1:2] / dist_sq.clamp_min(_EPS), shift, blocked

    def _speed(self, kappa: torch.Tensor, proximity: torch.Tensor, blocked: torch.Tensor | None,
               like: torch.Tensor) -> torch.Tensor:
        """v on the trail [..., 1]: the cruise speed, regulated (curvature, proximity, a blocked path), lowered so
        that omega = v * kappa stays within ``max_angular_speed_radps``, clipped to [0, v_max]."""
        p = self.params
        speed = torch.full_like(like, p.desired_speed_mps)
        if p.use_curvature_regulation:
            radius_ratio = 1.0 / (kappa.abs() * p.curvature_min_radius_m).clamp_min(_EPS)
            floor = min(p.regulated_min_speed_mps, p.desired_speed_mps)
            speed = (speed * radius_ratio.clamp(max=1.0)).clamp_min(floor)
        speed = speed * proximity
        if blocked is not None and p.avoid_speed_mps is not None:
            speed = torch.where(blocked, speed.clamp(max=p.avoid_speed_mps), speed)
        # Keep the arc through g when omega saturates: slow down instead of widening the turn.
        speed = torch.minimum(speed, p.max_angular_speed_radps / kappa.abs().clamp_min(_EPS))
        return speed.clamp(0.0, p.max_linear_speed_mps)

    def _turned_back(self, v: torch.Tensor, omega: torch.Tensor, goal: torch.Tensor, valid: torch.Tensor,
                     turn_back: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(v, omega) of the dead-end fallback: rotate in place towards g while its bearing exceeds
        ``turn_back_rotate_rad`` (see ``command``)."""
        p = self.params
        bearing = torch.atan2(goal[..., 1:2], goal[..., 0:1])
        rotate = turn_back.to(torch.bool).reshape(valid.shape) & valid & (bearing.abs() > p.turn_back_rotate_rad)
        v = torch.where(rotate, torch.zeros_like(v), v)
        return v, torch.where(rotate, p.rotate_gain * bearing, omega)

    def command(
        self,
        centerline: torch.Tensor,
        centerline_valid: torch.Tensor,
        velocity: torch.Tensor | None = None,
        lidar: torch.Tensor | None = None,
        goal_rel: torch.Tensor | None = None,
        turn_back: torch.Tensor | None = None,
        recovery: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The control law on tensors: returns (action [..., 2], kappa [..., 1], L_d [..., 1], the goal point g
        [..., 2] it steered at (``pp_goal_point``), the avoidance shift [..., 1] (``pp_avoid_shift``)).

        ``turn_back`` [..., 1] bool (``fork_turn_back``): the centerline is a path back to the last fork (it starts
        behind the robot); while the goal point's bearing exceeds ``turn_back_rotate_rad`` the robot rotates in
        place towards it (v = 0, omega = ``rotate_gain`` * bearing, clipped), then Pure Pursuit follows the path.
        ``recovery`` [..., 1] bool (``stuck_recovery``): back off, (``recovery_speed_mps``, 0), whatever else
        holds."""
        p = self.params
        points, valid = clean_centerline(centerline, centerline_valid)
        like = valid.to(points.dtype)
        lookahead = self._lookahead(velocity, like)
        proximity = self._proximity_scale(lidar, like)
        goal, kappa, shift, blocked = self._goal(points, lookahead, lidar, like)
        speed = self._speed(kappa, proximity, blocked, like)
        omega = speed * kappa
        v_fb, omega_fb = fallback_command(
            p.invalid_behavior,
            p.creep_speed_mps * proximity,
            None if goal_rel is None else torch.nan_to_num(goal_rel.to(like)),
            p.goal_heading_gain,
            p.max_angular_speed_radps,
        )
        v = torch.where(valid, speed, v_fb).clamp(0.0, p.max_linear_speed_mps)
        omega = torch.where(valid, omega, omega_fb)
        if turn_back is not None:
            # the rotation aims at the unshifted path: turning in place swings the LiDAR returns from one side to
            # the other, and so the avoidance shift, and a goal point on the shifted path flipped the turn's
            # direction every few steps (a robot rotating back and forth beside a tree until "stuck")
            shifted = p.use_obstacle_avoidance and points.shape[-2] > 0  # else the goal is on the path already
            plain = lookahead_point(points, lookahead) if shifted else goal
            v, omega = self._turned_back(v, omega, plain, valid, turn_back)
        omega = omega.clamp(-p.max_angular_speed_radps, p.max_angular_speed_radps)
        v, omega = self.safety_checked(v, omega, lidar, recovery)
        kappa = torch.where(valid, kappa, torch.zeros_like(kappa))
        goal = torch.where(valid, goal, torch.zeros_like(goal))
        return torch.cat([v, omega], dim=-1), kappa, lookahead, goal, torch.where(valid, shift, torch.zeros_like(shift))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action, kappa, lookahead, goal, shift = self.command(
            tensordict.get("centerline"),
            tensordict.get("centerline_valid"),
            velocity=tensordict.get("velocity", None),
            lidar=tensordict.get("lidar", None),
            goal_rel=tensordict.get("goal_rel", None),
            turn_back=tensordict.get("fork_turn_back", None),
            recovery=tensordict.get("stuck_recovery", None),
        )
        for key, value in zip(self.out_keys, (action, kappa, lookahead, goal, shift)):
            tensordict.set(key, value)
        return tensordict
