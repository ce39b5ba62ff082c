"""Convex blend of the SAC and Pure Pursuit commands (paper eqs. 10 and 13): a = lam * a_SAC + (1 - lam) * a_PP."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.data import Bounded, TensorSpec

from tr_forest import validation as V

BLEND_MODES = ("static", "confidence", "curvature")


class ActionBlend(TensorDictModuleBase):
    """Write ``action = lam * sac_action + (1 - lam) * pp_action`` and the ``lam`` used to ``blend_lambda``.

    lam is the weight of SAC: 1 is SAC alone, 0 is Pure Pursuit alone. The paper tunes it "statically or
    dynamically based on contextual information such as the curvature of the trail ... or the uncertainty of
    the learned policy"; the modes below are those choices, each picked by name.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``mode`` | "static" | - | how lam is chosen each step. ``"static"``: lam = ``lambda_static``. ``"confidence"``: trust Pure Pursuit when the trail is clearly seen; c = clamp(``trail_confidence``, 0, 1) if ``centerline_valid`` else 0, lam = ``lambda_max`` - (``lambda_max`` - ``lambda_min``) c. A confident segmentation gives a good centerline, which is what PP needs; with no trail, PP only creeps blind, so SAC (which also sees LiDAR and the goal) takes over. ``"curvature"``: trust Pure Pursuit in tight bends, where the paper's ablation without PP lost smoothness; c = clamp(abs(``pp_curvature``) / ``curvature_ref_inv_m``, 0, 1) if ``centerline_valid`` else 0, lam as above. |
    | ``lambda_static`` | 0.5 | - | lam of the static mode; the paper gives no value, 0.5 weighs both equally. |
    | ``lambda_min`` | 0.2 | - | lam at full confidence / curvature: PP leads, SAC still shapes the command (its critic keeps a learning signal). |
    | ``lambda_max`` | 1.0 | - | lam with no trail or a straight one: SAC alone. |
    | ``curvature_ref_inv_m`` | 1.0 | 1/m | abs(kappa) at which the curvature mode reaches ``lambda_min`` (a 1 m radius bend, tight for a 0.5 m long robot). |
    | ``sac_dim_weights`` | (1, 1) | - | per-dimension scale of lam, (v, omega): the blend of dimension i uses lam * w_i, so (1, 1) is the paper's scalar blend and (1, 0.2) lets SAC set the speed with weight lam but steer with only 0.2 lam (Pure Pursuit keeps the steering). Each w_i in [0, 1], so every dimension stays a convex blend. |
    | ``action_spec`` | None | - | a ``Bounded`` spec to clip ``action`` to, or None for no clipping. A convex blend of two in-bounds commands is in bounds (the box is convex), so clip only if a controller's limits are wider than the env's. |
    | ``out_key`` | "action" | - | where the blend is written (the env executes ``action``). |

    With weights w: ``action_i = lam w_i * sac_action_i + (1 - lam w_i) * pp_action_i``; ``blend_lambda`` is lam.

    Keys read: ``sac_action`` [..., 2], ``pp_action`` [..., 2], plus ``trail_confidence`` [..., 1] and
    ``centerline_valid`` [..., 1] (confidence mode) or ``pp_curvature`` [..., 1] and ``centerline_valid``
    (curvature mode; ``pp_curvature`` is written by ``PurePursuit``). Keys written: ``out_key`` [..., 2] and
    ``blend_lambda`` [..., 1]. ``lambda_static`` is a plain attribute, so a recipe may anneal it.

    During ``init_random_frames`` a collector runs a random policy instead of this chain, so ``action`` is
    then random and ``blend_lambda`` absent or zero.
    """

    def __init__(
        self,
        mode: str = "static",
        lambda_static: float = 0.5,
        lambda_min: float = 0.2,
        lambda_max: float = 1.0,
        curvature_ref_inv_m: float = 1.0,
        sac_dim_weights: tuple[float, ...] | list[float] = (1.0, 1.0),
        action_spec: TensorSpec | None = None,
        out_key: str = "action",
    ) -> None:
        super().__init__()
        V.check_choice("mode", mode, BLEND_MODES)
        for name, value in (("lambda_static", lambda_static), ("lambda_min", lambda_min), ("lambda_max", lambda_max)):
            V.check_float(name, value, 0, 1)
        if lambda_min > lambda_max:
            raise ValueError(f"lambda_min ({lambda_min}) must be <= lambda_max ({lambda_max})")
        V.check_float("curvature_ref_inv_m", curvature_ref_inv_m, 0, low_open=True)
        weights = V.check_float_list("sac_dim_weights", sac_dim_weights, 0, 1)
        if action_spec is not None and not isinstance(action_spec, Bounded):
            raise ValueError(f"action_spec must be a Bounded spec or None, got {type(action_spec).__name__}")

        self.mode = mode
        self.lambda_static = float(lambda_static)
        self.lambda_min = float(lambda_min)
        self.lambda_max = float(lambda_max)
        self.curvature_ref_inv_m = float(curvature_ref_inv_m)
        self.register_buffer("sac_dim_weights", torch.tensor(weights, dtype=torch.float32))
        if action_spec is None:
            self.low = self.high = None
        else:
            self.register_buffer("low", action_spec.space.low.clone())
            self.register_buffer("high", action_spec.space.high.clone())

        self.in_keys = ["sac_action", "pp_action"]
        if mode == "confidence":
            self.in_keys += ["trail_confidence", "centerline_valid"]
        elif mode == "curvature":
            self.in_keys += ["pp_curvature", "centerline_valid"]
        self.out_keys = [out_key, "blend_lambda"]

    def blend_lambda(self, tensordict: TensorDictBase, like: torch.Tensor) -> torch.Tensor:
        """lam [..., 1] for this step, in [0, 1]."""
        if self.mode == "static":
            return torch.full_like(like, self.lambda_static)
        valid = tensordict.get("centerline_valid").to(torch.bool).reshape(like.shape)
        if self.mode == "confidence":
            signal = tensordict.get("trail_confidence").to(like).reshape(like.shape)
        else:
            signal = (
                tensordict.get("pp_curvature").to(like).reshape(like.shape).abs() / self.curvature_ref_inv_m
            )
        # NaN (a failed segmenter) counts as "not confident", so SAC takes over rather than PP on a bad line.
        trust_pp = torch.where(
            valid, torch.nan_to_num(signal, nan=0.0).clamp(0.0, 1.0), torch.zeros_like(like)
        )
        return self.lambda_max - (self.lambda_max - self.lambda_min) * trust_pp

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        sac_action = tensordict.get("sac_action")
        pp_action = tensordict.get("pp_action").to(sac_action)
        lam = self.blend_lambda(tensordict, sac_action[..., :1])
        if self.sac_dim_weights.shape[-1] not in (1, sac_action.shape[-1]):
            raise ValueError(f"sac_dim_weights has {self.sac_dim_weights.shape[-1]} entries but the actions have "
                             f"{sac_action.shape[-1]} dimensions")
        weight = lam * self.sac_dim_weights.to(lam)
        action = weight * sac_action + (1.0 - weight) * pp_action
        if self.low is not None:
            action = torch.maximum(torch.minimum(action, self.high), self.low)
        out_key, lambda_key = self.out_keys
        tensordict.set(out_key, action)
        tensordict.set(lambda_key, lam)
        return tensordict
