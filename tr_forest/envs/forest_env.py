"""`ForestTrailEnv`: one `ForestSim` behind TorchRL's `EnvBase` (batch size ``[]``; batch it with ParallelEnv).

Keys are listed in ``docs/KEYS.md``. The robot senses ``pixels``, ``lidar``, ``odom``, ``velocity``, ``imu`` and
``goal_rel``; the simulator's truth goes under ``privileged`` (metrics, rewards and labels only, never the policy).
The env writes ``reward = 0``: rewards are a transform (`tr_forest.transforms.TrailReward`), so every reward
ablation is a composition, not a fork. One module because it is one class: the specs, reset, step and the
truth it writes share the episode's state.

| parameter | default | unit | effect |
|---|---|---|---|
| ``map`` | "A" | – | map family "A", "B", "C" or a `MapSpec`; or several: a string of family letters ("ABC") or a sequence of those. With several, every episode draws its map family uniformly (the one-policy-for-all-maps training), and ``privileged/map_index`` says which |
| ``map_weights`` | None | – | with several map families: the chance of each in the draw of every episode, in ``map``'s order (relative weights ≥ 0, e.g. ``(1, 2, 1)`` draws B half the time: a curriculum weighted to the hardest map); None: uniform. Ignored by ``seed_mode`` "cycle", which visits every family in turn |
| ``map_seeds`` | None | – | None: a fresh map seed per episode from [0, 10000) (training pool); int: one fixed world; sequence: the seeds to use (the same seeds for every map family) |
| ``seed_mode`` | "random" | – | for a sequence of ``map_seeds``: "random" draws one per episode, "cycle" goes through them in order (evaluation); with several maps, "cycle" visits every map family on a seed before the next seed: (A, s0), (B, s0), (C, s0), (A, s1), ...; each "cycle" episode's noise is drawn from (env seed, map, world, how often the cycle came round), so a world drives the same episode alone or in any list |
| ``map_overrides`` | None | – | dict of `MapSpec` fields to replace, e.g. ``{"goal_distance_m": 30}`` (in every map family) |
| ``camera`` | CameraModel() | – | 160x120, 70° vertical FOV, 0.45 m high, 20° down |
| ``camera_period`` | 1 | ticks | render every n-th control tick; in between ``pixels`` repeats and ``camera_fresh`` is False |
| ``control_hz`` / ``physics_hz`` | 10 / 240 | Hz | control tick rate / physics sub-step rate |
| ``lidar_rays`` | 72 | – | LiDAR azimuths over 360° (the length of ``lidar``), range 12 m |
| ``lidar_beams_deg`` | (0,) | deg | elevation of each LiDAR beam, negative down (`tr_forest.envs.robot.Lidar`): ``(0,)`` is a 2D scan plane 0.22 m over the ground, under which a low rock hides; several beams make a multi-beam LiDAR, projected to one 2D scan of the nearest return per azimuth |
| ``lidar_ground_clearance_m`` | None | m | returns less than this above the ground are dropped as ground (ideal ground segmentation); None keeps every return (on an uphill slope the scan plane then reads the ground as an obstacle) |
| ``v_limits_mps`` | (-0.3, 1.2) | m/s | linear speed command bounds (``action_spec``) |
| ``omega_limit_rps`` | 2.0 | rad/s | angular speed command bound |
| ``action_out_of_range`` | "raise" | – | "raise": an action outside ``action_spec`` (beyond 1e-4) is a ValueError; "clip": clipped to the bounds, and the tensordict's ``action`` becomes the clipped command. NaN/inf, non-float dtypes (bool) and shapes other than (2,) always raise |
| ``max_episode_s`` | 60 | s | truncation time limit |
| ``goal_radius_m`` | 0.75 | m | the paper's epsilon: success when the robot centre is this close to the goal (about the robot's length plus margin) |
| ``stuck_time_s`` / ``stuck_progress_m`` | 6 / 0.3 | s / m | terminate when the robot has moved less than this (straight-line, from where it last moved that far) over that time: wedged against an obstacle or spinning in place. Driving into a Map C dead end and back is not stuck (only the time limit ends that), so a turn-back can be recovered from |
| ``off_trail_limit_m`` | 1.0 | m | terminate when the robot centre is this far outside every trail edge |
| ``odom_scale_std`` | 0.01 | – | per-episode wheel-encoder scale error (std; clipped at 3 std) |
| ``gyro_bias_std_dps`` | 0.2 | deg/s | per-episode gyro yaw-rate bias (std; clipped at 3 std); yaw rate also gets 0.5 deg/s white noise |
| ``start_noise`` | True | – | start pose jitter: ±0.1 m lateral, ±0.15 rad heading |
| ``shadow_probability`` | 0.0 | – | chance that an episode renders with pybullet's own hard shadows (≈ +50 % render time) |
| ``lighting_effects`` | True | – | canopy shade, trunk shadows, sun flecks, wet soil, leaf litter and exposure changes drawn over every frame, randomised per world and episode (`tr_forest.envs.lighting`, ≈ 1 ms a frame); False: plain shading |

Every argument is checked at construction (``tr_forest.validation``): a wrong type or value raises a ValueError
naming the argument, the value and what is allowed. ``step`` before ``reset``, or after the episode ended
(``done``), raises a RuntimeError.

Odometry drift bound (documented, tested): with the defaults the odometry position error after driving d metres
stays below ``0.08 * d + 0.2`` m (encoder scale ≤ 3 %, heading drift ≤ 0.6°/s, plus the wheels' slip when the
skid-steer robot turns: 2-7 % of the distance on a winding Map-A trail with the wheel friction of `ForestSim`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from tr_forest import validation as V
from tr_forest.envs.audit import ObstacleAudit, trail_obstacles_in_view
from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import MapSpec, get_map_spec
from tr_forest.envs.robot import WHEEL_RADIUS_M
from tr_forest.envs.sim import ForestSim
from tr_forest.envs.world import TrailIndex, World
from tr_forest.trail.camera import CameraModel

STATUS_RUNNING, STATUS_GOAL, STATUS_STUCK, STATUS_OFF_TRAIL, STATUS_TIME_LIMIT, STATUS_FLIPPED = range(6)
STATUS_NAMES = {0: "running", 1: "goal", 2: "stuck", 3: "off_trail", 4: "time_limit", 5: "flipped"}
TRAIN_SEED_POOL = 10_000  # map seeds below this are for training; evaluation uses seeds >= 100_000


def is_success(status, collision_count):
    """The paper's success: the episode ended at the goal with zero collisions. Works on ints and on tensors
    (elementwise) of ``privileged/status`` and ``privileged/collision_count``."""
    return (status == STATUS_GOAL) & (collision_count == 0)


def base_env(env) -> ForestTrailEnv:
    """The `ForestTrailEnv` under ``env``: a ``TransformedEnv``'s ``base_env``, or ``env`` itself."""
    return getattr(env, "base_env", env)


def _map_weights(weights, n_maps: int) -> np.ndarray | None:
    """``map_weights`` as probabilities (None: uniform); a ValueError naming what is allowed."""
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64) if not isinstance(weights, (str, bytes)) else np.array([])
    if (w.ndim != 1 or len(w) != n_maps or not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0
            or any(isinstance(x, bool) for x in weights)):
        raise ValueError(f"map_weights must be None or {n_maps} finite weights >= 0 (one per map family of map, "
                         f"not all 0), got {weights!r}")
    return w / w.sum()


def map_families(map) -> list:
    """The map families of ``map``: "A" -> ["A"], "ABC" -> ["A", "B", "C"], ["A", "C"] or a `MapSpec` as given."""
    if isinstance(map, MapSpec):
        return [map]
    if isinstance(map, str):
        return list(map) if len(map) > 1 else [map]
    if isinstance(map, Sequence) and len(map) > 0:
        return [m for item in map for m in ([item] if isinstance(item, MapSpec) else map_families(item))]
    raise ValueError(f"map must be a map family 'A', 'B' or 'C', a string of them ('ABC'), a MapSpec or a "
                     f"non-empty sequence of those, got {map!r}")


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _bool_spec(shape):
    return Categorical(2, shape=shape, dtype=torch.bool)


class ForestTrailEnv(EnvBase):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        map: str | MapSpec = "A",
        map_seeds: int | Sequence[int] | None = None,
        map_weights: Sequence[float] | None = None,
        seed_mode: str = "random",
        map_overrides: dict | None = None,
        camera: CameraModel | None = None,
        camera_period: int = 1,
        control_hz: float = 10.0,
        physics_hz: float = 240.0,
        lidar_rays: int = 72,
        lidar_beams_deg=(0.0,),
        lidar_ground_clearance_m: float | None = None,
        v_limits_mps: tuple[float, float] = (-0.3, 1.2),
        omega_limit_rps: float = 2.0,
        action_out_of_range: str = "raise",
        max_episode_s: float = 60.0,
        goal_radius_m: float = 0.75,
        stuck_time_s: float = 6.0,
        stuck_progress_m: float = 0.3,
        off_trail_limit_m: float = 1.0,
        odom_scale_std: float = 0.01,
        gyro_bias_std_dps: float = 0.2,
        start_noise: bool = True,
        shadow_probability: float = 0.0,
        lighting_effects: bool = True,
        device: str = "cpu",
    ):
        super().__init__(device=device, batch_size=torch.Size([]))
        if map_overrides is not None and not isinstance(map_overrides, Mapping):
            raise ValueError(f"map_overrides must be a dict of MapSpec fields or None, got {map_overrides!r}")
        specs = [get_map_spec(m) for m in map_families(map)]
        self.map_specs = [s.with_overrides(**map_overrides) if map_overrides else s for s in specs]
        self.map_spec = self.map_specs[0]  # the map family of the current episode
        self.map_index = 0
        self.map_weights = _map_weights(map_weights, len(self.map_specs))
        self.set_map_seeds(map_seeds, seed_mode)
        self.action_out_of_range = V.check_choice("action_out_of_range", action_out_of_range, ("raise", "clip"))
        camera_period = V.check_int("camera_period", camera_period, low=1)
        if isinstance(camera, Mapping):  # a config block of CameraModel fields
            camera = CameraModel(**camera)
        if camera is not None and not isinstance(camera, CameraModel):
            raise ValueError(f"camera must be a CameraModel, a dict of its fields or None, got {camera!r}")
        control_hz = V.check_float("control_hz", control_hz, 0.0, low_open=True)
        physics_hz = V.check_float("physics_hz", physics_hz, 0.0, low_open=True)
        lidar_rays = V.check_int("lidar_rays", lidar_rays, 4, 2048)
        v_lo, v_hi = V.check_pair("v_limits_mps", v_limits_mps)
        if not (v_lo <= 0.0 < v_hi <= 3.0):
            raise ValueError(f"v_limits_mps must satisfy low <= 0 < high <= 3 m/s, got {v_limits_mps}")
        omega_limit_rps = V.check_float("omega_limit_rps", omega_limit_rps, 0.0, 6.0, low_open=True)
        for name, val in (("max_episode_s", max_episode_s), ("goal_radius_m", goal_radius_m),
                          ("stuck_time_s", stuck_time_s), ("off_trail_limit_m", off_trail_limit_m)):
            V.check_float(name, val, 0.0, low_open=True)
        if round(max_episode_s * control_hz) < 1:
            raise ValueError(f"max_episode_s must give at least one control step (>= {1 / control_hz:g} s at "
                             f"control_hz={control_hz:g}), got {max_episode_s!r}")
        V.check_float("stuck_progress_m", stuck_progress_m, 0.0)
        # The encoder scale 1 + e, with e clipped at 3 std, must stay positive.
        V.check_float("odom_scale_std", odom_scale_std, 0.0, 1.0 / 3.0, high_open=True)
        V.check_float("gyro_bias_std_dps", gyro_bias_std_dps, 0.0, 30.0)
        V.check_bool("start_noise", start_noise)
        V.check_probability("shadow_probability", shadow_probability)
        self.camera_period = camera_period
        self.goal_radius_m, self.max_episode_s = float(goal_radius_m), float(max_episode_s)
        self.stuck_time_s, self.stuck_progress_m = float(stuck_time_s), float(stuck_progress_m)
        self.off_trail_limit_m = float(off_trail_limit_m)
        self.odom_scale_std, self.gyro_bias_std = float(odom_scale_std), np.deg2rad(gyro_bias_std_dps)
        self.start_noise, self.shadow_probability = bool(start_noise), float(shadow_probability)

        self.sim = ForestSim(camera=camera, physics_hz=physics_hz, control_hz=control_hz, lidar_rays=lidar_rays,
                             lidar_beams_deg=lidar_beams_deg, lidar_ground_clearance_m=lidar_ground_clearance_m,
                             lighting_effects=V.check_bool("lighting_effects", lighting_effects))
        self.camera = self.sim.camera
        self.lidar_angles_rad = self.sim.lidar_angles_rad
        self.lidar_max_range_m = self.sim.lidar_max_range_m
        self.control_dt_s = 1.0 / control_hz
        self.audit = ObstacleAudit(self.control_dt_s)  # the episode's contact record: audit.events
        self.max_steps = int(round(max_episode_s * control_hz))
        self.action_low = np.array([v_lo, -omega_limit_rps], dtype=np.float32)
        self.action_high = np.array([v_hi, omega_limit_rps], dtype=np.float32)
        self._set_seed(0)
        self.world: World | None = None
        self._make_specs()

    # ------------------------------------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        h, w = self.camera.height_px, self.camera.width_px
        f32 = torch.float32
        self.observation_spec = Composite(
            pixels=Bounded(0, 255, shape=(h, w, 3), dtype=torch.uint8),
            trail_mask_gt=_bool_spec((h, w)),
            camera_fresh=_bool_spec((1,)),
            lidar=Bounded(0.0, self.lidar_max_range_m, shape=(len(self.lidar_angles_rad),), dtype=f32),
            odom=Unbounded(shape=(3,), dtype=f32),
            velocity=Unbounded(shape=(2,), dtype=f32),
            imu=Unbounded(shape=(3,), dtype=f32),
            goal_rel=Unbounded(shape=(2,), dtype=f32),
            privileged=Composite(
                pose=Unbounded(shape=(3,), dtype=f32),
                lateral_offset=Unbounded(shape=(1,), dtype=f32),
                heading_error=Unbounded(shape=(1,), dtype=f32),
                on_trail=_bool_spec((1,)),
                trail_half_width=Unbounded(shape=(1,), dtype=f32),
                speed=Unbounded(shape=(1,), dtype=f32),
                collision=_bool_spec((1,)),
                collision_count=Unbounded(shape=(1,), dtype=torch.int64),
                goal_distance=Unbounded(shape=(1,), dtype=f32),
                goal_reached=_bool_spec((1,)),
                route_progress=Unbounded(shape=(1,), dtype=f32),
                status=Unbounded(shape=(1,), dtype=torch.int64),
                map_seed=Unbounded(shape=(1,), dtype=torch.int64),
                map_index=Unbounded(shape=(1,), dtype=torch.int64),
            ),
        )
        self.action_spec = Bounded(low=torch.from_numpy(self.action_low), high=torch.from_numpy(self.action_high),
                                   shape=(2,), dtype=f32)
        self.reward_spec = Unbounded(shape=(1,), dtype=f32)
        self.done_spec = Composite(done=_bool_spec((1,)), terminated=_bool_spec((1,)), truncated=_bool_spec((1,)))

    # ------------------------------------------------------------------------------------------------ seeding
    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)
        # "cycle" episodes draw their noise from (this seed, map, world, visit), not from one running stream
        self._seed_entropy = np.random.SeedSequence(seed).entropy
        self._cycle_pos = 0

    def rng_state(self) -> dict:
        """The env's random state (episode draws, noise, the cycle position): save it with a checkpoint and give it
        back to ``set_rng_state`` to continue exactly where the env was (plain ints and dicts only)."""
        return {"rng": self._rng.bit_generator.state, "cycle_pos": int(self._cycle_pos),
                "seed_entropy": int(self._seed_entropy)}

    def set_rng_state(self, state: dict) -> None:
        self._rng = np.random.default_rng()
        self._rng.bit_generator.state = state["rng"]
        self._cycle_pos = int(state["cycle_pos"])
        self._seed_entropy = int(state.get("seed_entropy", 0))

    def set_map_seeds(self, map_seeds: int | Sequence[int] | None, seed_mode: str = "random") -> None:
        """Choose the worlds of the next episodes (the ``map_seeds``/``seed_mode`` arguments of the constructor);
        a "cycle" starts again from the first seed."""
        seed_mode = V.check_choice("seed_mode", seed_mode, ("random", "cycle"))
        map_seeds = V.check_seeds("map_seeds", map_seeds)
        self.map_seeds, self.seed_mode = map_seeds, seed_mode
        self._cycle_pos = 0

    def _next_map(self) -> tuple[int, int]:
        """(map index, map seed) of the next episode. A single map draws nothing for its index, so single-map runs
        consume the random stream exactly as before several maps existed."""
        n_maps = len(self.map_specs)
        if self.seed_mode == "cycle" and self.map_seeds is not None:
            k = self._cycle_pos
            self._cycle_pos += 1
            index, seed = k % n_maps, self.map_seeds[(k // n_maps) % len(self.map_seeds)]
            visit = k // (n_maps * len(self.map_seeds))
            # An episode's noise (lighting, start jitter, odometry, LiDAR) depends on the env seed, the world and
            # how often the cycle came round, not on its place in the run: a world run alone or in any list
            # drives the same episode, so one failure can be rerun by itself.
            self._rng = np.random.default_rng([self._seed_entropy, index, seed, visit])
            return index, seed
        if n_maps == 1:
            index = 0
        elif self.map_weights is None:
            index = int(self._rng.integers(n_maps))
        else:
            index = int(self._rng.choice(n_maps, p=self.map_weights))
        if self.map_seeds is None:
            return index, int(self._rng.integers(TRAIN_SEED_POOL))
        return index, int(self._rng.choice(self.map_seeds))

    def load_world(self, map_seed: int, map_index: int | None = None) -> World:
        """Build the world of ``map_seed`` (in map family ``map_index`` of ``map``; default: the current one) unless
        it is the one already loaded (rebuilds are the costly part)."""
        if map_index is not None:
            if not 0 <= map_index < len(self.map_specs):
                raise ValueError(f"map_index must be in [0, {len(self.map_specs)}), got {map_index!r}")
            self.map_index, self.map_spec = map_index, self.map_specs[map_index]
        if self.world is None or self.world.seed != map_seed or self.world.spec is not self.map_spec:
            self.world = generate_world(self.map_spec, map_seed)
            self.sim.build(self.world)
            self._trail_index = TrailIndex(self.world.trails)
            self._route_s = self.world.route.arc_length
            self._route_psi = self.world.route.tangents
        return self.world

    # ------------------------------------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDict | None = None, **kwargs) -> TensorDict:
        map_index, map_seed = self._next_map()
        world = self.load_world(map_seed, map_index)
        rng = self._rng
        self.sim.set_lighting(rng, self.shadow_probability)
        x0, y0, yaw0 = world.start_pose
        if self.start_noise:
            lat, dyaw = rng.uniform(-0.1, 0.1), rng.uniform(-0.15, 0.15)
            x0, y0, yaw0 = x0 - np.sin(yaw0) * lat, y0 + np.cos(yaw0) * lat, yaw0 + dyaw
        self.sim.reset_robot((x0, y0, yaw0))
        ground, rot, _, _ = self.sim.base_state()
        yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        self._start_xy, self._start_yaw = ground[:2].copy(), yaw
        c, s = np.cos(yaw), np.sin(yaw)
        d = world.goal_xy - self._start_xy
        self._goal_in_start = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        self._odom = np.zeros(3)
        self._odom_scale = 1.0 + np.clip(rng.normal(0, self.odom_scale_std), -3 * self.odom_scale_std,
                                         3 * self.odom_scale_std)
        self._gyro_bias = np.clip(rng.normal(0, self.gyro_bias_std), -3 * self.gyro_bias_std, 3 * self.gyro_bias_std)
        self._step_count = 0
        self._episode_done = False
        self._route_i = int(np.searchsorted(self._route_s, world.start_s))
        self._contacts: set[int] = set()
        self._collision_count = 0
        self._moved_from_xy = None  # set by the first _observe: where the robot last moved stuck_progress_m from
        self._moved_step = 0
        self._pixels, self._mask = self.sim.render()
        self.audit.reset()
        td, status = self._observe(new_contacts=0, measured=(0.0, 0.0), fresh=True, episode_start=True)
        del td["reward"]  # TorchRL: no reward at reset
        td.update(self._done_keys(status))
        return td

    # ------------------------------------------------------------------------------------------------ step
    def _check_action(self, action: torch.Tensor) -> np.ndarray:
        if not isinstance(action, torch.Tensor) or not action.dtype.is_floating_point:
            raise ValueError(f"action must be a float tensor of shape (2,) = (v m/s, omega rad/s), got "
                             f"{getattr(action, 'dtype', type(action).__name__)}: {action!r}")
        if tuple(action.shape) != (2,):
            raise ValueError(f"action must have shape (2,) = (v m/s, omega rad/s), got {tuple(action.shape)} "
                             "(it is not reshaped; batch envs with ParallelEnv/SerialEnv)")
        a = action.detach().to("cpu", torch.float64).numpy().reshape(-1)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        out = (a < self.action_low - 1e-4) | (a > self.action_high + 1e-4)
        if out.any() and self.action_out_of_range == "raise":
            raise ValueError(
                f"action {a.tolist()} outside action_spec: v in [{self.action_low[0]}, {self.action_high[0]}] m/s, "
                f"omega in [{self.action_low[1]}, {self.action_high[1]}] rad/s "
                "(pass action_out_of_range='clip' to clip instead)"
            )
        return np.clip(a, self.action_low, self.action_high)

    def _step(self, tensordict: TensorDict) -> TensorDict:
        if not hasattr(self, "_step_count"):
            raise RuntimeError("ForestTrailEnv.step() before any reset(): call env.reset() first")
        if self._episode_done:
            raise RuntimeError("ForestTrailEnv.step() after the episode ended (done=True, status "
                               f"{STATUS_NAMES[self._last_status]!r}): call env.reset() before stepping again")
        action = tensordict["action"]
        a = self._check_action(action)
        if self.action_out_of_range == "clip":
            clipped = torch.as_tensor(a, dtype=action.dtype)
            if not torch.equal(clipped, action):
                # The tensordict records the command the robot executed, not the one it was asked for: in place,
                # so the caller's tensordict (not only the copy a TransformedEnv hands down) carries it.
                try:
                    with torch.no_grad():
                        action.copy_(clipped)
                except RuntimeError:
                    tensordict.set("action", clipped.to(action.device))
        v_cmd, w_cmd = a
        speed_before = self._speed_mps  # the last observation's: nothing moved since
        self.sim.step(v_cmd, w_cmd)
        self._step_count += 1
        measured = self._update_odometry()
        contacts = self.sim.obstacle_contacts()
        onsets = sorted(contacts - self._contacts)
        new_contacts = len(onsets)
        self._contacts = contacts
        self._collision_count += new_contacts
        fresh = self._step_count % self.camera_period == 0
        if fresh:
            self._pixels, self._mask = self.sim.render()
        td, status = self._observe(new_contacts=new_contacts, measured=measured, fresh=fresh)
        if onsets:
            xy = td["privileged", "pose"][:2].numpy().astype(np.float64)
            for body in onsets:  # the speed it came in at: by the end of the step the obstacle has stopped it
                self.audit.contact(self._step_count, body, self.sim.scene.obstacles.get(body), xy, speed_before)
        td.update(self._done_keys(status))
        self._last_status = status
        self._episode_done = status != STATUS_RUNNING
        return td

    def _update_odometry(self) -> tuple[float, float]:
        """Integrate wheel encoders (translation) and the gyro (yaw), the usual skid-steer odometry."""
        dt = self.control_dt_s
        _, rot, _, ang = self.sim.base_state()
        v_enc = WHEEL_RADIUS_M * float(np.mean(self.sim.wheel_speeds())) * self._odom_scale
        yaw_rate = float(ang @ rot[:, 2]) + self._gyro_bias + self._rng.normal(0.0, np.deg2rad(0.5))
        x, y, th = self._odom
        th_mid = th + 0.5 * yaw_rate * dt
        self._odom = np.array([x + v_enc * np.cos(th_mid) * dt, y + v_enc * np.sin(th_mid) * dt,
                               _wrap(th + yaw_rate * dt)])
        return v_enc, yaw_rate

    # ------------------------------------------------------------------------------------------------ observe
    def _nearest_route_point(self, xy: np.ndarray) -> int:
        """Nearest route point within ±4 m of arc length of the last one, so a winding route that passes near
        itself cannot make the progress jump."""
        lo = max(0, self._route_i - 40)
        hi = min(len(self._route_s), self._route_i + 41)
        d = np.linalg.norm(self.world.route.points[lo:hi] - xy, axis=1)
        self._route_i = lo + int(np.argmin(d))
        return self._route_i

    def _observe(self, new_contacts: int, measured: tuple[float, float], fresh: bool,
                 episode_start: bool = False) -> tuple[TensorDict, int]:
        """The observation of the current state, and the episode status it implies (``STATUS_RUNNING`` at the
        episode start), which the tensordict also holds under ``privileged/status``."""
        world = self.world
        ground, rot, lin, _ = self.sim.base_state()
        xy = ground[:2]
        yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        i = self._nearest_route_point(xy)
        psi = self._route_psi[i]
        rel = xy - world.route.points[i]
        lateral = float(np.cos(psi) * rel[1] - np.sin(psi) * rel[0])
        edge = float(self._trail_index.edge_distance(xy))
        goal_dist = float(np.linalg.norm(world.goal_xy - xy))
        progress = float(self._route_s[i])
        if self._moved_from_xy is None or np.linalg.norm(xy - self._moved_from_xy) > self.stuck_progress_m:
            self._moved_from_xy, self._moved_step = xy.copy(), self._step_count
        ox, oy, oth = self._odom
        c, s = np.cos(oth), np.sin(oth)
        dg = self._goal_in_start - np.array([ox, oy])
        goal_rel = np.array([c * dg[0] + s * dg[1], -s * dg[0] + c * dg[1]])
        roll = float(np.arctan2(rot[2, 1], rot[2, 2]))
        pitch = float(-np.arcsin(np.clip(rot[2, 0], -1, 1)))
        status = STATUS_RUNNING if episode_start else self._status(goal_dist, float(rot[2, 2]), edge)
        speed = self._speed_mps = float(lin @ rot[:, 0])
        lidar = self.sim.lidar(self._rng)
        camera_seen = None
        if fresh:
            camera_seen = trail_obstacles_in_view(self.sim.camera_sensor.last_segmentation, self._mask,
                                                  self.sim.scene.obstacle_ids, self.audit.min_pixels)
        self.audit.observe(xy, self.sim.lidar_sensor.last_hit_ids, camera_seen)
        f = lambda *v: torch.tensor(v, dtype=torch.float32)
        b = lambda v: torch.tensor([bool(v)])
        return TensorDict(
            {
                "pixels": torch.from_numpy(self._pixels.copy()),
                "trail_mask_gt": torch.from_numpy(self._mask.copy()),
                "camera_fresh": b(fresh),
                "lidar": torch.from_numpy(lidar.astype(np.float32)),
                "odom": f(*self._odom),
                "velocity": f(*measured),
                "imu": f(roll, pitch, measured[1]),
                "goal_rel": f(*goal_rel),
                "reward": f(0.0),
                "privileged": {
                    "pose": f(xy[0], xy[1], yaw),
                    "lateral_offset": f(lateral),
                    "heading_error": f(_wrap(yaw - psi)),
                    "on_trail": b(edge <= 0.0),
                    "trail_half_width": f(world.route.widths[i] / 2),
                    "speed": f(speed),
                    "collision": b(new_contacts > 0),
                    "collision_count": torch.tensor([self._collision_count], dtype=torch.int64),
                    "goal_distance": f(goal_dist),
                    "goal_reached": b(goal_dist < self.goal_radius_m),
                    "route_progress": f(progress),
                    "status": torch.tensor([status], dtype=torch.int64),
                    "map_seed": torch.tensor([world.seed], dtype=torch.int64),
                    "map_index": torch.tensor([self.map_index], dtype=torch.int64),
                },
            },
            batch_size=self.batch_size,
        ), status

    def _status(self, goal_dist: float, upright: float, edge: float) -> int:
        """The status after a step: ``goal_dist`` to the goal (m), ``upright`` the z of the body's up axis,
        ``edge`` the distance outside the nearest trail edge (m, <= 0 on the trail)."""
        if goal_dist < self.goal_radius_m:
            return STATUS_GOAL
        if upright < np.cos(np.deg2rad(60)):
            return STATUS_FLIPPED
        if edge > self.off_trail_limit_m:
            return STATUS_OFF_TRAIL
        if (self._step_count - self._moved_step) * self.control_dt_s > self.stuck_time_s:
            return STATUS_STUCK
        if self._step_count >= self.max_steps:
            return STATUS_TIME_LIMIT
        return STATUS_RUNNING

    @staticmethod
    def _done_keys(status: int) -> dict:
        terminated = status in (STATUS_GOAL, STATUS_STUCK, STATUS_OFF_TRAIL, STATUS_FLIPPED)
        truncated = status == STATUS_TIME_LIMIT
        return {"done": torch.tensor([terminated or truncated]), "terminated": torch.tensor([terminated]),
                "truncated": torch.tensor([truncated])}

    # ------------------------------------------------------------------------------------------------ extras
    def render_rgb(self) -> np.ndarray:
        """The last camera frame (H, W, 3) uint8, for PixelRenderTransform / VideoRecorder."""
        return self._pixels.copy()

    def route_follow_action(self, lookahead_m: float = 1.2, speed_mps: float = 0.8) -> torch.Tensor:
        """A privileged pure-pursuit action along the true route: for datasets, demos and tests, never for the
        policy (it reads the simulator's truth)."""
        ground, rot, _, _ = self.sim.base_state()
        yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
        s_target = self._route_s[self._route_i] + lookahead_m
        j = min(int(np.searchsorted(self._route_s, s_target)), len(self._route_s) - 1)
        d = self.world.route.points[j] - ground[:2]
        y_local = -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]
        dist2 = max(float(d @ d), 1e-6)
        omega = float(np.clip(speed_mps * 2.0 * y_local / dist2, self.action_low[1], self.action_high[1]))
        return torch.tensor([speed_mps, omega], dtype=torch.float32)

    def close(self, *, raise_if_closed: bool = True):
        if getattr(self, "sim", None) is not None:
            self.sim.close()
        return super().close(raise_if_closed=raise_if_closed)
