"""n-step returns (``optim.n_step``, tr_forest.training.n_step) and the critics' layer norm
(``network.critic_layer_norm``): hand-made trajectories, the SAC target's gamma^n, nothing lost across batches,
demonstrations and checkpoints, and the defaults unchanged."""

from types import SimpleNamespace

import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.envs.transforms import MultiStepTransform
from torchrl.modules import MLP, ValueOperator

from tr_forest.modules import (
    make_qvalue,
    make_replay_buffer,
    make_sac_actor,
    make_sac_loss,
    make_sac_optimizer,
)
from tr_forest.modules.sac import sac_update
from tr_forest.training import factories as F
from tr_forest.training.learner import SACLearner
from tr_forest.training.n_step import STEPS_KEY, NStepTransitions

torch.set_num_threads(1)

GAMMA = 0.9
ACTION_SPEC = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))


def trajectory(rewards, done_at=(), terminal=True, start=0.0):
    """A [T] stream whose observation at t is ``start + t`` (so a transition names its state), ``done`` after the
    steps in ``done_at`` (terminated, or truncated with ``terminal=False``), the next state the following one (after
    a done the next episode's states are 1000 higher, as a collector's auto-reset gives another state)."""
    T = len(rewards)
    obs = start + torch.arange(T, dtype=torch.float32)
    nxt = obs + 1
    done = torch.zeros(T, dtype=torch.bool)
    for t in done_at:
        done[t] = True
        obs[t + 1:] += 1000.0
        nxt[t + 1:] += 1000.0
    return TensorDict({"observation": obs[:, None], "sac_action": torch.zeros(T, 2),
                       "next": {"observation": nxt[:, None], "reward": torch.tensor(rewards)[:, None].float(),
                                "done": done[:, None].clone(), "terminated": (done & terminal)[:, None].clone(),
                                "truncated": (done & (not terminal))[:, None].clone()}}, [T])


def column(td, key):
    return td.get(key).reshape(-1).tolist()


# ------------------------------------------------------------------------------------------- the transitions
def test_three_step_transitions_of_a_hand_made_trajectory():
    """Rewards 1, 2, 3, 4, gamma 0.9, done at step 4: the first transition sums three rewards and bootstraps from
    the state three steps later; the windows of the last ones end at the done, which they carry."""
    out = NStepTransitions(3, GAMMA).transitions(trajectory([1.0, 2.0, 3.0, 4.0], done_at=(3,)))
    assert out.shape == (4,)
    assert column(out, ("next", "reward")) == pytest.approx([1 + 0.9 * 2 + 0.81 * 3, 2 + 0.9 * 3 + 0.81 * 4,
                                                             3 + 0.9 * 4, 4])
    assert column(out, STEPS_KEY) == [3, 3, 2, 1]
    assert column(out, ("next", "observation")) == [3.0, 4.0, 4.0, 4.0]  # s_{t+k}; s_4 is the terminal state
    assert column(out, ("next", "terminated")) == [False, True, True, True]
    assert column(out, ("next", "done")) == [False, True, True, True]
    assert column(out, "observation") == [0.0, 1.0, 2.0, 3.0]


def test_a_truncated_episode_still_bootstraps_from_its_last_state():
    out = NStepTransitions(3, GAMMA).transitions(trajectory([1.0, 2.0, 3.0, 4.0], done_at=(3,), terminal=False))
    assert column(out, ("next", "terminated")) == [False] * 4  # the target bootstraps from s_4 (a time limit)
    assert column(out, ("next", "truncated")) == [False, True, True, True]
    assert column(out, ("next", "observation")) == [3.0, 4.0, 4.0, 4.0]


def test_torchrls_own_transform_leaves_the_done_flags_behind():
    """Why ``done_keys=[]``: TorchRL 0.14.1's MultiStepTransform keeps ("next", "terminated") of step t while it
    moves the next observation to the terminal state, so the window 2, 3, 4 would bootstrap from s_4."""
    data = trajectory([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], done_at=(3,))
    theirs = MultiStepTransform(3, GAMMA).inv(data)
    assert column(theirs, ("next", "observation"))[1] == 4.0 and column(theirs, ("next", "terminated"))[1] is False
    ours = NStepTransitions(3, GAMMA)(data)
    assert column(ours, ("next", "observation"))[1] == 4.0 and column(ours, ("next", "terminated"))[1] is True


def test_the_input_batch_is_left_as_it_was():
    data = trajectory([1.0, 2.0, 3.0, 4.0, 5.0], done_at=(3,))
    before = data.clone()
    NStepTransitions(3, GAMMA).transitions(data)
    assert (data == before).all() and set(data.keys(True, True)) == set(before.keys(True, True))


def test_nothing_is_lost_or_stored_twice_across_two_collector_batches():
    """Two batches of one episode: the windows of the first batch's last frames reach into the second; every frame
    is one transition once the held ones are flushed."""
    first = trajectory([float(t) for t in range(10)])
    second = trajectory([float(t) for t in range(10, 20)], start=10.0)
    nstep = NStepTransitions(3, GAMMA)
    a = nstep(first)
    assert a.shape == (7,) and nstep.held == 3  # TorchRL holds the last n frames until the next batch
    b = nstep(second)
    rest = nstep.flush()
    assert (b.shape, rest.shape, nstep.held) == ((10,), (3,), 0)
    stored = torch.cat([a, b, rest])
    assert column(stored, "observation") == [float(t) for t in range(20)]  # each frame once, in order
    # the transition of frame 8 sums the rewards of frames 8, 9 (first batch) and 10 (second)
    assert column(b, ("next", "reward"))[1] == pytest.approx(8 + 0.9 * 9 + 0.81 * 10)
    assert column(b, STEPS_KEY)[:8] == [3] * 8 and column(rest, STEPS_KEY) == [3, 2, 1]


def test_windows_end_where_the_next_batch_does_not_continue_the_episode():
    """The envs are reset between two batches without a done (a checkpoint's restart, another async worker's
    batch): the held frames' windows end with the first batch."""
    first, second = trajectory([1.0] * 6), trajectory([2.0] * 6, start=500.0)
    for batch in (first, second):
        batch["is_init"] = torch.zeros(6, 1, dtype=torch.bool)
    second["is_init"][0] = True
    nstep = NStepTransitions(3, GAMMA)
    nstep(first)
    out = nstep(second)
    assert column(out, "observation")[:3] == [3.0, 4.0, 5.0]
    assert column(out, STEPS_KEY)[:3] == [3, 2, 1]
    assert column(out, ("next", "observation"))[:3] == [6.0, 6.0, 6.0]  # the first batch's last next state
    assert column(out, ("next", "reward"))[:3] == pytest.approx([1 + 0.9 + 0.81, 1 + 0.9, 1.0])


def test_several_envs_stepping_together_keep_their_own_windows():
    # [2, 5]: env 1's states and rewards are env 0's + 100
    data = torch.stack([trajectory([1.0 + 100 * e, 2.0 + 100 * e, 3.0 + 100 * e, 4.0 + 100 * e, 5.0 + 100 * e],
                                   start=100.0 * e) for e in range(2)])
    nstep = NStepTransitions(2, GAMMA)
    out = nstep(data)
    assert out.shape == (6,) and nstep.held == 4  # 3 complete per env, the last 2 of each held
    assert column(out, "observation") == [0.0, 1.0, 2.0, 100.0, 101.0, 102.0]
    assert column(out, ("next", "observation")) == [2.0, 3.0, 4.0, 102.0, 103.0, 104.0]
    assert column(out, ("next", "reward"))[3] == pytest.approx(101 + 0.9 * 102)


# ------------------------------------------------------------------------------------------- SAC's target
def _loss(seed=0, **qvalue):
    torch.manual_seed(seed)
    actor, qnet = make_sac_actor(1, ACTION_SPEC, hidden=(8,)), make_qvalue(1, ACTION_SPEC, hidden=(8,), **qvalue)
    return make_sac_loss(actor, qnet, ACTION_SPEC, gamma=GAMMA)


def test_the_value_estimator_bootstraps_with_gamma_to_the_steps():
    loss, _ = _loss()
    td = TensorDict({STEPS_KEY: torch.tensor([[1], [2], [3], [3]]),
                     "next": {"reward": torch.full((4, 1), 2.0), "state_value": torch.full((4, 1), 10.0),
                              "done": torch.tensor([[False], [False], [False], [True]]),
                              "terminated": torch.tensor([[False], [False], [False], [True]])}}, [4])
    target = loss.value_estimator.value_estimate(td).reshape(-1)
    assert target.tolist() == pytest.approx([2 + 0.9 * 10, 2 + 0.81 * 10, 2 + 0.729 * 10, 2.0])


def test_the_sac_target_of_a_three_step_transition_uses_gamma_cubed():
    """SACLoss's target for the same batch, with steps_to_next_obs 3 and without (1), the actor's next action drawn
    from the same seed: (target - reward) scales by gamma^2; a terminated window bootstraps nothing."""
    loss, _ = _loss()
    batch = trajectory([1.0, 2.0, 3.0, 4.0])

    def target(steps=None):
        td = batch.clone()
        if steps is not None:
            td[STEPS_KEY] = torch.full((4, 1), steps)
        torch.manual_seed(1)
        return loss._compute_target_v2(td)

    reward = batch["next", "reward"].reshape(-1)
    one, three = target() - reward, target(3) - reward
    assert torch.allclose(three, GAMMA ** 2 * one, rtol=1e-5, atol=1e-6)
    assert torch.allclose(target(1), target())  # steps 1 is one-step TD
    ended = batch.clone()
    ended["next", "terminated"][:] = True
    ended[STEPS_KEY] = torch.full((4, 1), 3)
    assert torch.equal(loss._compute_target_v2(ended), reward)
    # the loss itself reads the key: another window length, another critic loss
    torch.manual_seed(1)
    a = loss(batch.clone())["loss_qvalue"]
    td = batch.clone()
    td[STEPS_KEY] = torch.full((4, 1), 3)
    torch.manual_seed(1)
    assert loss(td)["loss_qvalue"] != a


# ------------------------------------------------------------------------------------------- learner, checkpoint
class _Loss(nn.Module):
    in_keys = ("observation", "sac_action", ("next", "observation"), ("next", "reward"), ("next", "done"),
               ("next", "terminated"))


def _learner(n_step=3):
    actor = nn.Linear(1, 2)
    parts = SimpleNamespace(loss=_Loss(), optimizer=torch.optim.SGD(actor.parameters(), lr=0.1),
                            replay_buffer=make_replay_buffer(100, 4), update=lambda b, a: TensorDict())
    return SACLearner(actor, parts, utd_ratio=0.0, n_step=None if n_step == 1 else
                      NStepTransitions(n_step, GAMMA))


def test_the_learner_stores_every_collected_frame_once_by_the_checkpoint():
    sac = _learner()
    sac.update_phase(trajectory([1.0] * 10), frames=10)
    sac.update_phase(trajectory([1.0] * 10, start=10.0), frames=20)
    assert len(sac.parts.replay_buffer) == 17  # 3 frames wait for the next batch
    state = sac.checkpoint_state()  # the envs are reset after it: the held frames go in first
    assert len(sac.parts.replay_buffer) == 20 == state["replay_buffer"]["_filled_storage"]["len"]
    stored = sac.parts.replay_buffer[:]
    assert sorted(column(stored, "observation")) == [float(t) for t in range(20)]
    assert STEPS_KEY in stored


def test_a_resumed_learner_stores_what_the_uninterrupted_one_stores():
    from tr_forest.modules.sac import load_replay_buffer_state

    whole = _learner()
    whole.update_phase(trajectory([1.0] * 10), frames=10)
    state = whole.checkpoint_state()["replay_buffer"]
    resumed = _learner()
    load_replay_buffer_state(resumed.parts.replay_buffer, state)
    nxt = trajectory([2.0] * 10, start=500.0)  # after the checkpoint's restart: a new episode
    for sac in (whole, resumed):
        sac.update_phase(nxt.clone(), frames=20)
        sac.flush()
    a, b = whole.parts.replay_buffer[:], resumed.parts.replay_buffer[:]
    assert len(a) == len(b) == 20
    assert all(torch.equal(a[k], b[k]) for k in a.keys(True, True))


def test_one_step_learner_stores_the_batch_as_it_came():
    sac = _learner(n_step=1)
    data = trajectory([1.0, 2.0, 3.0])
    sac.update_phase(data, frames=3)
    stored = sac.parts.replay_buffer[:]
    assert STEPS_KEY not in stored
    expected = data.select(*_Loss.in_keys)
    assert all(torch.equal(stored[k], expected[k]) for k in expected.keys(True, True))
    assert sac.flush() == 0


def test_demonstrations_get_the_same_n_step_windows(tmp_path):
    """The demonstrations' buffer from the run's cache (no env driven): n-step transitions of the one-step ones the
    cache keeps, as many, the last window ending with the drive."""
    from tr_forest.io import save_torch

    cfg = F.compose_config("train_sac", ["demonstrations.frames=6", "optim.n_step=3", "optim.gamma=0.9"])
    data = trajectory([1.0, 2.0, 3.0, 4.0, 5.0, 6.0], done_at=(3,))
    cache = save_torch({"recipe": F.demonstration_recipe(cfg), "transitions": data.to_dict()}, tmp_path / "d.pt")
    rb = F.make_demonstrations(cfg, None, None, cache)
    assert len(rb) == 6 and torch.equal(rb.transitions["next", "reward"], data["next", "reward"])  # the cache's
    stored = rb[:]
    assert column(stored, ("next", "reward")) == pytest.approx([1 + 0.9 * 2 + 0.81 * 3, 2 + 0.9 * 3 + 0.81 * 4,
                                                                3 + 0.9 * 4, 4, 5 + 0.9 * 6, 6])
    assert column(stored, STEPS_KEY) == [3, 3, 2, 1, 2, 1]
    assert column(stored, ("next", "terminated")) == [False, True, True, True, False, False]
    one_step = F.make_demonstrations(OmegaConf.merge(cfg, {"optim": {"n_step": 1}}), None, None, cache)[:]
    assert STEPS_KEY not in one_step and torch.equal(one_step["next", "reward"], data["next", "reward"])


# ------------------------------------------------------------------------------------------- critic layer norm
def test_critic_layer_norm_puts_layer_norms_in_both_critics_and_none_in_the_actor():
    loss, _ = _loss(layer_norm=True)
    qnet = make_qvalue(1, ACTION_SPEC, hidden=(8, 16), layer_norm=True)
    layers = [type(m).__name__ for m in qnet.module.children()]
    assert layers == ["Linear", "LayerNorm", "ReLU", "Linear", "LayerNorm", "ReLU", "Linear"]  # RLPD's order
    norms = {k: v for k, v in loss.qvalue_network_params.flatten_keys().items() if k.startswith("module.1.")}
    assert norms and all(v.shape == (2, 8) for v in norms.values())  # weight and bias, one row per critic
    assert not any(isinstance(m, nn.LayerNorm) for m in loss.actor_network.modules())


@pytest.mark.parametrize("vmap_critics", [True, False])
def test_layer_norm_critics_train(vmap_critics):
    torch.manual_seed(0)
    actor = make_sac_actor(1, ACTION_SPEC, hidden=(8,))
    loss, updater = make_sac_loss(actor, make_qvalue(1, ACTION_SPEC, hidden=(8,), layer_norm=True), ACTION_SPEC,
                                  vmap_critics=vmap_critics)
    out = sac_update(loss, make_sac_optimizer(loss), updater, trajectory([1.0] * 8))
    assert torch.isfinite(out["loss_qvalue"]) and torch.isfinite(out["loss_actor"])


def test_the_default_critic_is_the_paper_critic_bit_for_bit():
    """Seeded, ``make_qvalue`` without layer norm is the MLP it always was: the same parameters, the same output."""
    torch.manual_seed(3)
    new = make_qvalue(30, ACTION_SPEC)
    torch.manual_seed(3)
    old = ValueOperator(MLP(in_features=32, out_features=1, num_cells=[256, 256, 256], activation_class=nn.ReLU),
                        in_keys=["observation", "sac_action"], out_keys=["state_action_value"])
    a, b = dict(new.named_parameters()), dict(old.named_parameters())
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    td = TensorDict({"observation": torch.randn(5, 30), "sac_action": torch.rand(5, 2)}, [5])
    assert torch.equal(new(td.clone())["state_action_value"], old(td.clone())["state_action_value"])
    assert not any(isinstance(m, nn.LayerNorm) for m in new.modules())


# ------------------------------------------------------------------------------------------- config
def test_the_defaults_and_a_config_from_before_the_keys_are_one_step_without_layer_norm():
    cfg = F.compose_config("train_sac")
    assert (F.optim_n_step(cfg), F.critic_layer_norm(cfg), F.n_step_transitions(cfg)) == (1, False, None)
    old = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    del old.optim["n_step"]
    del old.network["critic_layer_norm"]
    assert (F.optim_n_step(old), F.critic_layer_norm(old)) == (1, False)
    assert isinstance(F.n_step_transitions(F.compose_config("train_sac", ["optim.n_step=3"])), NStepTransitions)


@pytest.mark.parametrize(("override", "match"), [
    ("optim.n_step=0", r"optim.n_step must be an int >= 1, got 0"),
    ("optim.n_step=3.0", r"optim.n_step must be an int >= 1, got 3\.0"),
    ("optim.n_step=true", r"optim.n_step must be an int >= 1, got True"),
    ("optim.n_step=three", r"optim.n_step must be an int >= 1, got 'three'"),
    ("network.critic_layer_norm=maybe", r"network.critic_layer_norm must be a bool \(true or false\), got 'maybe'"),
    ('network.critic_layer_norm="true"', r"network.critic_layer_norm must be a bool \(true or false\), got 'true'"),
    ("network.critic_layer_norm=1", r"network.critic_layer_norm must be a bool \(true or false\), got 1"),
])
def test_bad_values_are_refused_naming_the_key(override, match):
    cfg = F.compose_config("train_sac")
    cfg.merge_with_dotlist([override])
    with pytest.raises(ValueError, match=match):
        F.validate_run_config(cfg)
    with pytest.raises(ValueError, match="layer_norm must be a bool"):
        make_qvalue(1, ACTION_SPEC, layer_norm="true")
