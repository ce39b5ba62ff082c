"""Runs are safe to repeat and to kill: atomic artifacts, valid JSON, safe checkpoint loading, no run overwrites
another's files, and a killed run resumed continues exactly."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from tr_forest.io import check_run_dir, load_torch, prepare_run_dir, save_json, save_text, save_torch

ROOT = Path(__file__).resolve().parents[1]


def test_json_has_no_nan(tmp_path):
    path = save_json({"time_to_goal_s": float("nan"), "x": [1.0, float("inf")], "n": torch.tensor(3)},
                     tmp_path / "m.json")
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"time_to_goal_s": None, "x": [1.0, None], "n": 3}


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = save_text("old", tmp_path / "config.yaml")

    class Boom:
        def __reduce__(self):
            raise RuntimeError("killed mid-write")

    with pytest.raises(RuntimeError, match="killed mid-write"):
        save_torch({"a": Boom()}, path)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["config.yaml"]


class Payload:  # anything torch.load(weights_only=False) would construct: it could run code
    pass


def test_checkpoints_load_with_weights_only(tmp_path):
    save_torch({"actor": {"w": torch.ones(2)}, "frames": 3, "rng": {"s": [1, 2]}}, tmp_path / "ok.pt")
    assert load_torch(tmp_path / "ok.pt")["frames"] == 3
    torch.save({"x": Payload()}, tmp_path / "foreign.pt")
    with pytest.raises(RuntimeError, match=r"foreign.pt is unreadable, corrupt or not a plain-weights file"):
        load_torch(tmp_path / "foreign.pt")
    with pytest.raises(FileNotFoundError, match="missing.pt does not exist"):
        load_torch(tmp_path / "missing.pt")


def test_run_dir_is_never_silently_reused(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "training_curve.png").write_bytes(b"old")
    with pytest.raises(FileExistsError, match="is not empty: a new run never replaces another run's files"):
        check_run_dir(run)
    with pytest.raises(FileNotFoundError, match="has no last.pt to resume from"):
        check_run_dir(run, resume=True)
    prepare_run_dir(run, overwrite=True)
    assert list(run.iterdir()) == []  # no stale file survives beside the new run's


def recipe(script, *args, timeout=600):
    cmd = [sys.executable, str(ROOT / "recipes" / script), *args]
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False, env=env)


def test_train_refuses_bad_config_before_building_or_writing_anything(tmp_path):
    ckpt = tmp_path / "ckpt"
    ckpt.mkdir()
    (ckpt / "history.json").write_text("{}")
    proc = recipe("train_sac.py", f"checkpoint.dir={ckpt}", "collector.total_frames=abc",
                  f"hydra.run.dir={tmp_path / 'h'}", "logger.backend=")
    assert proc.returncode == 2  # validation.CONFIG_ERROR_EXIT_CODE: refused before anything was built
    assert proc.stderr.strip() == "error: collector.total_frames must be an int >= 1, got 'abc'", proc.stderr[-2000:]
    assert [p.name for p in ckpt.iterdir()] == ["history.json"] and (ckpt / "history.json").read_text() == "{}"


RESUME_ARGS = ["collector.frames_per_batch=25", "optim.utd_ratio=10", "optim.actor_delay_frames=0",
               "optim.batch_size=32", "checkpoint.every_frames=25", "logger.backend=",
               "logger.eval_every_frames=100000", "network.hidden=[16,16]", "replay_buffer.size=1000",
               "env.map_seeds=[1,2]", "env.max_episode_s=3.0", "collector.total_frames=200"]


def train_run(tmp_path, name, *extra, kill_after_checkpoint=False):
    ckpt = tmp_path / name
    args = [*RESUME_ARGS, f"checkpoint.dir={ckpt}", f"hydra.run.dir={tmp_path / ('h_' + name)}", *extra]
    if not kill_after_checkpoint:
        proc = recipe("train_sac.py", *args, timeout=1200)
        assert proc.returncode == 0, proc.stderr[-3000:]
        return ckpt
    env = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, str(ROOT / "recipes/train_sac.py"), *args], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 1800
    while not (ckpt / "last.pt").exists() and proc.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)  # no clean-up, no final checkpoint: killed mid-run (collector workers too)
    proc.wait()
    return ckpt


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["sync", "async"])
def test_killed_and_resumed_run_gives_the_same_next_1000_updates(tmp_path, mode):
    stale = tmp_path / "whole"
    stale.mkdir()
    (stale / "training_curve.png").write_bytes(b"stale")
    whole = train_run(tmp_path, "whole", "checkpoint.overwrite=true", f"collector.mode={mode}")
    assert not (whole / "training_curve.png").exists() or (whole / "training_curve.png").read_bytes() != b"stale"
    killed = train_run(tmp_path, "killed", f"collector.mode={mode}", kill_after_checkpoint=True)
    state = load_torch(killed / "last.pt")
    at = state["frames"]
    assert {"rng", "replay_buffer", "episodes", "eval_env", "optimizer", "loss"} <= set(state)
    assert ("pending_batch" in state) == (mode == "async")  # async: the batch in flight at the checkpoint
    resumed = train_run(tmp_path, "killed", "checkpoint.resume=true", f"collector.mode={mode}")
    assert 25 <= at <= 100, at  # >= 1000 updates (10 per frame) are left to compare
    a = json.loads((whole / "history.json").read_text())
    b = json.loads((resumed / "history.json").read_text())
    after_a = [t for t in a["train"] if t["frames"] > at]
    after_b = [t for t in b["train"] if t["frames"] > at]
    assert sum(t["updates"] for t in after_b) >= 1000
    assert [t["frames"] for t in after_a] == [t["frames"] for t in after_b]
    for ta, tb in zip(after_a, after_b, strict=True):
        for key in ("loss_qvalue", "loss_actor", "loss_alpha", "alpha", "entropy"):
            assert math.isclose(ta[key], tb[key], rel_tol=1e-5, abs_tol=1e-6), (ta["frames"], key, ta[key], tb[key])
    assert a["frames_total"] == b["frames_total"] == 200 and a["episodes_total"] == b["episodes_total"]
    assert a["episode_reward"] == pytest.approx(b["episode_reward"], rel=1e-5)
    wa, wb = load_torch(whole / "actor.pt"), load_torch(resumed / "actor.pt")
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6)
