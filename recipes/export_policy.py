"""Export the deployable pipeline to ONNX: the realtime Mask R-CNN and the deterministic policy chain.

    python recipes/export_policy.py                                   # the committed actor and segmenter
    python recipes/export_policy.py export.checkpoint=runs/sac/<exp>/<time>/actor.pt export.out_dir=runs/export/mine
    python runs/export/mine/drive_onnx.py                             # drive the env with onnxruntime alone

Writes to ``export.out_dir``: ``policy.onnx`` (actor + Pure Pursuit + blend; inputs: the observation keys the
chain reads), ``segmenter_<H>x<W>.onnx`` per ``export.image_sizes`` (Mask R-CNN up to its 28 x 28 instance
masks; pasting and morphology run in numpy), ``export.json`` (settings, input and output names, parity) and
``drive_onnx.py`` (``tr_forest/export/drive_onnx.py``). Before finishing it compares the exported models with eager:
policy outputs on states of an eager rollout (``export.policy_tolerance``), masks on frames rendered on one
held-out world per map (``export.mask_iou_min``); a failed check raises and leaves the files for inspection.
How the export works: ``tr_forest/export/``. Needs onnxruntime (``pip install 'tr-forest[export]'``).
"""

import shutil

import hydra
import onnx
import onnxruntime
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest import validation as V
from tr_forest.export import (
    OnnxMaskRCNNSegmenter,
    OnnxPolicy,
    drive_onnx,
    export_maskrcnn,
    export_policy,
    policy_parity,
    record_frames,
    segmenter_parity,
)
from tr_forest.io import check_run_dir, prepare_run_dir, save_json
from tr_forest.segmenters.maskrcnn import MaskRCNNSegmenter, load_maskrcnn_checkpoint
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError, exit_on_config_error


def validate_export_config(cfg) -> None:
    e = cfg.export
    if F.recurrent_hidden_size(cfg) > 0:
        raise ConfigError("network.recurrent.hidden_size > 0: the ONNX export does not support the recurrent actor "
                          "(its LSTM state would be an input and an output of every step); export a run without it")
    V.check_int("export.parity_states", e.parity_states, low=1)
    V.check_int("export.parity_frames_per_map", e.parity_frames_per_map, low=1)
    V.check_float("export.policy_tolerance", e.policy_tolerance, 0.0, low_open=True)
    V.check_float("export.mask_iou_min", e.mask_iou_min, 0.0, 1.0)
    V.check_bool("export.overwrite", e.overwrite)
    sizes = OmegaConf.to_container(e.image_sizes)
    if not sizes or any(len(s) != 2 or any(not isinstance(v, int) or v < 16 for v in s) for s in sizes):
        raise ConfigError(f"export.image_sizes must be a non-empty list of [H, W] ints >= 16, got {sizes}")


@hydra.main(config_path="../configs", config_name="export_policy", version_base=None)
@exit_on_config_error  # a refused config value: one line on stderr, exit status 2
def main(cfg: DictConfig) -> None:
    validate_export_config(cfg)
    e = cfg.export
    out = check_run_dir(hydra.utils.to_absolute_path(e.out_dir), overwrite=e.overwrite, what="export.out_dir")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)

    # ---- the eager parts, as recipes/rollout.py builds them
    config = OmegaConf.to_container(cfg, resolve=True)
    env = F.make_env(config["env"], cfg.perception, cfg.reward)
    env.set_seed(cfg.seed)
    actor, policy = F.make_policy_parts(cfg, env)
    policy(env.fake_tensordict())
    if e.checkpoint:
        state = F.load_checkpoint(hydra.utils.to_absolute_path(e.checkpoint))
        actor.load_state_dict(state.get("actor", state))
    model, _ = load_maskrcnn_checkpoint(hydra.utils.to_absolute_path(e.segmenter))
    seg_options = {k: v for k, v in config["perception"]["maskrcnn"].items() if k != "model"}
    prepare_run_dir(out, overwrite=e.overwrite, what="export.out_dir")

    # ---- policy: export, then parity on the states of an eager deterministic rollout
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        states = env.rollout(e.parity_states, policy, break_when_any_done=False)
    inputs = export_policy(policy, states[0], out / "policy.onnx")
    policy_check = policy_parity(policy, OnnxPolicy(out / "policy.onnx"), [states[i] for i in range(len(states))])
    print(f"policy.onnx: max |onnx - eager| {policy_check['max_abs_diff']}")

    # ---- segmenter: one file per frame size, parity on recorded frames of each size
    eager_segmenter = MaskRCNNSegmenter(model, **seg_options)
    segmenters = {}
    for h, w in OmegaConf.to_container(e.image_sizes):
        name = f"segmenter_{h}x{w}.onnx"
        export_maskrcnn(model, out / name, (h, w))
        frames = record_frames((h, w), per_map=e.parity_frames_per_map)
        check = segmenter_parity(eager_segmenter, OnnxMaskRCNNSegmenter(out / name, **seg_options), frames)
        segmenters[f"{h}x{w}"] = {"file": name, "options": seg_options, "parity": check}
        print(f"{name}: mask IoU with eager min {check['iou_min']:.4f} over {check['frames']} frames")

    manifest = {
        "env": config["env"], "perception": config["perception"], "reward": config.get("reward"),
        "policy": {"file": "policy.onnx", "checkpoint": e.checkpoint, "inputs": inputs,
                   "outputs": list(policy_check["max_abs_diff"]), "parity": policy_check},
        "segmenters": segmenters,
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": onnxruntime.__version__},
    }
    save_json(manifest, out / "export.json")
    shutil.copyfile(drive_onnx.__file__, out / "drive_onnx.py")
    env.close()
    worst = max(policy_check["max_abs_diff"].values())
    if worst > e.policy_tolerance:
        raise RuntimeError(f"exported policy differs from eager by {worst} > export.policy_tolerance "
                           f"{e.policy_tolerance} (files left in {out})")
    low = min(s["parity"]["iou_min"] for s in segmenters.values())
    if low < e.mask_iou_min:
        raise RuntimeError(f"exported segmenter's mask IoU with eager {low} < export.mask_iou_min {e.mask_iou_min} "
                           f"(files left in {out})")
    print(f"done: {out}; drive with: python {out / 'drive_onnx.py'}")


if __name__ == "__main__":
    main()
