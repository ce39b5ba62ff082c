"""Media for the loggers the recipes build (``tr_forest.training.factories.make_logger``): overlay videos and figures.

A video is always written as an H.264 mp4 next to the run's other artifacts (``tr_forest.reporting.viz.write_mp4``:
imageio-ffmpeg's bundled FFmpeg, written atomically), then sent to the logger: wandb gets a ``wandb.Video``
(needs ``moviepy``) and an image for PNGs; the CSV logger gets the frames as its ``.pt`` video; no logger: only
the file. :func:`require_video_support` checks both packages at start-up, before any frame is collected.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

VIDEO_PACKAGES = {  # module: what needs it
    "imageio_ffmpeg": "the mp4 files (tr_forest.reporting.viz.write_mp4)",
    "moviepy": "wandb.Video (the videos in wandb)",
}


def require_video_support(enabled: bool, option: str = "logger.video", wandb: bool = True) -> None:
    """Raise ``ImportError`` now, naming ``option``, when videos are on (``enabled``) and a package they need
    (``VIDEO_PACKAGES``: imageio-ffmpeg for the mp4s, moviepy for wandb; both core dependencies) cannot be
    imported. A recipe calls it at start-up, so a broken install fails before training, not at the first
    evaluation.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``enabled`` | - | - | whether the run writes videos (``cfg.logger.video``; ``rollout.video_episodes > 0``); False: nothing is checked. |
    | ``option`` | "logger.video" | - | the config key the error names. |
    | ``wandb`` | True | - | whether the videos also go to wandb (``logger.backend == "wandb"``): only then is moviepy needed. |
    """
    import importlib

    if not enabled:
        return
    missing = []
    for module, why in VIDEO_PACKAGES.items():
        if module == "moviepy" and not wandb:
            continue
        try:
            importlib.import_module(module)
        except ImportError:
            missing.append(f"{module.replace('_', '-')} (for {why})")
    if missing:
        raise ImportError(f"{option} turns videos on, and they need {' and '.join(missing)}: install it "
                          f"(pip install -e . ; tr-forest depends on both) or turn {option} off")


def is_wandb(logger) -> bool:
    from torchrl.record.loggers.wandb import WandbLogger

    return isinstance(logger, WandbLogger)


def rollout_fps(env) -> int:
    """Frames per second of ``env``'s rollouts: one row per SAC decision, ``env.control_hz`` /
    ``policy.decision_period`` (``tr_forest.modules.decision_period_of``)."""
    from tr_forest.envs import base_env
    from tr_forest.modules import decision_period_of

    return max(1, round(1.0 / (base_env(env).control_dt_s * decision_period_of(env))))


def episode_video(env, td, path: str | Path | None = None, fps: int | None = None) -> list[np.ndarray]:
    """Overlay frames of one episode of ``env`` (``tr_forest.reporting.viz.episode_frames``: camera with mask,
    centerline, fork branches, Pure Pursuit lookahead, lambda and (v, omega); top-down inset with the path),
    written to ``path`` as mp4 when given. Call it while the episode's world is loaded (``evaluate``'s
    ``on_episode``)."""
    from tr_forest.envs import base_env
    from tr_forest.reporting.viz import episode_frames, write_mp4

    base = base_env(env)
    frames = episode_frames(td, base.camera, base.world)
    if path is not None:
        write_mp4(frames, path, fps or rollout_fps(env))
    return frames


def log_video(logger, name: str, frames: list[np.ndarray], step: int, fps: int) -> None:
    """Frames (T of (H, W, 3) uint8) to ``logger`` as one video (nothing when ``logger`` is None)."""
    if logger is None or not frames:
        return
    video = np.stack(frames).transpose(0, 3, 1, 2)  # T, C, H, W
    if is_wandb(logger):
        logger.log_video(name, video, step=step, fps=fps)
    else:
        import torch

        logger.log_video(name, torch.from_numpy(video).unsqueeze(0), step=step)


def log_image(logger, name: str, path: str | Path, step: int) -> None:
    """A PNG to wandb as an image (other loggers keep the file only)."""
    if logger is None or not is_wandb(logger):
        return
    import wandb

    payload = {name: wandb.Image(str(path))}
    if hasattr(logger, "_log_payload"):  # TorchRL 0.14: keeps its own step metric consistent with log_metrics
        logger._log_payload(payload, step=step)
    else:  # pragma: no cover - older TorchRL
        logger.experiment.log(payload, step=step)
