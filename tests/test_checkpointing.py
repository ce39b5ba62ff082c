"""tr_forest.training.checkpointing and the replay buffer's part of a checkpoint: what a resumed run may change, the
frame-count and cadence checks, the Ctrl-C stop, the wandb run id, and a small last.pt for a large buffer."""

import os
import signal

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from tr_forest.io import load_torch, save_torch, save_yaml
from tr_forest.modules.sac import load_replay_buffer_state, make_replay_buffer, replay_buffer_state
from tr_forest.training import checkpointing as C
from tr_forest.training.collection import finished_episodes
from tr_forest.training.config_versions import CONFIG_VERSION
from tr_forest.training.factories import compose_config, validate_run_config

torch.set_num_threads(1)


def transitions(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(n, 48, generator=g), "action": torch.rand(n, 2, generator=g),
                       "next": {"observation": torch.randn(n, 48, generator=g),
                                "reward": torch.randn(n, 1, generator=g),
                                "done": torch.zeros(n, 1, dtype=torch.bool),
                                "terminated": torch.zeros(n, 1, dtype=torch.bool)}}, [n])


# ------------------------------------------------------------------------------------------------ replay buffer
@pytest.mark.parametrize("scratch", [False, True])
def test_a_1m_slot_buffer_with_600_items_checkpoints_small_and_resumes_exactly(tmp_path, scratch):
    rb = make_replay_buffer(1_000_000, 32, str(tmp_path / "a") if scratch else None)
    data = transitions(600)
    rb.extend(data)
    save_torch({"replay_buffer": replay_buffer_state(rb)}, tmp_path / "last.pt")
    size = os.path.getsize(tmp_path / "last.pt")
    assert size < 3_000_000, size  # ~0.25 MB: 600 x 398 B (the whole 1M-slot storage would be ~400 MB)
    resumed = make_replay_buffer(1_000_000, 32, str(tmp_path / "b") if scratch else None)
    load_replay_buffer_state(resumed, load_torch(tmp_path / "last.pt")["replay_buffer"])
    assert len(resumed) == 600 and resumed._storage.max_size == 1_000_000
    stored = resumed[torch.arange(600)]
    for key in data.keys(True, True):
        assert torch.equal(stored[key], data[key]), key
    torch.manual_seed(5)
    a = [rb.sample() for _ in range(3)]
    torch.manual_seed(5)
    b = [resumed.sample() for _ in range(3)]
    for x, y in zip(a, b, strict=True):
        assert torch.equal(x["index"], y["index"]) and torch.equal(x["observation"], y["observation"])
    more = transitions(10, seed=1)
    rb.extend(more)
    resumed.extend(more)  # writes continue at the same cursor
    assert len(resumed) == 610 and torch.equal(resumed[torch.arange(600, 610)]["action"], more["action"])


def test_a_wrapped_buffer_resumes_with_its_cursor(tmp_path):
    rb = make_replay_buffer(100, 8)
    rb.extend(transitions(250))  # full; the next write goes to slot 50
    state = replay_buffer_state(rb)
    resumed = make_replay_buffer(100, 8)
    load_replay_buffer_state(resumed, state)
    assert len(resumed) == 100 and torch.equal(resumed[torch.arange(100)]["action"], rb[torch.arange(100)]["action"])
    nxt = transitions(5, seed=2)
    rb.extend(nxt)
    resumed.extend(nxt)
    assert torch.equal(resumed[torch.arange(50, 55)]["action"], nxt["action"])
    assert torch.equal(resumed[torch.arange(100)]["action"], rb[torch.arange(100)]["action"])


def test_loading_a_buffer_state_into_another_capacity_is_refused():
    rb = make_replay_buffer(100, 8)
    rb.extend(transitions(10))
    with pytest.raises(ValueError, match=r"holds 100 slots but this one 50 \(replay_buffer.size must be the run's\)"):
        load_replay_buffer_state(make_replay_buffer(50, 8), replay_buffer_state(rb))


def test_an_empty_buffer_and_an_old_full_state_dict_load():
    empty = make_replay_buffer(100, 8)
    resumed = make_replay_buffer(100, 8)
    load_replay_buffer_state(resumed, replay_buffer_state(empty))
    assert len(resumed) == 0
    rb = make_replay_buffer(100, 8)
    rb.extend(transitions(7))
    old = make_replay_buffer(100, 8)
    load_replay_buffer_state(old, rb.state_dict())  # checkpoints written before the filled-part format
    assert len(old) == 7


# ------------------------------------------------------------------------------------------------ resume config
SAVED = {"seed": 0, "threads": 1, "env": {"map": "A", "map_seeds": [1, 2]},
         "collector": {"total_frames": 1000, "frames_per_batch": 100},
         "replay_buffer": {"size": 1000000}, "optim": {"lr": 3e-4},
         "logger": {"backend": "wandb", "video": True},
         "checkpoint": {"dir": "runs/x", "every_frames": 100, "resume": False}}


def requested(**changes):
    cfg = OmegaConf.create(SAVED)
    for k, v in changes.items():
        OmegaConf.update(cfg, k.replace("__", "."), v)
    return OmegaConf.to_container(cfg)


def test_resume_takes_the_saved_config_and_the_resumable_overrides():
    req = requested(collector__total_frames=3000, logger__backend="csv", checkpoint__resume=True,
                    checkpoint__every_frames=500, threads=2, env__map="B")  # env.map: not on the command line
    config, changes, added = C.resumed_config(SAVED, req, ["collector.total_frames", "logger.backend",
                                                           "checkpoint.resume", "checkpoint.every_frames", "threads"])
    assert config["collector"] == {"total_frames": 3000, "frames_per_batch": 100}
    assert config["logger"]["backend"] == "csv" and config["threads"] == 2 and config["checkpoint"]["resume"] is True
    assert config["env"]["map"] == "A"  # the run's own value: a default that changed since is not taken
    assert changes["collector.total_frames"] == (1000, 3000) and added == []
    assert SAVED["collector"]["total_frames"] == 1000  # the saved dict is untouched


def test_resume_refuses_other_changes_naming_each_key_and_both_values():
    req = requested(replay_buffer__size=1000, collector__frames_per_batch=200, env__map="B",
                    collector__total_frames=3000)
    with pytest.raises(ValueError) as err:
        C.resumed_config(SAVED, req, ["replay_buffer.size", "collector.frames_per_batch", "env", "collector.total_frames"])
    msg = str(err.value)
    assert "the command line changes 3 key(s) that cannot change in the middle of a run:\n" in msg
    assert "  replay_buffer.size: 1000000 (config.yaml) -> 1000 (command line)" in msg
    assert "  collector.frames_per_batch: 100 (config.yaml) -> 200 (command line)" in msg
    assert "  env.map: 'A' (config.yaml) -> 'B' (command line)" in msg
    assert "total_frames:" not in msg
    assert "A resume may change only collector.total_frames, logger.*, checkpoint.every_frames" in msg


def test_resume_accepts_an_override_equal_to_the_saved_value_and_fills_keys_added_later():
    req = requested(optim__lr=3e-4)
    req["compile"] = {"compile": False}
    config, changes, added = C.resumed_config(SAVED, req, ["optim.lr"])
    assert changes == {} and added == ["compile.compile"] and config["compile"] == {"compile": False}


def test_resume_config_reads_the_runs_config_yaml_and_never_writes_it(tmp_path):
    run = tmp_path / "run"
    saved = compose_config("train_sac", ["replay_buffer.size=5000", "collector.total_frames=2000",
                                         f"checkpoint.dir={run}"])
    save_yaml(saved, run / "config.yaml")
    before = (run / "config.yaml").read_text()
    # the command line of a resume: only the run directory, total frames and the logger
    overrides = ["checkpoint.resume=true", f"checkpoint.dir={run}", "collector.total_frames=4000", "logger.backend=csv"]
    cfg, notes = C.resume_config(compose_config("train_sac", overrides), overrides, compose_config("train_sac", []))
    assert cfg.replay_buffer.size == 5000 and cfg.collector.total_frames == 4000 and cfg.logger.backend == "csv"
    assert cfg.checkpoint.resume is True
    assert notes == [("resumed with command-line changes: collector.total_frames 2000 -> 4000, "
                      "logger.backend 'wandb' -> 'csv'")]
    bad = [*overrides, "replay_buffer.size=1000000", "optim.lr=0.001"]
    with pytest.raises(ValueError, match=r"replay_buffer.size: 5000 \(config.yaml\) -> 1000000 \(command line\)"):
        C.resume_config(compose_config("train_sac", bad), bad, compose_config("train_sac", []))
    smoke = [*overrides, "+preset=smoke"]  # a config group: every key it sets counts as set on the command line
    with pytest.raises(ValueError, match=r"  optim.batch_size: 128 \(config.yaml\) -> 32 \(command line\)"):
        C.resume_config(compose_config("train_sac", smoke), smoke, compose_config("train_sac", []))
    assert (run / "config.yaml").read_text() == before
    with pytest.raises(FileNotFoundError, match=r"has no config.yaml: a resumed run continues with the config"):
        C.resume_config(compose_config("train_sac", [f"checkpoint.dir={tmp_path}"]), [], compose_config("train_sac", []))


def test_a_run_from_before_config_version_resumes_as_it_ran(tmp_path):
    """Its config.yaml is migrated first: a key the run did not have takes the value the run drove with (the arc
    check off), not today's default, and the resumed config is at today's version."""
    run = tmp_path / "run"
    saved = OmegaConf.create(OmegaConf.to_container(compose_config("train_sac", [f"checkpoint.dir={run}"])))
    del saved["config_version"]
    del saved.controller.pure_pursuit["use_arc_check"]
    save_yaml(saved, run / "config.yaml")
    overrides = ["checkpoint.resume=true", f"checkpoint.dir={run}"]
    cfg, notes = C.resume_config(compose_config("train_sac", overrides), overrides, compose_config("train_sac", []))
    assert cfg.controller.pure_pursuit.use_arc_check is False and cfg.config_version == CONFIG_VERSION
    assert not any("use_arc_check" in note for note in notes)


# ------------------------------------------------------------------------------------------------ frame counts
def test_a_total_that_is_not_a_whole_number_of_batches_is_refused():
    with pytest.raises(ValueError) as err:
        validate_run_config(compose_config("train_sac", ["collector.total_frames=600"]))
    assert str(err.value) == (
        "collector.total_frames=600 is not a multiple of collector.frames_per_batch=1000: the collector collects "
        "whole batches, so it would run 1000 frames. Use collector.total_frames=1000, or a "
        "collector.frames_per_batch that divides 600")
    with pytest.raises(ValueError, match=r"would run 2500 frames. Use collector.total_frames=2000 or 2500,"):
        C.check_frame_counts(2300, 500)
    C.check_frame_counts(2500, 500)


def test_checkpoints_shorter_than_an_episode_warn():
    assert C.cadence_warnings(1000, 600, 1) == []
    assert C.cadence_warnings(1000, 600, 2) == [(
        "checkpoint.every_frames=1000 is shorter than an episode (600 steps per env = env.max_episode_s * "
        "env.control_hz, 2 training env(s)): every checkpoint resets the training envs, so an episode longer than "
        "500 steps is cut there and never recorded in history.json (no training curve). Use "
        "checkpoint.every_frames >= 1200")]
    assert C.cadence_warnings(600, 600, 2, decision_period=2) == []  # 300 decisions per episode
    assert C.cadence_warnings(500, 601, 2, decision_period=2) == [(
        "checkpoint.every_frames=500 is shorter than an episode (301 frames per env = env.max_episode_s * "
        "env.control_hz / policy.decision_period, 2 training env(s)): every checkpoint resets the training envs, "
        "so an episode longer than 250 frames is cut there and never recorded in history.json (no training "
        "curve). Use checkpoint.every_frames >= 602")]


# ------------------------------------------------------------------------------------------------ episodes
def batch_with_ends(done):
    done = torch.as_tensor(done, dtype=torch.bool)
    shape = done.shape
    count = torch.arange(done.numel(), dtype=torch.float32).reshape(*shape, 1)
    return TensorDict({"next": {"done": done.unsqueeze(-1), "episode_reward": count, "step_count": count.long() + 1,
                                "privileged": {"status": torch.zeros(*shape, 1, dtype=torch.long),
                                               "collision_count": torch.zeros(*shape, 1, dtype=torch.long),
                                               "map_index": torch.zeros(*shape, 1, dtype=torch.long)}}}, shape)


def test_episodes_are_recorded_at_the_frame_they_end():
    one = finished_episodes(batch_with_ends([0, 0, 1, 0, 0, 0, 1, 0]), frames_before=1000)
    assert one["frames"] == [1003, 1007] and one["episode_reward"] == [2.0, 6.0] and one["episode_length"] == [3, 7]
    # two envs stepping together: at step t the run has made 2 (t + 1) frames; ordered by the step they end
    two = finished_episodes(batch_with_ends([[0, 0, 0, 1], [0, 1, 0, 0]]), frames_before=0)
    assert two["frames"] == [4, 8] and two["episode_reward"] == [5.0, 3.0]
    assert finished_episodes(batch_with_ends([0, 0]), 0)["frames"] == []


# ------------------------------------------------------------------------------------------------ Ctrl-C, wandb
def test_the_first_ctrl_c_asks_for_a_stop_the_second_quits(capsys):
    # a process started in the background (nohup, CI runners) may begin with SIGINT ignored: the test installs
    # Python's own handler first and checks that the context restores whatever was there
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    with C.StopOnInterrupt(" in runs/x/last.pt") as stop:
        os.kill(os.getpid(), signal.SIGINT)
        assert stop.requested
        assert "Ctrl-C: stopping at the end of this batch with a checkpoint in runs/x/last.pt" in capsys.readouterr().err
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    signal.signal(signal.SIGINT, before)


def test_the_resume_command_names_the_run_relative_to_the_working_directory(tmp_path):
    assert C.resume_command(tmp_path / "runs/sac/a", cwd=tmp_path) == \
        "python recipes/train_sac.py checkpoint.resume=true checkpoint.dir=runs/sac/a"
    assert C.resume_command("/elsewhere/run", cwd=tmp_path) == \
        "python recipes/train_sac.py checkpoint.resume=true checkpoint.dir=/elsewhere/run"


def test_the_wandb_run_id_is_kept_across_a_resume(tmp_path, monkeypatch):
    run_id, new = C.wandb_run_id(tmp_path, resume=False)
    assert new and len(run_id) == 8
    C.save_wandb_run_id(tmp_path, run_id)
    assert C.wandb_run_id(tmp_path, resume=True) == (run_id, False)
    assert C.wandb_run_id(tmp_path, resume=False)[0] != run_id
    pytest.importorskip("wandb")
    from tr_forest.training.factories import make_logger

    monkeypatch.setenv("WANDB_MODE", "offline")
    cfg = OmegaConf.create({"backend": "wandb", "mode": "offline", "project": "p", "group": "g",
                            "log_dir": str(tmp_path / "logs")})
    ids = []
    for _ in range(2):  # the run, then its resume
        logger = make_logger(cfg, "exp", {"a": 1}, run_id=run_id)
        ids.append(logger.experiment.id)
        logger.experiment.finish()
    assert ids == [run_id, run_id]
    runs = sorted(p.name for p in (tmp_path / "logs/wandb").glob("offline-run-*"))
    # both offline folders carry the id (a second one within the same second gets a "-1" suffix)
    assert sum(run_id in name for name in runs) == 2, runs
