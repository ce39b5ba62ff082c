"""The parts of recipes/train_sac.py's loop that live in the package: what history.json records
(tr_forest.training.history), the checkpoint and evaluation cadence, the update phase and the learner's part of a
checkpoint (tr_forest.training.learner), and last.pt / history.json written and read back
(tr_forest.training.run_checkpoint). The recipe end to end: tests/test_train_recipe.py."""

import json
import warnings
from types import SimpleNamespace

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from tr_forest.envs.forest_env import STATUS_GOAL, STATUS_TIME_LIMIT
from tr_forest.modules.sac import make_replay_buffer
from tr_forest.training import checkpointing as C
from tr_forest.training.history import (
    TrainingHistory,
    config_notes,
    progress_postfix,
    reward_term_metrics,
    untrained_note,
)
from tr_forest.training.learner import NO_BUFFER_NOTE, SACLearner
from tr_forest.training.run_checkpoint import RunCheckpoints

torch.set_num_threads(1)


def batch(done, reward=None, success=None, map_index=None):
    """A collector batch of one env: ``done`` per step; episode reward, status and map index per step."""
    n = len(done)
    reward = torch.arange(n, dtype=torch.float32) if reward is None else torch.as_tensor(reward, dtype=torch.float32)
    success = [True] * n if success is None else success
    status = torch.as_tensor([STATUS_GOAL if s else STATUS_TIME_LIMIT for s in success]).reshape(n, 1)
    return TensorDict({"next": {
        "done": torch.as_tensor(done, dtype=torch.bool).reshape(n, 1), "episode_reward": reward.reshape(n, 1),
        "step_count": torch.arange(1, n + 1).reshape(n, 1),
        "privileged": {"status": status, "collision_count": torch.zeros(n, 1, dtype=torch.long),
                       "map_index": torch.as_tensor(map_index or [0] * n).reshape(n, 1)}}}, [n])


def test_the_history_records_each_episode_at_its_frame_and_logs_the_last_20():
    h = TrainingHistory()
    assert h.add_batch(batch([0, 0, 0, 1], reward=[0, 0, 0, 4.0], map_index=[1, 1, 1, 1])) == 4
    assert h.add_batch(batch([0, 1, 0, 0], reward=[0, 2.0, 0, 0], success=[1, 0, 1, 1])) == 8
    assert h.record["frames"] == [4, 6] and h.record["episode_reward"] == [4.0, 2.0]
    assert h.record["success"] == [True, False] and h.record["map_index"] == [1, 0]
    assert h.record["episode_length"] == [4, 2] and (h.frames, h.episodes) == (8, 2)
    assert h.train_metrics() == {"train/frames": 8, "train/episodes": 2, "train/episode_reward": 3.0,
                                 "train/success_rate_last20": 0.5, "train/episode_length": 3.0}
    for _ in range(25):
        h.add_batch(batch([1], reward=[10.0]))
    assert h.train_metrics()["train/episode_reward"] == 10.0 and h.episodes == 27 and h.frames == 33
    empty = TrainingHistory()
    empty.add_batch(batch([0, 0]))
    assert empty.train_metrics() == {"train/frames": 2, "train/episodes": 0} and "map_index" not in empty.record


def test_update_phases_count_actor_updates_and_record_mean_losses():
    h = TrainingHistory()
    h.frames = 100
    losses = [TensorDict({"loss_actor": torch.tensor(1.0), "alpha": torch.tensor(0.5)}, []),
              TensorDict({"loss_actor": torch.tensor(3.0), "alpha": torch.tensor(0.25)}, [])]
    assert h.add_updates(2, False, losses) == {"train/loss_actor": 2.0, "train/alpha": 0.375}
    assert h.actor_updates == 0
    assert h.add_updates(3, True, []) == {} and h.actor_updates == 3
    assert h.record["train"] == [{"frames": 100, "updates": 2, "actor": False, "loss_actor": 2.0, "alpha": 0.375}]
    assert progress_postfix({"train/alpha": 0.12345, "train/loss_actor": 2.0}) == {"alpha": 0.123}


def test_history_json_says_whether_the_actor_trained():
    trained, fixed = TrainingHistory(trainable=True), TrainingHistory(trainable=False)
    assert trained.to_json()["actor_trained"] is False and fixed.to_json()["actor_trained"] is True
    trained.add_updates(5, True, [])
    doc = trained.to_json(timings_s={"loop_s": 1.5})
    assert doc["actor_trained"] is True and doc["actor_updates"] == 5 and doc["timings_s"] == {"loop_s": 1.5}
    assert list(doc)[:5] == ["frames", "episode_reward", "success", "eval", "train"]
    assert list(doc)[5:] == ["frames_total", "episodes_total", "actor_updates", "actor_trained", "notes", "timings_s"]


def test_a_resumed_history_keeps_earlier_notes_but_the_recomputed_ones():
    h = TrainingHistory()
    with pytest.warns(UserWarning) as caught:
        h.note("checkpoint.every_frames=50 is shorter than an episode (new)", "this run's own")
    assert [str(w.message) for w in caught] == h.notes  # each note is a warning too
    state = {"frames": 300, "history": {"frames": [50], "episode_reward": [1.0], "success": [True], "eval": []},
             "notes": ["earlier", "this run's own", "checkpoint.every_frames=50 (old)", "the actor is never trained: x"],
             "interrupted_at": 250}
    h.load(state)
    h.resume_notes(state, every_frames=100, resumed=["resumed with command-line changes: x"])
    assert (h.frames, h.episodes, h.actor_updates, h.record["train"]) == (300, 1, 0, [])
    assert h.notes == ["earlier", "checkpoint.every_frames=50 is shorter than an episode (new)", "this run's own",
                       ("stopped by Ctrl-C at 250 frames and resumed: the training envs restarted there, so from "
                        "then on this run is a continuation but not bit-identical to an uninterrupted one"),
                       "resumed with command-line changes: x"]
    at_checkpoint = TrainingHistory()
    at_checkpoint.resume_notes({"interrupted_at": 200}, every_frames=100)
    assert at_checkpoint.notes == ["stopped by Ctrl-C at 200 frames and resumed (at a checkpoint: exactly)"]


def test_the_config_notes_name_the_cadence_and_an_actor_that_never_trains():
    cfg = OmegaConf.create({"collector": {"backend": "local", "num_workers": 2, "total_frames": 1000,
                                          "ray": {"num_collectors": 4}},
                            "checkpoint": {"every_frames": 500}, "env": {"max_episode_s": 30.0, "control_hz": 10},
                            "optim": {"actor_delay_frames": 1000}})
    notes = config_notes(cfg, trainable=True)
    assert len(notes) == 2 and "(300 steps per env" in notes[0] and "2 training env(s)" in notes[0]
    assert notes[1] == untrained_note(cfg) == (
        "the actor is never trained: collector.total_frames=1000 <= optim.actor_delay_frames=1000 (critic "
        "warm-up), so actor.pt is the initial actor")
    assert config_notes(cfg, trainable=False) == notes[:1]
    cfg.collector.backend = "ray"  # the envs stepping together are the ray collectors
    assert "4 training env(s)" in config_notes(cfg, trainable=False)[0]
    cfg.checkpoint.every_frames = 1200
    assert config_notes(cfg, trainable=False) == []


def test_reward_terms_are_means_per_step():
    data = TensorDict({"next": {"reward_terms": {"trail": torch.tensor([1.0, 2.0]),
                                                 "goal": torch.tensor([0, 1])}}}, [2])
    assert reward_term_metrics(data) == {"reward_terms/trail": 1.5, "reward_terms/goal": 0.5}
    assert reward_term_metrics(TensorDict({"next": {"reward": torch.zeros(2, 1)}}, [2])) == {}


def test_a_cadence_from_where_the_run_stands():
    every = C.Cadence(100, frames=250)
    assert every.next == 300
    assert [f for f in range(25, 601, 25) if every.reached(f)] == [300, 400, 500, 600]
    coarse = C.Cadence(100)  # batches of 250 frames: every batch passes a point, and the points left behind
    assert [every_batch for every_batch in (250, 500, 750, 1000) if coarse.reached(every_batch)] == [
        250, 500, 750, 1000]
    assert coarse.next == 500


def test_claim_run_dir_writes_config_and_wandb_id_once(tmp_path):
    cfg = OmegaConf.create({"seed": 3})
    C.claim_run_dir(tmp_path / "run", cfg, resume=False, overwrite=False, new_wandb_run_id="abc")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["config.yaml", "wandb_run_id"]
    (tmp_path / "run" / "last.pt").write_bytes(b"")
    C.claim_run_dir(tmp_path / "run", OmegaConf.create({"seed": 4}), resume=True, overwrite=False)
    assert (tmp_path / "run" / "config.yaml").read_text() == "seed: 3\n"  # a resumed run keeps its config.yaml
    assert C.wandb_run_id(tmp_path / "run", resume=True) == ("abc", False)


# ------------------------------------------------------------------------------------------------ learner, last.pt
def transitions(n, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict({"observation": torch.randn(n, 3, generator=g), "action": torch.rand(n, 2, generator=g),
                       "next": {"observation": torch.randn(n, 3, generator=g)}}, [n])


class Loss(torch.nn.Module):
    in_keys = ("observation", "action", ("next", "observation"))

    def __init__(self, actor):
        super().__init__()
        self.actor, self.q = actor, torch.nn.Linear(5, 1)


def learner(utd_ratio=0.5, actor_delay_frames=10):
    actor = torch.nn.Linear(3, 2)
    loss = Loss(actor)
    calls = []

    def update(batch, train_actor):
        calls.append((batch.shape[0], train_actor))
        return TensorDict({"loss_qvalue": batch["action"].sum()}, [])

    parts = SimpleNamespace(loss=loss, optimizer=torch.optim.Adam(loss.parameters(), lr=0.1),
                            replay_buffer=make_replay_buffer(100, 4), update=update)
    return SACLearner(actor, parts, utd_ratio=utd_ratio, actor_delay_frames=actor_delay_frames), calls


def test_the_update_phase_stores_the_batch_then_steps_utd_ratio_times_per_frame():
    sac, calls = learner(utd_ratio=0.5, actor_delay_frames=10)
    n, train_actor, losses = sac.update_phase(transitions(6), frames=6)
    assert (n, train_actor, len(losses)) == (3, False, 3) and calls == [(4, False)] * 3
    assert len(sac.parts.replay_buffer) == 6
    n, train_actor, _ = sac.update_phase(transitions(6, seed=1), frames=12)
    assert (n, train_actor, len(sac.parts.replay_buffer)) == (3, True, 12)


class EvalEnv:
    def __init__(self):
        self.state = {"rng": 1, "cycle_pos": 0, "seed_entropy": 0}

    def rng_state(self):
        return dict(self.state)

    def set_rng_state(self, state):
        self.state = dict(state)


def test_last_pt_and_history_json_round_trip_into_a_resumed_run(tmp_path):
    sac, _ = learner()
    sac.update_phase(transitions(6), frames=6)
    env, cfg = EvalEnv(), OmegaConf.create({"every_frames": 100, "save_replay_buffer": True, "actor_snapshots": True})
    history = TrainingHistory()
    history.add_batch(batch([0, 1]))
    env.state["cycle_pos"] = 7
    run = RunCheckpoints(tmp_path, cfg, {"seed": 0}, env, sac)
    run.save(history, {"pending_batch": {"batch_size": [0], "data": {}}})
    doc = json.loads((tmp_path / "history.json").read_text())
    assert doc["frames_total"] == 2 and doc["episodes_total"] == 1 and doc["actor_trained"] is False
    run.save_actor_snapshot(2)
    run.save_actor()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["actor.pt", "actor_2.pt", "history.json", "last.pt"]

    fresh, _ = learner()
    resumed_env, resumed = EvalEnv(), TrainingHistory()
    state = RunCheckpoints(tmp_path, cfg, {"seed": 0}, resumed_env, fresh).resume(resumed, ["a resume note"])
    assert state["pending_batch"]["batch_size"] == [0] and state["config"] == {"seed": 0}
    assert (resumed.frames, resumed.episodes, resumed.notes) == (2, 1, ["a resume note"])
    assert resumed_env.state["cycle_pos"] == 7 and len(fresh.parts.replay_buffer) == 6
    assert torch.equal(fresh.actor.weight, sac.actor.weight) and torch.equal(fresh.parts.loss.q.bias, sac.parts.loss.q.bias)

    no_buffer = OmegaConf.merge(cfg, {"save_replay_buffer": False, "actor_snapshots": False})
    RunCheckpoints(tmp_path, no_buffer, {}, env, sac).save(history)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        RunCheckpoints(tmp_path, no_buffer, {}, EvalEnv(), learner()[0]).resume(again := TrainingHistory())
    assert again.notes == [NO_BUFFER_NOTE] and [str(w.message) for w in caught] == [NO_BUFFER_NOTE]
    fixed = RunCheckpoints(tmp_path / "fixed", no_buffer, {}, env)  # a policy SAC does not train: no models
    fixed.save(history)
    fixed.save_actor()
    assert "loss" not in torch.load(tmp_path / "fixed" / "last.pt", weights_only=True)
    assert sorted(p.name for p in (tmp_path / "fixed").iterdir()) == ["history.json", "last.pt"]
