"""End-to-end pixel policy (the stand-in for reference [25]) and its DAgger: commands stay in the action bounds,
training fits a small labelled set, the DAgger label of a state the learner visits is the oracle's command there,
the policy drives an env episode through the factory, a saved model reloads to the same commands, resume refuses
another recipe, bad parameters are refused by name."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tr_forest.envs import ForestTrailEnv
from tr_forest.modules import OraclePlanner
from tr_forest.modules.pixel_policy import (
    PixelPolicy,
    PixelPolicyNet,
    action_loss,
    augment,
    load_model,
    save_model,
    train_regressor,
)
from tr_forest.training import dagger as D
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "artifacts" / "pixel_policy"
LOW, HIGH = torch.tensor([-0.3, -2.0]), torch.tensor([1.2, 2.0])


def small_net(**kw) -> PixelPolicyNet:
    return PixelPolicyNet(input_hw=(24, 32), channels=(4, 8, 8, 8), hidden=32, vector_hidden=8, **kw)


def inputs(n: int, seed: int = 0, hw=(120, 160)):
    g = torch.Generator().manual_seed(seed)
    return (torch.randint(0, 256, (n, *hw, 3), generator=g, dtype=torch.uint8),
            torch.randn(n, 2, generator=g) * 8.0, torch.rand(n, 2, generator=g) * torch.tensor([1.2, 4.0])
            - torch.tensor([0.0, 2.0]))


def test_commands_stay_within_the_action_bounds():
    net = small_net().eval()
    with torch.no_grad():
        action = net(*inputs(64))
    assert action.shape == (64, 2)
    assert (action >= LOW).all() and (action <= HIGH).all()
    with torch.no_grad():  # a head driven far into saturation still lands on the bounds, not beyond
        net.head[-1].weight.mul_(1e3)
        net.head[-1].bias.copy_(torch.tensor([1e4, -1e4]))
        saturated = net(*inputs(8, seed=1))
    assert torch.allclose(saturated, torch.tensor([1.2, -2.0]).expand(8, 2))
    # the policy keeps the batch dims
    policy = PixelPolicy(small_net(), v_limits_mps=(-0.3, 1.2), omega_limit_rps=2.0)
    pixels, goal, velocity = inputs(6, seed=2)
    td = TensorDict({"pixels": pixels.reshape(2, 3, 120, 160, 3), "goal_rel": goal.reshape(2, 3, 2),
                     "velocity": velocity.reshape(2, 3, 2)}, [2, 3])
    out = policy(td)["action"]
    assert out.shape == (2, 3, 2) and out.dtype == torch.float32
    assert (out >= LOW).all() and (out <= HIGH).all()
    policy.train()
    assert not policy.model.training  # a collector's train() never unfreezes batch norm


def bar_set(n: int, seed: int) -> dict:
    """Noise frames with a bright bar at a random column; label: omega from the bar's column, v from the goal
    distance. Learnable from pixels and the vector input together."""
    g = torch.Generator().manual_seed(seed)
    column = torch.randint(2, 28, (n,), generator=g)
    frames = torch.randint(0, 80, (n, 24, 32, 3), generator=g, dtype=torch.uint8)
    for i, c in enumerate(column.tolist()):
        frames[i, :, c - 2:c + 2] = 250
    goal = torch.stack([torch.rand(n, generator=g) * 10.0 + 0.5, torch.zeros(n)], 1)
    omega = (15.0 - column.float()) / 13.0 * 1.5
    v = 0.1 + goal[:, 0] / 10.5 * 0.9
    return {"frames": frames, "goal_rel": goal, "velocity": torch.zeros(n, 2), "action": torch.stack([v, omega], 1)}


def test_training_overfits_a_tiny_labelled_set():
    torch.manual_seed(0)
    net = small_net()
    data = bar_set(48, seed=0)
    with torch.no_grad():
        before = float(action_loss(net.eval(), data["frames"], data["goal_rel"], data["velocity"], data["action"]))
    history = train_regressor(net, data, steps=400, batch_size=48, lr=3e-3, weight_decay=0.0, shift_px=0,
                              brightness=0.0, hflip=False, seed=0, log_every=100, log=lambda *_: None)
    with torch.no_grad():
        after = float(action_loss(net, data["frames"], data["goal_rel"], data["velocity"], data["action"]))
    assert [h["step"] for h in history] == [100, 200, 300, 400]
    assert before > 0.1 and after < 0.02, (before, after)  # in the normalised units of the loss (sum over v, omega)
    assert not net.training


def test_augmentation_mirrors_the_labels_with_the_frame():
    frames, goal, velocity = inputs(16, seed=3, hw=(24, 32))
    action = torch.rand(16, 2) * 2 - 1
    g = torch.Generator().manual_seed(0)
    x, goal2, velocity2, action2 = augment(frames, goal, velocity, action, g, shift_px=0, brightness=0.0, hflip=True)
    flipped = action2[:, 1] != action[:, 1]
    assert 3 <= int(flipped.sum()) <= 13  # about half of them
    assert torch.equal(x[flipped], frames[flipped].flip(2).float())
    assert torch.equal(x[~flipped], frames[~flipped].float())
    for before, after in ((goal, goal2), (velocity, velocity2), (action, action2)):
        assert torch.equal(after[:, 0], before[:, 0])
        assert torch.equal(after[:, 1], torch.where(flipped, -before[:, 1], before[:, 1]))
    shifted, *_ = augment(frames, goal, velocity, action, g, shift_px=4, brightness=0.2, hflip=False)
    assert shifted.shape == (16, 24, 32, 3) and shifted.min() >= 0 and shifted.max() <= 255


def test_the_dagger_label_is_the_oracles_command_on_the_states_the_learner_visits():
    env = ForestTrailEnv(map="B", map_seeds=[3], seed_mode="cycle", max_episode_s=1.5)
    oracle = OraclePlanner(env.map_spec)
    net = small_net()
    with torch.no_grad():  # a learner that drives off to the left: its states are not the oracle's
        net.head[-1].weight.zero_()
        net.head[-1].bias.copy_(torch.tensor([0.2, 0.6]))
    learner = PixelPolicy(net)
    env.set_seed(7)
    steps, episode = D.drive_episode(env, oracle, learner, net.resize, beta=0.0, rng=np.random.default_rng(0))
    assert episode["steps"] == 15 and not steps["oracle_drove"].any()
    assert steps["frames"].shape == (15, 24, 32, 3) and steps["frames"].dtype == torch.uint8
    assert (steps["learner_action"][:, 1] > 1.0).all()  # the learner turned left at every step ...
    assert (steps["action"][:, 1] - steps["learner_action"][:, 1]).abs().max() > 0.5  # ... and the oracle disagrees
    env.set_map_seeds([3], "cycle")  # replay the same episode: every recorded label is the oracle asked directly
    env.set_seed(7)
    td = env.reset()
    for i in range(15):
        direct = oracle(td.clone())["action"]
        seed, pose = int(td["privileged", "map_seed"]), td["privileged", "pose"].numpy()
        assert torch.equal(steps["action"][i], direct)
        by_hand = torch.tensor(oracle.command(oracle.plan_for_seed(seed), pose), dtype=torch.float32)
        assert torch.allclose(direct, by_hand)
        assert torch.equal(D.oracle_label(oracle, td), direct)
        td["action"] = steps["learner_action"][i]
        td = env.step(td)["next"]
    env.close()


def test_the_factory_builds_the_policy_and_it_drives_an_episode(tmp_path):
    net = small_net()
    with torch.no_grad():  # straight ahead at 0.6 m/s
        net.head[-1].weight.zero_()
        net.head[-1].bias.copy_(net.normalize(torch.tensor([0.6, 0.0])).atanh())
    save_model(net, tmp_path / "model.pt")
    cfg = F.compose_config("train_sac", ["policy=pixel_policy", "env.map_seeds=3", "env.max_episode_s=2.0",
                                         f"policy.pixel_policy.checkpoint={tmp_path / 'model.pt'}"])
    env = F.make_env(*F.env_blocks(cfg))
    actor, policy = F.make_policy_parts(cfg, env)
    assert actor is policy and isinstance(policy, PixelPolicy) and F.decision_period(cfg) == 1
    td = env.rollout(100, policy, break_when_any_done=True)
    assert td.shape[0] == 20  # the 2 s episode, one row per control tick
    assert torch.allclose(td["action"], torch.tensor([0.6, 0.0]).expand(20, 2), atol=1e-5)
    moved = (td["next", "privileged", "pose"][-1, :2] - td["privileged", "pose"][0, :2]).norm()
    assert moved > 0.6, moved  # ~1 m in 2 s, less the start
    for checkpoint, error in (("null", ValueError), (str(tmp_path / "none.pt"), FileNotFoundError)):
        bad = F.compose_config("train_sac", ["policy.name=pixel_policy",
                                             f"policy.pixel_policy.checkpoint={checkpoint}"])
        with pytest.raises(error, match="checkpoint|pixel policy model"):
            F.make_actor(bad, env)
    env.close()


def test_a_saved_model_reloads_to_identical_commands(tmp_path):
    from tr_forest.training.trained_policy import build_policy

    torch.manual_seed(1)
    net = small_net().eval()
    with torch.no_grad():  # batch-norm statistics that are not the defaults
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    save_model(net, tmp_path / "model.pt", iteration=3)
    x = inputs(5, seed=4)
    with torch.no_grad():
        assert torch.equal(load_model(tmp_path / "model.pt")(*x), net(*x))
    policy = PixelPolicy.from_checkpoint(tmp_path / "model.pt")
    assert torch.equal(policy.act(*x), net(*x))
    # the evaluation's path: the row's checkpoint loaded again into the factory's policy (its "actor" entry)
    cfg = F.compose_config("train_sac", ["policy.name=pixel_policy", "env.map_seeds=3",
                                         f"policy.pixel_policy.checkpoint={tmp_path / 'model.pt'}"])
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    _, evaluated, notes = build_policy(cfg, env, tmp_path / "model.pt")
    assert torch.equal(evaluated.act(*x), net(*x)) and notes == []
    env.close()
    with pytest.raises(FileNotFoundError, match="pixel policy model"):
        load_model(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not a pixel policy model"):
        load_model(tmp_path / "other.pt")


@pytest.mark.parametrize("kwargs, match", [
    ({"hidden": 0}, "hidden"),
    ({"vector_hidden": 0}, "vector_hidden"),
    ({"channels": (8, 8)}, "channels"),
    ({"input_hw": (60,)}, "input_hw"),
    ({"dropout": 1.0}, "dropout"),
    ({"goal_scale_m": 0.0}, "goal_scale_m"),
    ({"v_limits_mps": (0.2, 1.0)}, "v_limits_mps"),
    ({"v_limits_mps": (0.5,)}, "v_limits_mps"),
    ({"omega_limit_rps": -1.0}, "omega_limit_rps"),
])
def test_bad_network_parameters_raise(kwargs, match):
    with pytest.raises(ValueError, match=match):
        PixelPolicyNet(**kwargs)


def test_bad_policy_and_training_parameters_raise():
    with pytest.raises(ValueError, match="v_limits_mps"):  # the env's bounds must hold the model's
        PixelPolicy(small_net(), v_limits_mps=(-0.3, 1.0))
    with pytest.raises(ValueError, match="omega_limit_rps"):
        PixelPolicy(small_net(), omega_limit_rps=1.5)
    with pytest.raises(TypeError, match="PixelPolicyNet"):
        PixelPolicy(torch.nn.Linear(2, 2))
    data = bar_set(4, seed=0)
    for kwargs, match in (({"steps": 0}, "steps"), ({"steps": 1, "brightness": 1.5}, "brightness"),
                          ({"steps": 1, "shift_px": -1}, "shift_px"), ({"steps": 1, "lr": 0.0}, "lr")):
        with pytest.raises(ValueError, match=match):
            train_regressor(small_net(), data, **kwargs)


def recipe_config(*overrides):
    return F.compose_config("train_pixel_policy", ["out_dir=runs/x", *overrides])


@pytest.mark.parametrize("override, match", [
    ("splits.val=[400000,2]", "splits.val"),       # an evaluation's worlds
    ("splits.val=[5000,2]", "splits.val"),         # a training world
    ("splits.train=[9990,20]", "splits.train"),    # beyond the training pool
    ("splits.train=[0,20]", "splits.train holds 20 worlds but the iterations use 23"),
    ("dagger.beta=1.5", "dagger.beta"),
    ("dagger.select=first", "dagger.select"),
    ("dagger.noise_hold_steps=0", "dagger.noise_hold_steps"),
    ("train.loss_weights=[1.0,-1.0]", "train.loss_weights"),
    ("maps=[A,D]", "maps"),
])
def test_bad_recipe_config_raises_naming_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        D.validate_config(recipe_config(override))


def test_iterations_take_consecutive_training_worlds_and_beta_decays():
    cfg = recipe_config()
    worlds = D.iteration_worlds(cfg)
    assert worlds == [list(range(8)), list(range(8, 13)), list(range(13, 18)), list(range(18, 23))]
    assert [D.beta_of(cfg, k) for k in range(4)] == [1.0, 0.5, 0.25, 0.125]


def test_resume_continues_a_state_and_refuses_another_recipe(tmp_path):
    run = D.DaggerRun(recipe_config("model.channels=[4,8,8,8]", "model.input_hw=[24,32]"), tmp_path, tmp_path / "s")
    (tmp_path / "s").mkdir()
    run.chunks = [{**bar_set(4, seed=0), "oracle_drove": torch.ones(4, dtype=torch.bool)}]
    run.models = [{k: v.clone() for k, v in run.net.state_dict().items()}]
    run.metrics = [{"iteration": 0, "val": {"success_rate": 0.5, "loss": 0.1}}]
    run.save_state(0)
    again = D.DaggerRun(recipe_config("model.channels=[4,8,8,8]", "model.input_hw=[24,32]", "resume=true",
                                      "dagger.iterations=5"), tmp_path, tmp_path / "s")
    assert again.load_state() == 1  # the next iteration: 1 (dagger.iterations may grow)
    assert all(torch.equal(again.net.state_dict()[k], v) for k, v in run.models[0].items())
    torch.manual_seed(123)  # the initial weights come from the recipe's seed, not from torch's global state
    assert all(torch.equal(again.models[0][k], v) for k, v in D.DaggerRun(
        recipe_config("model.channels=[4,8,8,8]", "model.input_hw=[24,32]"), tmp_path, tmp_path / "t").net
        .state_dict().items())
    assert torch.equal(again.chunks[0]["frames"], run.chunks[0]["frames"]) and again.metrics == run.metrics
    other = D.DaggerRun(recipe_config("model.channels=[4,8,8,8]", "model.input_hw=[24,32]", "train.lr=0.01"),
                        tmp_path, tmp_path / "s")
    with pytest.raises(ConfigError, match=r"other \['train.lr'\]"):
        other.load_state()


def test_committed_model_and_metrics():
    metrics = json.loads((COMMITTED / "metrics.json").read_text())
    assert (COMMITTED / "model.pt").stat().st_size < 10e6
    model = load_model(COMMITTED / "model.pt")
    iterations = metrics["iterations"]
    sizes = [it["dataset_size"] for it in iterations]
    assert len(iterations) >= 2 and sizes == sorted(sizes) and sizes[0] > 1000
    assert iterations[0]["beta"] == 1.0 and iterations[1]["collect"]["oracle_share"] < 0.75  # the learner drove
    assert metrics["parameters"] == sum(p.numel() for p in model.parameters())
    k = metrics["selected_iteration"]
    assert metrics["val_success_rate"] == iterations[k]["val"]["success_rate"]
    with torch.no_grad():
        action = model(*inputs(4, seed=5))
    assert (action >= LOW).all() and (action <= HIGH).all()
