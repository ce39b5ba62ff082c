"""RLPD-style demonstrations (tr_forest.training.demonstrations): Pure Pursuit's transitions and the mixed batch."""

import pytest
import torch
from tensordict import TensorDict

from tr_forest.modules import PurePursuit, make_replay_buffer
from tr_forest.training.demonstrations import (
    check_demonstrations,
    collect_demonstrations,
    demonstration_policy,
    mixed_batch,
)


def buffer(marker: float, n: int = 500):
    rb = make_replay_buffer(size=n, batch_size=16)
    rb.extend(TensorDict({"x": torch.full((n, 1), marker)}, [n]))
    return rb


@pytest.mark.parametrize(("fraction", "demo_rows"), [(0.5, 64), (0.25, 32), (0.0, 0), (0.3, 38)])
def test_a_mixed_batch_draws_the_fraction_from_the_demonstrations(fraction, demo_rows):
    torch.manual_seed(0)
    batch = mixed_batch(buffer(0.0), buffer(1.0), 128, fraction)
    assert batch.shape == (128,)
    assert int(batch["x"].sum()) == demo_rows  # round(fraction * 128) rows from the demonstrations


@pytest.mark.parametrize(("frames", "fraction", "match"), [
    (-1, 0.5, "demonstrations.frames"), (10.0, 0.5, "demonstrations.frames"), (10, 1.0, "demonstrations.fraction"),
    (10, -0.1, "demonstrations.fraction"), (10, "half", "demonstrations.fraction")])
def test_bad_demonstration_settings_are_refused(frames, fraction, match):
    with pytest.raises(ValueError, match=match):
        check_demonstrations(frames, fraction)


def test_the_demonstration_policy_labels_the_command_as_sacs():
    pp = PurePursuit(invalid_behavior="creep")
    td = TensorDict({"centerline": torch.stack([torch.linspace(0, 3, 20), 0.3 * torch.linspace(0, 3, 20)], -1),
                     "centerline_valid": torch.tensor([True])}, [])
    out = demonstration_policy(pp)(td)
    assert out["pp_action"][1] > 0.1  # a left bend
    assert torch.equal(out["sac_action"], out["pp_action"]) and torch.equal(out["action"], out["pp_action"])


def test_demonstrations_are_pure_pursuit_driving_the_training_env():
    from tr_forest.training import factories as F

    cfg = F.compose_config("train_sac", ["perception.segmenter=gt", "env.map_seeds=[1]", "env.max_episode_s=2.0"])
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    try:
        data = collect_demonstrations(env, F.make_controller(cfg.controller, env), 30, seed=3)
        again = collect_demonstrations(env, F.make_controller(cfg.controller, env), 30, seed=3)
    finally:
        env.close()
    assert data.shape == (30,)  # 20-step episodes: one reset inside, the frames keep coming
    assert int(data["next", "done"].sum()) == 1
    assert torch.equal(data["sac_action"], data["pp_action"]) and torch.equal(data["action"], data["pp_action"])
    assert data["pp_action"][:, 0].max() > 0.5  # it drives
    assert torch.equal(data["next", "reward"], again["next", "reward"])  # seeded: a resume collects the same


def test_a_resume_reloads_the_runs_demonstrations_instead_of_driving_them(tmp_path, monkeypatch):
    """make_learner with the run's demonstrations.pt: the same transitions, no env driven; another recipe (a
    changed seed) drives them again."""
    import tr_forest.training.demonstrations as D
    from tr_forest.training import factories as F

    over = ["perception.segmenter=gt", "env.map_seeds=[1]", "env.max_episode_s=2.0", "demonstrations.frames=24",
            "policy.decision_period=1", "collector.init_random_frames=0"]
    cfg = F.compose_config("train_sac", over)
    env = F.make_env(*F.env_blocks(cfg))
    try:
        actor, _ = F.make_policy_parts(cfg, env)
        learner = F.make_learner(cfg, env, actor)
        assert F.save_demonstrations(learner, cfg, tmp_path) == tmp_path / F.DEMONSTRATIONS_FILE
        assert F.save_demonstrations(learner, cfg, tmp_path) is None  # written once

        def no_driving(*args, **kwargs):
            raise AssertionError("the demonstrations were driven again")

        monkeypatch.setattr(D, "collect_demonstrations", no_driving)
        again = F.make_learner(cfg, env, actor, tmp_path / F.DEMONSTRATIONS_FILE)
        first, second = learner.demonstrations.transitions, again.demonstrations.transitions
        assert len(second) == 24 and set(first.keys(True, True)) == set(second.keys(True, True))
        for key in first.keys(True, True):
            assert torch.equal(first[key], second[key]), key
        with pytest.raises(AssertionError, match="driven again"):
            F.make_learner(F.compose_config("train_sac", [*over, "seed=5"]), env, actor,
                           tmp_path / F.DEMONSTRATIONS_FILE)
    finally:
        env.close()
