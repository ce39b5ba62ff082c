"""recipes/train_sac.py end to end: trains, checkpoints, resumes (subprocess, as a user runs it)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def train(tmp_path, total, *extra):
    cmd = [sys.executable, str(ROOT / "recipes/train_sac.py"), f"collector.total_frames={total}",
           "collector.frames_per_batch=100", "logger.backend=csv", f"logger.log_dir={tmp_path / 'logs'}",
           "logger.eval_every_frames=100000", "checkpoint.every_frames=100", f"checkpoint.dir={tmp_path / 'ckpt'}",
           "env.map_seeds=[1,2]", f"hydra.run.dir={tmp_path / 'hydra'}", *extra]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def check_resume(tmp_path, first, total):
    train(tmp_path, first, "optim.actor_delay_frames=0")
    state = torch.load(tmp_path / "ckpt/last.pt", map_location="cpu", weights_only=False)
    assert state["frames"] == first
    assert {"loss", "optimizer", "actor"} <= set(state)
    log_alpha_before = state["loss"]["log_alpha"].clone()
    out = train(tmp_path, total, "optim.actor_delay_frames=0", "checkpoint.resume=true")
    assert f"resumed from {tmp_path / 'ckpt/last.pt'} at {first} frames" in out
    state = torch.load(tmp_path / "ckpt/last.pt", map_location="cpu", weights_only=False)
    assert state["frames"] == total
    assert not torch.equal(state["loss"]["log_alpha"], log_alpha_before)  # it kept training
    history = json.loads((tmp_path / "ckpt/history.json").read_text())
    assert "timings_s" in history


def test_short_training_checkpoints_and_resumes(tmp_path):
    check_resume(tmp_path, 200, 300)


@pytest.mark.slow
def test_2k_frame_training_run_resumes(tmp_path):
    check_resume(tmp_path, 2000, 2500)


def test_controller_prior_run_rolls_out_with_its_training_config(tmp_path):
    """A prior-actor checkpoint loads in rollout.py without repeating network.controller_prior=true: rollout
    takes the policy blocks from the run's config.yaml; the command line still wins (blend.lambda_static)."""
    train(tmp_path, 200, "network.controller_prior=true", "network.hidden=[32,32]", "optim.actor_delay_frames=100",
          "checkpoint.actor_snapshots=true", "logger.eval_every_frames=200", "logger.eval_episodes=1",
          "env.max_episode_s=3.0")
    assert (tmp_path / "ckpt/actor_200.pt").is_file()
    cmd = [sys.executable, str(ROOT / "recipes/rollout.py"), f"rollout.checkpoint={tmp_path / 'ckpt/actor.pt'}",
           "rollout.episodes=1", "rollout.video_episodes=0", "rollout.trajectory_plots=0", "env.max_episode_s=3.0",
           "blend.lambda_static=0.25", f"rollout.out_dir={tmp_path / 'rollout'}", f"hydra.run.dir={tmp_path / 'h2'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "rollout/metrics.json").read_text())
    assert result["config"]["network"]["controller_prior"] is True
    assert result["config"]["network"]["hidden"] == [32, 32]
    assert result["config"]["blend"]["lambda_static"] == 0.25
    assert result["summary"]["episodes"] == 1
