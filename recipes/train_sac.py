"""Train SAC with Pure Pursuit blended after the actor, on a forest map.

    python recipes/train_sac.py                                    # Map A, ground-truth segmentation
    python recipes/train_sac.py env.map=C perception.segmenter=hsv collector.total_frames=100000
    python recipes/train_sac.py checkpoint.resume=true checkpoint.dir=runs/sac/<exp>/<time>   # continue that run

Each run writes to its own ``checkpoint.dir`` (timestamped by default) and refuses a non-empty one unless
``checkpoint.overwrite=true`` (or ``checkpoint.resume=true``). Every file is written atomically
(``tr_forest.io``); ``config.yaml`` only once the config passed its checks and the run has started. A resumed
run continues exactly: it runs with the run's own ``config.yaml`` (the command line may change only
``tr_forest.training.checkpointing.RESUMABLE_KEYS``: total frames, logging, checkpoint cadence, threads; anything else
that differs is refused, and ``config.yaml`` is never rewritten); models, optimisers, replay buffer (its filled
part), RNG states, frame and episode counters come from ``last.pt``; the training envs are reseeded and reset at
every checkpoint in both the uninterrupted and the resumed run; wandb logs to the same run. Ctrl-C stops at the
end of the batch with a checkpoint and prints the command that continues the run (exit status 130).

Reads top to bottom: the checks, one factory call per part, the resume, then the loop (collect → extend →
update → log → evaluate → checkpoint) and the wrap-up. Factories live in ``tr_forest.training.factories``; what
history.json records in ``tr_forest.training.history``, the update phase in ``tr_forest.training.learner``, the
checkpoint files in ``tr_forest.training.run_checkpoint``, the evaluations in ``tr_forest.reporting.training_eval``;
the config is ``configs/train_sac.yaml``.
"""

import shlex
import sys
import time

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl._utils import timeit
from tqdm import tqdm

from tr_forest import validation as V
from tr_forest.envs import base_env
from tr_forest.evaluation.files import run_environment
from tr_forest.io import check_run_dir
from tr_forest.reporting.media import log_image, require_video_support
from tr_forest.reporting.training_eval import EvalDuringTraining, eval_line, eval_metrics
from tr_forest.training import checkpointing as C
from tr_forest.training import factories as F
from tr_forest.training.collection import TrainingBatches
from tr_forest.training.history import (
    TrainingHistory,
    config_notes,
    progress_postfix,
    reward_term_metrics,
    untrained_note,
)
from tr_forest.training.run_checkpoint import RunCheckpoints
from tr_forest.training.seeding import seed_everything, set_rng_states
from tr_forest.validation import exit_on_config_error


def checked_config(cfg: DictConfig) -> tuple:
    """The checks: nothing is built or written before the config and the run directory pass. Returns ``(cfg,
    run_dir, resume, resume_notes)``; a resumed run's cfg is its own config.yaml with the command line's changes
    to what may change mid-run, which ``resume_notes`` name."""
    resume = V.check_bool("checkpoint.resume", cfg.checkpoint.resume)
    resume_notes = []
    if resume:
        run_dir = check_run_dir(hydra.utils.to_absolute_path(cfg.checkpoint.dir), resume)
        cfg, resume_notes = C.resume_config(OmegaConf.merge(cfg, {"checkpoint": {"dir": str(run_dir)}}),
                                            HydraConfig.get().overrides.task, F.compose_config("train_sac", []))
    F.validate_run_config(cfg)
    require_video_support(cfg.logger.video, "logger.video", wandb=cfg.logger.backend == "wandb")
    run_dir = check_run_dir(hydra.utils.to_absolute_path(cfg.checkpoint.dir), resume, cfg.checkpoint.overwrite)
    return cfg, run_dir, resume, resume_notes


@hydra.main(config_path="../configs", config_name="train_sac", version_base=None)
@exit_on_config_error
def main(cfg: DictConfig) -> None:
    cfg, ckpt_dir, resume, resume_notes = checked_config(cfg)
    torch.set_num_threads(cfg.threads)
    seed_everything(cfg.seed)
    config = OmegaConf.to_container(cfg, resolve=True)
    trainable = F.policy_is_trained(cfg)
    history = TrainingHistory(trainable)  # counters, episodes, losses, evaluations, notes: history.json
    history.note(*config_notes(cfg, trainable))

    # ---- parts
    # one env step = one SAC decision of policy.decision_period control ticks (F.env_blocks: ControlLoop)
    make_train_env = F.env_factory(*F.env_blocks(cfg))
    eval_env = F.make_env(*F.env_blocks(cfg, {**config["env"], **config["eval_env"]}))
    eval_env.set_seed(cfg.seed + 1)
    actor, policy = F.make_policy_parts(cfg, eval_env)
    policy(eval_env.fake_tensordict())  # initialise shapes
    # SAC's parts and the demonstrations (a resume reloads the run's own demonstrations.pt)
    demos_cache = ckpt_dir / F.DEMONSTRATIONS_FILE if resume else None
    learner = F.make_learner(cfg, eval_env, actor, demos_cache) if trainable else None
    checkpoints = RunCheckpoints(ckpt_dir, cfg.checkpoint, config, eval_env, learner)

    # ---- resume: counters, history, models, optimisers, replay buffer from last.pt
    state = checkpoints.resume(history, resume_notes) if resume else {}
    # which command and code revision trained from which frame on (history.json launches; a resume adds one)
    history.add_launch(shlex.join(["python", "recipes/train_sac.py", *sys.argv[1:]]), run_environment())
    if history.frames >= cfg.collector.total_frames:
        print(f"nothing to do: {history.frames} frames already >= collector.total_frames")
        return
    # collector.mode=sync: collect, then update; async: a worker process collects the next batch meanwhile
    # (tr_forest.training.collection: weights reach it at batch boundaries, one batch behind)
    random_frames = max(0, cfg.collector.init_random_frames - history.frames)
    batches = TrainingBatches(OmegaConf.merge(cfg, {"collector": {"init_random_frames": random_frames}}),
                              policy, make_train_env, history.frames, pending_batch=state.get("pending_batch"))
    run_id, new_run_id = C.wandb_run_id(ckpt_dir, resume)
    logger = F.make_logger(cfg.logger, cfg.logger.exp_name, config, run_id=run_id)
    if resume:
        set_rng_states(state["rng"])  # last, after everything that draws random numbers while being built
    batches.restart(history.frames)
    # ---- the run has started: claim the directory, then record the config that the artifacts come from
    C.claim_run_dir(ckpt_dir, cfg, resume, cfg.checkpoint.overwrite, run_id if new_run_id else None)
    if learner is not None:
        F.save_demonstrations(learner, cfg, ckpt_dir)  # once per run directory

    evals = EvalDuringTraining(eval_env, policy, cfg.logger, ckpt_dir, history.frames)
    with C.StopOnInterrupt(f" in {checkpoints.last}") as stop:  # the first Ctrl-C ends the loop at a batch's end
        loop_s = train(cfg, batches, history, learner, evals, checkpoints, logger, stop)
        interrupted = stop.requested and history.frames < cfg.collector.total_frames
        if interrupted:  # a checkpoint to resume from
            checkpoints.save(history, batches.checkpoint_state(), interrupted_at=history.frames)
            batches.shutdown()
    if interrupted:
        F.finish_logger(logger)
        eval_env.close()
        print(f"interrupted at {history.frames} frames; checkpoint {checkpoints.last}. Continue with:\n"
              f"  {C.resume_command(ckpt_dir, hydra.utils.get_original_cwd())}", flush=True)
        sys.exit(130)
    batches.shutdown()
    wrap_up(cfg, history, checkpoints, eval_env, logger, loop_s)


def train(cfg, batches, history, learner, evals, checkpoints, logger, stop) -> float:
    """The loop until collector.total_frames, or a Ctrl-C (``stop``): collect → extend → update → log → evaluate →
    checkpoint. timeit, as TorchRL's sota recipes: time/collect, time/rb_extend, time/rb_sample, time/update,
    time/eval are per-call seconds; the totals go to history.json. Returns the loop's wall time (frames / loop_s
    is the training speed)."""
    total = cfg.collector.total_frames
    checkpoint_due = C.Cadence(cfg.checkpoint.every_frames, history.frames)
    timeit.erase()
    bar = tqdm(total=total, initial=history.frames, desc="frames")
    start = time.perf_counter()
    while True:
        with timeit("collect"):
            data = batches.next()
        if data is None:
            break
        frames = history.add_batch(data)  # each episode at the frame it ended, not at the batch's end
        flat = data.reshape(-1)
        bar.update(flat.numel())
        metrics = {**history.train_metrics(), **reward_term_metrics(flat)}
        if learner is not None:  # the batch into the replay buffer, then optim.utd_ratio gradient steps per frame
            # (the batch as collected, [envs, T]: optim.n_step's windows run along each env's time axis)
            metrics.update(history.add_updates(*learner.update_phase(data, frames)))
            batches.sync_weights()
        if evals.due(frames):
            summary = evals(frames, logger)
            history.add_eval(summary)
            checkpoints.save_actor_snapshot(frames)
            metrics.update(eval_metrics(summary))
            bar.write(eval_line(frames, summary))
        metrics.update(timeit.todict(prefix="time"))
        if logger is not None:
            logger.log_metrics(metrics, step=frames)
        if stop.requested and frames < total:
            break
        if checkpoint_due.reached(frames):
            checkpoints.save(history, batches.checkpoint_state() if frames < total else None)
            if frames < total:  # reseeded and reset, as a run resumed from this checkpoint does
                batches.restart(frames)
        bar.set_postfix(progress_postfix(metrics))
    bar.close()
    return time.perf_counter() - start


def wrap_up(cfg, history, checkpoints, eval_env, logger, loop_s: float) -> None:
    """The last checkpoint, actor.pt, the training curve, and history.json with the run's summary."""
    if history.trainable and history.actor_updates == 0:
        history.note_once(untrained_note(cfg))
    checkpoints.save(history)
    checkpoints.save_actor()
    curve = checkpoints.run_dir / "training_curve.png"
    converged = history.training_curve(curve, cfg.curve, title=cfg.logger.exp_name)  # without episodes: a note
    if history.has_episodes:
        log_image(logger, "train/training_curve", curve, step=history.frames)
    map_names = [m.name for m in base_env(eval_env).map_specs]
    checkpoints.save_history(history, converged_at_frames=converged,
                             frames_to_90pct_success=history.frames_to_success(0.9, cfg.curve.ma_window, map_names),
                             timings_s={**timeit.todict(percall=False), "loop_s": loop_s})
    F.finish_logger(logger)
    eval_env.close()
    print(f"done: {history.frames} frames; artifacts in {checkpoints.run_dir}")


if __name__ == "__main__":
    main()
