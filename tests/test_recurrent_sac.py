"""The recurrent SAC actor (``network.recurrent.hidden_size``, the stand-in for the paper's reference [46]): TorchRL's
LSTMModule over the observation before the actor's MLP, its state carried by the env's TensorDictPrimer and reset
at ``is_init``, trained one step from the state stored with each transition (``modules.make_recurrent_memory``)."""

import itertools
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import LSTMModule

from tr_forest.modules import (
    actor_is_recurrent,
    make_qvalue,
    make_sac_actor,
    make_sac_loss,
    make_sac_optimizer,
    recurrent_primer,
    sac_update,
    write_recurrent_states,
)
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError

torch.set_num_threads(1)

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "WANDB_MODE": "offline", "OMP_NUM_THREADS": "1"}
OBS_DIM, HIDDEN = 33, 16
ACTION_SPEC = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))
H, C = "recurrent_state_h", "recurrent_state_c"


def step(actor, obs, h, c, is_init=False):
    """One deterministic step of ``actor`` from state (h, c): (sac_action, next h, next c)."""
    td = TensorDict({"observation": obs, H: h, C: c, "is_init": torch.tensor([is_init])}, [])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        actor(td)
    return td["sac_action"], td["next", H], td["next", C]


def transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    state = lambda: 0.3 * torch.randn(n, 1, HIDDEN, generator=g)
    return TensorDict({
        "observation": torch.randn(n, OBS_DIM, generator=g), H: state(), C: state(),
        "is_init": torch.zeros(n, 1, dtype=torch.bool),
        "sac_action": ACTION_SPEC.low + (ACTION_SPEC.high - ACTION_SPEC.low) * torch.rand(n, 2, generator=g),
        "next": {"observation": torch.randn(n, OBS_DIM, generator=g), H: state(), C: state(),
                 "is_init": torch.zeros(n, 1, dtype=torch.bool), "reward": torch.randn(n, 1, generator=g),
                 "done": torch.zeros(n, 1, dtype=torch.bool), "terminated": torch.zeros(n, 1, dtype=torch.bool)},
    }, [n])


def test_the_actor_is_an_lstm_before_the_mlp_and_off_by_default():
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32, 32), recurrent_hidden_size=HIDDEN)
    assert actor_is_recurrent(actor)
    assert {"observation", H, C, "is_init"} <= set(actor.in_keys)
    assert {("next", H), ("next", C), "observation_memory", "sac_action"} <= set(actor.out_keys)
    first = next(m for m in actor.modules() if isinstance(m, torch.nn.Linear))
    assert first.in_features == HIDDEN  # the MLP reads the LSTM's output, not the observation
    plain = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32, 32))
    assert not actor_is_recurrent(plain) and set(plain.in_keys) == {"observation"}
    # the default leaves the actor's parameter names (old checkpoints) as they were
    assert list(make_sac_actor(OBS_DIM, ACTION_SPEC, recurrent_hidden_size=0).state_dict()) == \
        list(make_sac_actor(OBS_DIM, ACTION_SPEC).state_dict())
    primer = recurrent_primer(HIDDEN)
    assert {k: tuple(v.shape) for k, v in primer.primers.items()} == {H: (1, HIDDEN), C: (1, HIDDEN)}


def test_the_action_depends_on_the_past():
    """Two observation sequences that end in the same observation give different actions (measured: 0.03 to 0.1
    apart in v and omega at this seed); the memoryless actor gives the same one."""
    torch.manual_seed(0)
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32, 32), recurrent_hidden_size=HIDDEN)
    g = torch.Generator().manual_seed(1)
    a_seq, b_seq, last = torch.randn(5, OBS_DIM, generator=g), torch.randn(5, OBS_DIM, generator=g), torch.randn(OBS_DIM)
    ends = []
    for seq in (a_seq, b_seq):
        h = c = torch.zeros(1, HIDDEN)
        states = []
        for t, obs in enumerate(seq):
            _, h, c = step(actor, obs, h, c, is_init=t == 0)
            states.append(h)
        assert all((s1 - s0).abs().max() > 1e-3 for s0, s1 in itertools.pairwise(states))  # the state moves
        ends.append(step(actor, last, h, c)[0])
    assert (ends[0] - ends[1]).abs().max() > 1e-2, ends
    # is_init zeroes the state it is handed: the same action as from zeros
    fresh = step(actor, last, torch.zeros(1, HIDDEN), torch.zeros(1, HIDDEN))[0]
    assert torch.allclose(step(actor, last, h, c, is_init=True)[0], fresh)
    plain = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32, 32))
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        same = [plain(TensorDict({"observation": last}, []))["sac_action"] for _ in range(2)]
    assert torch.equal(*same)


def test_200_updates_on_a_fixed_batch_cut_the_critic_loss_and_train_the_lstm():
    torch.manual_seed(0)
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, recurrent_hidden_size=HIDDEN)  # the paper's 3 x 256 after it
    loss, updater = make_sac_loss(actor, make_qvalue(OBS_DIM, ACTION_SPEC), ACTION_SPEC)
    # the stored-state approach: the loss reads the state stored with the transition, at the root and on next
    assert {H, C, "is_init", ("next", H), ("next", C), ("next", "is_init")} <= set(loss.in_keys)
    optimizer = make_sac_optimizer(loss)
    lstm_before = {k: v.detach().clone() for k, v in actor.state_dict().items() if "lstm" in k}
    batch = transitions(128)
    first = sac_update(loss, optimizer, updater, batch.clone())["loss_qvalue"].item()
    history = [sac_update(loss, optimizer, updater, batch.clone())["loss_qvalue"].item() for _ in range(199)]
    end = sum(history[-10:]) / 10
    assert end < 0.2 * first, (first, end)  # measured: 7.15 -> 0.071 (the memoryless actor: 7.01 -> 0.082)
    moved = [(actor.state_dict()[k] - v).abs().max().item() for k, v in lstm_before.items()]
    assert len(moved) == 4 and min(moved) > 1e-3, moved  # the actor loss reaches the LSTM's weights


def test_write_recurrent_states_runs_the_memory_along_a_rollout():
    """The demonstrations' states: zero at each episode's start, each step's next state the following root state."""
    torch.manual_seed(0)
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32,), recurrent_hidden_size=HIDDEN)
    is_init = torch.tensor([True, False, False, True, False, False]).unsqueeze(-1)
    data = TensorDict({"observation": torch.randn(6, OBS_DIM), "is_init": is_init,
                       H: torch.zeros(6, 1, HIDDEN), C: torch.zeros(6, 1, HIDDEN),
                       "next": {H: torch.zeros(6, 1, HIDDEN), C: torch.zeros(6, 1, HIDDEN)}}, [6])
    write_recurrent_states(actor, data)
    h, nh = data[H], data["next", H]
    assert h[0].abs().max() == 0 and h[3].abs().max() == 0
    for t in (0, 1, 3, 4):
        assert torch.equal(nh[t], h[t + 1])
    assert h[1].abs().max() > 1e-3 and h[5].abs().max() > 1e-3
    _, h2, _ = step(actor, data["observation"][1], h[1], data[C][1])
    assert torch.allclose(h2, nh[1])


def config(*overrides):
    return F.compose_config("train_sac", ["env.map_seeds=[3]", "env.max_episode_s=1.0", "network.hidden=[16,16]",
                                          *overrides])


def test_the_env_carries_the_state_and_resets_it_at_each_episode():
    """The recipes' env (ControlLoop at 5 Hz, residual actor on Pure Pursuit) with the primer: 1 s episodes are 5
    decisions, so a 8-step rollout resets once (row 5)."""
    cfg = config("network.recurrent.hidden_size=8")
    env = F.make_env(*F.env_blocks(cfg))
    try:
        names = [type(t).__name__ for t in env.transform]
        assert names[-2:] == ["TensorDictPrimer", "ControlLoop"]  # the state rides through the loop's ticks
        actor, policy = F.make_policy_parts(cfg, env)
        assert actor_is_recurrent(actor) and "pp_action" in actor.out_keys
        torch.manual_seed(0)
        with torch.no_grad():
            td = env.rollout(8, policy, break_when_any_done=False)
    finally:
        env.close()
    h, nh, init = td[H], td["next", H], td["is_init"].squeeze(-1)
    assert init.tolist() == [True, False, False, False, False, True, False, False]
    assert h[0].abs().max() == 0 and h[5].abs().max() == 0  # zeros at reset
    for t in (1, 2, 3, 4, 6, 7):
        assert (h[t] - h[t - 1]).abs().max() > 1e-4  # it changes every decision
        assert torch.equal(h[t], nh[t - 1])  # the state the actor handed on is the one it acts from next
    # without the switch no primer and no LSTM (every run and recipe hash as before)
    assert F.env_blocks(config())[4] is None
    assert F.env_blocks(config("network.recurrent.hidden_size=8", "policy=rule_based"))[4] is None
    assert F.env_blocks(config("network.recurrent=null"))[4] is None


@pytest.mark.parametrize(("value", "shown"), [("-1", "-1"), ("2.5", "2.5"), ("true", "True")])
def test_a_bad_hidden_size_names_the_key(value, shown):
    cfg = config(f"network.recurrent.hidden_size={value}")
    with pytest.raises(ConfigError, match=rf"^network\.recurrent\.hidden_size must be an int >= 0, got {shown}"):
        F.env_blocks(cfg)
    with pytest.raises(ConfigError, match=r"^network\.recurrent\.hidden_size must be an int >= 0"):
        F.validate_run_config(cfg)
    with pytest.raises(ValueError, match=r"^recurrent_hidden_size must be an int >= 0, got -3"):
        make_sac_actor(OBS_DIM, ACTION_SPEC, recurrent_hidden_size=-3)


def test_export_refuses_the_recurrent_actor(tmp_path):
    from tr_forest.export.policy import export_policy

    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(8,), recurrent_hidden_size=4)
    with pytest.raises(ValueError, match="does not support the recurrent actor"):
        export_policy(actor, TensorDict({}, []), tmp_path / "policy.onnx")


def test_the_recurrent_sac_row_needs_its_checkpoint_only_when_run():
    from tr_forest.evaluation.rows import row_config

    cfg = F.compose_config("evaluate", [])
    spec = cfg.row_specs.recurrent_sac
    assert spec.checkpoint == "artifacts/recurrent_sac/actor.pt" and "[46]" in spec.doc
    assert "recurrent_sac" not in cfg.evaluate.rows
    with pytest.raises(FileNotFoundError, match=r"^row recurrent_sac: checkpoint .*recurrent_sac/actor.pt does not"):
        row_config(cfg, "recurrent_sac", [], base_dir=ROOT)


def test_smoke_run_trains_checkpoints_and_its_actor_reloads(tmp_path):
    """recipes/train_sac.py +preset=smoke with the LSTM (and Pure Pursuit's demonstrations, whose states the memory
    fills): the run completes, actor.pt loads into the policy its config.yaml builds, the recurrent_sac row reads
    it, and the reloaded policy drives with its state carried."""
    from tr_forest.evaluation.rows import episode_row_configs, row_config
    from tr_forest.evaluation.runs import EpisodeRunner, make_tasks
    from tr_forest.training.trained_policy import build_policy, with_training_config

    ckpt = tmp_path / "ckpt"
    cmd = [sys.executable, str(ROOT / "recipes/train_sac.py"), "+preset=smoke", "network.recurrent.hidden_size=32",
           "collector.total_frames=200", "env.max_episode_s=3.0", "demonstrations.frames=60",
           f"logger.log_dir={tmp_path / 'logs'}", f"checkpoint.dir={ckpt}", f"hydra.run.dir={tmp_path / 'hydra'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, check=False, env=ENV)
    assert proc.returncode == 0, proc.stderr[-3000:]
    history = json.loads((ckpt / "history.json").read_text())
    assert history["frames_total"] == 200 and history["actor_updates"] > 0 and history["actor_trained"] is True
    demos = torch.load(ckpt / F.DEMONSTRATIONS_FILE, weights_only=True)["transitions"]
    assert demos[H].shape == (60, 1, 32) and demos[H].abs().max() > 1e-3  # the memory rode along
    state = torch.load(ckpt / "actor.pt", weights_only=True)
    assert any("lstm.weight_hh_l0" in k for k in state)
    cfg = with_training_config(F.compose_config("train_sac", ["env.map_seeds=[3]", "env.max_episode_s=1.0"]),
                               ckpt / "config.yaml")
    assert cfg.network.recurrent.hidden_size == 32
    env = F.make_env(*F.env_blocks(cfg))
    try:
        actor, policy, _ = build_policy(cfg, env, ckpt / "actor.pt")
        assert [m.lstm.hidden_size for m in actor.modules() if isinstance(m, LSTMModule)] == [32]
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            td = env.rollout(4, policy)
    finally:
        env.close()
    assert td[H][0].abs().max() == 0 and td[H][1:].abs().max() > 1e-4
    evaluate_cfg = F.compose_config("evaluate", [f"row_specs.recurrent_sac.checkpoint={ckpt / 'actor.pt'}"])
    row = row_config(evaluate_cfg, "recurrent_sac", [])
    assert row["config"]["network"]["recurrent"]["hidden_size"] == 32
    assert row["config"]["perception"]["segmenter"] == "maskrcnn"
    # one evaluation episode of the row (ground truth and 1 s here, for time), as recipes/evaluate.py runs it
    row = row_config(evaluate_cfg, "recurrent_sac", ["perception.segmenter=gt", "env.max_episode_s=1.0"])
    runner = EpisodeRunner(episode_row_configs({"recurrent_sac": row}), keep_rollout=True)
    try:
        result = runner(make_tasks(["recurrent_sac"], ["A"], 1, 400000, seed=0)[0])
    finally:
        runner.close()
    td = runner.last_rollout
    assert result.record is not None and td[H][0].abs().max() == 0 and td[H][1:].abs().max() > 1e-4
