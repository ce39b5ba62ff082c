"""Bad input is refused at construction / config time, with a message naming the parameter, the value and what
is allowed (tr_forest.validation); misuse of a built env (step before reset, step after done) raises clearly."""

import math
from pathlib import Path

import pytest
import torch

from tr_forest import validation as V
from tr_forest.envs import ForestTrailEnv
from tr_forest.trail.camera import CameraModel
from tr_forest.training.factories import validate_run_config

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]

# (constructor keyword arguments, regex the ValueError must match: parameter name, and the value or the rule)
BAD_ENV_ARGS = [
    ({"map_seeds": "12"}, r"map_seeds must be a non-negative int or a non-empty list.*got '12'"),
    ({"map_seeds": True}, r"map_seeds must be .*got True"),
    ({"map_seeds": 1.7}, r"map_seeds must be .*got 1\.7"),
    ({"map_seeds": "x"}, r"map_seeds must be .*got 'x'"),
    ({"map_seeds": [1, "2"]}, r"map_seeds must be .*got \[1, '2'\]"),
    ({"map_seeds": []}, r"map_seeds must be .*got \[\]"),
    ({"map_seeds": [-1]}, r"map_seeds must be .*got \[-1\]"),
    ({"seed_mode": "shuffle"}, r"seed_mode must be one of 'random', 'cycle', got 'shuffle'"),
    ({"control_hz": float("nan")}, r"control_hz must be a finite number > 0.0, got nan"),
    ({"control_hz": "10"}, r"control_hz must be a finite number > 0.0, got '10'"),
    ({"max_episode_s": float("inf")}, r"max_episode_s must be a finite number > 0.0, got inf"),
    ({"max_episode_s": 0.01}, r"max_episode_s must give at least one control step .*got 0\.01"),
    ({"max_episode_s": 0}, r"max_episode_s must be a finite number > 0.0, got 0"),
    ({"camera": CameraModel}, r"camera must be a CameraModel"),
    ({"camera": {"width_px": 160.5}}, r"width_px must be an int in \[16, 1920\], got 160\.5"),
    ({"camera_period": 1.0}, r"camera_period must be an int >= 1, got 1\.0"),
    ({"odom_scale_std": -1}, r"odom_scale_std must be a finite number in \[0.0, 0.333+\), got -1"),
    ({"gyro_bias_std_dps": float("nan")}, r"gyro_bias_std_dps must be .*got nan"),
    ({"shadow_probability": 5}, r"shadow_probability must be a finite number in \[0.0, 1.0\], got 5"),
    ({"stuck_progress_m": -1}, r"stuck_progress_m must be a finite number >= 0.0, got -1"),
    ({"stuck_time_s": -2}, r"stuck_time_s must be .*> 0.0, got -2"),
    ({"goal_radius_m": "1"}, r"goal_radius_m must be .*got '1'"),
    ({"off_trail_limit_m": True}, r"off_trail_limit_m must be .*got True"),
    ({"start_noise": "no"}, r"start_noise must be a bool .*got 'no'"),
    ({"lidar_rays": 72.5}, r"lidar_rays must be an int in \[4, 2048\], got 72\.5"),
    ({"v_limits_mps": "fast"}, r"v_limits_mps must be a pair of finite numbers"),
    ({"v_limits_mps": (0.0, float("nan"))}, r"v_limits_mps must be a pair of finite numbers"),
    ({"omega_limit_rps": float("nan")}, r"omega_limit_rps must be .*got nan"),
    ({"action_out_of_range": "wrap"}, r"action_out_of_range must be one of 'raise', 'clip', got 'wrap'"),
    ({"map_overrides": [("goal_distance_m", 3)]}, r"map_overrides must be a dict"),
]


@pytest.mark.parametrize(("kwargs", "match"), BAD_ENV_ARGS, ids=[next(iter(k)) + "=" + repr(next(iter(k.values())))
                                                                 for k, _ in BAD_ENV_ARGS])
def test_bad_env_argument_is_refused_at_construction(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ForestTrailEnv(map="A", **kwargs)


def test_camera_model_checks_its_fields():
    with pytest.raises(ValueError, match=r"width_px must be an int in \[16, 1920\], got 160\.5"):
        CameraModel(width_px=160.5)
    with pytest.raises(ValueError, match=r"fov_deg must be a finite number, got nan"):
        CameraModel(fov_deg=float("nan"))


@pytest.fixture(scope="module")
def env():
    e = ForestTrailEnv(map="A", map_seeds=1, start_noise=False, max_episode_s=0.3)
    yield e
    e.close()


BAD_ACTIONS = [
    (torch.tensor([True, False]), r"action must be a float tensor"),
    (torch.tensor([1, 0]), r"action must be a float tensor"),
    (torch.zeros(1, 2), r"action must have shape \(2,\) .*got \(1, 2\)"),
    (torch.zeros(2, 1), r"action must have shape \(2,\) .*got \(2, 1\)"),
    (torch.zeros(3), r"action must have shape \(2,\) .*got \(3,\)"),
    (torch.tensor([float("nan"), 0.0]), r"action must be finite"),
    (torch.tensor([5.0, 0.0]), r"outside action_spec"),
]


@pytest.mark.parametrize(("action", "match"), BAD_ACTIONS, ids=[m.split()[1] + str(i) for i, (_, m) in
                                                                 enumerate(BAD_ACTIONS)])
def test_bad_action_is_refused(env, action, match):
    td = env.reset()
    td.set("action", action)
    with pytest.raises(ValueError, match=match):
        env._step(td)  # the env's own check (EnvBase.step may refuse a bad shape even earlier)


def test_step_before_reset_and_after_done_raise_clearly():
    e = ForestTrailEnv(map="A", map_seeds=1, start_noise=False, max_episode_s=0.2)
    td = e.fake_tensordict()
    td["action"] = torch.tensor([0.5, 0.0])
    with pytest.raises(RuntimeError, match=r"step\(\) before any reset\(\)"):
        e.step(td)
    td = e.reset()
    for _ in range(2):  # max_episode_s=0.2 at 10 Hz: done after the second step
        td["action"] = torch.tensor([0.5, 0.0])
        td = e.step(td)["next"]
    assert td["done"].item() and td["truncated"].item()
    td["action"] = torch.tensor([0.5, 0.0])
    with pytest.raises(RuntimeError, match=r"after the episode ended \(done=True, status 'time_limit'\)"):
        e.step(td)
    td = e.reset()  # a reset makes it usable again
    td["action"] = torch.tensor([0.5, 0.0])
    e.step(td)
    e.close()


def test_clipped_action_is_what_the_tensordict_records():
    from torchrl.envs import InitTracker, TransformedEnv

    e = TransformedEnv(ForestTrailEnv(map="A", map_seeds=1, action_out_of_range="clip"), InitTracker())
    td = e.reset()
    td["action"] = torch.tensor([5.0, -9.0])
    out = e.step(td)
    assert out["action"].tolist() == pytest.approx([1.2, -2.0])
    rollout = e.rollout(3, lambda td: td.set("action", torch.tensor([-4.0, 3.0])))
    assert torch.allclose(rollout["action"], torch.tensor([[-0.3, 2.0]] * 3))
    e.close()


def test_nan_segmenter_confidence_becomes_zero():
    from tr_forest.transforms.segmentation import TrailSegmentation

    class NaNSegmenter:
        input_key = "pixels"

        def __call__(self, x):
            return torch.zeros(x.shape[:-1], dtype=torch.bool), torch.full((*x.shape[:-3], 1), float("nan"))

    seg = TrailSegmentation(NaNSegmenter())
    _, conf = seg._segment(torch.zeros(2, 8, 8, 3, dtype=torch.uint8))
    assert conf.tolist() == [[0.0], [0.0]]


def train_cfg(*overrides):
    from tr_forest.training.factories import compose_config

    cfg = compose_config("train_sac")  # with its config groups (policy, controller, collector)
    cfg.merge_with_dotlist(list(overrides))
    return cfg


BAD_RUN_CONFIG = [
    ("collector.total_frames=abc", r"collector.total_frames must be an int >= 1, got 'abc'"),
    ("collector.total_frames=-1", r"collector.total_frames must be an int >= 1, got -1"),
    ("collector.frames_per_batch=0", r"collector.frames_per_batch must be an int >= 1, got 0"),
    ("collector.frames_per_batch=1.5", r"collector.frames_per_batch must be an int >= 1, got 1\.5"),
    ("collector.num_workers=0", r"collector.num_workers must be an int >= 1, got 0"),
    ("optim.actor_delay_frames=-5", r"optim.actor_delay_frames must be an int >= 0, got -5"),
    ("optim.utd_ratio=nan", r"optim.utd_ratio must be a finite number > 0.0, got '?nan"),
    ("optim.batch_size=0", r"optim.batch_size must be an int >= 1, got 0"),
    ("replay_buffer.size=0", r"replay_buffer.size must be an int >= 1, got 0"),
    ("checkpoint.every_frames=0", r"checkpoint.every_frames must be an int >= 1, got 0"),
    ("checkpoint.resume=maybe", r"checkpoint.resume must be a bool .*got 'maybe'"),
    ("logger.eval_every_frames=0", r"logger.eval_every_frames must be an int >= 1, got 0"),
]


@pytest.mark.parametrize(("override", "match"), BAD_RUN_CONFIG, ids=[o for o, _ in BAD_RUN_CONFIG])
def test_bad_run_config_is_refused_before_anything_is_built(override, match):
    with pytest.raises(ValueError, match=match):
        validate_run_config(train_cfg(override))


def test_default_run_config_passes():
    validate_run_config(train_cfg())


def test_validation_helpers_do_not_coerce():
    assert V.check_seeds("s", 3) == [3] and V.check_seeds("s", range(2)) == [0, 1] and V.check_seeds("s", None) is None
    assert V.check_float("x", 2) == 2.0 and math.isinf(V.check_float("x", float("inf"), finite=False))
    for bad in (True, 3.0, "3", None):
        with pytest.raises(ValueError, match="n must be an int"):
            V.check_int("n", bad)
    with pytest.raises(ValueError, match=r"p must be a finite number in \(0, 1\], got 0"):
        V.check_float("p", 0, 0, 1, low_open=True)


def test_controller_checks_and_parameter_dataclass_overrides():
    import dataclasses

    V.check_positive(a=1, b=0.5)
    with pytest.raises(V.ConfigError, match=r"^b must be a finite number > 0, got nan$"):
        V.check_positive(a=1, b=float("nan"))
    V.check_fallback("creep", 0.2, 1.2)
    with pytest.raises(V.ConfigError, match=r"creep_speed_mps must be in \[0, max_linear_speed_mps\], got 2"):
        V.check_fallback("creep", 2, 1.2)
    with pytest.raises(V.ConfigError, match=r"invalid_behavior must be one of \('stop', "):
        V.check_fallback("fly", 0.2, 1.2)

    @dataclasses.dataclass(frozen=True)
    class Params:
        gain: float = 1.0
        steps: int = 2
        on: bool = False
        cap: float | None = None

        def __post_init__(self):
            V.check_positive(gain=self.gain)
            V.canonical_fields(self)

    built = V.with_overrides(Params, None, {"gain": 2, "cap": 1}, "Thing")
    assert built == Params(2.0, 2, False, 1.0) and isinstance(built.gain, float) and isinstance(built.cap, float)
    assert V.with_overrides(Params, built, {}, "Thing") is built
    assert V.with_overrides(Params, built, {"on": True}, "Thing") == Params(2.0, 2, True, 1.0)
    with pytest.raises(V.ConfigError, match=r"^gian is not a parameter of Thing \(allowed: gain, steps, on, cap\)$"):
        V.with_overrides(Params, None, {"gian": 2}, "Thing")
    with pytest.raises(V.ConfigError, match="gain must be a finite number > 0, got 0"):
        V.with_overrides(Params, built, {"gain": 0}, "Thing")
    with pytest.raises(V.ConfigError, match="params must be a Params or None"):
        V.with_overrides(Params, {"gain": 2}, {}, "Thing")


def test_interval_and_list_checks_name_the_parameter_and_what_is_allowed():
    from tr_forest import validation as V

    assert V.check_interval("r", (0.3, 0.6), 0, 5, low_open=True) == (0.3, 0.6)
    assert V.check_interval("r", None, allow_none=True) is None
    for bad in ((0.6, 0.3), (0, 1), (1, 6), "ab", (1,), (True, 1.0)):
        with pytest.raises(ValueError, match=r"r must be a pair \[low, high\] of finite numbers with low <= high, "
                                             r"both in \(0, 5\], got"):
            V.check_interval("r", bad, 0, 5, low_open=True)
    assert V.check_float_list("w", (1, 0.2), 0, 1) == [1.0, 0.2]
    for bad in ([], [1.5], "1", [float("nan")], None):
        with pytest.raises(ValueError, match=r"w must be a non-empty list of finite numbers in \[0, 1\], got"):
            V.check_float_list("w", bad, 0, 1)
    assert V.check_int_list("hidden", [256, 256], low=1) == [256, 256]
    for bad in ([], [0], [2.0], [True], 3):
        with pytest.raises(ValueError, match=r"hidden must be a non-empty list of ints >= 1, got"):
            V.check_int_list("hidden", bad, low=1)


# ------------------------------------------------------------------ errors name the dotted key; recipes print one line
def test_config_block_names_the_dotted_key():
    q = V.qualify_message
    assert q("mode must be one of 'static', got 'x'", "blend") == "blend.mode must be one of 'static', got 'x'"
    cfg = {"perception": {"centerline": {"max_range_m": -1.0}}, "reward": {"w_trail": "x"}}
    assert q("max_range_m must be > 0, got -1.0", "", cfg) == "perception.centerline.max_range_m must be > 0, got -1.0"
    assert q("w_trail must be >= 0", "", cfg) == "reward.w_trail must be >= 0"
    assert q("perception.fork must be a block", "", cfg) == "perception.fork must be a block"  # already dotted
    assert q("something odd happened", "blend") == "blend: something odd happened"
    assert q("ActionBlend.__init__() got an unexpected keyword argument 'mde'", "blend", {"mde": 1}) == (
        "blend.mde is not an option there (ActionBlend.__init__() got an unexpected keyword argument 'mde')")


def test_config_block_turns_value_errors_into_config_errors_and_leaves_other_type_errors():
    expected = r"^blend\.lambda_static must be a finite number in \[0.0, 1.0\], got 2.0$"
    with pytest.raises(V.ConfigError, match=expected), V.config_block("blend"):
        V.check_probability("lambda_static", 2)
    with pytest.raises(TypeError, match="^unsupported operand") as err, V.config_block("blend"):
        _ = 1 + "a"
    assert not isinstance(err.value, V.ConfigError)  # a bug keeps its own type and traceback


def test_factories_name_the_key_the_user_typed():
    from tr_forest.training import factories as F

    with pytest.raises(V.ConfigError, match=r"^blend\.mode must be one of 'static', 'confidence', 'curvature', "
                                            r"got 'sideways'$"):
        F.make_blend({"mode": "sideways"})
    with pytest.raises(V.ConfigError, match=r"^env\.max_episode_s must be a finite number > 0\.0, got -1"):
        F.make_env({"map": "A", "max_episode_s": -1}, {"segmenter": "gt"})
    with pytest.raises(V.ConfigError, match=r"^perception\.centerline\.max_range_m must be a finite number > 0\.0"):
        F.make_env({"map": "A"}, {"segmenter": "gt", "centerline": {"max_range_m": -1.0}})
    with pytest.raises(V.ConfigError, match=r"^perception\.hsv\.foo is not an option there \(HSVSegmenter"):
        F.make_segmenter({"segmenter": "hsv", "hsv": {"foo": 1}})


def test_exit_on_config_error_prints_one_line_and_exits_2(capsys, monkeypatch):
    @V.exit_on_config_error
    def main(value):
        V.check_int("collector.total_frames", value, low=1)
        return "ran"

    assert main(5) == "ran" and main.__name__ == "main"
    monkeypatch.delenv(V.TRACEBACK_ENV, raising=False)
    with pytest.raises(SystemExit) as exit_info:
        main(0)
    assert exit_info.value.code == 2
    assert capsys.readouterr().err == "error: collector.total_frames must be an int >= 1, got 0\n"
    monkeypatch.setenv(V.TRACEBACK_ENV, "1")
    with pytest.raises(V.ConfigError):
        main(0)


@pytest.mark.parametrize(("override", "message"), [
    ("blend.mode=sideways", ("error: row pure_pursuit cannot be built: blend.mode must be one of 'static', "
                             "'confidence', 'curvature', got 'sideways'")),
    ("evaluate.episodes=0", "error: evaluate.episodes must be an int >= 1, got 0"),
])
def test_a_recipe_refuses_a_bad_override_in_one_line(override, message, tmp_path):
    import os
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
    env.pop(V.TRACEBACK_ENV, None)
    cmd = [sys.executable, "recipes/evaluate.py", override, "evaluate.rows=[pure_pursuit]", "evaluate.maps=[A]",
           "evaluate.episodes=1" if "episodes" not in override else "evaluate.workers=1",
           f"evaluate.out_dir={tmp_path / 'eval'}", f"hydra.run.dir={tmp_path / 'hydra'}"]
    res = subprocess.run(cmd, check=False, capture_output=True, text=True, cwd=ROOT, env=env, timeout=170)
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines() == [message]
    assert "Traceback" not in res.stdout and not (tmp_path / "eval").exists()
