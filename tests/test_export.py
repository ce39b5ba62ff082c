"""The exported pipeline (tr_forest.export): ONNX policy chain and Mask R-CNN against eager, on recorded states
and frames; the numpy mask pasting against torchvision's."""

from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

pytest.importorskip("onnxruntime", reason="onnxruntime is not installed (pip install -e '.[dev]' or '.[export]')")
pytest.importorskip("onnxscript", reason="onnxscript is not installed (pip install -e '.[dev]' or '.[export]')")

from tr_forest.export import (
    OnnxMaskRCNNSegmenter,
    OnnxPolicy,
    export_maskrcnn,
    export_policy,
    policy_parity,
    record_frames,
    segmenter_parity,
    union_trail_mask,
)
from tr_forest.segmenters.maskrcnn import MaskRCNNSegmenter, load_maskrcnn_checkpoint
from tr_forest.training import factories as F

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
CFG = F.compose_config("train_sac")
ACTOR = ROOT / "artifacts/sac_mapA_gt_prior_confidence/actor.pt"
MASKRCNN = ROOT / "artifacts/maskrcnn_realtime/best.pt"


@pytest.fixture(scope="module")
def policy_and_states():
    """The recipe's policy chain (residual actor on Pure Pursuit, confidence blend) with the committed actor,
    and 30 states of an eager rollout on a held-out Map A world."""
    env = F.make_env({**OmegaConf.to_container(CFG.env), "map_seeds": [100000]}, CFG.perception, CFG.reward)
    env.set_seed(0)
    actor, policy = F.make_policy_parts(CFG, env)
    policy(env.fake_tensordict())
    actor.load_state_dict(F.load_checkpoint(ACTOR))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        states = env.rollout(30, policy, break_when_any_done=False)
    env.close()
    return policy, [states[i] for i in range(len(states))]


def test_exported_policy_matches_eager_within_1e4(policy_and_states, tmp_path):
    policy, states = policy_and_states
    # also the fallback branch of Pure Pursuit: the trail lost, low confidence
    lost = [s.clone().set("centerline_valid", torch.zeros(1, dtype=torch.bool)).set(
        "trail_confidence", torch.zeros(1)) for s in states[:5]]
    inputs = export_policy(policy, states[0], tmp_path / "policy.onnx")
    # lidar: Pure Pursuit's obstacle avoidance (on in the recipe's config)
    assert set(inputs) == {"centerline", "centerline_valid", "goal_rel", "lidar", "observation", "trail_confidence"}
    exported = OnnxPolicy(tmp_path / "policy.onnx")
    assert exported.output_names == ["action", "sac_action", "pp_action", "blend_lambda"]
    check = policy_parity(policy, exported, states + lost)
    assert check["states"] == 35
    for key, gap in check["max_abs_diff"].items():
        assert gap < 1e-4, (key, gap)
    # the states span the cases: moving forward and turning both ways
    actions = torch.stack([exported(s.clone())["action"] for s in states])
    assert actions[:, 0].max() > 0.3 and actions[:, 1].min() < 0 < actions[:, 1].max()
    assert "action" in policy.out_keys and "pp_curvature" in policy.out_keys  # the eager chain is left as it was


def test_union_mask_pastes_like_torchvision():
    """The numpy pasting of 28 x 28 instance masks equals torchvision's paste_masks_in_image then the union."""
    from torchvision.models.detection.roi_heads import paste_masks_in_image

    g = torch.Generator().manual_seed(0)
    h, w = 120, 160
    xy0 = torch.rand(6, 2, generator=g) * torch.tensor([w, h]) - 10
    boxes = torch.cat([xy0, xy0 + 4 + torch.rand(6, 2, generator=g) * 80], 1)
    scores = torch.tensor([0.9, 0.7, 0.55, 0.3, 0.8, 0.1])
    probs = torch.rand(6, 28, 28, generator=g)
    pasted = paste_masks_in_image(probs[:, None], boxes, (h, w))[:, 0]
    want = (pasted[scores >= 0.5] >= 0.5).any(0).numpy()
    got, conf = union_trail_mask(boxes.numpy(), scores.numpy(), probs.numpy(), (h, w))
    assert conf == pytest.approx(0.9)
    assert (got != want).sum() <= 0.001 * h * w, (got != want).sum()  # a handful of pixels at 0.5 exactly
    empty, none = union_trail_mask(boxes.numpy(), 0.2 * scores.numpy(), probs.numpy(), (h, w))
    assert none == 0.0 and not empty.any()


@pytest.fixture(scope="module")
def maskrcnn():
    model, _ = load_maskrcnn_checkpoint(MASKRCNN)
    return model


def test_exported_segmenter_masks_match_eager_on_recorded_frames(maskrcnn, tmp_path):
    export_maskrcnn(maskrcnn, tmp_path / "seg.onnx", (120, 160))
    exported = OnnxMaskRCNNSegmenter(tmp_path / "seg.onnx")
    frames = record_frames((120, 160), per_map=2) + [torch.zeros(120, 160, 3, dtype=torch.uint8)]  # + no trail
    check = segmenter_parity(MaskRCNNSegmenter(maskrcnn), exported, frames)
    assert check["frames"] == 7
    assert check["iou_min"] >= 0.99, check  # measured: 1.0 on every frame
    assert check["confidence_gap_max"] < 1e-4, check
    masks, conf = exported(torch.stack(frames[:6]))
    assert masks.shape == (6, 120, 160) and masks.dtype == torch.bool and conf.shape == (6, 1)
    assert masks.float().mean() > 0.05 and (conf > 0.5).all()  # the frames do show the trail
    black, none = exported(frames[-1][None])
    assert not black.any() and none.item() == 0.0
    with pytest.raises(ValueError, match="exported for"):
        exported.segment(np.zeros((240, 320, 3), dtype=np.uint8))


@pytest.mark.slow
def test_exported_segmenter_at_320x240_matches_eager(maskrcnn, tmp_path):
    export_maskrcnn(maskrcnn, tmp_path / "seg.onnx", (240, 320))
    check = segmenter_parity(MaskRCNNSegmenter(maskrcnn), OnnxMaskRCNNSegmenter(tmp_path / "seg.onnx"),
                             record_frames((240, 320), per_map=2))
    assert check["iou_min"] >= 0.99, check


@pytest.mark.slow
def test_export_recipe_writes_a_pipeline_that_drives_the_env(tmp_path):
    """recipes/export_policy.py end to end, then its drive_onnx.py for 30 steps on a held-out world."""
    import json
    import subprocess
    import sys

    out = tmp_path / "export"
    subprocess.run([sys.executable, str(ROOT / "recipes/export_policy.py"), f"export.out_dir={out}",
                    "export.parity_states=10", "export.parity_frames_per_map=1", "export.image_sizes=[[120,160]]",
                    f"hydra.run.dir={tmp_path / 'hydra'}"], check=True, cwd=ROOT)
    manifest = json.loads((out / "export.json").read_text())
    assert max(manifest["policy"]["parity"]["max_abs_diff"].values()) < 1e-4
    assert manifest["segmenters"]["120x160"]["parity"]["iou_min"] >= 0.99
    run = subprocess.run([sys.executable, str(out / "drive_onnx.py"), "--max-steps", "30"], check=True,
                         capture_output=True, text=True, cwd=tmp_path)
    episode = json.loads(run.stdout.strip().splitlines()[-1])
    assert episode["steps"] == 30 and episode["collisions"] == 0
