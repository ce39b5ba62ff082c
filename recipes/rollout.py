"""Run a trained policy (or Pure Pursuit alone, or the rule-based stand-in) for N episodes on held-out worlds.

    python recipes/rollout.py rollout.checkpoint=runs/sac/<exp>/<time>/actor.pt
    python recipes/rollout.py blend.mode=static blend.lambda_static=0.0 env.map=C          # Pure Pursuit alone
    python recipes/rollout.py policy.name=rule_based                      # the "without SAC" stand-in

Prints success rate, time to goal, lateral deviation, collisions and reward per episode (the paper's Table 1
metrics, see ``tr_forest.evaluation.episodes``), each episode's contacts and failure class; writes ``metrics.json``,
a picture of the first contact of every failed episode (``contact_*.png``), trajectory plots and episode videos (camera with
the predicted mask, centerline, fork branches and Pure Pursuit lookahead; lambda and (v, omega) of SAC, PP and the
blend; a top-down inset with the robot's path). With ``logger.backend=wandb`` the summary, per-episode metrics,
videos and trajectory plots also go to wandb (offline by default).
"""

from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from tr_forest import validation as V
from tr_forest.evaluation.episodes import evaluate, records_to_json
from tr_forest.io import check_run_dir, dumps_json, prepare_run_dir, save_json
from tr_forest.reporting.contact_figures import contact_figure
from tr_forest.reporting.media import episode_video, log_image, log_video, require_video_support, rollout_fps
from tr_forest.reporting.viz import trajectory_figure
from tr_forest.training import factories as F
from tr_forest.training.trained_policy import POLICY_BLOCKS, build_policy, with_training_config
from tr_forest.validation import exit_on_config_error


def with_run_config(cfg: DictConfig, checkpoint: str) -> DictConfig:
    """``cfg`` with the policy blocks of the training run beside ``checkpoint`` (its ``config.yaml``), then this
    command line's overrides on top (``tr_forest.training.trained_policy.with_training_config``); unchanged when the
    checkpoint has no ``config.yaml`` beside it."""
    trained_file = Path(checkpoint).parent / "config.yaml"
    if not trained_file.is_file():
        return cfg
    overrides = [o for o in HydraConfig.get().overrides.task if not o.startswith(("+", "~"))]
    print(f"policy blocks {POLICY_BLOCKS} from {trained_file}, command-line overrides on top")
    return with_training_config(cfg, trained_file, overrides)


def validate_rollout_config(cfg) -> None:
    r = cfg.rollout
    V.check_int("rollout.episodes", r.episodes, low=1)
    V.check_int("rollout.map_seeds_first", r.map_seeds_first, low=0)
    V.check_int("rollout.video_episodes", r.video_episodes, low=0, high=r.episodes)
    V.check_int("rollout.trajectory_plots", r.trajectory_plots, low=0)
    V.check_bool("rollout.deterministic", r.deterministic)
    V.check_bool("rollout.overwrite", r.get("overwrite", False))
    V.check_bool("rollout.failure_figures", r.failure_figures)
    V.check_int("seed", cfg.seed, low=0)
    V.check_int("threads", cfg.threads, low=1)


@hydra.main(config_path="../configs", config_name="rollout", version_base=None)
@exit_on_config_error
def main(cfg: DictConfig) -> None:
    validate_rollout_config(cfg)
    require_video_support(cfg.rollout.video_episodes > 0, "rollout.video_episodes", wandb=cfg.logger.backend == "wandb")
    out = check_run_dir(hydra.utils.to_absolute_path(cfg.rollout.out_dir), overwrite=cfg.rollout.get("overwrite", False),
                        what="rollout.out_dir")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    if cfg.rollout.checkpoint:
        cfg = with_run_config(cfg, hydra.utils.to_absolute_path(cfg.rollout.checkpoint))
    r = cfg.rollout
    seeds = list(range(r.map_seeds_first, r.map_seeds_first + r.episodes))
    env_cfg = {**OmegaConf.to_container(cfg.env, resolve=True), "map_seeds": seeds, "seed_mode": "cycle"}
    env = F.make_env(*F.env_blocks(cfg, env_cfg))  # at the decision rate of the checkpoint's policy block
    env.set_seed(cfg.seed)
    ckpt = Path(hydra.utils.to_absolute_path(r.checkpoint)) if r.checkpoint else None
    _, policy, notes = build_policy(cfg, env, ckpt, what="rollout.checkpoint")

    prepare_run_dir(out, overwrite=cfg.rollout.get("overwrite", False), what="rollout.out_dir")
    fps = rollout_fps(env)  # a row per SAC decision
    videos = []

    def keep_video(i, record, td):  # while the episode's world is loaded; frames are not kept for the others
        if i < r.video_episodes:
            videos.append(episode_video(env, td, out / f"episode_{i}.mp4", fps))
        if r.failure_figures and not record.success:
            contact_figure(env.base_env.world, record, td, str(out / f"contact_{i}_seed{record.map_seed}.png"))

    summary, records = evaluate(env, policy, r.episodes, deterministic=r.deterministic, progress=True,
                                on_episode=keep_video, desc="rollout episodes")
    # JSON has no NaN: a metric without a value (time_to_goal_s when no episode succeeded) is written as null.
    result = {"summary": summary, "episodes": records_to_json(records), "map": cfg.env.map,
              "map_seeds": seeds, "checkpoint": r.checkpoint, "notes": notes,
              "config": OmegaConf.to_container(cfg, resolve=True)}
    save_json(result, out / "metrics.json")
    plots = []
    for i, rec in enumerate(records[: r.trajectory_plots]):
        env.base_env.load_world(rec.map_seed)
        plots.append(out / f"trajectory_{i}_seed{rec.map_seed}.png")
        trajectory_figure(env.base_env.world, [rec.trajectory], str(plots[-1]),
                          title=f"Map {cfg.env.map} seed {rec.map_seed}: {rec.status}, {rec.collisions} collisions")
    logger = F.make_logger(cfg.logger, cfg.logger.exp_name, result["config"])
    if logger is not None:
        logger.log_metrics({f"rollout/{k}": v for k, v in summary.items() if isinstance(v, float)}, step=0)
        for i, rec in enumerate(records):
            logger.log_metrics({"rollout/episode_reward": rec.reward, "rollout/episode_length": rec.steps,
                                "rollout/success": float(rec.success)}, step=i)
        for i, frames in enumerate(videos):
            log_video(logger, f"rollout/video_{i}", frames, step=i, fps=fps)
        for i, path in enumerate(plots):
            log_image(logger, f"rollout/trajectory_{i}", path, step=i)
        if hasattr(logger, "experiment") and hasattr(logger.experiment, "finish"):
            logger.experiment.finish()
    print(dumps_json({"map": cfg.env.map, **summary}, indent=None))
    print(f"wrote {out}")
    env.close()


if __name__ == "__main__":
    main()
