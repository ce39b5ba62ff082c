"""The evaluations of a training run (``recipes/train_sac.py``): every ``logger.eval_every_frames`` frames,
``logger.eval_episodes`` deterministic episodes of the policy on the evaluation env
(``tr_forest.evaluation.episodes.evaluate``), with the first one's overlay video (``logger.video``) written to
``<run dir>/eval_<frames>.mp4`` and sent to the logger as ``eval/video``."""

from __future__ import annotations

from pathlib import Path

from torchrl._utils import timeit

from tr_forest.evaluation.episodes import evaluate
from tr_forest.reporting.media import episode_video, log_video, rollout_fps
from tr_forest.training.checkpointing import Cadence


def eval_metrics(summary: dict) -> dict:
    """The evaluation summary's numbers as ``eval/`` log metrics."""
    return {f"eval/{k}": v for k, v in summary.items() if isinstance(v, float)}


def eval_line(frames: int, summary: dict) -> str:
    """The line the recipe prints after an evaluation."""
    return (f"[{frames}] eval: success {summary['success_rate']:.2f}, "
            f"collisions {summary['collisions_per_episode']:.2f}, reward {summary['reward_per_episode']:.1f}")


class EvalDuringTraining:
    """The evaluations of a run that stands at ``frames`` (0, or where a resumed run continues).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``eval_env`` | (required) | - | the evaluation env (``eval_env`` block over ``env``): the videos' fps is its decision rate (``media.rollout_fps``). |
    | ``policy`` | (required) | - | the policy chain the collectors run. |
    | ``logger_cfg`` | (required) | - | the ``logger`` block: ``eval_every_frames``, ``eval_episodes``, ``video``. |
    | ``run_dir`` | (required) | - | where ``eval_<frames>.mp4`` go. |
    | ``frames`` | 0 | frames | the run's frame count now: the first evaluation is at the next multiple of ``eval_every_frames``. |
    """

    def __init__(self, eval_env, policy, logger_cfg, run_dir: str | Path, frames: int = 0):
        self.env, self.policy, self.run_dir = eval_env, policy, Path(run_dir)
        self.episodes, self.video = logger_cfg.eval_episodes, logger_cfg.video
        self.cadence = Cadence(logger_cfg.eval_every_frames, frames)
        self.fps = rollout_fps(eval_env)  # a row per decision

    def due(self, frames: int) -> bool:
        """Whether the run at ``frames`` evaluates now; checked once per batch (a True moves the cadence on)."""
        return self.cadence.reached(frames)

    def __call__(self, frames: int, logger=None) -> dict:
        """Evaluate now (timed as ``time/eval``), log the video; returns the summary."""
        videos = []

        def keep_video(i, record, td):  # the first episode, overlaid, while its world is loaded
            if self.video and i == 0:
                videos.append(episode_video(self.env, td, self.run_dir / f"eval_{frames}.mp4", self.fps))

        with timeit("eval"):
            summary, _ = evaluate(self.env, self.policy, self.episodes, progress=True, on_episode=keep_video)
        for v in videos:
            log_video(logger, "eval/video", v, step=frames, fps=self.fps)
        return summary
