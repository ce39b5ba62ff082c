"""Recovery from wheel slip: :class:`StuckRecovery` sees that the robot is not moving while its wheels say it is,
and asks Pure Pursuit to back off.

On Map B a skid-steer robot that climbs a root at a slant can hang on it with all four wheels spinning: the wheel
odometry goes on counting 0.5-0.8 m/s while the chassis stays put, nothing touches an obstacle, and the episode
ends "stuck" six seconds later. Going on is what fails (the same wheels on the same root); backing off 30 cm and
coming at the root again from where Pure Pursuit then steers gets over it.

**What shows the slip.** The LiDAR. The static world seen now is compared with the world seen ``window_steps``
ago under two hypotheses: the robot moved as the odometry says, or it did not move at all. Each hypothesis moves
the old returns into the robot's present frame; its residual is the median distance from each of them to the
nearest present return. When the odometry claims at least ``min_odom_m`` over the window, yet the unmoved scan
fits within ``static_residual_m`` and ``residual_ratio`` times better than the moved one, the wheels slip. A
scan-matching check of odometry, not a model of the wheels: it needs no threshold on currents or torques, which
the simulator's robot does not report, and a robot that really drives is never flagged, since its old scan then
fits only where the odometry puts it.

**What it writes.** ``stuck_recovery`` (bool [*B, 1]): True on the ``backoff_steps`` control steps of a back-off.
``PurePursuit`` reads it (optional key, like ``fork_turn_back``) and drives straight back at its
``recovery_speed_mps`` while it is True. Bounded: at most ``max_backoffs`` per episode, and after each the window
starts afresh, so a robot that stays stuck ends as it would have, only later.

Keys read: ``lidar`` [*B, N] (ranges, ``lidar_angles_rad`` of the env), ``odom`` [*B, 3] (x, y, yaw of the wheel
odometry). Nothing privileged.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite

from tr_forest import validation as V
from tr_forest.trail.geometry import move_points
from tr_forest.transforms._common import StatefulPerceptionTransform, base_env_attribute

__all__ = ["SlipMonitor", "SlipMonitorParams", "StuckRecovery"]


@dataclass(frozen=True)
class SlipMonitorParams:
    """Parameters of :class:`SlipMonitor` (and of :class:`StuckRecovery`, which passes them on).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``window_steps`` | 10 | control steps | the present scan and odometry are compared with those of this many steps ago (1 s at 10 Hz): long enough for 0.8 m/s to move the world 0.8 m, short enough to react before the env's 6 s stuck limit. |
    | ``min_odom_m`` | 0.25 | m | the odometry must claim at least this displacement over the window for a slip to be judged: slower, the two hypotheses are too alike to tell apart. |
    | ``static_residual_m`` | 0.08 | m | the unmoved old scan must fit the present one within this median residual. The LiDAR's noise is 5 mm, but a robot rocking on a root turns a little: 1° of yaw moves a trunk 10 m away by 17 cm. Driving, the unmoved scan is off by 0.5-1 m on Map B. |
    | ``residual_ratio`` | 3.0 | - | and fit this many times better than the scan moved by the odometry. |
    | ``max_range_m`` | 11.5 | m | returns at or beyond this are not matched: the env's LiDAR reads 12 m where a ray hits nothing. Far returns count: on open Map B ground often only 5-8 returns lie within 6 m, and a far return fits the unmoved scan as exactly as a near one. |
    | ``min_returns`` | 5 | - | with fewer returns within ``max_range_m`` in either scan nothing is judged (open ground). |
    | ``confirm_steps`` | 3 | control steps | slip judged on this many consecutive steps starts a back-off. |
    | ``backoff_steps`` | 12 | control steps | length of a back-off (1.2 s; at -0.25 m/s about 30 cm). |
    | ``max_backoffs`` | 4 | - | back-offs per episode, at most. |
    """

    window_steps: int = 10
    min_odom_m: float = 0.25
    static_residual_m: float = 0.08
    residual_ratio: float = 3.0
    max_range_m: float = 11.5
    min_returns: int = 5
    confirm_steps: int = 3
    backoff_steps: int = 12
    max_backoffs: int = 4

    def __post_init__(self):
        for name in ("window_steps", "confirm_steps", "backoff_steps", "min_returns"):
            V.check_int(name, getattr(self, name), low=1)
        V.check_int("max_backoffs", self.max_backoffs, low=0)
        V.check_positive(min_odom_m=self.min_odom_m, static_residual_m=self.static_residual_m,
                         max_range_m=self.max_range_m)
        V.check_float("residual_ratio", self.residual_ratio, low=1.0)
        V.canonical_fields(self)  # a YAML 1 reads as 1.0


def _points(ranges: np.ndarray, angles: np.ndarray, max_range_m: float) -> np.ndarray:
    hit = ranges < max_range_m
    return np.stack([ranges[hit] * np.cos(angles[hit]), ranges[hit] * np.sin(angles[hit])], axis=-1)


class SlipMonitor:
    """One env's slip check and back-off timer (plain numpy; see the module doc). :meth:`step` takes one control
    step's LiDAR ranges and odometry and says whether this step is a back-off step."""

    def __init__(self, angles_rad: np.ndarray, params: SlipMonitorParams | None = None):
        self.params = params or SlipMonitorParams()
        self.angles = np.asarray(angles_rad, dtype=np.float64)
        self.reset()

    def reset(self) -> None:
        self.history: deque = deque(maxlen=self.params.window_steps + 1)
        self.slip_count = 0
        self.backoff_left = 0
        self.backoffs = 0

    def residuals(self, ranges_then: np.ndarray, odom_then: np.ndarray, ranges_now: np.ndarray,
                  odom_now: np.ndarray) -> tuple[float, float] | None:
        """(median residual of the unmoved old scan, of the old scan moved by the odometry), metres; None with
        fewer than ``min_returns`` returns in either scan."""
        p = self.params
        then = _points(ranges_then, self.angles, p.max_range_m)
        now = _points(ranges_now, self.angles, p.max_range_m)
        if len(then) < p.min_returns or len(now) < p.min_returns:
            return None
        tree = cKDTree(now)
        static = float(np.median(tree.query(then)[0]))
        moved = float(np.median(tree.query(move_points(then, odom_then, odom_now))[0]))
        return static, moved

    def slipping(self, ranges: np.ndarray, odom: np.ndarray) -> bool:
        """Whether the wheels slip now, judged against the oldest step of the window (False until it is full)."""
        p = self.params
        if len(self.history) <= p.window_steps:
            return False
        ranges_then, odom_then = self.history[0]
        if np.linalg.norm(odom[:2] - odom_then[:2]) < p.min_odom_m:
            return False
        res = self.residuals(ranges_then, odom_then, ranges, odom)
        return res is not None and res[0] <= p.static_residual_m and res[0] * p.residual_ratio <= res[1]

    def step(self, ranges: np.ndarray, odom: np.ndarray) -> bool:
        p = self.params
        if self.backoff_left > 0:
            self.backoff_left -= 1
            if self.backoff_left == 0:
                self.history.clear()  # the window starts afresh behind the back-off
            return True
        self.history.append((np.asarray(ranges, np.float64).copy(), np.asarray(odom, np.float64).copy()))
        self.slip_count = self.slip_count + 1 if self.slipping(ranges, odom) else 0
        if self.slip_count >= p.confirm_steps and self.backoffs < p.max_backoffs:
            self.slip_count, self.backoffs = 0, self.backoffs + 1
            self.backoff_left = p.backoff_steps - 1
            return True
        return False


class StuckRecovery(StatefulPerceptionTransform):
    """Writes ``stuck_recovery`` (see the module doc): one :class:`SlipMonitor` per env. Every keyword beyond those
    below is a field of :class:`SlipMonitorParams` (its table documents them).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``lidar_angles_rad`` | None → ``parent.base_env.lidar_angles_rad`` | rad | the ray angles of ``lidar`` (0 = forward, CCW+). |
    | ``lidar_key``, ``odom_key`` | "lidar", "odom" | - | key names read. |
    """

    OUT_KEYS = ("stuck_recovery",)

    def __init__(self, lidar_angles_rad=None, *, lidar_key: str = "lidar", odom_key: str = "odom", **params):
        super().__init__(in_keys=[lidar_key, odom_key], out_keys=list(self.OUT_KEYS))
        self.params = V.with_overrides(SlipMonitorParams, None, params, "StuckRecovery")
        self._angles = None if lidar_angles_rad is None else np.asarray(lidar_angles_rad, dtype=np.float64)
        self.lidar_key, self.odom_key = lidar_key, odom_key
        self._monitors: list[SlipMonitor] = []

    def _angles_rad(self) -> np.ndarray:
        if self._angles is None:
            angles = base_env_attribute(self, "lidar_angles_rad")
            if angles is None:
                raise ValueError("StuckRecovery needs lidar_angles_rad (pass it, or put it under a ForestTrailEnv)")
            self._angles = np.asarray(angles, dtype=np.float64)
        return self._angles

    def _process(self, td: TensorDictBase, reset: np.ndarray | None) -> TensorDictBase:
        lidar_t = td.get(self.lidar_key)
        batch_shape = lidar_t.shape[:-1]
        n = int(np.prod(tuple(batch_shape))) if len(batch_shape) else 1
        if len(self._monitors) != n:
            self._monitors = [SlipMonitor(self._angles_rad(), self.params) for _ in range(n)]
        lidar = lidar_t.reshape(n, -1).cpu().numpy()
        odom = td.get(self.odom_key).reshape(n, 3).cpu().numpy().astype(np.float64)
        backing = np.zeros(n, bool)
        for e, monitor in enumerate(self._monitors):
            if reset is not None:
                if not reset[e]:
                    continue
                monitor.reset()
            backing[e] = monitor.step(lidar[e], odom[e])
        td.set("stuck_recovery", torch.as_tensor(backing, device=lidar_t.device).reshape(*batch_shape, 1))
        return td

    def _batch_shape(self, tensordict_reset: TensorDictBase) -> torch.Size:
        return tensordict_reset.get(self.lidar_key).shape[:-1]

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        missing = [key for key in (self.lidar_key, self.odom_key) if key not in observation_spec.keys(True)]
        if missing:
            raise KeyError(f"StuckRecovery needs {missing} in the observation spec")
        b, dev = observation_spec.shape, observation_spec.device
        observation_spec["stuck_recovery"] = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=dev)
        return observation_spec
