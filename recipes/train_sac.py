"""Train SAC with Pure Pursuit blended after the actor, on a forest map.

    python recipes/train_sac.py                                    # Map A, ground-truth segmentation
    python recipes/train_sac.py env.map=C perception.segmenter=hsv collector.total_frames=100000
    python recipes/train_sac.py checkpoint.resume=true             # continue from checkpoint.dir/last.pt

Reads top to bottom: setup, one factory call per part, the update step, then the loop (collect → extend →
update → log → evaluate → checkpoint). Factories live in ``tr_forest.factories``; the config is
``configs/train_sac.yaml``.
"""

import json
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torchrl._utils import timeit
from tqdm import tqdm

from tr_forest import factories as F
from tr_forest.curves import plot_training_curve
from tr_forest.envs.forest_env import STATUS_GOAL
from tr_forest.evaluation import evaluate
from tr_forest.media import episode_video, log_image, log_video
from tr_forest.modules import make_qvalue, make_replay_buffer, make_sac_loss, make_sac_optimizer, sac_update


@hydra.main(config_path="../configs", config_name="train_sac", version_base=None)
def main(cfg: DictConfig) -> None:
    if cfg.optim.actor_delay_frames < 0:
        raise ValueError(f"optim.actor_delay_frames must be >= 0, got {cfg.optim.actor_delay_frames}")
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    np.random.seed(cfg.seed)
    config = OmegaConf.to_container(cfg, resolve=True)
    ckpt_dir = Path(hydra.utils.to_absolute_path(cfg.checkpoint.dir))
    ckpt_dir.mkdir(parents=True, exist_ok=True)
    (ckpt_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))

    # ---- parts
    make_train_env = F.env_factory(cfg.env, cfg.perception, cfg.get("reward"))
    eval_env = F.make_env({**config["env"], **config["eval_env"]}, cfg.perception, cfg.get("reward"))
    eval_env.set_seed(cfg.seed + 1)
    actor, policy = F.make_policy_parts(cfg, eval_env)
    policy(eval_env.fake_tensordict())  # initialise shapes
    trainable = cfg.policy.name == "sac"
    logger = F.make_logger(cfg.logger, cfg.logger.exp_name, config)
    if trainable:
        qnet = make_qvalue(eval_env.observation_spec, eval_env.action_spec, hidden=list(cfg.network.hidden),
                           observe_controller="pp_action" in actor.out_keys)  # a residual actor writes it
        loss, updater = make_sac_loss(actor, qnet, eval_env.action_spec, gamma=cfg.optim.gamma,
                                      alpha_init=cfg.optim.alpha_init, target_entropy=cfg.optim.target_entropy,
                                      loss_function=cfg.optim.loss_function, tau=cfg.optim.tau)
        optimizer = make_sac_optimizer(loss, lr=cfg.optim.lr)
        scratch = cfg.replay_buffer.scratch_dir
        rb = make_replay_buffer(cfg.replay_buffer.size, cfg.optim.batch_size,
                                hydra.utils.to_absolute_path(scratch) if scratch else None)

    # ---- resume
    frames, history = 0, {"frames": [], "episode_reward": [], "success": [], "eval": []}
    if cfg.checkpoint.resume:
        state = F.load_checkpoint(ckpt_dir / "last.pt")
        frames, history = state["frames"], state["history"]
        if trainable:
            loss.load_state_dict(state["loss"])
            optimizer.load_state_dict(state["optimizer"])
            if "replay_buffer" in state:
                rb.load_state_dict(state["replay_buffer"])
        print(f"resumed from {ckpt_dir / 'last.pt'} at {frames} frames")

    def checkpoint(name: str) -> None:
        state = {"frames": frames, "history": history, "config": config}
        if trainable:
            state.update(loss=loss.state_dict(), optimizer=optimizer.state_dict(),
                         actor=actor.state_dict())
            if cfg.checkpoint.get("save_replay_buffer", False):
                state["replay_buffer"] = rb.state_dict()
        F.save_checkpoint(ckpt_dir / name, **state)

    remaining = cfg.collector.total_frames - frames
    if remaining <= 0:
        print(f"nothing to do: {frames} frames already >= collector.total_frames")
        return
    collector = F.make_collector(OmegaConf.merge(cfg, {"collector": {"total_frames": remaining}}), policy,
                                 make_train_env)

    # ---- loop (timeit, as TorchRL's sota recipes: time/collect, time/rb_extend, time/rb_sample, time/update,
    # time/eval are per-call seconds; the totals go to history.json)
    timeit.erase()
    fps = round(1.0 / eval_env.base_env.control_dt_s)
    next_eval = (frames // cfg.logger.eval_every_frames + 1) * cfg.logger.eval_every_frames
    next_ckpt = (frames // cfg.checkpoint.every_frames + 1) * cfg.checkpoint.every_frames
    bar = tqdm(total=cfg.collector.total_frames, initial=frames, desc="frames")
    c_iter = iter(collector)
    while True:
        with timeit("collect"):
            data = next(c_iter, None)
        if data is None:
            break
        data = data.reshape(-1)
        frames += data.numel()
        bar.update(data.numel())
        done = data["next", "done"].squeeze(-1)
        if done.any():
            ep_r = data["next", "episode_reward"][done].squeeze(-1).tolist()
            succ = ((data["next", "privileged", "status"][done].squeeze(-1) == STATUS_GOAL)
                    & (data["next", "privileged", "collision_count"][done].squeeze(-1) == 0)).tolist()
            history["frames"] += [frames] * len(ep_r)
            history["episode_reward"] += ep_r
            history["success"] += [bool(s) for s in succ]
            if ("next", "step_count") in data.keys(True):
                history.setdefault("episode_length", [])
                history["episode_length"] += data["next", "step_count"][done].squeeze(-1).tolist()
        metrics = {"train/frames": frames}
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
                rb.extend(data.select(*loss.in_keys))
            n_updates = int(data.numel() * cfg.optim.utd_ratio)
            train_actor = frames > cfg.optim.actor_delay_frames
            losses = []
            for _ in range(n_updates):
                with timeit("rb_sample"):
                    batch = rb.sample()
                with timeit("update"):
                    losses.append(sac_update(loss, optimizer, updater, batch, train_actor))
            stacked = torch.stack(losses).mean()
            metrics.update({f"train/{k}": float(v) for k, v in stacked.items()})
            collector.update_policy_weights_()
        if frames >= next_eval:
            videos = []

            def keep_video(i, record, td, videos=videos, frames=frames):  # the first eval episode, overlaid
                if cfg.logger.video and i == 0:
                    videos.append(episode_video(eval_env, td, ckpt_dir / f"eval_{frames}.mp4", fps))

            with timeit("eval"):
                summary, _ = evaluate(eval_env, policy, cfg.logger.eval_episodes, progress=True,
                                      on_episode=keep_video)
            history["eval"].append({"frames": frames, **summary})
            if trainable and cfg.checkpoint.get("actor_snapshots", False):
                torch.save(actor.state_dict(), ckpt_dir / f"actor_{frames}.pt")  # ~0.6 MB: re-evaluate later
            metrics.update({f"eval/{k}": v for k, v in summary.items() if isinstance(v, float)})
            for v in videos:
                log_video(logger, "eval/video", v, step=frames, fps=fps)
            next_eval += cfg.logger.eval_every_frames
            bar.write(f"[{frames}] eval: success {summary['success_rate']:.2f}, "
                      f"collisions {summary['collisions_per_episode']:.2f}, reward {summary['reward_per_episode']:.1f}")
        metrics.update(timeit.todict(prefix="time"))
        if logger is not None:
            logger.log_metrics(metrics, step=frames)
        if frames >= next_ckpt:
            checkpoint("last.pt")
            next_ckpt += cfg.checkpoint.every_frames
        bar.set_postfix({k.split("/")[-1]: round(v, 3) for k, v in metrics.items()
                         if k in ("train/episode_reward", "train/success_rate_last20", "train/alpha")})
    bar.close()
    collector.shutdown()

    # ---- wrap up: checkpoint, curve, final evaluation summary
    checkpoint("last.pt")
    if trainable:
        torch.save(actor.state_dict(), ckpt_dir / "actor.pt")
    tc = None
    if history["episode_reward"]:
        c = cfg.get("curve", {})
        tc = plot_training_curve(history["frames"], history["episode_reward"], str(ckpt_dir / "training_curve.png"),
                                 ma_window=c.get("ma_window", 20), k=c.get("k", 20), epsilon=c.get("epsilon", 0.05),
                                 sigma2=c.get("sigma2", 4.0), title=cfg.logger.exp_name,
                                 eval_frames=[e["frames"] for e in history["eval"]],
                                 eval_success=[e["success_rate"] for e in history["eval"]])
        log_image(logger, "train/training_curve", ckpt_dir / "training_curve.png", step=frames)
    timings = timeit.todict(percall=False)
    (ckpt_dir / "history.json").write_text(json.dumps({**history, "converged_at_frames": tc,
                                                       "timings_s": timings}, indent=1))
    if logger is not None and hasattr(logger, "experiment") and hasattr(logger.experiment, "finish"):
        logger.experiment.finish()
    eval_env.close()
    print(f"done: {frames} frames; artifacts in {ckpt_dir}")


if __name__ == "__main__":
    main()
