"""`TrailCenterline`: the transform that turns ``trail_mask`` into ``centerline`` and the fork
``centerline_branches`` in the robot frame, on every camera frame.

The algorithm, one image at a time, is :class:`~tr_forest.trail.centerline_extractor.CenterlineExtractor` (pure numpy,
its module docstring walks through it); the polyline helpers are in ``tr_forest.trail.geometry``, the ground grid in
``tr_forest.trail.camera``. This module adds the tensordict side: keys, batching, stale frames, resets and specs. The
names it used to hold stay importable from here.
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Composite, Unbounded

from tr_forest.testing import render_trail_mask
from tr_forest.trail.camera import CameraModel, GroundGrid
from tr_forest.trail.centerline_extractor import (
    CenterlineExtractor,
    CenterlineExtractorParams,
    CenterlineResult,
)
from tr_forest.trail.geometry import (
    arc_length,
    nearest_on_polyline,
    path_curvature,
    resample_polyline,
    trim_to_foot,
)
from tr_forest.transforms._common import (
    CENTERLINE_KEYS,
    StatefulPerceptionTransform,
    base_env_attribute,
)

# half_width_range_m="map": the map family's half-width range widened by this much, for the segmentation's blur
_WIDTH_MARGIN_M = 0.05

__all__ = [
    "CenterlineExtractor",
    "CenterlineExtractorParams",
    "CenterlineResult",
    "GroundGrid",
    "TrailCenterline",
    "arc_length",
    "nearest_on_polyline",
    "path_curvature",
    "render_trail_mask",
    "resample_polyline",
    "trim_to_foot",
]


class TrailCenterline(StatefulPerceptionTransform):
    """``trail_mask`` → ``centerline`` and fork ``centerline_branches`` in the robot frame (see the module doc).

    Keys read: ``trail_mask`` (bool ``[*B, H, W]``), ``goal_rel`` (``[*B, 2]``, optional: branch choice),
    ``camera_fresh`` (bool ``[*B, 1]``, optional: on a stale frame the previous result is reused).

    Keys written (``*B`` = batch dims of the env):

    | key | shape / dtype | meaning |
    |---|---|---|
    | ``centerline`` | ``[*B, K, 2]`` f32 | chosen branch, K points equally spaced in arc length from the robot's foot on it to the far visible end (m) |
    | ``centerline_valid`` | ``[*B, 1]`` bool | a trail was found |
    | ``centerline_branches`` | ``[*B, N, K, 2]`` f32 | candidate branches at forks; ``[0]`` is ``centerline`` |
    | ``centerline_branches_valid`` | ``[*B, N]`` bool | which slots hold a branch |
    | ``centerline_half_width`` | ``[*B, 1]`` f32 | trail half width (m): median of the two-edge measurements along the chosen branch, 0 if none |
    | ``centerline_age`` | ``[*B, 1]`` f32 | control steps since the camera frame the centerline was measured in (0 on a fresh frame) |

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``camera`` | None → ``parent.base_env.camera`` | - | the :class:`CameraModel` the mask was rendered with. |
    | ``**extractor_kwargs`` | - | - | every other keyword is a field of :class:`~tr_forest.trail.centerline_extractor.CenterlineExtractorParams` (``num_points``, ``max_range_m``, ... ``half_width_range_m``: its table documents each one, with its default). |
    | ``half_width_range_m`` | None | m | as in ``CenterlineExtractorParams`` (``[low, high]`` or None), or ``"map"`` for the env's map family (``MapSpec.trail_width_m`` / 2, +-5 cm, read at every reset). |
    | ``width_smoothing`` | 0.3 | - | weight of a new two-edge half width in the running (exponential) average kept across frames, the prior for one-edge frames and for ``narrow_ratio``; 1 keeps only the last measurement. |
    | ``reuse_stale`` | True | - | when ``camera_fresh`` is False, reuse the last result instead of recomputing it from the same (stale) mask; ``centerline_age`` counts those steps either way. |
    | ``mask_key``, ``goal_key``, ``camera_fresh_key`` | "trail_mask", "goal_rel", "camera_fresh" | - | key names read. |

    The transform keeps per-env state, cleared on reset for the envs being reset: the last result and its age, and
    the running average of the half widths measured between two seen edges (the prior for frames where only one
    edge is in view, or where an occluder narrows the trail).
    Batched envs with leading dims are handled by looping over the envs.
    """

    def __init__(
        self,
        camera: CameraModel | None = None,
        *,
        reuse_stale: bool = True,
        width_smoothing: float = 0.3,
        mask_key: str = "trail_mask",
        goal_key: str = "goal_rel",
        camera_fresh_key: str = "camera_fresh",
        **extractor_kwargs,
    ):
        # Every other keyword is a CenterlineExtractorParams field, with its default there; building an extractor
        # now (with a default camera if none is given) validates them, so a bad config, or an unknown name, fails
        # at construction rather than at the first step.
        super().__init__(in_keys=[mask_key], out_keys=list(self.OUT_KEYS))
        if camera is not None and not isinstance(camera, CameraModel):
            raise ValueError(f"camera must be a CameraModel or None, got {type(camera).__name__}")
        # half_width_range_m="map": the trail width range of the env's map family (MapSpec.trail_width_m), read
        # from the base env at every reset: prior knowledge of the kind of trail, not of this world's trail.
        self._width_range_from_map = extractor_kwargs.get("half_width_range_m") == "map"
        if self._width_range_from_map:
            extractor_kwargs = {**extractor_kwargs, "half_width_range_m": None}
        probe = CenterlineExtractor(camera or CameraModel(), **extractor_kwargs)
        self._extractor_kwargs = dict(extractor_kwargs)
        self.num_points = probe.params.num_points
        self.max_branches = probe.params.max_branches
        self.reuse_stale = bool(reuse_stale)
        if not (isinstance(width_smoothing, (int, float)) and 0.0 < width_smoothing <= 1.0):
            raise ValueError(f"width_smoothing must be in (0, 1], got {width_smoothing!r}")
        self.width_smoothing = float(width_smoothing)
        self.mask_key, self.goal_key, self.camera_fresh_key = mask_key, goal_key, camera_fresh_key
        self._camera = camera
        self._extractor: CenterlineExtractor | None = None
        self._last: list[CenterlineResult | None] = []
        self._age: np.ndarray = np.zeros(0)
        self._width: np.ndarray = np.zeros(0)  # last half width measured between two seen edges, per env

    OUT_KEYS = CENTERLINE_KEYS

    @property
    def extractor(self) -> CenterlineExtractor:
        if self._extractor is None:
            camera = self._camera
            if camera is None:
                camera = base_env_attribute(self, "camera")
                if not isinstance(camera, CameraModel):
                    raise ValueError(
                        "camera: pass a CameraModel, or use TrailCenterline inside a TransformedEnv whose base env "
                        "has a `camera` attribute"
                    )
            self._extractor = CenterlineExtractor(camera, **self._extractor_kwargs)
        return self._extractor

    # -------------------------------------------------------------- processing
    def _process(self, td: TensorDictBase, reset: torch.Tensor | None) -> TensorDictBase:
        """``reset``: None for a step, else a flat bool mask of the envs being reset."""
        mask = td.get(self.mask_key)
        batch_shape = mask.shape[:-2]
        masks = mask.reshape(-1, *mask.shape[-2:]).cpu().numpy()
        n = masks.shape[0]
        if len(self._last) != n:
            self._last, self._age, self._width = [None] * n, np.zeros(n), np.zeros(n)
        goal = td.get(self.goal_key, None)
        goals = goal.reshape(n, -1).detach().cpu().numpy().astype(np.float64) if goal is not None else None
        fresh = td.get(self.camera_fresh_key, None)
        fresh = fresh.reshape(n, -1).any(-1).cpu().numpy() if fresh is not None else np.ones(n, bool)
        if reset is not None and self._width_range_from_map:
            self._set_map_width_range()
        results = []
        for k in range(n):
            if reset is not None:
                if not reset[k]:
                    # not reset: TorchRL keeps this env's current values; leave its state alone
                    results.append(self._last[k] or CenterlineResult.empty(self.num_points, self.max_branches))
                    continue
                self._last[k], self._age[k], self._width[k] = None, 0.0, 0.0
            if reset is None and not fresh[k] and self.reuse_stale and self._last[k] is not None:
                self._age[k] += 1.0
            else:
                self._measure(k, masks[k], goals[k] if goals is not None else None, fresh[k] or reset is not None)
            results.append(self._last[k])
        return self._write(td, results, batch_shape, mask.device)

    def _set_map_width_range(self) -> None:
        """``half_width_range_m="map"``: the extractor's range from the base env's map family, widened by
        ``_WIDTH_MARGIN_M``."""
        spec = base_env_attribute(self, "map_spec")
        widths = getattr(spec, "trail_width_m", None)
        if widths is None:
            raise ValueError("half_width_range_m='map' needs a base env with a map_spec (ForestTrailEnv); pass "
                             "[low, high] in metres instead")
        self.extractor.half_width_range_m = (0.5 * widths[0] - _WIDTH_MARGIN_M, 0.5 * widths[1] + _WIDTH_MARGIN_M)

    def _measure(self, k: int, mask: np.ndarray, goal: np.ndarray | None, new_frame: bool) -> None:
        """Env ``k``'s centerline from its ``mask``: its last result, running half width and age (0 on a
        ``new_frame``, a fresh camera frame or a reset; else one more step)."""
        result = self.extractor(mask, goal, half_width_prior_m=self._width[k] or None)
        if result.half_width_measured:
            # smoothed over frames (the "known trail width" of one-edge frames and of narrowing occluders)
            w_old = self._width[k]
            self._width[k] = result.half_width_m if w_old <= 0 else (
                (1.0 - self.width_smoothing) * w_old + self.width_smoothing * result.half_width_m)
        self._last[k] = result
        self._age[k] = 0.0 if new_frame else self._age[k] + 1.0

    def _write(self, td: TensorDictBase, results: list[CenterlineResult], batch_shape, device) -> TensorDictBase:
        """The per-env ``results`` and ages as the centerline keys of ``td`` (batch dims ``batch_shape``)."""
        def stack(values, dtype):
            return torch.as_tensor(np.stack(values), dtype=dtype, device=device)

        td.set("centerline", stack([r.centerline for r in results], torch.float32).reshape(*batch_shape, -1, 2))
        td.set("centerline_valid", stack([[r.valid] for r in results], torch.bool).reshape(*batch_shape, 1))
        td.set(
            "centerline_branches",
            stack([r.branches for r in results], torch.float32).reshape(
                *batch_shape, self.max_branches, self.num_points, 2
            ),
        )
        td.set(
            "centerline_branches_valid",
            stack([r.branches_valid for r in results], torch.bool).reshape(*batch_shape, self.max_branches),
        )
        td.set(
            "centerline_half_width",
            stack([[r.half_width_m] for r in results], torch.float32).reshape(*batch_shape, 1),
        )
        td.set("centerline_age", torch.as_tensor(self._age, dtype=torch.float32, device=device).reshape(*batch_shape, 1))
        return td

    def _batch_shape(self, tensordict_reset: TensorDictBase) -> torch.Size:
        return tensordict_reset.get(self.mask_key).shape[:-2]

    # -------------------------------------------------------------- specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.mask_key not in observation_spec.keys(True):
            raise KeyError(f"TrailCenterline needs '{self.mask_key}' in the observation spec (add TrailSegmentation)")
        b, dev = observation_spec.shape, observation_spec.device
        k, n = self.num_points, self.max_branches
        observation_spec["centerline"] = Unbounded(shape=(*b, k, 2), dtype=torch.float32, device=dev)
        observation_spec["centerline_valid"] = Binary(n=1, shape=(*b, 1), dtype=torch.bool, device=dev)
        observation_spec["centerline_branches"] = Unbounded(shape=(*b, n, k, 2), dtype=torch.float32, device=dev)
        observation_spec["centerline_branches_valid"] = Binary(n=n, shape=(*b, n), dtype=torch.bool, device=dev)
        observation_spec["centerline_half_width"] = Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev)
        observation_spec["centerline_age"] = Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev)
        return observation_spec
