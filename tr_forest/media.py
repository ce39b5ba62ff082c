"""Media for the loggers the recipes build (``tr_forest.factories.make_logger``): overlay videos and figures.

A video is always written as an mp4 next to the run's other artifacts (OpenCV, no FFmpeg needed), then sent to
the logger: wandb gets a ``wandb.Video`` (needs ``moviepy``) and an image for PNGs; the CSV logger gets the
frames as its ``.pt`` video; no logger: only the file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def is_wandb(logger) -> bool:
    from torchrl.record.loggers.wandb import WandbLogger

    return isinstance(logger, WandbLogger)


def episode_video(env, td, path: str | Path | None = None, fps: int | None = None) -> list[np.ndarray]:
    """Overlay frames of one episode of ``env`` (``tr_forest.viz.episode_frames``: camera with mask,
    centerline, fork branches, Pure Pursuit lookahead, lambda and (v, omega); top-down inset with the path),
    written to ``path`` as mp4 when given. Call it while the episode's world is loaded (``evaluate``'s
    ``on_episode``)."""
    from tr_forest.envs import base_env
    from tr_forest.viz import episode_frames, write_mp4

    base = base_env(env)
    frames = episode_frames(td, base.camera, base.world)
    if path is not None:
        write_mp4(frames, path, fps or round(1.0 / base.control_dt_s))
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
