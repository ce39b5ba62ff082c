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

Reads top to bottom: setup, one factory call per part, the update step, then the loop (collect → extend →
update → log → evaluate → checkpoint). Factories live in ``tr_forest.training.factories``; the config is
``configs/train_sac.yaml``.
"""

import random
import sys
import time
import warnings

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl._utils import timeit
from tqdm import tqdm

from tr_forest import validation as V
from tr_forest.envs import base_env
from tr_forest.evaluation.episodes import evaluate
from tr_forest.io import check_run_dir, prepare_run_dir, save_json, save_torch, save_yaml
from tr_forest.modules import store_next_commands
from tr_forest.modules.sac import load_replay_buffer_state, replay_buffer_state
from tr_forest.reporting.media import episode_video, log_image, log_video, require_video_support
from tr_forest.training import checkpointing as C
from tr_forest.training import factories as F
from tr_forest.training.collection import finished_episodes
from tr_forest.training.curves import frames_to_success_rate, plot_training_curve
from tr_forest.training.demonstrations import mixed_batch
from tr_forest.validation import exit_on_config_error


@hydra.main(config_path="../configs", config_name="train_sac", version_base=None)
@exit_on_config_error
def main(cfg: DictConfig) -> None:
    # ---- checks: nothing is built or written before the config and the run directory pass
    resume = V.check_bool("checkpoint.resume", cfg.checkpoint.resume)
    if resume:  # the run's own config.yaml, with the command line's changes to what may change mid-run
        ckpt_dir = check_run_dir(hydra.utils.to_absolute_path(cfg.checkpoint.dir), resume)
        cfg, resume_notes = C.resume_config(
            OmegaConf.merge(cfg, {"checkpoint": {"dir": str(ckpt_dir)}}), HydraConfig.get().overrides.task,
            F.compose_config("train_sac", []))
    F.validate_run_config(cfg)
    require_video_support(cfg.logger.video, "logger.video", wandb=cfg.logger.backend == "wandb")
    overwrite = cfg.checkpoint.overwrite
    ckpt_dir = check_run_dir(hydra.utils.to_absolute_path(cfg.checkpoint.dir), resume, overwrite)
    notes = []  # recorded in history.json
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    random.seed(cfg.seed)
    config = OmegaConf.to_container(cfg, resolve=True)
    trainable = F.policy_is_trained(cfg)
    num_envs = cfg.collector.ray.num_collectors if cfg.collector.get("backend", "local") == "ray" \
        else cfg.collector.num_workers
    for w in C.cadence_warnings(cfg.checkpoint.every_frames,
                                round(cfg.env.max_episode_s * cfg.env.control_hz), num_envs):
        notes.append(w)
        warnings.warn(w, stacklevel=1)
    untrained = (f"the actor is never trained: collector.total_frames={cfg.collector.total_frames} <= "
                 f"optim.actor_delay_frames={cfg.optim.actor_delay_frames} (critic warm-up), so actor.pt is the "
                 "initial actor")
    if trainable and cfg.collector.total_frames <= cfg.optim.actor_delay_frames:
        notes.append(untrained)
        warnings.warn(untrained, stacklevel=1)

    # ---- parts
    make_train_env = F.env_factory(cfg.env, cfg.perception, cfg.reward)
    eval_env = F.make_env({**config["env"], **config["eval_env"]}, cfg.perception, cfg.reward)
    eval_env.set_seed(cfg.seed + 1)
    actor, policy = F.make_policy_parts(cfg, eval_env)
    policy(eval_env.fake_tensordict())  # initialise shapes
    if trainable:
        sac = F.make_sac_parts(cfg, eval_env, actor)
        loss, optimizer, rb, update = sac.loss, sac.optimizer, sac.replay_buffer, sac.update
        demos = F.make_demonstrations(cfg, actor, loss)  # None with demonstrations.frames 0
        sample = (rb.sample if demos is None else
                  lambda: mixed_batch(rb, demos, cfg.optim.batch_size, cfg.demonstrations.fraction))

    # ---- resume
    frames, episodes, actor_updates = 0, 0, 0
    history = {"frames": [], "episode_reward": [], "success": [], "eval": [], "train": []}
    state = None
    if resume:
        state = F.load_checkpoint(ckpt_dir / "last.pt")
        frames, history = state["frames"], state["history"]
        history.setdefault("train", [])
        episodes = state.get("episodes", len(history["episode_reward"]))
        actor_updates = state.get("actor_updates", 0)
        if trainable:
            loss.load_state_dict(state["loss"])
            actor.load_state_dict(state["actor"])
            optimizer.load_state_dict(state["optimizer"])
            if "replay_buffer" in state:
                load_replay_buffer_state(rb, state["replay_buffer"])
            else:
                notes.append("resumed without a saved replay buffer (checkpoint.save_replay_buffer was false): "
                             "the buffer restarts empty, so this is not an exact continuation")
                warnings.warn(notes[-1], stacklevel=1)
        if "eval_env" in state:
            base_env(eval_env).set_rng_state(state["eval_env"])
        # the earlier runs' notes first, except those each run derives from its own config again
        recomputed = ("the actor is never trained", "checkpoint.every_frames=")
        notes[:0] = [n for n in state.get("notes", []) if n not in notes and not n.startswith(recomputed)]
        if "interrupted_at" in state:  # between two checkpoints, the envs restart where the run never would
            between = state["interrupted_at"] % cfg.checkpoint.every_frames
            notes.append(f"stopped by Ctrl-C at {state['interrupted_at']} frames and resumed" + (
                ": the training envs restarted there, so from then on this run is a continuation but not "
                "bit-identical to an uninterrupted one" if between else " (at a checkpoint: exactly)"))
        notes.extend(resume_notes)
        print(f"resumed from {ckpt_dir / 'last.pt'} at {frames} frames")

    def checkpoint(name: str, collection: dict | None = None, **extra) -> None:
        state = {"frames": frames, "episodes": episodes, "actor_updates": actor_updates, "history": history,
                 "notes": notes, "config": config, "rng": F.rng_states(), "eval_env": base_env(eval_env).rng_state(),
                 **(collection or {}), **extra}
        if trainable:
            state.update(loss=loss.state_dict(), optimizer=optimizer.state_dict(),
                         actor=actor.state_dict())
            if cfg.checkpoint.save_replay_buffer:  # the filled part only, not the preallocated slots
                state["replay_buffer"] = replay_buffer_state(rb)
        F.save_checkpoint(ckpt_dir / name, **state)
        save_json({**history, "frames_total": frames, "episodes_total": episodes, "actor_updates": actor_updates,
                   "actor_trained": actor_updates > 0 or not trainable, "notes": notes}, ckpt_dir / "history.json")

    remaining = cfg.collector.total_frames - frames
    if remaining <= 0:
        print(f"nothing to do: {frames} frames already >= collector.total_frames")
        return
    # collector.mode=sync: collect, then update; async: a worker process collects the next batch meanwhile
    # (tr_forest.training.collection: weights reach it at batch boundaries, one batch behind)
    batches = F.TrainingBatches(
        OmegaConf.merge(cfg, {"collector": {"init_random_frames": max(0, cfg.collector.init_random_frames - frames)}}),
        policy, make_train_env, frames, pending_batch=state.get("pending_batch") if state else None)
    run_id, new_run_id = C.wandb_run_id(ckpt_dir, resume)
    logger = F.make_logger(cfg.logger, cfg.logger.exp_name, config, run_id=run_id)
    if state is not None:
        F.set_rng_states(state["rng"])  # last, after everything that draws random numbers while being built
    batches.restart(frames)
    # ---- the run has started: claim the directory, then record the config that the artifacts come from
    prepare_run_dir(ckpt_dir, resume, overwrite)
    if not resume:  # a resumed run keeps its config.yaml (the command line's changes go to history.json notes)
        save_yaml(cfg, ckpt_dir / "config.yaml")
    if new_run_id:
        C.save_wandb_run_id(ckpt_dir, run_id)

    # ---- loop (timeit, as TorchRL's sota recipes: time/collect, time/rb_extend, time/rb_sample, time/update,
    # time/eval are per-call seconds; the totals go to history.json)
    timeit.erase()
    fps = round(1.0 / base_env(eval_env).control_dt_s)
    next_eval = (frames // cfg.logger.eval_every_frames + 1) * cfg.logger.eval_every_frames
    next_ckpt = (frames // cfg.checkpoint.every_frames + 1) * cfg.checkpoint.every_frames
    bar = tqdm(total=cfg.collector.total_frames, initial=frames, desc="frames")
    loop_start = time.perf_counter()
    stop = C.StopOnInterrupt(f" in {ckpt_dir / 'last.pt'}")
    stop.__enter__()  # until the loop ends: the first Ctrl-C ends it at a batch boundary
    while True:
        with timeit("collect"):
            data = batches.next()
        if data is None:
            break
        ended = finished_episodes(data, frames)  # each at the frame it ended, not at the batch's end
        data = data.reshape(-1)
        frames += data.numel()
        bar.update(data.numel())
        if ended["frames"]:
            episodes += len(ended["frames"])
            for key in ("frames", "episode_reward", "success"):
                history[key] += ended[key]
            history.setdefault("map_index", [])  # which of env.map's families (several: one policy for all)
            history["map_index"] += ended["map_index"]
            if ended["episode_length"]:
                history.setdefault("episode_length", [])
                history["episode_length"] += ended["episode_length"]
        metrics = {"train/frames": frames, "train/episodes": episodes}
        if history["episode_reward"]:
            metrics["train/episode_reward"] = float(np.mean(history["episode_reward"][-20:]))
            metrics["train/success_rate_last20"] = float(np.mean(history["success"][-20:]))
        if history.get("episode_length"):
            metrics["train/episode_length"] = float(np.mean(history["episode_length"][-20:]))
        if ("next", "reward_terms") in data.keys(True):  # the paper's five terms, unweighted, per step
            metrics.update({f"reward_terms/{k}": float(v.float().mean())
                            for k, v in data["next", "reward_terms"].items()})
        if trainable:
            with timeit("rb_extend"):
                # the controller's command on next states, once per transition: updates reuse it (stored keys)
                stored = store_next_commands(actor, data)
                rb.extend(data.select(*loss.in_keys, *stored))
            n_updates = int(data.numel() * cfg.optim.utd_ratio)
            train_actor = frames > cfg.optim.actor_delay_frames
            losses = []
            for _ in range(n_updates):
                with timeit("rb_sample"):
                    batch = sample()
                with timeit("update"):
                    losses.append(update(batch, train_actor))
            actor_updates += n_updates if train_actor else 0
            if losses:
                stacked = torch.stack(losses).mean()
                metrics.update({f"train/{k}": float(v) for k, v in stacked.items()})
                history["train"].append({"frames": frames, "updates": n_updates, "actor": train_actor,
                                         **{k: float(v) for k, v in stacked.items()}})
            batches.sync_weights()
        if frames >= next_eval:
            videos = []

            def keep_video(i, record, td, videos=videos, frames=frames):  # the first eval episode, overlaid
                if cfg.logger.video and i == 0:
                    videos.append(episode_video(eval_env, td, ckpt_dir / f"eval_{frames}.mp4", fps))

            with timeit("eval"):
                summary, _ = evaluate(eval_env, policy, cfg.logger.eval_episodes, progress=True,
                                      on_episode=keep_video)
            history["eval"].append({"frames": frames, **summary})
            if trainable and cfg.checkpoint.actor_snapshots:
                save_torch(actor.state_dict(), ckpt_dir / f"actor_{frames}.pt")  # ~0.6 MB: re-evaluate later
            metrics.update({f"eval/{k}": v for k, v in summary.items() if isinstance(v, float)})
            for v in videos:
                log_video(logger, "eval/video", v, step=frames, fps=fps)
            next_eval += cfg.logger.eval_every_frames
            bar.write(f"[{frames}] eval: success {summary['success_rate']:.2f}, "
                      f"collisions {summary['collisions_per_episode']:.2f}, reward {summary['reward_per_episode']:.1f}")
        metrics.update(timeit.todict(prefix="time"))
        if logger is not None:
            logger.log_metrics(metrics, step=frames)
        if stop.requested and frames < cfg.collector.total_frames:
            break
        if frames >= next_ckpt:
            checkpoint("last.pt", batches.checkpoint_state() if frames < cfg.collector.total_frames else None)
            next_ckpt += cfg.checkpoint.every_frames
            if frames < cfg.collector.total_frames:
                batches.restart(frames)
        bar.set_postfix({k.split("/")[-1]: round(v, 3) for k, v in metrics.items()
                         if k in ("train/episode_reward", "train/success_rate_last20", "train/alpha")})
    bar.close()
    loop_s = time.perf_counter() - loop_start  # the loop's wall time: frames / loop_s is the training speed
    if stop.requested and frames < cfg.collector.total_frames:  # Ctrl-C: a checkpoint to resume from, then exit
        checkpoint("last.pt", batches.checkpoint_state(), interrupted_at=frames)
        batches.shutdown()
        stop.__exit__()
        if logger is not None and hasattr(logger, "experiment") and hasattr(logger.experiment, "finish"):
            logger.experiment.finish()
        eval_env.close()
        print(f"interrupted at {frames} frames; checkpoint {ckpt_dir / 'last.pt'}. Continue with:\n"
              f"  {C.resume_command(ckpt_dir, hydra.utils.get_original_cwd())}", flush=True)
        sys.exit(130)
    stop.__exit__()
    batches.shutdown()

    # ---- wrap up: checkpoint, curve, final evaluation summary
    if trainable and actor_updates == 0 and untrained not in notes:
        notes.append(untrained)
        warnings.warn(untrained, stacklevel=1)
    checkpoint("last.pt")
    if trainable:
        save_torch(actor.state_dict(), ckpt_dir / "actor.pt")
    tc = None
    if history["episode_reward"]:
        tc = plot_training_curve(history["frames"], history["episode_reward"], str(ckpt_dir / "training_curve.png"),
                                 **cfg.curve, title=cfg.logger.exp_name,
                                 eval_frames=[e["frames"] for e in history["eval"]],
                                 eval_success=[e["success_rate"] for e in history["eval"]])
        log_image(logger, "train/training_curve", ckpt_dir / "training_curve.png", step=frames)
    if not history["episode_reward"]:
        notes.append(f"no training episode ended in {frames} frames: history.json has no episodes and there is no "
                     "training curve (episodes are cut at every checkpoint, see checkpoint.every_frames)")
        warnings.warn(notes[-1], stacklevel=1)
    timings = {**timeit.todict(percall=False), "loop_s": loop_s}
    map_index = history.get("map_index")  # per episode; older histories (before env.map could be several) lack it
    to_90 = frames_to_success_rate(history["frames"], history["success"],
                                   map_index if map_index and len(map_index) == len(history["success"]) else None,
                                   target=0.9, window=cfg.curve.ma_window,
                                   map_names=[m.name for m in base_env(eval_env).map_specs])
    save_json({**history, "frames_total": frames, "episodes_total": episodes, "actor_updates": actor_updates,
               "actor_trained": actor_updates > 0 or not trainable, "notes": notes, "converged_at_frames": tc,
               "frames_to_90pct_success": to_90,
               "timings_s": timings}, ckpt_dir / "history.json")
    if logger is not None and hasattr(logger, "experiment") and hasattr(logger.experiment, "finish"):
        logger.experiment.finish()
    eval_env.close()
    print(f"done: {frames} frames; artifacts in {ckpt_dir}")


if __name__ == "__main__":
    main()
