"""The deployable pipeline: Mask R-CNN segmenter and deterministic policy chain as ONNX, run with onnxruntime.

Both go through ``torch.export`` and then ``torch.onnx.export(..., dynamo=True)``; onnxruntime runs them
(``pip install 'tr-forest[export]'``). What a deployment needs besides the two files is numpy, OpenCV and the
perception transforms (centerline, carry-over, features), which are not networks.

**Segmenter.** A torchvision Mask R-CNN does not ``torch.export`` as it is: its NMS (``batched_nms``) and its
multi-scale RoIAlign branch on data-dependent sizes (the number of boxes left after score filtering), and its
mask pasting loops in Python over the detections. What works (``export_maskrcnn``):

* the image size is fixed at export (one file per camera size); the number of detections stays dynamic;
* while exporting, ``batched_nms`` is swapped for torchvision's own coordinate-offset trick without its two
  size branches (empty input, more than 4000 boxes), and the multi-scale RoIAlign for one that pools every RoI
  at every level and keeps the RoI's own level with a mask (the same numbers, no data-dependent indexing);
* the exported graph stops at the 28 x 28 mask probabilities of each detection (``MaskRCNNCore``): pasting them
  into the frame, the union of the confident instances and the morphology run in numpy/OpenCV
  (``union_trail_mask``, ``OnnxMaskRCNNSegmenter``), as ``MaskRCNNSegmenter`` does after the network.

**Policy.** ``export_policy`` exports the deterministic policy chain (the actor, Pure Pursuit inside the
residual actor or after the plain one, the blend) as one graph whose inputs are the observation keys the chain
reads (``policy.in_keys``) and whose outputs are ``POLICY_OUTPUTS``.
``OnnxPolicy`` runs it on a TensorDict, so it drops into ``env.rollout``.
"""

from tr_forest.export.maskrcnn import (
                                       MaskRCNNCore,
                                       export_maskrcnn,
                                       exportable_maskrcnn,
                                       record_frames,
                                       segmenter_parity,
)
from tr_forest.export.policy import POLICY_OUTPUTS, OnnxPolicy, export_policy, input_name, policy_parity
from tr_forest.segmenters.onnx import MASKRCNN_OUTPUTS, OnnxMaskRCNNSegmenter, union_trail_mask

__all__ = ["MASKRCNN_OUTPUTS", "POLICY_OUTPUTS", "MaskRCNNCore", "OnnxMaskRCNNSegmenter", "OnnxPolicy",
           "export_maskrcnn", "export_policy", "exportable_maskrcnn", "input_name", "policy_parity",
           "record_frames", "segmenter_parity", "union_trail_mask"]
