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
from tr_forest.trail.fork_decider import ForkDecider
from tr_forest.transforms._common import PerceptionTransform, base_env_attribute, batch_reset_mask

__all__ = ["FORK_KEYS", "ForkChoice", "ForkDecider"]

FORK_KEYS = (
    "fork_choice",
    "fork_scores",
    "fork_num_candidates",
    "fork_dead_end",
    "fork_turn_back",
    "fork_known",
)


class ForkChoice(PerceptionTransform):
    """Choose the branch at forks, hold it through the fork, turn back from dead ends (see the module doc).

    Place it after :class:`~tr_forest.transforms.CenterlineCarryOver` (or ``TrailCenterline``) and before
    ``TrailFeatures``.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``camera`` | None → ``parent.base_env.camera`` | - | to tell a trail that ends from one that leaves the image. |
    | ``switch_margin`` | 0.3 | - | how much better (goal score) another candidate must be to replace the held one. |
    | ``switch_frames`` | 3 | fresh frames | on how many consecutive frames it must be, for the switch to happen. |
    | ``hold_frames`` | 40 | fresh frames | while no candidate matches the held branch (a merged, cut or occluded view, or an arm that has left the image at a junction), the held branch, moved by odometry (and, with less than 2 m of it ahead, extended straight by ``extension_m``), is followed for up to this many frames before the best candidate is taken instead; and only while no candidate in view scores ``switch_margin`` better than it. |
    | ``continuity_weight`` | 1.0 | - | weight of the straight-on term (cosine of the robot → branch-end bearing) beside the goal terms in the score: a trail continues smoothly, a side trail leaves it at an angle (how 1.0 was chosen: `artifacts/fork_targets/README.md`). |
    | ``match_max_m`` | 0.5 | m | a candidate farther than this from the held branch, measured only where the held branch was seen (not past its far end), is not the held branch; several within it (the held branch ends before they part) are all the held branch, and the best-scoring one is taken. |
    | ``extension_m`` | 1.5 | m | how far a remembered arm is continued straight (along the chord of its last metre) when it is followed without a view of it: the held branch once less than 2 m of it is ahead, and the other branch of a turn-back. |
    | ``dead_end_range_m`` | 4.0 | m | a centerline whose far end is nearer than this may be a dead end ... |
    | ``dead_end_goal_margin_m`` | 1.5 | m | ... when the goal is farther than this from all of that centerline (beyond its end, or off to a side: a side trail may end 2-3 m from the goal, through the trees) ... |
    | ``dead_end_border_px`` | 12 | px | ... and the end lies this far inside the image border ... |
    | ``dead_end_probe_m`` | 0.8 | m | ... and the ground this far (and 0.3, 0.6 m farther) beyond the end, along the chord of the centerline's last metre, is in view and not trail (more than Map C's largest half width, 0.75 m: the skeleton of a blunt end stops about a half width short of it) ... |
    | ``dead_end_frames`` | 4 | fresh frames | ... on this many ... |
    | ``dead_end_window`` | 6 | fresh frames | ... of the last this many (a vote: approaching a real trail end the check passes and fails from frame to frame, and four in a row came too late; >= ``dead_end_frames``; equal to it asks for consecutive frames). |
    | ``dead_end_max_tilt_rad`` | 0.05 | rad | a frame votes for a dead end only while the IMU's roll and pitch are both within this (about 3°): the probe beyond the end assumes the robot's ground plane, which on a slope is not the ground ahead, and climbing to a crest the trail in view ends at the crest (Map B: five of six false turn-backs replayed voted at 4-13° nose up). Without ``imu`` in the tensordict the robot counts as level. |
    | ``fork_reached_m`` | 0.6 | m | the turn-back ends when the robot is this near the fork point or the branch it turns back to, or this far past the fork point along the path. |
    | ``align_rad`` / ``align_ahead_m`` / ``max_align_steps`` | 0.5 / 1.5 / 40 | rad / m / control steps | after a turn-back the other branch usually leaves the way back at a sharp angle: ``fork_turn_back`` stays True (Pure Pursuit rotates in place) while the bearing of the point ``align_ahead_m`` along the held branch exceeds ``align_rad``, for at most ``max_align_steps``. Measured along the branch, not at a fixed share of its points: an arm that bends away just past the junction is turned onto until it is in view, or the stem (then the only trail in view) is taken back instead. |
    | ``stitch_m`` | 0.4 | m | a candidate starting farther than this from the robot (at a fork, the stem before the junction is often not measured and an arm's near end is extrapolated the wrong way) is joined to the held branch's near part where it meets it. |
    | ``max_turn_back_steps`` | 300 | control steps | a turn-back that has not reached the fork by then, or that has moved more than 1 m away from it again, is abandoned. Driving back out of Map C's longest side trail (14 m) at Pure Pursuit's 0.8 m/s, with the rotations at both ends, takes about 200 steps. |
    | ``wrong_way_m`` / ``wrong_way_ratio`` | 3.0 / 0.6 | m / - | outside a turn-back, when over the last ``wrong_way_m`` of the robot's path the odometry goal got farther by more than ``wrong_way_ratio`` of that distance, that stretch is rejected and the robot turns around (``fork_dead_end`` True on that step): back along its path to an arm seen but not driven (the trail map), or else the stretch back and straight on (`tr_forest/trail/fork_decider.py` step 7). A correct route never leads away from the goal like this (on the held-out worlds of every map at most 0.3 of any 3 m); the robot taking the trail back towards the start after a turn-back does. ``wrong_way_m`` 0 turns it off. |
    | ``trail_map`` | True | - | count every fresh ``trail_mask`` in an odometry-frame :class:`~tr_forest.trail.trail_map.TrailMap`: at a dead end with no fork remembered, the trail seen but not driven is the arm not taken, and the robot turns back to it along its own path. False: such a dead end is only flagged (the ablation). |
    | ``track_m`` | 25 | m | how much of its own path (odometry) the robot remembers: every turn-back drives back along it to the junction, remembered or found in the trail map (a Map C side trail is 5-14 m long; a straight line back cuts through the trees beside a bending one). |
    | ``missed_branch_m`` | 1.5 | m | trail cells farther than this from the remembered path and from the dead end (and within twice it of the path) are trail not driven: trail edges lie within a half width (0.5-0.75 m on Map C) plus the robot's offset of its path. |
    | ``missed_branch_area_m2`` | 0.3 | m² | the least area of such cells, seen on two frames or more, that counts as an arm not taken. |
    | ``max_range_m`` | 5.0 | m | ``TrailCenterline``'s ``max_range_m`` (an end there is the grid's cut, not a dead end). |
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
        ForkDecider(camera, **decider_kwargs)  # validate now
        self._camera, self._kwargs = camera, dict(decider_kwargs)
        self.enabled, self.odom_key, self.goal_key, self.mask_key = enabled, odom_key, goal_key, mask_key
        self.imu_key = imu_key
        self._deciders: list[ForkDecider] = []

    def _new_decider(self) -> ForkDecider:
        camera = self._camera
        if camera is None:
            camera = base_env_attribute(self, "camera")
        return ForkDecider(camera if isinstance(camera, CameraModel) else None, **self._kwargs)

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

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return self._process(next_tensordict, reset=None)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        batch_shape = tensordict_reset.get("centerline_branches").shape[:-3]
        return self._process(tensordict_reset, reset=batch_reset_mask(tensordict, batch_shape))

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
