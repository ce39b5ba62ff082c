"""What users look at: overlay video frames, the top-down inset, the training curve with eval success, evaluation
progress and per-episode hooks, and (slow) the wandb media and metrics of a short training run and a rollout."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def episode():
    from tr_forest.modules import ActionBlend, PurePursuit, make_policy, make_sac_actor
    from tr_forest.training import factories as F

    env = F.make_env({"map": "C", "map_seeds": 3, "max_episode_s": 1.5}, {"segmenter": "gt"})
    actor = make_sac_actor(env.observation_spec, env.action_spec, hidden=[16], controller=PurePursuit())
    policy = make_policy(actor, None, ActionBlend(mode="confidence"))
    with torch.no_grad():
        td = env.rollout(15, policy)
    yield env, policy, td
    env.close()


def test_overlay_frame_draws_mask_centerline_lookahead_and_text(episode):
    from tr_forest.reporting.viz import TopDownRenderer, overlay_frame

    env, _, td = episode
    base = env.base_env
    plain = overlay_frame(td[5].exclude("trail_mask", "centerline", "pp_lookahead_m"), base.camera, scale=2)
    full = overlay_frame(td[5], base.camera, scale=2)
    assert full.shape == plain.shape and full.dtype == np.uint8
    assert (full != plain).any(axis=-1).mean() > 0.05  # the overlays changed a good part of the picture
    inset = TopDownRenderer(base.world, width_px=200, height_px=120)
    framed = overlay_frame(td[5], base.camera, inset, path=td["privileged", "pose"][:6, :2].numpy())
    assert framed.shape[1] == full.shape[1] + 200


def test_overlay_dot_is_the_point_pure_pursuit_steered_at(episode):
    """With avoidance the steered point is off the centerline: the dot follows ``pp_goal_point``."""
    from tr_forest.reporting.viz import overlay_frame

    env, _, td = episode
    frame = td[5].clone()
    columns = []
    for y in (0.4, -0.4):  # 1.5 m ahead, 0.4 m left / right of the robot
        frame["pp_goal_point"] = torch.tensor([1.5, y])
        img = overlay_frame(frame, env.base_env.camera, scale=2).astype(int)
        dot = (img[..., 0] > 240) & (img[..., 1] > 40) & (img[..., 1] < 80) & (img[..., 2] < 20)  # (255, 60, 0)
        assert dot.sum() > 10
        columns.append(np.nonzero(dot)[1].mean())
    assert columns[0] < columns[1] - 20  # left of the robot is left in the image


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_top_down_keeps_the_map_aspect_ratio(map_name):
    from tr_forest.envs import generate_world, get_map_spec
    from tr_forest.reporting.viz import TopDownRenderer

    world = generate_world(get_map_spec(map_name), 0)
    lo, hi = world.bounds(3.0)
    r = TopDownRenderer(world, width_px=300, height_px=300)
    a, b = r.px(lo), r.px(hi)
    span_px = np.abs(b - a)
    assert abs(span_px[0] / span_px[1] - (hi - lo)[0] / (hi - lo)[1]) < 0.05 * (hi - lo)[0] / (hi - lo)[1]
    assert r.draw(np.array([world.start_pose[:2], world.goal_xy]), world.start_pose).shape == (300, 300, 3)


def test_episode_video_file(episode, tmp_path):
    import cv2

    from tr_forest.reporting.media import episode_video

    env, _, td = episode
    frames = episode_video(env, td, tmp_path / "ep.mp4")
    assert len(frames) == td.shape[0]
    cap = cv2.VideoCapture(str(tmp_path / "ep.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(frames)


def test_evaluate_calls_on_episode_with_a_progress_bar(episode, capsys):
    from tr_forest.evaluation.episodes import evaluate

    env, policy, _ = episode
    seen = []
    summary, _ = evaluate(env, policy, 2, progress=True, on_episode=lambda i, rec, td: seen.append((i, td.shape[0])))
    assert [i for i, _ in seen] == [0, 1] and summary["episodes"] == 2
    assert "eval episodes" in capsys.readouterr().err


def test_training_curve_shows_eval_success(tmp_path):
    from tr_forest.training.curves import plot_training_curve

    plot_training_curve(np.arange(50) * 100, np.random.default_rng(0).normal(size=50), str(tmp_path / "c.png"),
                        eval_frames=[1000, 3000, 5000], eval_success=[0.0, 0.4, 0.8])
    assert (tmp_path / "c.png").stat().st_size > 10_000


@pytest.mark.slow
def test_train_and_rollout_log_media_and_metrics_to_wandb(tmp_path):
    env = {"WANDB_MODE": "offline", "OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT)}
    common = ["env.max_episode_s=3.0", "network.hidden=[32,32]", "logger.backend=wandb",
              f"logger.log_dir={tmp_path / 'logs'}"]
    subprocess.run([sys.executable, str(ROOT / "recipes/train_sac.py"), "collector.total_frames=200",
                    "collector.frames_per_batch=100", "logger.eval_every_frames=200", "logger.eval_episodes=1",
                    f"checkpoint.dir={tmp_path / 'ckpt'}", "env.map_seeds=[1,2]", f"hydra.run.dir={tmp_path / 'h'}",
                    *common], cwd=ROOT, env=env, check=True, capture_output=True, timeout=900)
    run = next((tmp_path / "logs/wandb").glob("offline-run-*"))
    assert list(run.glob("files/media/videos/eval/*.mp4")) and list(run.glob("files/media/images/train/*.png"))
    blob = next(run.glob("run-*.wandb")).read_bytes()
    for key in ("time/collect", "time/rb_sample", "time/update", "time/eval", "reward_terms/trail",
                "reward_terms/deviation", "train/episode_length", "eval/success_rate"):
        assert key.encode() in blob, key
    subprocess.run([sys.executable, str(ROOT / "recipes/rollout.py"), f"rollout.checkpoint={tmp_path / 'ckpt/actor.pt'}",
                    "rollout.episodes=2", "rollout.video_episodes=1", "rollout.trajectory_plots=1",
                    f"rollout.out_dir={tmp_path / 'rollout'}", f"hydra.run.dir={tmp_path / 'h2'}", *common],
                   cwd=ROOT, env=env, check=True, capture_output=True, timeout=900)
    assert (tmp_path / "rollout/episode_0.mp4").is_file()
    runs = sorted((tmp_path / "logs/wandb").glob("offline-run-*"))
    assert len(runs) == 2 and any(r.glob("files/media/videos/rollout/*.mp4") for r in runs)
