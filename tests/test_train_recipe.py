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
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def check_resume(tmp_path, first, total):
    train(tmp_path, first)
    state = torch.load(tmp_path / "ckpt/last.pt", map_location="cpu", weights_only=False)
    assert state["frames"] == first
    assert {"loss", "optimizer", "actor"} <= set(state)
    log_alpha_before = state["loss"]["log_alpha"].clone()
    out = train(tmp_path, total, "checkpoint.resume=true")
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
