"""ControlLoop: one env step is one SAC decision of ``decision_period`` control ticks; Pure Pursuit runs on every
tick with SAC's decision held as a residual, rewards add up, a done ends the decision, period 1 changes nothing;
and the recipes wire it for SAC only."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.envs import StepCounter
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.modules import ControlLoop, decision_period_of
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError

SHORT = ["perception.segmenter=gt", "env.map_seeds=[1]", "env.max_episode_s=2.0", "env.start_noise=false"]


def setup_module():
    torch.set_num_threads(1)


def recipe(*overrides):
    return F.compose_config("train_sac", [*SHORT, *overrides])


def env_with_loop(cfg, period=None, hold="residual"):
    """The recipes' env (period 1, no loop), with a ControlLoop of ``period`` ticks appended when given."""
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    if period is not None:
        controller = F.make_controller(cfg.controller, env)
        env.append_transform(ControlLoop(controller, F.make_blend(cfg.blend, controller), period, hold=hold))
    return env


def chain(cfg, env, sac_offset=(0.3, -0.4)):
    """A stand-in of the policy chain: Pure Pursuit's command, a SAC command ``sac_offset`` off it, the blend."""
    offset = torch.tensor(sac_offset)
    sac = TensorDictModule(lambda pp: pp + offset, in_keys=["pp_action"], out_keys=["sac_action"])
    controller = F.make_controller(cfg.controller, env)
    return TensorDictSequential(controller, sac, F.make_blend(cfg.blend, controller))


def decision(cfg, env, td):
    return chain(cfg, env)(td)


def test_one_decision_is_two_ticks_with_a_fresh_pure_pursuit_command_and_their_rewards_summed():
    cfg = recipe()
    loop, ticks = env_with_loop(cfg, 2), env_with_loop(cfg)
    try:
        loop.set_seed(0)
        ticks.set_seed(0)
        td = decision(cfg, loop, loop.reset())
        out = loop.step(td.clone())["next"]
        # the same decision, tick by tick: tick 0 the chain's action, tick 1 Pure Pursuit on tick 1's observation
        # plus the residual sac_action - pp_action of tick 0, blended with tick 1's confidence
        t0 = decision(cfg, ticks, ticks.reset())
        assert torch.equal(t0["action"], td["action"])
        residual = t0["sac_action"] - t0["pp_action"]
        n0 = ticks.step(t0)["next"]
        t1 = n0.exclude("reward").clone()
        F.make_controller(cfg.controller, ticks)(t1)
        t1["sac_action"] = t1["pp_action"] + residual
        F.make_blend(cfg.blend, F.make_controller(cfg.controller, ticks))(t1)
        n1 = ticks.step(t1)["next"]
        assert loop.base_env._step_count == 2 and out["step_count"].item() == 2  # two ticks of the sim
        assert torch.equal(out["reward"], n0["reward"] + n1["reward"])
        for key in ("trail", "progress", "deviation"):
            assert torch.equal(out["reward_terms", key], n0["reward_terms", key] + n1["reward_terms", key])
        assert torch.equal(out["episode_reward"], n1["episode_reward"])
        for key in ("observation", "odom", "lidar", "centerline", ("privileged", "pose")):
            assert torch.equal(out[key], n1[key]), key  # the last tick's observation
        # the trail moved in the robot frame between the ticks: Pure Pursuit's tick-1 command is a new one, and
        # the action executed on tick 1 is not tick 0's
        assert not torch.equal(n0["centerline"], t0["centerline"])
        assert (t1["pp_action"] - t0["pp_action"]).abs().max() > 1e-3
        assert (t1["action"] - t0["action"]).abs().max() > 1e-3
    finally:
        loop.close()
        ticks.close()


def test_holding_the_action_instead_drives_elsewhere():
    cfg = recipe()
    runs = {}
    for hold in ("residual", "action"):
        env = env_with_loop(cfg, 4, hold=hold)
        try:
            env.set_seed(0)
            td = decision(cfg, env, env.reset())
            runs[hold] = env.step(td)["next"]["odom"]
        finally:
            env.close()
    assert not torch.allclose(runs["residual"], runs["action"], atol=1e-4)


def test_a_done_ends_the_decision_early():
    cfg = recipe("env.max_episode_s=0.3")  # truncated after 3 ticks: on tick 0 of the second decision
    env = env_with_loop(cfg, 2)
    try:
        env.set_seed(0)
        td = env.rollout(5, chain(cfg, env), break_when_any_done=True)
    finally:
        env.close()
    assert td["next", "step_count"].flatten().tolist() == [2, 3]
    assert td["next", "truncated"].flatten().tolist() == [False, True]
    assert env.base_env._step_count == 3


def test_decision_period_1_is_the_env_without_the_transform():
    cfg = recipe()
    rollouts = []
    policy = None
    for period in (None, 1):
        env = env_with_loop(cfg, period)
        try:
            if policy is None:
                torch.manual_seed(0)
                _, policy = F.make_policy_parts(cfg, env)
                policy(env.fake_tensordict())
            env.set_seed(0)
            with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
                rollouts.append(env.rollout(6, policy))
        finally:
            env.close()
    a, b = rollouts
    assert a.shape == b.shape == (6,)
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key


def test_bad_values_are_refused_naming_the_parameter():
    pp = F.make_controller({"name": "pure_pursuit"}, None)
    for bad in (0, -1, 1.5, 2.0, "2", True):
        with pytest.raises(ValueError, match=r"^decision_period must be an int >= 1, got "):
            ControlLoop(pp, decision_period=bad)
    with pytest.raises(ValueError, match="hold"):
        ControlLoop(pp, hold="both")
    with pytest.raises(ValueError, match="pp_action"):
        ControlLoop(F.make_blend({}))
    with pytest.raises(ConfigError, match=r"^policy\.decision_period must be an int >= 1, got 0"):
        F.env_blocks(recipe("policy.decision_period=0"))
    with pytest.raises(ConfigError, match=r"^policy\.decision_hold must be one of"):
        F.env_blocks(recipe("policy.decision_hold=both"))
    with pytest.raises(ConfigError, match=r"^env\.camera_period=3 with policy\.camera_at_decisions=true"):
        F.env_blocks(recipe("env.camera_period=3"))
    with pytest.raises(RuntimeError, match="stored data"):
        ControlLoop(pp)(TensorDict({}, []))


def test_it_must_be_the_last_transform():
    cfg = recipe()
    env = env_with_loop(cfg, 2)
    env.append_transform(StepCounter(step_count_key="decisions"))
    try:
        env.set_seed(0)
        with pytest.raises(RuntimeError, match="last transform"):
            env.step(decision(cfg, env, env.reset()))
    finally:
        env.close()


def test_the_recipes_decide_at_5_hz_with_sac_and_every_tick_without():
    cfg = recipe()
    assert cfg.policy.decision_period == ControlLoop.__init__.__defaults__[1] == 2  # the class default, restated
    env_cfg, _, _, loop, _ = F.env_blocks(cfg)
    assert loop["decision_period"] == 2 and env_cfg["camera_period"] == 2  # the camera at the decisions
    assert F.env_blocks(recipe("policy.camera_at_decisions=false"))[0]["camera_period"] == 1
    assert F.env_blocks(recipe("policy.decision_period=1"))[3] is None
    assert loop["decision_hold"] == "residual" and ControlLoop.__init__.__defaults__[2] == "residual"
    for no_sac in (["policy=rule_based"], ["policy=oracle"], ["blend.mode=static", "blend.lambda_static=0.0"]):
        env_cfg, _, _, loop, _ = F.env_blocks(recipe(*no_sac))
        assert loop is None and env_cfg["camera_period"] == 1, no_sac
    env = F.make_env(*F.env_blocks(cfg))
    try:
        assert isinstance(env.transform[-1], ControlLoop) and decision_period_of(env) == 2
        assert env.transform[-1].hold == "residual"
        assert F.make_control_loop(F.env_blocks(recipe("policy.decision_hold=action"))[3], env).hold == "action"
        assert env.base_env.camera_period == 2
        env.set_seed(0)
        td = env.rollout(3, chain(cfg, env))
        assert td["next", "camera_fresh"].all()  # every observation a decision reads was rendered for it
        assert td["next", "step_count"].flatten().tolist() == [2, 4, 6]
    finally:
        env.close()


def test_an_episode_record_counts_control_ticks():
    from tr_forest.evaluation.episodes import row_of_tick, run_episode

    cfg = recipe("env.max_episode_s=1.5")
    env = F.make_env(*F.env_blocks(cfg))
    try:
        env.set_seed(0)
        record, td = run_episode(env, chain(cfg, env))
    finally:
        env.close()
    assert record.steps == 15 and td.shape == (8,) and record.duration_s == pytest.approx(1.5)
    assert record.trajectory.shape == (8, 2)
    assert [row_of_tick(td, tick) for tick in (1, 2, 3, 4, 15)] == [0, 0, 1, 1, 7]


def test_a_decision_at_the_action_bounds_stays_within_them():
    """SAC alone (static lambda 1) commanding the bounds: on the ticks after the first, the bound plus Pure
    Pursuit's change would leave them (the env refuses such an action: env.action_out_of_range=raise)."""
    # no shield: its arc check would slow the command off the bound (tests/test_shield.py checks the shield)
    cfg = recipe("blend.mode=static", "blend.lambda_static=1.0", "blend.shield=false")
    env = env_with_loop(cfg, 2)
    high = env.action_spec.space.high
    at_bound = TensorDictModule(lambda pp: pp * 0 + high,
                                in_keys=["pp_action"], out_keys=["sac_action"])
    controller = F.make_controller(cfg.controller, env)
    policy = TensorDictSequential(controller, at_bound, F.make_blend(cfg.blend, controller))
    try:
        env.set_seed(0)
        td = env.rollout(8, policy)
    finally:
        env.close()
    assert td.shape == (8,) and env.base_env._step_count == 16
    assert torch.equal(td["action"], high.expand(8, 2))
