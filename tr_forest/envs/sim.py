"""`ForestSim`: one pybullet DIRECT client holding a forest `World` and a skid-steer robot. Knows nothing of TorchRL.

`ForestSim` owns the client and the physics clock (``physics_hz / control_hz`` sub-steps per control tick) and
composes the two halves that change for different reasons: `tr_forest.envs.scene` (the world's bodies: body pool,
builders, lighting; textures and meshes from `tr_forest.envs.assets`) and `tr_forest.envs.robot` (the robot, its
drive, wheel encoders, gyro, camera and LiDAR).

Speed comes from low-poly meshes (6-sided trunks, 20-face canopies), shapes cached per client and reused across
worlds, textures loaded once per client (tinted per world through ``rgbaColor``), and a world rebuilt only when
the map seed changes.

| parameter | default | unit | effect |
|---|---|---|---|
| ``camera`` | None | – | the forward camera's `CameraModel`; None: its defaults |
| ``physics_hz`` | 240 | Hz | physics sub-step rate |
| ``control_hz`` | 10 | Hz | rate of ``step``: one command, one set of sensor readings |
| ``lidar_rays`` | 72 | – | rays of the 2D LiDAR, evenly over 360° starting straight behind (−180°) |
| ``lidar_max_range_m`` | 12 | m | LiDAR range; no return reads as this value |
| ``lidar_height_m`` | 0.22 | m | height of the scan plane above the ground (low rocks below it are not seen) |
| ``lidar_noise_std_m`` | 0.005 | m | Gaussian range noise |
| ``lidar_beams_deg`` | (0,) | deg | elevation of each LiDAR beam (negative: down); several make a multi-beam LiDAR projected to one 2D scan (`Lidar`) |
| ``lidar_ground_clearance_m`` | None | m | returns less than this above the ground are dropped as ground (None: every return counts) |
| ``wheel_force_n`` | 30 | N·m | motor torque limit per wheel |
| ``lighting_effects`` | True | – | draw canopy shade, trunk shadows, sun flecks, wet soil, leaf litter and exposure changes over each frame (`tr_forest.envs.lighting`); False: pybullet's plain shading |
| ``track_scale`` | 1.2 | – | effective track width / geometric track, calibrated on flat ground so the yaw rate follows the command (the calibration: README, "The worlds: the robot's limits") |
| ``wheel_axle_friction`` | 0.3 | – | anisotropic friction along the wheel axle, relative to rolling direction: skid-steer wheels must slide sideways when turning, and with isotropic friction pybullet's stick-slip made the yaw response erratic. It also sets the cross-slope limit: at 0.15 the robot slid sideways off any slope over ~9° (measured, `tr_forest.envs.limits`), at 0.3 it holds 15° |
"""

from __future__ import annotations

import weakref

import numpy as np
import pybullet as p

from tr_forest import validation as V
from tr_forest.envs.robot import CameraSensor, Lidar, Robot
from tr_forest.envs.scene import Scene
from tr_forest.envs.world import World
from tr_forest.trail.camera import CameraModel


def check_beams_deg(beams_deg) -> tuple[float, ...]:
    """``lidar_beams_deg`` as a tuple of floats: 1 to 16 elevations in [-45, 45] degrees."""
    values = V.check_float_list("lidar_beams_deg", beams_deg, -45.0, 45.0)
    if len(values) > 16:
        raise ValueError(f"lidar_beams_deg must list 1 to 16 beam elevations (degrees), got {len(values)}")
    return tuple(values)


def _disconnect(client: int) -> None:
    if p.isConnected(client):
        p.disconnect(client)


class ForestSim:
    """A pybullet forest with one robot: owns the client and the physics clock, and composes the `Scene`
    (``build(world)``, ``set_lighting``) with the `Robot` and its sensors (``reset_robot``, ``step``, ``render``,
    ``lidar``, ``base_state``, ``wheel_speeds``, ``obstacle_contacts``)."""

    def __init__(
        self,
        camera: CameraModel | None = None,
        physics_hz: float = 240.0,
        control_hz: float = 10.0,
        lidar_rays: int = 72,
        lidar_max_range_m: float = 12.0,
        lidar_height_m: float = 0.22,
        lidar_noise_std_m: float = 0.005,
        lidar_beams_deg=(0.0,),
        lidar_ground_clearance_m: float | None = None,
        wheel_force_n: float = 30.0,
        track_scale: float = 1.2,
        wheel_axle_friction: float = 0.3,
        lighting_effects: bool = True,
    ):
        control_hz = V.check_float("control_hz", control_hz, 0.0, low_open=True)
        physics_hz = V.check_float("physics_hz", physics_hz, control_hz)
        if abs(physics_hz / control_hz - round(physics_hz / control_hz)) > 1e-6:
            raise ValueError(f"physics_hz / control_hz must be an integer, got {physics_hz}/{control_hz}")
        lidar_rays = V.check_int("lidar_rays", lidar_rays, 4, 2048)
        lidar_max_range_m = V.check_float("lidar_max_range_m", lidar_max_range_m, 0.5, 100.0)
        lidar_height_m = V.check_float("lidar_height_m", lidar_height_m, 0.0, low_open=True)
        lidar_noise_std_m = V.check_float("lidar_noise_std_m", lidar_noise_std_m, 0.0)
        lidar_beams_deg = check_beams_deg(lidar_beams_deg)
        if lidar_ground_clearance_m is not None:
            lidar_ground_clearance_m = V.check_float("lidar_ground_clearance_m", lidar_ground_clearance_m, 0.0, 1.0,
                                                     low_open=True)
        wheel_force_n = V.check_float("wheel_force_n", wheel_force_n, 0.0, low_open=True)
        track_scale = V.check_float("track_scale", track_scale, 0.0, low_open=True)
        wheel_axle_friction = V.check_float("wheel_axle_friction", wheel_axle_friction, 0.0, low_open=True)
        lighting_effects = V.check_bool("lighting_effects", lighting_effects)
        if camera is not None and not isinstance(camera, CameraModel):
            raise ValueError(f"camera must be a CameraModel or None, got {camera!r}")
        self.physics_hz, self.control_hz = physics_hz, control_hz
        self.substeps = int(round(physics_hz / control_hz))

        self._sensor_args = {"camera": camera or CameraModel(),
                             "wheel": (wheel_force_n, track_scale, wheel_axle_friction),
                             "lidar": (lidar_rays, lidar_max_range_m, lidar_height_m, lidar_noise_std_m,
                                       lidar_beams_deg, lidar_ground_clearance_m),
                             "lighting_effects": lighting_effects}
        self._connect()
        self.camera = self.camera_sensor.camera
        self.lidar_angles_rad, self.lidar_max_range_m = self.lidar_sensor.angles_rad, self.lidar_sensor.max_range_m

    def _connect(self) -> None:
        """A new pybullet client with the scene, the robot and its sensors in it."""
        args = self._sensor_args
        self.client = p.connect(p.DIRECT)
        # An env dropped without close() still frees its client once garbage-collected. (Clients are not reused
        # across sims: body ids would then depend on the process's history, and with them the order of contact
        # constraints, so a new env would no longer be bit-identical to one in a fresh process.)
        self._finalizer = weakref.finalize(self, _disconnect, self.client)
        self._p = dict(physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, **self._p)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.physics_hz, numSolverIterations=10,
                                    deterministicOverlappingPairs=1, **self._p)
        # Order matters for bit-identical worlds: textures (in the scene) are loaded before the robot is created.
        self.scene = Scene(self.client, lighting_effects=args["lighting_effects"])
        self.robot = Robot(self.client, *args["wheel"])
        self.camera_sensor = CameraSensor(self.client, args["camera"])
        self.lidar_sensor = Lidar(self.client, *args["lidar"])

    @property
    def world(self) -> World | None:
        return self.scene.world

    # ----------------------------------------------------------------------------------------------- world
    def build(self, world: World) -> None:
        """Lay out ``world`` in a client of its own, replacing the previous world and its client.

        Why a new client: bodies reused from an earlier world keep that world's ids, and the ids set the order of
        the contact constraints, so the same world driven with the same commands ended up to 8 mm apart after 6 s
        depending on the worlds built before it in the process. A fresh client per world makes every episode a
        function of its world and seed alone (an evaluation worker's earlier episodes no longer matter). It costs
        about 0.05 s per build over re-posing pooled bodies (0.24 against 0.19 s for a Map B world) and memory
        stays flat, since a disconnect frees everything the client held."""
        if self.scene.world is not None:
            self._finalizer()
            self._connect()
        self.scene.build(world)

    def set_lighting(self, rng, shadow_probability: float = 0.0) -> None:
        """Draw the episode's sun and the lighting layer's episode state."""
        self.scene.set_lighting(rng, shadow_probability)

    def add_test_obstacle(self, xy, radius: float, height: float = 1.0) -> int:
        """A trunk-like cylinder obstacle (for tests and demos): counted in collisions, seen by the LiDAR. It lives
        until the next ``build``."""
        return self.scene.add_test_obstacle(xy, radius, height)

    # ----------------------------------------------------------------------------------------------- robot
    def reset_robot(self, pose_xy_yaw) -> None:
        """Place the robot at (x, y, yaw) on the ground and let the suspension settle for 0.1 s, so the first
        observation is not of a falling robot."""
        x, y, _ = (float(v) for v in pose_xy_yaw)
        self.robot.place(pose_xy_yaw, self.scene.ground_z((x, y)))
        for _ in range(int(self.physics_hz * 0.1)):
            p.stepSimulation(**self._p)

    def step(self, v: float, omega: float) -> None:
        """Run one control tick with wheel velocity targets from the (v, omega) command."""
        self.robot.drive(v, omega)
        for _ in range(self.substeps):
            p.stepSimulation(**self._p)

    # ----------------------------------------------------------------------------------------------- sensors
    def base_state(self):
        """(ground point under the chassis centre (3,), rotation robot->world (3, 3), linear vel (3,), angular vel (3,))."""
        return self.robot.base_state()

    def wheel_speeds(self) -> np.ndarray:
        """Wheel angular velocities (rad/s), FL, RL, FR, RR: what the wheel encoders measure."""
        return self.robot.wheel_speeds()

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera image (H, W, 3) uint8 and the exact trail mask (H, W) bool from the segmentation buffer."""
        ground, rot, _, _ = self.robot.base_state()
        return self.camera_sensor.render(self.scene, ground, rot)

    def lidar(self, rng=None) -> np.ndarray:
        """LiDAR ranges (m), ``lidar_rays`` of them; with ``rng``, range noise on every return."""
        ground, rot, _, _ = self.robot.base_state()
        return self.lidar_sensor.scan(ground, rot, rng, ground_height=self._ground_height)

    def _ground_height(self, xy: np.ndarray) -> np.ndarray:
        terrain = self.scene.world.terrain
        return terrain.height(xy) if terrain.amplitude else np.zeros(len(xy))

    def obstacle_contacts(self) -> set[int]:
        """Ids of obstacle bodies (trunks, bushes, rocks, logs) touching the robot now."""
        return self.robot.contacts(self.scene.obstacle_ids)

    def close(self) -> None:
        self._finalizer()  # disconnects once; later calls do nothing
        self.client = None
        self._p = dict(physicsClientId=-1)  # a closed sim cannot touch the client another sim now uses
