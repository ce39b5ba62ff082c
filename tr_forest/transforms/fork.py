"""Fork decision and dead-end turn-back from what the robot may observe: :class:`ForkChoice`.

Inputs, and only these: the branch candidates of :class:`~tr_forest.transforms.TrailCenterline` (carried over by
:class:`~tr_forest.transforms.CenterlineCarryOver`), the odometry goal direction ``goal_rel`` and the odometry
pose ``odom``. Nothing privileged. The rule itself, step by step, is
:class:`~tr_forest.trail.fork_decider.ForkDecider` (plain numpy, `tr_forest/trail/fork_decider.py`); this module is the
transform that keeps one decider per env and writes what it decides.

**Why a transform of its own** (and not inside ``TrailCenterline`` or ``PurePursuit``): the choice needs memory
over many frames in the odometry frame (the held branch, the last fork and the branches not taken), which is
perception state like the carry-over's, not geometry of one image (``TrailCenterline``) nor a stateless control
law (``PurePursuit``, which also runs inside SAC's loss on replayed states, where no such memory exists). As a
transform its result is part of the observation: it overwrites ``centerline`` with the chosen branch, so Pure
Pursuit, ``TrailFeatures``, SAC and the critics all follow the same choice, and it writes the choice and the
candidates to keys of their own, so an ablation replaces the rule by replacing (or disabling) this one transform.

Keys read: ``centerline_branches`` [*B, N, K, 2], ``centerline_branches_valid`` [*B, N], ``centerline_valid``
[*B, 1], ``centerline_age`` [*B, 1], ``goal_rel`` [*B, 2], ``odom`` [*B, 3], ``trail_mask`` [*B, H, W] (optional:
the dead-end check). Keys written:

| key | shape / dtype | meaning |
|---|---|---|
| ``centerline`` | [*B, K, 2] f32 | overwritten: the chosen branch (or the turn-back path) |
| ``centerline_valid`` | [*B, 1] bool | overwritten: True also while a turn-back path is followed |
| ``fork_choice`` | [*B, 1] int64 | slot of ``centerline_branches`` chosen, -1 when none (no trail, or the turn-back path, which is not a slot) |
| ``fork_scores`` | [*B, N] f32 | goal score of each candidate slot in [-1, 1], -2 for empty slots |
| ``fork_num_candidates`` | [*B, 1] int64 | valid candidate slots this step |
| ``fork_dead_end`` | [*B, 1] bool | a dead end is recognised on this step (or the wrong way: the trail driven leads away from the goal) |
| ``fork_turn_back`` | [*B, 1] bool | the turn-back to the last fork (remembered, or found in the trail map) is being driven |
| ``fork_known`` | [*B, 1] bool | a fork (with a branch not taken) is remembered |
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded

from tr_forest.trail.camera import CameraModel
from tr_forest.trail.fork_decider import ForkDecider, ForkDeciderParams
from tr_forest.transforms._common import StatefulPerceptionTransform, base_env_attribute

__all__ = ["FORK_KEYS", "ForkChoice", "ForkDecider", "ForkDeciderParams"]

FORK_KEYS = (
    "fork_choice",
    "fork_scores",
    "fork_num_candidates",
    "fork_dead_end",
    "fork_turn_back",
    "fork_known",
)


class ForkChoice(StatefulPerceptionTransform):
    """Choose the branch at forks, hold it through the fork, turn back from dead ends (see the module doc).

    Place it after :class:`~tr_forest.transforms.CenterlineCarryOver` (or ``TrailCenterline``) and before
    ``TrailFeatures``. Every keyword beyond those below is a field of
    :class:`~tr_forest.trail.fork_decider.ForkDeciderParams` (its table documents them: ``switch_margin``,
    ``dead_end_range_m``, ...), or ``params``, a whole ``ForkDeciderParams`` those keywords then replace fields of.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``camera`` | None → ``parent.base_env.camera`` | - | to tell a trail that ends from one that leaves the image. |
    | ``enabled`` | True | - | False passes everything through (the extractor's per-frame goal choice, no memory). |
    | ``odom_key``, ``goal_key``, ``mask_key``, ``imu_key`` | "odom", "goal_rel", "trail_mask", "imu" | - | key names read (the mask and the IMU's roll, pitch when present). |
    """

    OUT_KEYS = ("centerline", "centerline_valid", *FORK_KEYS)

    def __init__(self, camera: CameraModel | None = None, *, enabled: bool = True, odom_key: str = "odom",
                 goal_key: str = "goal_rel", mask_key: str = "trail_mask", imu_key: str = "imu", **decider_kwargs):
        if not isinstance(enabled, bool):
            raise ValueError(f"enabled must be a bool, got {enabled!r}")  # noqa: TRY004
        super().__init__(in_keys=["centerline_branches", "centerline_branches_valid", "centerline_valid",
                                  odom_key, goal_key], out_keys=list(self.OUT_KEYS))
        self._camera = camera
        self.decider_params = ForkDecider(None, **decider_kwargs).params  # checked now; every env's decider shares it
        self.enabled, self.odom_key, self.goal_key, self.mask_key = enabled, odom_key, goal_key, mask_key
        self.imu_key = imu_key
        self._deciders: list[ForkDecider] = []

    def _new_decider(self) -> ForkDecider:
        camera = self._camera
        if camera is None:
            camera = base_env_attribute(self, "camera")
        return ForkDecider(camera if isinstance(camera, CameraModel) else None, self.decider_params)

    def _process(self, td: TensorDictBase, reset: np.ndarray | None) -> TensorDictBase:
        branches_t = td.get("centerline_branches")
        batch_shape = branches_t.shape[:-3]
        nb, k = branches_t.shape[-3], branches_t.shape[-2]
        n = int(np.prod(tuple(batch_shape))) if len(batch_shape) else 1
        if len(self._deciders) != n:
            self._deciders = [self._new_decider() for _ in range(n)]
        branches = branches_t.reshape(n, nb, k, 2).cpu().numpy()
        bvalid = td.get("centerline_branches_valid").reshape(n, nb).cpu().numpy()
        cvalid = td.get("centerline_valid").reshape(n).cpu().numpy()
        centerline = td.get("centerline").reshape(n, k, 2).cpu().numpy().copy()
        age = td.get("centerline_age", None)
        fresh = (age.reshape(n).cpu().numpy() == 0) if age is not None else np.ones(n, bool)
        goal = td.get(self.goal_key).reshape(n, 2).cpu().numpy().astype(np.float64)
        odom = td.get(self.odom_key).reshape(n, 3).cpu().numpy().astype(np.float64)
        mask_t = td.get(self.mask_key, None)
        masks = mask_t.reshape(n, *mask_t.shape[-2:]).cpu().numpy() if mask_t is not None else [None] * n
        imu_t = td.get(self.imu_key, None)
        tilt = (imu_t.reshape(n, -1)[:, :2].abs().amax(-1).cpu().numpy().astype(np.float64) if imu_t is not None
                else np.zeros(n))
        choice = np.full(n, -1, np.int64)
        scores = np.full((n, nb), -2.0, np.float32)
        num = np.zeros(n, np.int64)
        dead, back, known = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
        valid = cvalid.copy()
        for e in range(n):
            dec = self._deciders[e]
            if reset is not None:
                if not reset[e]:
                    continue
                dec.reset()
            if not self.enabled:
                choice[e] = 0 if cvalid[e] else -1
                scores[e] = dec.scores(branches[e], bvalid[e] & cvalid[e], goal[e])
                num[e] = int((bvalid[e] & cvalid[e]).sum())
                continue
            o = dec.step(branches[e], bvalid[e], bool(cvalid[e]), bool(fresh[e]), goal[e], odom[e], masks[e],
                         float(tilt[e]))
            choice[e], scores[e], num[e] = o["choice"], o["scores"], o["num"]
            dead[e], back[e] = o["dead_end"], o["turn_back"]
            known[e] = dec.state.fork_point is not None and bool(dec.state.others)
            if o["centerline"] is not None:
                centerline[e], valid[e] = o["centerline"], o["valid"]
        dev = branches_t.device

        def put(key, value, dtype, shape):
            td.set(key, torch.as_tensor(value, dtype=dtype, device=dev).reshape(*batch_shape, *shape))

        put("centerline", centerline, torch.float32, (k, 2))
        put("centerline_valid", valid, torch.bool, (1,))
        put("fork_choice", choice, torch.int64, (1,))
        put("fork_scores", scores, torch.float32, (nb,))
        put("fork_num_candidates", num, torch.int64, (1,))
        put("fork_dead_end", dead, torch.bool, (1,))
        put("fork_turn_back", back, torch.bool, (1,))
        put("fork_known", known, torch.bool, (1,))
        return td

    def _batch_shape(self, tensordict_reset: TensorDictBase) -> torch.Size:
        return tensordict_reset.get("centerline_branches").shape[:-3]

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        need = ["centerline_branches", "centerline_branches_valid", "centerline_valid", self.odom_key, self.goal_key]
        missing = [key for key in need if key not in observation_spec.keys(True)]
        if missing:
            raise KeyError(f"ForkChoice needs {missing} in the observation spec (put it after TrailCenterline)")
        b, dev = observation_spec.shape, observation_spec.device
        nb = observation_spec["centerline_branches"].shape[-3]
        observation_spec["fork_choice"] = Bounded(low=-1, high=nb - 1, shape=(*b, 1), dtype=torch.int64, device=dev)
        observation_spec["fork_scores"] = Unbounded(shape=(*b, nb), dtype=torch.float32, device=dev)
        observation_spec["fork_num_candidates"] = Bounded(low=0, high=nb, shape=(*b, 1), dtype=torch.int64,
                                                          device=dev)
        for key in ("fork_dead_end", "fork_turn_back", "fork_known"):
            observation_spec[key] = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=dev)
        return observation_spec
