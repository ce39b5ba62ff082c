"""The gymnasium face (tr_forest.gym_envs): both checkers, vector envs, RecordVideo, info contents."""

import warnings

import gymnasium
import numpy as np
import pytest

import tr_forest  # noqa: F401  (registers the ids, as documented)
from tr_forest.gym_envs import GYM_IDS, PERCEPTION_GYM_IDS

SHORT = {"map_seeds": [1, 2], "max_episode_s": 2.0}


def run_checkers(env):
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # advice only (unbounded odometry boxes, action units)
        check_env(env.unwrapped, skip_render_check=False)
        sb3_check_env(env.unwrapped, warn=True)


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_sensor_ids_pass_gymnasium_and_sb3_checkers(map_name):
    env = gymnasium.make(GYM_IDS[map_name], render_mode="rgb_array", **SHORT)
    run_checkers(env)
    obs, info = env.reset(seed=0)
    assert obs["pixels"].dtype == np.uint8 and obs["pixels"].shape == (120, 160, 3)
    assert all(v.dtype == np.float32 for k, v in obs.items() if k != "pixels")
    assert "trail_mask_gt" not in obs and "privileged" not in obs  # truth stays in info
    assert info["trail_mask_gt"].shape == (120, 160) and "pose" in info["privileged"]
    obs, reward, terminated, truncated, info = env.step(np.array([0.6, 0.0], np.float32))
    assert type(reward) is float and type(terminated) is bool and type(truncated) is bool
    assert set(info["reward_terms"]) == {"trail", "progress", "goal", "collision", "deviation"}
    assert env.render().shape == (120, 160, 3)
    env.close()


def test_perception_id_passes_checkers_and_carries_the_chain():
    env = gymnasium.make(PERCEPTION_GYM_IDS["C"], **SHORT)
    run_checkers(env)
    obs, info = env.reset(seed=1)
    assert obs.shape == env.observation_space.shape and obs.dtype == np.float32
    for key in ("trail_mask", "centerline", "centerline_valid", "trail_confidence", "privileged"):
        assert key in info
    env.close()


def test_string_id_with_module_prefix_needs_no_import():
    import subprocess
    import sys

    code = ("import gymnasium; e = gymnasium.make('tr_forest:tr_forest/MapA-v0', map_seeds=1); "
            "o, _ = e.reset(seed=0); print(o['pixels'].shape)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True)
    assert "(120, 160, 3)" in out.stdout


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_make_vec(mode):
    envs = gymnasium.make_vec(GYM_IDS["A"], num_envs=2, vectorization_mode=mode, **SHORT)
    obs, _ = envs.reset(seed=0)
    assert obs["pixels"].shape == (2, 120, 160, 3) and obs["lidar"].dtype == np.float32
    for _ in range(3):
        obs, reward, terminated, _, _ = envs.step(np.tile([0.6, 0.1], (2, 1)).astype(np.float32))
    assert reward.shape == (2,) and terminated.dtype == bool
    envs.close()


def test_record_video_camera_and_top_down(tmp_path):
    from gymnasium.wrappers import RecordVideo

    for view in ("camera", "top_down"):
        env = gymnasium.make(GYM_IDS["B"], render_mode="rgb_array", render_view=view, map_seeds=3, max_episode_s=1.0)
        env = RecordVideo(env, str(tmp_path / view), episode_trigger=lambda i: True, disable_logger=True)
        env.reset(seed=0)
        done = False
        while not done:
            _, _, terminated, truncated, _ = env.step(np.array([0.6, 0.0], np.float32))
            done = terminated or truncated
        frame = env.render()
        assert frame.dtype == np.uint8 and frame.ndim == 3
        env.close()
        assert list((tmp_path / view).glob("*.mp4")), view


@pytest.mark.slow
def test_sb3_multi_input_policy_learns_on_the_sensor_id():
    """The issue's first try: PPO("MultiInputPolicy", gymnasium.make("tr_forest/MapA-v0")) (no nested spaces)."""
    from stable_baselines3 import PPO

    env = gymnasium.make(GYM_IDS["A"], **SHORT)
    model = PPO("MultiInputPolicy", env, n_steps=8, batch_size=8, n_epochs=1, device="cpu", seed=0)
    model.learn(total_timesteps=8)
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
    env.close()


def test_envs_package_does_not_import_perception_or_gymnasium_registration():
    import ast
    from pathlib import Path

    for path in (Path(__file__).resolve().parents[1] / "tr_forest/envs").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                names = [node.module or ""] if isinstance(node, ast.ImportFrom) else [a.name for a in node.names]
                for name in names:
                    assert not name.startswith(("tr_forest.transforms", "tr_forest.segmenters", "tr_forest.gym_envs",
                                                "gymnasium")), f"{path.name} imports {name}"


def test_unknown_keyword_is_refused_naming_the_accepted_ones():
    with pytest.raises(TypeError) as err:
        gymnasium.make(PERCEPTION_GYM_IDS["A"], perceptoin_cfg={"segmenter": "hsv"}, **SHORT)
    msg = str(err.value)
    assert msg.startswith("unknown keyword argument perceptoin_cfg; accepted: map, perception, render_mode, "
                          "render_view, reward_kwargs, perception_cfg, action_out_of_range and ForestTrailEnv's "
                          "map_seeds, map_weights, seed_mode, map_overrides, ")
    assert "max_episode_s" in msg and "self" not in msg


def test_perception_options_in_perception_are_refused():
    """The documented keyword is perception_cfg; a dict in ``perception`` once ran ground truth silently."""
    with pytest.raises(TypeError, match=r"perception must be True or False .*got \{'segmenter': 'hsv'\}; the "
                                         r"perception chain's options go in perception_cfg"):
        gymnasium.make(PERCEPTION_GYM_IDS["A"], perception={"segmenter": "hsv"}, **SHORT)
    with pytest.raises(ValueError, match="perception_cfg is for the perception ids"):
        gymnasium.make(GYM_IDS["A"], perception_cfg={"segmenter": "hsv"}, **SHORT)


def test_perception_cfg_picks_the_segmenter_and_the_fork_keys_reach_info():
    from tr_forest.gym_envs import FORK_INFO_KEYS
    from tr_forest.segmenters import HSVSegmenter
    from tr_forest.transforms.fork import FORK_KEYS

    assert FORK_INFO_KEYS == FORK_KEYS
    env = gymnasium.make(PERCEPTION_GYM_IDS["C"], perception_cfg={"segmenter": "hsv", "fork": {}}, **SHORT)
    chain = env.unwrapped._env.transform
    assert any(isinstance(getattr(t, "segmenter", None), HSVSegmenter) for t in chain)
    _, info = env.reset(seed=1)
    _, _, _, _, info = env.step(np.array([0.5, 0.0], np.float32))
    n_slots = info["centerline_branches_valid"].shape[0]
    assert set(FORK_KEYS) <= set(info)
    assert info["fork_choice"].shape == (1,) and -1 <= int(info["fork_choice"][0]) < n_slots
    assert info["fork_scores"].shape == (n_slots,)
    assert info["fork_num_candidates"].dtype == np.int64 and info["fork_dead_end"].dtype == np.bool_
    assert "centerline_chosen_branch" not in info
    env.close()
    env = gymnasium.make(PERCEPTION_GYM_IDS["C"], **SHORT)  # default: the recipes' chain, ground truth, fork rule
    base = env.unwrapped.base_env
    assert np.allclose(np.rad2deg(base.sim.lidar_sensor.beams_rad), [0, -4, -8, -15])  # the recipes' env block
    _, info = env.reset(seed=1)
    assert set(FORK_KEYS) <= set(info) and "trail_visible" in info
    env.close()
    env = gymnasium.make(PERCEPTION_GYM_IDS["C"], perception_cfg={"segmenter": "gt", "fork": None}, **SHORT)
    _, info = env.reset(seed=1)
    assert not set(FORK_KEYS) & set(info)  # fork: null leaves ForkChoice out
    env.close()
