"""TorchRL transforms of the paper's perception pipeline, one step each, each replaceable:

``TrailSegmentation`` (pixels → ``trail_mask``) → ``TrailCenterline`` (mask → ``centerline`` + fork branches, robot
frame) → ``CenterlineCarryOver`` (bridges camera gaps and short trail losses with odometry) → ``ForkChoice`` (the
branch toward the goal, held through forks; turn-back from dead ends) → ``StuckRecovery`` (LiDAR against
odometry: wheels that slip on the spot ask for a back-off; optional) → ``TrailFeatures``
(→ ``observation``, paper eq. 3 plus goal, speed, visibility) → ``TrailReward`` (the paper's five terms → ``reward``).

:func:`make_perception_chain` builds them in that order from plain config values.
"""

from __future__ import annotations

from collections.abc import Mapping

from torchrl.envs import Compose

from tr_forest.segmenters.base import Segmenter
from tr_forest.trail.camera import CameraModel
from tr_forest.transforms._common import PerceptionTransform
from tr_forest.transforms.carry_over import CenterlineCarryOver
from tr_forest.transforms.centerline import TrailCenterline
from tr_forest.transforms.features import TrailFeatures
from tr_forest.transforms.fork import ForkChoice
from tr_forest.transforms.recovery import StuckRecovery
from tr_forest.transforms.reward import TrailReward
from tr_forest.transforms.segmentation import TrailSegmentation

__all__ = [
    "CenterlineCarryOver",
    "ForkChoice",
    "PerceptionTransform",
    "StuckRecovery",
    "TrailCenterline",
    "TrailFeatures",
    "TrailReward",
    "TrailSegmentation",
    "make_perception_chain",
]


def make_perception_chain(
    segmenter: Segmenter,
    *,
    camera: CameraModel | None = None,
    reuse_stale_masks: bool = True,
    centerline_kwargs: Mapping | None = None,
    carry_over: bool = True,
    carry_over_kwargs: Mapping | None = None,
    fork: bool = True,
    fork_kwargs: Mapping | None = None,
    recovery: bool = False,
    recovery_kwargs: Mapping | None = None,
    features_kwargs: Mapping | None = None,
    reward: bool = True,
    reward_kwargs: Mapping | None = None,
) -> Compose:
    """The perception chain in pipeline order, as a ``Compose`` (iterable: ``Compose(InitTracker(), *chain)``).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``segmenter`` | (required) | - | any :class:`~tr_forest.segmenters.Segmenter` (``tr_forest.training.factories.make_segmenter`` builds one from the ``perception`` config: "gt", "hsv", "maskrcnn"). |
    | ``camera`` | None | - | the env's :class:`CameraModel`; None lets ``TrailCenterline`` read ``base_env.camera``. |
    | ``reuse_stale_masks`` | True | - | ``TrailSegmentation(reuse_stale=...)``. |
    | ``centerline_kwargs`` | None | - | ``TrailCenterline`` keyword arguments (``num_points``, ``max_range_m``, ...). |
    | ``carry_over`` | True | - | False leaves ``CenterlineCarryOver`` out (the "no memory" ablation). |
    | ``carry_over_kwargs`` | None | - | ``CenterlineCarryOver`` keyword arguments (``max_age_steps``). |
    | ``fork`` | True | - | ``ForkChoice``: the branch toward the goal held through forks, turn-back from dead ends, as in the recipes. False leaves it out (the extractor's per-frame goal choice, no hysteresis, no turn-back). |
    | ``fork_kwargs`` | None | - | ``ForkChoice`` keyword arguments (``switch_margin``, ``dead_end_range_m``, ...). |
    | ``recovery`` | False | - | ``StuckRecovery``: LiDAR scans against wheel odometry; wheels slipping on the spot (hung on a root) ask Pure Pursuit for a back-off (``stuck_recovery``). On in the recipes. |
    | ``recovery_kwargs`` | None | - | ``StuckRecovery`` keyword arguments (``window_steps``, ``backoff_steps``, ...). |
    | ``features_kwargs`` | None | - | ``TrailFeatures`` keyword arguments. Its ``max_age_steps`` defaults to the carry-over's. |
    | ``reward`` | True | - | False leaves ``TrailReward`` out (the env's reward stays 0). |
    | ``reward_kwargs`` | None | - | ``TrailReward`` keyword arguments (weights ``w_*``, ``source``, ``d_min_m``, ...). |
    """
    carry_kw = dict(carry_over_kwargs or {})
    features_kw = dict(features_kwargs or {})
    if carry_over and "max_age_steps" in carry_kw:
        features_kw.setdefault("max_age_steps", carry_kw["max_age_steps"])
    transforms = [
        TrailSegmentation(segmenter, reuse_stale=reuse_stale_masks),
        TrailCenterline(camera, **dict(centerline_kwargs or {})),
    ]
    if carry_over:
        transforms.append(CenterlineCarryOver(**carry_kw))
    if fork:
        fork_kw = dict(fork_kwargs or {})
        fork_kw.setdefault("max_range_m", dict(centerline_kwargs or {}).get("max_range_m", 5.0))
        transforms.append(ForkChoice(camera, **fork_kw))
    if recovery:
        transforms.append(StuckRecovery(**dict(recovery_kwargs or {})))
    transforms.append(TrailFeatures(**features_kw))
    if reward:
        transforms.append(TrailReward(**dict(reward_kwargs or {})))
    return Compose(*transforms)
