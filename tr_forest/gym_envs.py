"""The gymnasium face of tr-forest: standard spaces that gymnasium's and Stable-Baselines3's checkers accept.

``import tr_forest`` registers two families of ids (``gymnasium.make("tr_forest:tr_forest/MapA-v0")`` works
with no import of ours: gymnasium imports the module named before the colon):

| id | observation |
|---|---|
| ``tr_forest/MapA-v0``, ``MapB``, ``MapC`` | ``Dict``: ``pixels`` uint8 (H, W, 3) and float32 vectors ``lidar`` (N,), ``odom`` (3,), ``imu`` (3,), ``velocity`` (2,), ``goal_rel`` (2,), ``camera_fresh`` (1,) (1.0 when the frame was rendered at this tick) |
| ``tr_forest/MapA-Perception-v0``, ... | ``Box`` float32 (33,): the paper's state from the perception chain (segmentation → centerline → carry-over → features), no images |

Both: action ``Box`` float32 (2,) = (v m/s, omega rad/s) within ``ForestTrailEnv``'s limits (out-of-range actions
are clipped, the gymnasium convention; ``action_out_of_range="raise"`` restores the TorchRL env's check); the
reward is the paper's five-term reward (`tr_forest.transforms.TrailReward`, from the simulator's truth unless
``reward_kwargs={"source": "perception"}``), a Python float; ``terminated`` (goal, stuck, off trail, flipped) and
``truncated`` (time limit) are bools. ``info`` holds what a policy must not see: ``privileged`` (the truth of
``docs/KEYS.md``), ``reward_terms``, ``trail_mask_gt``, ``status`` (a name), ``map_seed``, and ``is_success``
(goal reached with no collision; SB3 reads this key) at the end of an episode; the perception family adds
``trail_mask``, ``trail_confidence``, ``centerline``, ``centerline_valid``, ``centerline_branches``,
``centerline_branches_valid``, ``trail_visible`` and, when ``perception_cfg`` has a ``fork`` block (``ForkChoice``
in the chain), the fork keys ``fork_choice``, ``fork_scores``, ``fork_num_candidates``, ``fork_dead_end``,
``fork_turn_back`` and ``fork_known`` (``docs/KEYS.md``).

``render_mode="rgb_array"``: ``render()`` returns the camera frame, or with ``render_view="top_down"`` a top-down
map with the robot's path (``tr_forest.reporting.viz.TopDownRenderer``), so ``gymnasium.wrappers.RecordVideo`` works.
``gymnasium.make_vec(id, num_envs, vectorization_mode="sync" | "async")`` works (one pybullet client per env).

Keyword arguments of ``gymnasium.make`` (all optional): ``render_mode``, ``render_view``, ``reward_kwargs``,
``action_out_of_range``, for the perception family ``perception_cfg`` (the ``perception`` block of
``configs/train_sac.yaml`` as a dict, default: that block with ground-truth segmentation, so the fork rule and
the carry-over's trail memory are on as in the recipes; ``{"segmenter": "hsv", "fork": {}}`` for colour thresholds
and the fork rule), and the keyword arguments of ``ForestTrailEnv`` (``map_seeds``, ``max_episode_s``, ...).
What is not given comes from the recipes' config: its ``env`` block (three LiDAR beams, the ground clearance)
and its ``reward`` block (``tr_forest.training.factories.recipe_blocks``). Any other keyword is refused with a
``TypeError`` that lists the accepted ones, so a misspelt option never runs silently with the defaults.

    gymnasium.make("tr_forest/MapC-Perception-v0", perception_cfg={"segmenter": "hsv", "fork": {}}, map_seeds=3)
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

MAPS = ("A", "B", "C")
GYM_IDS = {m: f"tr_forest/Map{m}-v0" for m in MAPS}
PERCEPTION_GYM_IDS = {m: f"tr_forest/Map{m}-Perception-v0" for m in MAPS}
VECTOR_KEYS = ("lidar", "odom", "imu", "velocity", "goal_rel")
RENDER_VIEWS = ("camera", "top_down")
# Keys of the perception chain copied into ``info`` when the chain writes them: the fork keys
# (tr_forest.transforms.fork.FORK_KEYS, spelt out so that ``import tr_forest`` stays free of torch) only with a
# ``fork`` block in ``perception_cfg``.
FORK_INFO_KEYS = ("fork_choice", "fork_scores", "fork_num_candidates", "fork_dead_end", "fork_turn_back",
                  "fork_known")
PERCEPTION_INFO_KEYS = ("trail_mask", "trail_confidence", "centerline", "centerline_valid", "centerline_branches",
                        "centerline_branches_valid", "trail_visible", *FORK_INFO_KEYS)
# ForestGymEnv's own keyword arguments; every other one must be a ForestTrailEnv argument
GYM_KWARGS = ("map", "perception", "render_mode", "render_view", "reward_kwargs", "perception_cfg",
              "action_out_of_range")


def _np(x):
    a = x.detach().cpu().numpy()
    return a.copy()


def _td_to_dict(td) -> dict:
    return {k: (_td_to_dict(v) if hasattr(v, "keys") else _np(v)) for k, v in td.items()}


class ForestGymEnv(gymnasium.Env):
    """A gymnasium ``Env`` over ``ForestTrailEnv`` (and, with ``perception=True``, the perception chain).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``map`` | "A" | - | "A", "B" or "C" (or a ``MapSpec``). |
    | ``perception`` | False | - | False: the sensor dict observation; True: the perception chain's ``observation`` vector (a bool: the chain's options go in ``perception_cfg``). |
    | ``render_mode`` | None | - | None or "rgb_array". |
    | ``render_view`` | "camera" | - | "camera" (the robot's camera) or "top_down" (map with the robot's path). |
    | ``reward_kwargs`` | None | - | ``TrailReward`` keyword arguments (weights ``w_*``, ``source``, ...). |
    | ``perception_cfg`` | None | - | the ``perception`` config block for the perception family (segmenter "gt", "hsv" or "maskrcnn" and the options of each; a ``fork`` block adds ``ForkChoice``), as in ``configs/train_sac.yaml``; None: the recipes' block with ``segmenter: gt`` (fork rule and trail memory on). Refused on the sensor family, which has no chain. |
    | ``action_out_of_range`` | "clip" | - | "clip" (default here) or "raise". |
    | ``**env_kwargs`` | - | - | ``ForestTrailEnv`` keyword arguments; any other name raises ``TypeError`` listing the accepted ones. |
    """

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, map="A", *, perception: bool = False, render_mode: str | None = None,
                 render_view: str = "camera", reward_kwargs: Mapping | None = None,
                 perception_cfg: Mapping | None = None, action_out_of_range: str = "clip", **env_kwargs):
        import torch
        from torchrl.envs import Compose, InitTracker, TransformedEnv

        from tr_forest.envs.forest_env import ForestTrailEnv

        _check_kwargs(env_kwargs, ForestTrailEnv)
        if not isinstance(perception, bool):
            raise TypeError(f"perception must be True or False (which family of ids), got {perception!r}; the "
                             f"perception chain's options go in perception_cfg={{...}}")
        if perception_cfg is not None and not perception:
            raise ValueError("perception_cfg is for the perception ids (tr_forest/Map*-Perception-v0, "
                             "perception=True); the sensor ids run no perception chain")
        if perception_cfg is not None and not isinstance(perception_cfg, Mapping):
            raise TypeError(f"perception_cfg must be a dict (the perception block of configs/train_sac.yaml) or "
                             f"None, got {perception_cfg!r}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if render_view not in RENDER_VIEWS:
            raise ValueError(f"render_view must be one of {RENDER_VIEWS}, got {render_view!r}")
        torch.set_num_threads(1)  # a CPU simulator: one thread per env (vector envs run several)
        self.render_mode, self.render_view, self.perception = render_mode, render_view, bool(perception)
        from tr_forest.training.factories import recipe_blocks

        # the recipes' robot (LiDAR beams, perception chain, reward) under the caller's keyword arguments
        recipe = recipe_blocks(["perception.segmenter=gt"])
        env_kw = {**recipe["env"], "map": map, "action_out_of_range": action_out_of_range, **env_kwargs}
        base = ForestTrailEnv(**env_kw)
        reward_kwargs = {**recipe["reward"], **dict(reward_kwargs or {})}
        if self.perception:
            from tr_forest.training.factories import make_perception

            chain = make_perception(perception_cfg or recipe["perception"], base.camera, reward_kwargs)
            self._env = TransformedEnv(base, Compose(InitTracker(), *chain))
        else:
            from tr_forest.transforms import TrailReward

            self._env = TransformedEnv(base, TrailReward(**reward_kwargs))
        self.base_env = base
        self.action_space = spaces.Box(base.action_low.copy(), base.action_high.copy(), dtype=np.float32)
        if self.perception:
            n = self._env.observation_spec["observation"].shape[-1]
            self.observation_space = spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
        else:
            h, w = base.camera.height_px, base.camera.width_px
            inf = lambda n: spaces.Box(-np.inf, np.inf, shape=(n,), dtype=np.float32)
            self.observation_space = spaces.Dict({
                "pixels": spaces.Box(0, 255, shape=(h, w, 3), dtype=np.uint8),
                "lidar": spaces.Box(0.0, base.lidar_max_range_m, shape=(len(base.lidar_angles_rad),),
                                    dtype=np.float32),
                "odom": inf(3), "imu": inf(3), "velocity": inf(2), "goal_rel": inf(2),
                "camera_fresh": spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32),
            })
        self._td = None
        self._seeded = False
        self._path: list = []
        self._top_down = None

    # ------------------------------------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None or not self._seeded:
            # the TorchRL env's generator (map seeds, lighting, start jitter, sensor noise) follows gymnasium's
            self._env.set_seed(int(self.np_random.integers(2**31 - 1)))
            self._seeded = True
        td = self._env.reset()
        self._td = td
        self._path = [_np(td["privileged", "pose"])[:2]]
        return self._observation(td), self._info(td, done=False)

    def step(self, action):
        import torch

        if self._td is None:
            raise RuntimeError("call reset() before step()")
        from torchrl.envs.utils import step_mdp

        td = self._td.clone(False)
        td.set("action", torch.as_tensor(np.asarray(action, dtype=np.float32).reshape(2)))
        out = self._env.step(td)
        nxt = out["next"]
        terminated, truncated = bool(nxt["terminated"].item()), bool(nxt["truncated"].item())
        obs, reward = self._observation(nxt), float(nxt["reward"].item())
        info = self._info(nxt, done=terminated or truncated)
        self._path.append(_np(nxt["privileged", "pose"])[:2])
        self._td = step_mdp(out, exclude_action=True)
        return obs, reward, terminated, truncated, info

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called with render_mode=None: pass render_mode='rgb_array'")
            return None
        if self._td is None:
            raise RuntimeError("call reset() before render()")
        if self.render_view == "camera":
            return _np(self._td["pixels"])
        return self.top_down_frame()

    def top_down_frame(self, size_px: int = 320) -> np.ndarray:
        """The map with the robot's path so far, (size_px, size_px, 3) uint8 (the map letterboxed in the square)."""
        from tr_forest.reporting.viz import TopDownRenderer

        world = self.base_env.world
        if self._top_down is None or self._top_down.world is not world:
            self._top_down = TopDownRenderer(world, width_px=size_px, height_px=size_px)
        return self._top_down.draw(np.asarray(self._path), pose=_np(self._td["privileged", "pose"]))

    def close(self):
        if getattr(self, "_env", None) is not None and not self._env.is_closed:
            self._env.close()
        super().close()

    # ------------------------------------------------------------------------------------------------ helpers
    def _observation(self, td):
        if self.perception:
            return _np(td["observation"]).astype(np.float32)
        obs = {k: _np(td[k]).astype(np.float32) for k in VECTOR_KEYS}
        obs["pixels"] = _np(td["pixels"])
        obs["camera_fresh"] = _np(td["camera_fresh"]).astype(np.float32)
        obs["lidar"] = np.clip(obs["lidar"], 0.0, self.base_env.lidar_max_range_m)
        return obs

    def _info(self, td, done: bool) -> dict:
        from tr_forest.envs.forest_env import STATUS_NAMES, is_success

        priv = _td_to_dict(td["privileged"])
        status = int(priv["status"][0])
        info = {
            "privileged": priv,
            "reward_terms": _td_to_dict(td["reward_terms"]) if "reward_terms" in td else {},
            "trail_mask_gt": _np(td["trail_mask_gt"]),
            "status": STATUS_NAMES[status],
            "map_seed": int(priv["map_seed"][0]),
        }
        if self.perception:
            keys = td.keys()
            info.update({k: _np(td[k]) for k in PERCEPTION_INFO_KEYS if k in keys})
        if done:
            info["is_success"] = bool(is_success(status, int(priv["collision_count"][0])))
        return info


def _check_kwargs(env_kwargs: Mapping, env_cls) -> None:
    """Refuse keyword arguments that are neither ForestGymEnv's nor ``env_cls``'s, naming the accepted ones."""
    import inspect

    env_params = [n for n, prm in inspect.signature(env_cls.__init__).parameters.items()
                  if n not in ("self", *GYM_KWARGS) and prm.kind in (prm.POSITIONAL_OR_KEYWORD, prm.KEYWORD_ONLY)]
    unknown = sorted(set(env_kwargs) - set(env_params))
    if unknown:
        raise TypeError(f"unknown keyword argument{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}; accepted: "
                        f"{', '.join(GYM_KWARGS)} and ForestTrailEnv's {', '.join(env_params)}")


def register_gym_envs() -> None:
    """Register ``tr_forest/Map{A,B,C}-v0`` and ``tr_forest/Map{A,B,C}-Perception-v0`` (idempotent)."""
    for m in MAPS:
        for env_id, perception in ((GYM_IDS[m], False), (PERCEPTION_GYM_IDS[m], True)):
            if env_id not in gymnasium.registry:
                gymnasium.register(env_id, entry_point="tr_forest.gym_envs:ForestGymEnv",
                                   kwargs={"map": m, "perception": perception})
