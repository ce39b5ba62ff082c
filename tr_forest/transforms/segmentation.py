"""`TrailSegmentation`: any :class:`~tr_forest.segmenters.Segmenter` as a TorchRL transform."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.data import Binary, Bounded, Composite

from tr_forest.segmenters.base import Segmenter
from tr_forest.transforms._common import StatefulPerceptionTransform

__all__ = ["TrailSegmentation"]


class TrailSegmentation(StatefulPerceptionTransform):
    """``segmenter.input_key`` (``pixels`` uint8 ``[*B, H, W, 3]``, or ``trail_mask_gt`` for the oracle) →
    ``trail_mask`` (bool ``[*B, H, W]``) and ``trail_confidence`` (float32 ``[*B, 1]`` in [0, 1]).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``segmenter`` | (required) | - | any object following :class:`~tr_forest.segmenters.Segmenter` (``input_key`` plus ``__call__(x) -> (mask, confidence)`` on batched tensors). An ``nn.Module`` segmenter (Mask R-CNN) becomes a submodule, so ``.to(device)``, ``state_dict`` and ``eval()`` reach it. |
    | ``reuse_stale`` | True | - | when ``camera_fresh`` is False the image did not change, so the last mask of that env is reused instead of running the segmenter again (this matters for a network). Needs ``camera_fresh``; without it every step is treated as fresh. |
    | ``mask_key``, ``confidence_key``, ``camera_fresh_key`` | "trail_mask", "trail_confidence", "camera_fresh" | - | key names. |

    Works on reset and step, and on batched envs (the segmenter sees the images of the envs that need a new mask
    as one batch ``[n, H, W, 3]``). ``forward`` (replay buffers, datasets) segments every image, statelessly.
    """

    def __init__(
        self,
        segmenter: Segmenter,
        *,
        reuse_stale: bool = True,
        mask_key: str = "trail_mask",
        confidence_key: str = "trail_confidence",
        camera_fresh_key: str = "camera_fresh",
    ):
        if not isinstance(segmenter, Segmenter) or not isinstance(getattr(segmenter, "input_key", None), str):
            raise ValueError(  # noqa: TRY004 - config errors are ValueErrors throughout the project
                f"segmenter must follow tr_forest.segmenters.Segmenter (an `input_key` str and "
                f"`__call__(x) -> (mask, confidence)`), got {type(segmenter).__name__}"
            )
        super().__init__(in_keys=[segmenter.input_key], out_keys=[mask_key, confidence_key])
        self.segmenter = segmenter
        self.reuse_stale = bool(reuse_stale)
        self.mask_key, self.confidence_key, self.camera_fresh_key = mask_key, confidence_key, camera_fresh_key
        self._cache_mask: torch.Tensor | None = None  # [n, H, W] per flat env index
        self._cache_conf: torch.Tensor | None = None  # [n, 1]

    @property
    def input_key(self) -> str:
        return self.segmenter.input_key

    def _image_ndim(self) -> int:
        return 2 if self.input_key == "trail_mask_gt" else 3

    def _segment(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mask, conf = self.segmenter(x)
        image_shape = x.shape[-self._image_ndim() :][:2]
        if mask.shape != (*x.shape[: x.ndim - self._image_ndim()], *image_shape):
            raise ValueError(f"segmenter returned a mask of shape {tuple(mask.shape)} for input {tuple(x.shape)}")
        # A NaN confidence (a segmenter that could not score the frame) means no trust in the mask: 0, never NaN.
        conf = torch.nan_to_num(conf.to(torch.float32), nan=0.0, posinf=1.0, neginf=0.0)
        return mask.to(torch.bool), conf.clamp(0.0, 1.0)

    def _process(self, td: TensorDictBase, reset: torch.Tensor | None) -> TensorDictBase:
        x = td.get(self.input_key)
        nd = self._image_ndim()
        batch_shape = x.shape[: x.ndim - nd]
        flat = x.reshape(-1, *x.shape[x.ndim - nd :])
        n = flat.shape[0]
        cache_ok = self._cache_mask is not None and self._cache_mask.shape[0] == n
        if reset is not None:
            todo = torch.as_tensor(reset, dtype=torch.bool)
        else:
            fresh = td.get(self.camera_fresh_key, None)
            todo = torch.ones(n, dtype=torch.bool)
            if fresh is not None and self.reuse_stale and cache_ok:
                todo = fresh.reshape(n, -1).any(-1).cpu()
        if not cache_ok:
            h, w = flat.shape[1:3]
            self._cache_mask = torch.zeros(n, h, w, dtype=torch.bool, device=x.device)
            self._cache_conf = torch.zeros(n, 1, dtype=torch.float32, device=x.device)
            if reset is not None:
                todo = torch.ones(n, dtype=torch.bool)  # nothing cached yet: every env needs a mask
        idx = torch.nonzero(todo).flatten().to(x.device)
        if len(idx):
            mask, conf = self._segment(flat.index_select(0, idx))
            self._cache_mask = self._cache_mask.clone()
            self._cache_conf = self._cache_conf.clone()
            self._cache_mask[idx] = mask.to(self._cache_mask.device)
            self._cache_conf[idx] = conf.to(self._cache_conf.device)
        td.set(self.mask_key, self._cache_mask.reshape(*batch_shape, *self._cache_mask.shape[1:]).clone())
        td.set(self.confidence_key, self._cache_conf.reshape(*batch_shape, 1).clone())
        return td

    def _batch_shape(self, tensordict_reset: TensorDictBase) -> torch.Size:
        x = tensordict_reset.get(self.input_key)
        return x.shape[: x.ndim - self._image_ndim()]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask, conf = self._segment(tensordict.get(self.input_key))
        tensordict.set(self.mask_key, mask)
        tensordict.set(self.confidence_key, conf)
        return tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if self.input_key not in observation_spec.keys(True):
            raise KeyError(f"TrailSegmentation: the segmenter reads '{self.input_key}', absent from the env's specs")
        spec = observation_spec[self.input_key]
        b, dev = observation_spec.shape, observation_spec.device
        h, w = spec.shape[len(b) : len(b) + 2]
        observation_spec[self.mask_key] = Binary(n=w, shape=(*b, h, w), dtype=torch.bool, device=dev)
        observation_spec[self.confidence_key] = Bounded(0.0, 1.0, shape=(*b, 1), dtype=torch.float32, device=dev)
        return observation_spec
