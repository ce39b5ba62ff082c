"""Temporal carry-over of the centerline: :class:`CenterlineCarryOver`.

The camera may run slower than the control loop (``camera_fresh`` False between frames) and the trail may vanish
for a few frames (occluders, a sharp turn leaving the view). Between measurements the last measured centerline is
still the best estimate of where the trail is, provided it is moved with the robot: a robot-frame centerline
measured at odometry pose ``P0`` is expressed at the current pose ``P1`` through the odometry delta
``P1⁻¹ ∘ P0``. Odometry drifts, but over the ~1 s this bridges its error is centimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDictBase

from tr_forest.trail.geometry import arc_length, move_points, resample_polyline, trim_to_foot
from tr_forest.transforms._common import (
    CENTERLINE_KEYS,
    StatefulPerceptionTransform,
    base_env_attribute,
    batch_reset_mask,
)

__all__ = ["CENTERLINE_KEYS", "CenterlineCarryOver", "base_env_attribute", "batch_reset_mask", "move_points"]

@dataclass
class _Memory:
    branches: np.ndarray  # (N, K, 2) at the pose of measurement, branches[0] is the centerline
    branches_valid: np.ndarray  # (N,)
    half_width: float
    pose: np.ndarray  # odometry pose of the measurement
    age: int = 0  # control steps since the measurement


def _moved(memory: _Memory, pose: np.ndarray, num_points: int) -> tuple[np.ndarray, np.ndarray]:
    """The remembered branches moved by odometry to ``pose``, cut at the robot's foot and resampled; a branch
    driven past its far end (nothing of it ahead any more) becomes invalid."""
    moved = np.zeros_like(memory.branches)
    moved_valid = memory.branches_valid.copy()
    for b in np.nonzero(memory.branches_valid)[0]:
        line = trim_to_foot(move_points(memory.branches[b].astype(np.float64), memory.pose, pose))
        moved[b] = resample_polyline(line, num_points)
        moved_valid[b] = np.linalg.norm(moved[b][-1] - moved[b][0]) > 1e-3
    return moved, moved_valid


def _write(td: TensorDictBase, batch_shape, device, branches, branches_valid, valid, half_width, age) -> None:
    """The carried-over centerline keys, from flat per-env arrays back to the batch shape."""
    num_branches, num_points = branches.shape[1], branches.shape[2]
    branches_out = torch.as_tensor(branches, dtype=torch.float32, device=device)
    td.set("centerline_branches", branches_out.reshape(*batch_shape, num_branches, num_points, 2))
    td.set("centerline", branches_out[:, 0].reshape(*batch_shape, num_points, 2).clone())
    td.set("centerline_branches_valid",
           torch.as_tensor(branches_valid, dtype=torch.bool, device=device).reshape(*batch_shape, num_branches))
    td.set("centerline_valid", torch.as_tensor(valid, dtype=torch.bool, device=device).reshape(*batch_shape, 1))
    td.set("centerline_half_width",
           torch.as_tensor(half_width, dtype=torch.float32, device=device).reshape(*batch_shape, 1))
    td.set("centerline_age", torch.as_tensor(age, dtype=torch.float32, device=device).reshape(*batch_shape, 1))


class CenterlineCarryOver(StatefulPerceptionTransform):
    """Bridge camera gaps and short trail losses with the last measured centerline, moved by odometry.

    Placed right after :class:`~tr_forest.transforms.TrailCenterline`. On each step, per env:

    * a **fresh measurement** (``centerline_valid`` and ``centerline_age == 0``) is stored with the current
      ``odom`` pose and passed through, its near part (``smoothing_m``) smoothed with the previous measurement
      moved by odometry;
    * otherwise (a stale camera frame, or a fresh frame where no trail was found) the stored centerline and
      branches are moved into the current robot frame by the odometry delta, cut at the robot's foot and resampled
      (so point 0 stays the foot), and written with ``centerline_valid`` True and ``centerline_age`` = steps since the
      measurement, as long as that age is at most ``max_age_steps``;
    * past ``max_age_steps`` (or with nothing stored) the centerline is invalid: zeros, ``centerline_valid``
      False, and ``centerline_age`` keeps counting the steps since the last valid measurement.

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``max_age_steps`` | 10 | control steps | oldest centerline still trusted (1 s at 10 Hz). Longer bridges longer occlusions but lets odometry drift and trail changes (a fork appearing) go unseen longer. |
    | ``smoothing_m`` / ``smoothing_gain`` / ``outlier_m`` | 1.5 / 0.1 / 0.4 | m / - / m | temporal smoothing of a fresh measurement's near part with the previous one moved by odometry (see ``_smooth``): the weight of the new measurement ramps from ``smoothing_gain`` at the robot's foot to 1 at ``smoothing_m`` of arc. A small gain makes the near part a trail memory: the ground under the robot as it was seen 1-1.5 m ahead, where the view measures it best, instead of each frame's extrapolation; 0.05 lowers the centerline's lateral error on every map (Map B: median 12.9 -> 7.4 cm, ``artifacts/fork_targets/README.md``), but a small gain also takes longer to follow a real change of the near trail (a turn-back at a dead end). 0.1 is the balance the recipes drive with: 8.1 cm against 12.0 cm (gain 0.4) median centerline lateral error on Map B (``docs/RESULTS.md``, *Forks, dead ends and rugged trails*). ``smoothing_m=0`` turns it off (a fresh measurement then passes through unchanged). |
    | ``enabled`` | True | - | False passes everything through (the "no memory" ablation), leaving the age written by ``TrailCenterline`` (steps since its camera frame). |
    | ``odom_key`` | "odom" | - | odometry pose (x, y, theta) in the start frame. |

    Keys read and overwritten: ``centerline``, ``centerline_valid``, ``centerline_branches``,
    ``centerline_branches_valid``, ``centerline_half_width``, ``centerline_age`` (no new keys, so no spec change).
    State is per env and cleared on reset for the envs being reset.
    """

    KEYS = CENTERLINE_KEYS

    def __init__(self, max_age_steps: int = 10, *, enabled: bool = True, odom_key: str = "odom",
                 smoothing_m: float = 1.5, smoothing_gain: float = 0.1, outlier_m: float = 0.4):
        if isinstance(max_age_steps, bool) or not isinstance(max_age_steps, (int, np.integer)) or max_age_steps < 0:
            raise ValueError(f"max_age_steps must be an integer >= 0, got {max_age_steps!r}")
        if not isinstance(enabled, bool):
            raise ValueError(f"enabled must be a bool, got {enabled!r}")  # noqa: TRY004 - config errors are ValueErrors
        super().__init__(in_keys=[*self.KEYS, odom_key], out_keys=list(self.KEYS))
        for name, value in (("smoothing_m", smoothing_m), ("outlier_m", outlier_m)):
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if not (isinstance(smoothing_gain, (int, float)) and 0.0 < smoothing_gain <= 1.0):
            raise ValueError(f"smoothing_gain must be in (0, 1], got {smoothing_gain!r}")
        self.max_age_steps = int(max_age_steps)
        self.smoothing_m, self.smoothing_gain, self.outlier_m = float(smoothing_m), float(smoothing_gain), float(outlier_m)
        self.enabled = enabled
        self.odom_key = odom_key
        self._memory: list[_Memory | None] = []
        self._since_valid: np.ndarray = np.zeros(0)

    def _process(self, td: TensorDictBase, reset: np.ndarray | None) -> TensorDictBase:
        if not self.enabled:
            return td

        branches_t = td.get("centerline_branches")
        batch_shape = branches_t.shape[:-3]
        num_branches, num_points = branches_t.shape[-3], branches_t.shape[-2]
        n = int(np.prod(tuple(batch_shape))) if len(batch_shape) else 1
        if len(self._memory) != n:
            self._memory, self._since_valid = [None] * n, np.zeros(n)
        branches = branches_t.reshape(n, num_branches, num_points, 2).cpu().numpy().copy()
        branches_valid = td.get("centerline_branches_valid").reshape(n, num_branches).cpu().numpy().copy()
        valid = td.get("centerline_valid").reshape(n).cpu().numpy().copy()
        half_width = td.get("centerline_half_width").reshape(n).cpu().numpy().copy()
        age = td.get("centerline_age").reshape(n).cpu().numpy().copy()
        odom = td.get(self.odom_key).reshape(n, -1).cpu().numpy().astype(np.float64)

        for k in range(n):
            if reset is not None:
                if not reset[k]:
                    continue  # TorchRL keeps this env's current values
                self._memory[k], self._since_valid[k] = None, 0.0
            if valid[k] and age[k] == 0:
                memory = self._memory[k]
                if self.smoothing_m > 0 and memory is not None and memory.age + 1 <= self.max_age_steps:
                    branches[k] = self._smooth(branches[k], branches_valid[k], memory, odom[k])
                self._memory[k] = _Memory(branches[k].copy(), branches_valid[k].copy(), float(half_width[k]), odom[k])
                self._since_valid[k] = 0.0
                continue
            self._since_valid[k] += 1.0
            memory = self._memory[k]
            if memory is not None:
                memory.age += 1
                if memory.age > self.max_age_steps:
                    self._memory[k] = memory = None
            if memory is None:
                branches[k], branches_valid[k], valid[k], half_width[k] = 0.0, False, False, 0.0
                age[k] = self._since_valid[k]
                continue
            moved, moved_valid = _moved(memory, odom[k], num_points)
            if not moved_valid[0]:
                branches[k], branches_valid[k], valid[k], half_width[k] = 0.0, False, False, 0.0
                age[k] = self._since_valid[k]
                continue
            branches[k], branches_valid[k] = np.where(moved_valid[:, None, None], moved, 0.0), moved_valid
            valid[k], half_width[k], age[k] = True, memory.half_width, memory.age

        _write(td, batch_shape, branches_t.device, branches, branches_valid, valid, half_width, age)
        return td

    def _smooth(self, branches: np.ndarray, branches_valid: np.ndarray, memory: _Memory, pose: np.ndarray):
        """Temporal smoothing of the near part of a fresh measurement with the previous one, moved by odometry.

        Near the robot the trail is seen worst (the first ~0.5 m never, and on wide trails both edges leave the
        view): there the centerline is extrapolated, or measured from one edge and a half width, while the previous
        frames saw the same ground from farther back. Applied at every fresh frame to the previous (smoothed)
        result, a small ``smoothing_gain`` keeps the near part close to what was measured while that ground was
        about ``smoothing_m`` ahead: a short trail memory in the odometry frame. Points within ``smoothing_m`` of
        arc length from the robot are blended: ``new + (1 - a) * (old - new)`` with ``a`` ramping from ``smoothing_gain`` at the robot to 1 at
        ``smoothing_m``; where the two differ by more than ``outlier_m`` the old point is trusted more (``a``
        halved), since a one-frame jump of the near trail is a perception error, not motion."""

        old_line = trim_to_foot(move_points(memory.branches[0].astype(np.float64), memory.pose, pose))
        if len(old_line) < 2 or arc_length(old_line)[-1] < self.smoothing_m:
            return branches
        num_points = branches.shape[1]
        s_old = arc_length(old_line)
        out = branches.copy()
        for b in np.nonzero(branches_valid)[0]:
            new = branches[b].astype(np.float64)
            s = arc_length(new)
            near = s < self.smoothing_m
            if near.sum() < 2:
                continue
            old = np.column_stack([np.interp(s[near], s_old, old_line[:, 0]), np.interp(s[near], s_old, old_line[:, 1])])
            a = self.smoothing_gain + (1.0 - self.smoothing_gain) * s[near] / self.smoothing_m
            jump = np.linalg.norm(old - new[near], axis=1) > self.outlier_m
            a = np.where(jump, 0.5 * a, a)
            new[near] = a[:, None] * new[near] + (1.0 - a[:, None]) * old
            out[b] = resample_polyline(trim_to_foot(new), num_points)
        return out

    def _batch_shape(self, tensordict_reset: TensorDictBase) -> torch.Size:
        return tensordict_reset.get("centerline_branches").shape[:-3]

    def transform_observation_spec(self, observation_spec):
        missing = [k for k in (*self.KEYS, self.odom_key) if k not in observation_spec.keys(True)]
        if self.enabled and missing:
            raise KeyError(f"CenterlineCarryOver needs {missing} in the observation spec (put it after TrailCenterline)")
        return observation_spec
