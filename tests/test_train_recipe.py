"""recipes/train_sac.py end to end on the smoke preset (configs/preset/smoke.yaml): trains, checkpoints, stops on
Ctrl-C with a checkpoint, resumes with its own config (subprocess, as a user runs it)."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}


def args(tmp_path, *extra):
    return [sys.executable, str(ROOT / "recipes/train_sac.py"), "+preset=smoke", f"logger.log_dir={tmp_path / 'logs'}",
            f"checkpoint.dir={tmp_path / 'ckpt'}", f"hydra.run.dir={tmp_path / 'hydra'}", *extra]


def train(tmp_path, *extra, returncode=0):
    proc = subprocess.run(args(tmp_path, *extra), cwd=ROOT, capture_output=True, text=True, timeout=900,
                          check=False, env=ENV)
    assert proc.returncode == returncode, proc.stderr[-3000:]
    return proc


def resume(tmp_path, *extra, returncode=0):
    """A resume as the README shows it: the run directory and what may change, nothing else."""
    cmd = [sys.executable, str(ROOT / "recipes/train_sac.py"), "checkpoint.resume=true",
           f"checkpoint.dir={tmp_path / 'ckpt'}", f"hydra.run.dir={tmp_path / 'hydra2'}", *extra]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, check=False, env=ENV)
    assert proc.returncode == returncode, proc.stderr[-3000:]
    return proc


def interrupt_after_first_checkpoint(tmp_path, *extra):
    """Start a smoke run and send it SIGINT once its first last.pt (100 frames) exists: it stops at the end of the
    next batch (200 frames). ``(process, stdout, stderr)``."""
    ckpt = tmp_path / "ckpt"
    proc = subprocess.Popen(args(tmp_path, *extra), cwd=ROOT, env=ENV, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 600
    while not (ckpt / "last.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=600)
    return proc, out, err


def test_ctrl_c_checkpoints_and_the_printed_command_resumes_with_the_runs_config(tmp_path):
    ckpt = tmp_path / "ckpt"
    proc, out, err = interrupt_after_first_checkpoint(tmp_path, "collector.total_frames=300")
    assert proc.returncode == 130, err[-3000:]
    assert "Ctrl-C: stopping at the end of this batch with a checkpoint in" in err
    command = f"python recipes/train_sac.py checkpoint.resume=true checkpoint.dir={ckpt}"
    assert f"interrupted at 200 frames; checkpoint {ckpt / 'last.pt'}. Continue with:\n  {command}\n" in out
    state = torch.load(ckpt / "last.pt", map_location="cpu", weights_only=True)
    assert state["frames"] == state["interrupted_at"] == 200
    assert state["replay_buffer"]["_filled_storage"]["len"] == 200  # the filled part only, of 10000 slots
    config_yaml = (ckpt / "config.yaml").read_text()
    log_alpha = state["loss"]["log_alpha"].clone()

    # a resume may not change the run's replay buffer (or anything but length, logging, cadence, threads)
    refused = resume(tmp_path, "replay_buffer.size=1000000", "collector.total_frames=400", returncode=1)
    assert "  replay_buffer.size: 10000 (config.yaml) -> 1000000 (command line)" in refused.stderr
    # the printed command, with a longer run: the smoke preset's values come from config.yaml, not the defaults
    done = resume(tmp_path, *command.split()[3:], "collector.total_frames=400", f"logger.log_dir={tmp_path / 'logs'}")
    assert f"resumed from {ckpt / 'last.pt'} at 200 frames" in done.stdout
    state = torch.load(ckpt / "last.pt", map_location="cpu", weights_only=True)
    assert state["frames"] == 400 and state["config"]["replay_buffer"]["size"] == 10000
    assert state["config"]["collector"]["frames_per_batch"] == 100
    assert not torch.equal(state["loss"]["log_alpha"], log_alpha)  # it kept training
    assert (ckpt / "config.yaml").read_text() == config_yaml
    history = json.loads((ckpt / "history.json").read_text())
    assert "resumed with command-line changes: collector.total_frames 300 -> 400" in history["notes"]
    assert "stopped by Ctrl-C at 200 frames and resumed (at a checkpoint: exactly)" in history["notes"]
    assert history["frames_total"] == 400 and "timings_s" in history
    # every start of the run with its command and code revision, from the frame it started at
    assert [launch["frames"] for launch in history["launches"]] == [0, 200]
    assert history["launches"][1]["command"].startswith("python recipes/train_sac.py checkpoint.resume=true")
    assert "+preset=smoke" in history["launches"][0]["command"]
    assert all(launch["environment"]["git_commit"] for launch in history["launches"])
    # each episode at the frame it ended, not at the end of its 100-frame batch (5 s episodes: 50 control ticks,
    # episode_length's unit, in 25 frames: a frame is one SAC decision of policy.decision_period=2 ticks)
    assert history["frames"][:2] == [25, 50] and history["episode_length"][0] == 50


def test_a_total_that_is_not_whole_batches_is_refused_before_anything_runs(tmp_path):
    proc = train(tmp_path, "collector.total_frames=250", returncode=1)
    assert ("collector.total_frames=250 is not a multiple of collector.frames_per_batch=100: the collector collects "
            "whole batches, so it would run 300 frames. Use collector.total_frames=200 or 300") in proc.stderr
    assert not (tmp_path / "ckpt").exists()


@pytest.mark.slow
def test_a_run_stopped_by_ctrl_c_at_a_checkpoint_and_resumed_trains_as_the_whole_run(tmp_path):
    whole = tmp_path / "whole"
    train(whole, "collector.total_frames=400")
    stopped = tmp_path / "stopped"
    proc, _, err = interrupt_after_first_checkpoint(stopped, "collector.total_frames=400")
    assert proc.returncode == 130, err[-3000:]
    resume(stopped)
    a, b = (json.loads((d / "ckpt/history.json").read_text()) for d in (whole, stopped))
    assert [t["frames"] for t in a["train"]] == [t["frames"] for t in b["train"]] == [100, 200, 300, 400]
    for ta, tb in zip(a["train"], b["train"], strict=True):
        for key in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"):
            assert ta[key] == pytest.approx(tb[key], rel=1e-5, abs=1e-6), (ta["frames"], key)
    assert a["frames"] == b["frames"] and a["episode_reward"] == pytest.approx(b["episode_reward"], rel=1e-5)


@pytest.mark.slow
def test_2k_frame_training_run_resumes(tmp_path):
    train(tmp_path, "collector.total_frames=2000", "checkpoint.every_frames=500", "logger.eval_every_frames=1000")
    resume(tmp_path, "collector.total_frames=2500")
    state = torch.load(tmp_path / "ckpt/last.pt", map_location="cpu", weights_only=True)
    assert state["frames"] == 2500


def test_controller_prior_run_rolls_out_with_its_training_config(tmp_path):
    """A prior-actor checkpoint loads in rollout.py without repeating network.controller_prior=true: rollout
    takes the policy blocks from the run's config.yaml; the command line still wins (blend.lambda_static)."""
    train(tmp_path, "collector.total_frames=200", "network.controller_prior=true", "checkpoint.actor_snapshots=true",
          "logger.eval_every_frames=200", "env.max_episode_s=3.0", "demonstrations.frames=60")
    assert (tmp_path / "ckpt/actor_200.pt").is_file()
    assert "frames: 60" in (tmp_path / "ckpt/config.yaml").read_text()  # trained with Pure Pursuit's demonstrations
    cmd = [sys.executable, str(ROOT / "recipes/rollout.py"), f"rollout.checkpoint={tmp_path / 'ckpt/actor.pt'}",
           "rollout.episodes=1", "rollout.video_episodes=0", "rollout.trajectory_plots=0", "env.max_episode_s=3.0",
           "blend.lambda_static=0.25", f"rollout.out_dir={tmp_path / 'rollout'}", f"hydra.run.dir={tmp_path / 'h2'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False, env=ENV)
    assert proc.returncode == 0, proc.stderr[-3000:]
    result = json.loads((tmp_path / "rollout/metrics.json").read_text())
    assert result["config"]["network"]["controller_prior"] is True
    assert result["config"]["network"]["hidden"] == [32, 32]
    assert result["config"]["blend"]["lambda_static"] == 0.25
    assert result["summary"]["episodes"] == 1
