"""`ForestSim`: one pybullet DIRECT client holding a forest `World` and a skid-steer robot. Knows nothing of TorchRL.

Speed comes from low-poly meshes (6-sided trunks, 20-face canopies), shapes cached per client and reused across
worlds, textures loaded once per client (tinted per world through ``rgbaColor``), and a world rebuilt only when
the map seed changes. Physics runs ``physics_hz / control_hz`` sub-steps per control tick.

Robot (the paper's platform): chassis 0.5 x 0.4 x 0.3 m overall (box 0.5 x 0.4 x 0.21 m over 9 cm ground clearance),
four 0.1 m-radius wheels, skid-steer: the (v, omega) command becomes left/right wheel velocity targets.

| parameter | default | unit | effect |
|---|---|---|---|
| ``physics_hz`` | 240 | Hz | physics sub-step rate |
| ``control_hz`` | 10 | Hz | rate of ``step``: one command, one set of sensor readings |
| ``lidar_rays`` | 72 | – | rays of the 2D LiDAR, evenly over 360° starting straight behind (−180°) |
| ``lidar_max_range_m`` | 12 | m | LiDAR range; no return reads as this value |
| ``lidar_height_m`` | 0.22 | m | height of the scan plane above the ground (low rocks below it are not seen) |
| ``lidar_noise_std_m`` | 0.005 | m | Gaussian range noise |
| ``wheel_force_n`` | 30 | N·m | motor torque limit per wheel |
| ``lighting_effects`` | True | – | draw canopy shade, trunk shadows, sun flecks, wet soil, leaf litter and exposure changes over each frame (`tr_forest.envs.lighting`); False: pybullet's plain shading |
| ``track_scale`` | 1.2 | – | effective track width / geometric track, calibrated on flat ground so the yaw rate follows the command (0.8, 1.06, 2.4, 0.27 rad/s measured for (v, omega) = (0, 1), (0.5, 1), (0.8, 2), (0.5, 0.3)) |
| ``wheel_axle_friction`` | 0.3 | – | anisotropic friction along the wheel axle, relative to rolling direction: skid-steer wheels must slide sideways when turning, and with isotropic friction pybullet's stick-slip made the yaw response erratic. It also sets the cross-slope limit: at 0.15 the robot slid sideways off any slope over ~9° (measured, `tr_forest.envs.limits`), at 0.3 it holds 15° |
"""

from __future__ import annotations

import atexit
import colorsys
import hashlib
import os
import shutil
import tempfile
import weakref
from typing import ClassVar

import cv2
import numpy as np
import pybullet as p

from tr_forest.camera import CameraModel
from tr_forest.envs.lighting import LightingLayer
from tr_forest.envs.world import TRAIL_STEP_M, Trail, World, terrain_half_extent_m

WHEEL_RADIUS_M = 0.1
WHEEL_WIDTH_M = 0.08
CHASSIS_HALF_EXTENTS = (0.25, 0.2, 0.105)
CHASSIS_CENTRE_HEIGHT_M = 0.09 + 0.105  # ground clearance + half box height, at rest on flat ground
WHEEL_OFFSETS = [(0.17, 0.24), (-0.17, 0.24), (0.17, -0.24), (-0.17, -0.24)]  # FL, RL, FR, RR (x, y)
LEFT_WHEELS, RIGHT_WHEELS = (0, 1), (2, 3)
TRACK_M = 0.48


PIECE_LENGTH_M = 0.3  # chord length of one trail-surface piece


def _q(x: float, step: float) -> float:
    """Quantise a size so that pooled shapes are reused across worlds."""
    return round(max(step, round(float(x) / step) * step), 4)


def _quat_to_matrix(q) -> np.ndarray:
    return np.array(p.getMatrixFromQuaternion(q)).reshape(3, 3)


def _prism(sides: int = 6):
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    verts = [[np.cos(a), np.sin(a), z] for z in (-0.5, 0.5) for a in ang]
    idx = []
    for i in range(sides):
        j = (i + 1) % sides
        idx += [i, j, sides + i, j, sides + j, sides + i]
    normals = [[np.cos(a), np.sin(a), 0.0] for _ in (0, 1) for a in ang]
    uvs = [[i / sides * 2, z + 0.5] for z in (-0.5, 0.5) for i in range(sides)]
    return verts, idx, normals, uvs


def _icosahedron():
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=float)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    f = [0, 11, 5, 0, 5, 1, 0, 1, 7, 0, 7, 10, 0, 10, 11, 1, 5, 9, 5, 11, 4, 11, 10, 2, 10, 7, 6, 7, 1, 8,
         3, 9, 4, 3, 4, 2, 3, 2, 6, 3, 6, 8, 3, 8, 9, 4, 9, 5, 2, 4, 11, 6, 2, 10, 8, 6, 7, 9, 8, 1]
    uvs = (v[:, :2] * 0.5 + 0.5).tolist()
    return v.tolist(), f, v.tolist(), uvs


def _noise(rng, size: int, scales=(4, 8, 16, 32), weights=(0.4, 0.3, 0.2, 0.1)) -> np.ndarray:
    """Tileable-ish fractal value noise in [0, 1]."""
    out = np.zeros((size, size))
    for s, w in zip(scales, weights):
        grid = rng.random((s, s))
        out += w * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
    out -= out.min()
    return out / max(out.max(), 1e-9)


class TextureLibrary:
    """A few procedural texture variants per material, written to a temp dir and loaded once per client.

    Textures carry pattern and some hue variation; the per-world colour comes from ``rgbaColor`` (pybullet's
    TinyRenderer multiplies the two)."""

    MATERIALS = ("ground", "trail", "bark", "foliage", "rock")

    def __init__(self, client: int, variants: int = 4, size: int = 128, seed: int = 12345):
        rng = np.random.default_rng(seed)
        self.ids: dict[str, list[int]] = {}
        with tempfile.TemporaryDirectory(prefix="tr_forest_tex_") as tmp:
            for mat in self.MATERIALS:
                self.ids[mat] = []
                for k in range(variants):
                    img = self._make(mat, rng, size)
                    path = os.path.join(tmp, f"{mat}_{k}.png")
                    cv2.imwrite(path, cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
                    self.ids[mat].append(p.loadTexture(path, physicsClientId=client))

    @staticmethod
    def _make(material: str, rng, size: int) -> np.ndarray:
        n1, n2 = _noise(rng, size), _noise(rng, size, scales=(16, 32, 64), weights=(0.5, 0.3, 0.2))
        if material == "ground":
            # Grass and moss with patches of brown leaf litter: litter shares the trail's hue on purpose.
            litter = (_noise(rng, size, scales=(3, 6, 12), weights=(0.5, 0.3, 0.2)) > 0.55).astype(float)
            litter = cv2.GaussianBlur(litter, (0, 0), 2.0)
            green = np.stack([0.55 + 0.3 * n2, 0.85 + 0.15 * n2, 0.45 + 0.25 * n2], -1)
            brown = np.stack([1.0 + 0 * n2, 0.72 + 0.15 * n2, 0.45 + 0.2 * n2], -1)
            rgb = green * (1 - litter[..., None]) + brown * litter[..., None]
            rgb *= (0.6 + 0.4 * n1)[..., None]
        elif material == "trail":
            pebbles = (rng.random((size, size)) > 0.985).astype(float)
            pebbles = cv2.GaussianBlur(pebbles, (0, 0), 0.8) * 3
            base = 0.75 + 0.25 * n2 + 0.2 * pebbles
            rgb = np.stack([base, base * (0.95 + 0.05 * n1), base * (0.9 + 0.1 * n1)], -1)
            rgb *= (0.8 + 0.2 * n1)[..., None]
            # Fallen leaves and moss on the trail: greener, darker blotches that colour thresholds miss.
            leaves = (_noise(rng, size, scales=(12, 24, 48), weights=(0.3, 0.4, 0.3)) > 0.64).astype(float)
            leaves = cv2.GaussianBlur(leaves, (0, 0), 1.0)[..., None]
            rgb = rgb * (1 - leaves) + leaves * np.array([0.45, 0.6, 0.3]) * (0.7 + 0.3 * n1[..., None])
        elif material == "bark":
            streaks = cv2.resize(rng.random((size, 8)), (size, size), interpolation=cv2.INTER_CUBIC)
            base = 0.6 + 0.4 * (0.6 * streaks + 0.4 * n2)
            rgb = np.stack([base, base, base], -1)
        elif material == "foliage":
            leaves = (rng.random((size, size)) > 0.5).astype(float)
            leaves = cv2.GaussianBlur(leaves, (0, 0), 1.2)
            base = 0.55 + 0.45 * (0.5 * leaves + 0.5 * n1)
            hue_shift = 0.15 * n2
            rgb = np.stack([base * (0.8 + hue_shift), base, base * (0.8 - hue_shift)], -1)
        else:  # rock
            base = 0.6 + 0.4 * n2
            rgb = np.stack([base, base, base * 0.97], -1)
        return (np.clip(rgb, 0, 1) * 255).astype(np.uint8)

    def pick(self, material: str, rng) -> int:
        return self.ids[material][int(rng.integers(len(self.ids[material])))]


class MeshFiles:
    """Meshes handed to pybullet as OBJ files, written once per process and named by their content.

    pybullet never frees a mesh passed in memory (``createVisualShape``/``createCollisionShape`` with
    ``vertices=``): about 6 MiB per 121 x 121 ground grid, kept after ``disconnect`` and after ``resetSimulation``
    alike (measured: 6.1 MiB per connect/create/disconnect cycle, 0.003 MiB with the same mesh loaded from a file).
    So every mesh goes through a file: identical meshes share one, and the directory is removed at exit."""

    _dir: ClassVar[str | None] = None
    _paths: ClassVar[dict[str, str]] = {}  # content hash -> file

    @classmethod
    def path(cls, vertices, indices, uvs, normals) -> str:
        v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        uv = np.asarray(uvs, dtype=np.float64).reshape(-1, 2)
        n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        faces = np.asarray(indices, dtype=np.int64).reshape(-1, 3) + 1  # OBJ indices start at 1
        if not (len(v) == len(uv) == len(n)) or faces.min(initial=1) < 1 or faces.max(initial=1) > len(v):
            raise ValueError(f"mesh arrays disagree: {len(v)} vertices, {len(uv)} uvs, {len(n)} normals, "
                             f"face indices in [{faces.min(initial=1) - 1}, {faces.max(initial=1) - 1}]")
        # repr-exact decimals: the file parses back to the same float32 values pybullet took from memory
        lines = [f"v {a!r} {b!r} {c!r}" for a, b, c in v.tolist()]
        lines += [f"vt {a!r} {b!r}" for a, b in uv.tolist()]
        lines += [f"vn {a!r} {b!r} {c!r}" for a, b, c in n.tolist()]
        lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in faces.tolist()]
        text = "\n".join(lines) + "\n"
        key = hashlib.sha1(text.encode()).hexdigest()
        if key not in cls._paths:
            if cls._dir is None:
                cls._dir = tempfile.mkdtemp(prefix="tr_forest_meshes_")
                atexit.register(shutil.rmtree, cls._dir, True)
            file = os.path.join(cls._dir, f"{key}.obj")
            with open(file, "w") as f:
                f.write(text)
            cls._paths[key] = file
        return cls._paths[key]


def _disconnect(client: int) -> None:
    if p.isConnected(client):
        p.disconnect(client)


class ForestSim:
    """A pybullet forest with one robot. ``build(world)`` lays out a world; ``reset_robot``/``step``/sensors."""

    def __init__(
        self,
        camera: CameraModel | None = None,
        physics_hz: float = 240.0,
        control_hz: float = 10.0,
        lidar_rays: int = 72,
        lidar_max_range_m: float = 12.0,
        lidar_height_m: float = 0.22,
        lidar_noise_std_m: float = 0.005,
        wheel_force_n: float = 30.0,
        track_scale: float = 1.2,
        wheel_axle_friction: float = 0.3,
        lighting_effects: bool = True,
    ):
        if physics_hz <= 0 or control_hz <= 0 or physics_hz < control_hz:
            raise ValueError(f"need physics_hz >= control_hz > 0, got physics_hz={physics_hz}, control_hz={control_hz}")
        if abs(physics_hz / control_hz - round(physics_hz / control_hz)) > 1e-6:
            raise ValueError(f"physics_hz / control_hz must be an integer, got {physics_hz}/{control_hz}")
        if not 4 <= lidar_rays <= 2048:
            raise ValueError(f"lidar_rays must be within [4, 2048], got {lidar_rays}")
        if not 0.5 <= lidar_max_range_m <= 100:
            raise ValueError(f"lidar_max_range_m must be within [0.5, 100] m, got {lidar_max_range_m}")
        self.camera = camera or CameraModel()
        self.physics_hz, self.control_hz = float(physics_hz), float(control_hz)
        self.substeps = int(round(physics_hz / control_hz))
        self.lidar_rays, self.lidar_max_range_m = int(lidar_rays), float(lidar_max_range_m)
        self.lidar_height_m, self.lidar_noise_std_m = float(lidar_height_m), float(lidar_noise_std_m)
        self.lidar_angles_rad = -np.pi + np.arange(self.lidar_rays) * (2 * np.pi / self.lidar_rays)
        self._lidar_start_radius_m = 0.34  # outside the chassis box, so rays never hit the robot itself
        self.wheel_force_n, self.track_scale = float(wheel_force_n), float(track_scale)
        self.wheel_axle_friction = float(wheel_axle_friction)

        self.client = p.connect(p.DIRECT)
        # An env dropped without close() still frees its client once garbage-collected. (Clients are not reused
        # across sims: body ids would then depend on the process's history, and with them the order of contact
        # constraints, so a new env would no longer be bit-identical to one in a fresh process.)
        self._finalizer = weakref.finalize(self, _disconnect, self.client)
        self._p = dict(physicsClientId=self.client)
        p.setGravity(0, 0, -9.81, **self._p)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / self.physics_hz, numSolverIterations=10,
                                    deterministicOverlappingPairs=1, **self._p)
        self.textures = TextureLibrary(self.client)
        self.lighting = LightingLayer(enabled=lighting_effects)
        cx, cy = self.camera.principal_point
        u, v = np.meshgrid(np.arange(self.camera.width_px) + 0.5, np.arange(self.camera.height_px) + 0.5)
        f = self.camera.focal_px
        self._pixel_rays = np.stack([(u - cx) / f, (v - cy) / f, np.ones_like(u)], -1)  # camera frame, z = 1
        self._shape_cache: dict[tuple, int] = {}
        self._pool: dict[tuple, list[int]] = {}
        self._in_use: dict[tuple, int] = {}
        self._active: list[int] = []
        self.obstacle_ids: set[int] = set()
        self.trail_ids: np.ndarray = np.zeros(0, dtype=np.int64)
        self.world: World | None = None
        self.robot = self._make_robot()
        self.light = dict(lightDirection=[1, 1, 2], lightColor=[1, 1, 1], lightAmbientCoeff=0.5,
                          lightDiffuseCoeff=0.5, lightSpecularCoeff=0.05, shadow=0)
        self._proj = p.computeProjectionMatrixFOV(self.camera.fov_deg, self.camera.aspect, self.camera.near_m,
                                                  self.camera.far_m)

    # ----------------------------------------------------------------------------------------------- shapes
    def _cached(self, key: tuple, make):
        if key not in self._shape_cache:
            self._shape_cache[key] = make()
        return self._shape_cache[key]

    def _mesh_visual(self, kind: str, scale: tuple[float, float, float]) -> int:
        scale = tuple(round(float(s), 2) for s in scale)

        def make():
            v, i, n, uv = _prism() if kind == "prism" else _icosahedron()
            return p.createVisualShape(p.GEOM_MESH, fileName=MeshFiles.path(v, i, uv, n), meshScale=scale,
                                       **self._p)

        return self._cached(("vis", kind, scale), make)

    def _cylinder_collision(self, radius: float, height: float) -> int:
        r, h = round(float(radius), 2), round(float(height), 2)
        return self._cached(("col_cyl", r, h),
                            lambda: p.createCollisionShape(p.GEOM_CYLINDER, radius=r, height=h, **self._p))

    def _sphere_collision(self, radius: float) -> int:
        r = round(float(radius), 2)
        return self._cached(("col_sph", r), lambda: p.createCollisionShape(p.GEOM_SPHERE, radius=r, **self._p))

    # ----------------------------------------------------------------------------------------------- robot
    def _make_robot(self) -> int:
        chassis_col = p.createCollisionShape(p.GEOM_BOX, halfExtents=CHASSIS_HALF_EXTENTS, **self._p)
        chassis_vis = p.createVisualShape(p.GEOM_BOX, halfExtents=CHASSIS_HALF_EXTENTS,
                                          rgbaColor=[0.85, 0.45, 0.1, 1], **self._p)
        wheel_orn = p.getQuaternionFromEuler([np.pi / 2, 0, 0])
        wheel_col = p.createCollisionShape(p.GEOM_CYLINDER, radius=WHEEL_RADIUS_M, height=WHEEL_WIDTH_M,
                                           collisionFrameOrientation=wheel_orn, **self._p)
        wheel_vis = p.createVisualShape(p.GEOM_CYLINDER, radius=WHEEL_RADIUS_M, length=WHEEL_WIDTH_M,
                                        visualFrameOrientation=wheel_orn, rgbaColor=[0.1, 0.1, 0.1, 1], **self._p)
        z_wheel = WHEEL_RADIUS_M - CHASSIS_CENTRE_HEIGHT_M
        robot = p.createMultiBody(
            baseMass=8.0, baseCollisionShapeIndex=chassis_col, baseVisualShapeIndex=chassis_vis,
            basePosition=[0, 0, CHASSIS_CENTRE_HEIGHT_M],
            linkMasses=[0.5] * 4, linkCollisionShapeIndices=[wheel_col] * 4, linkVisualShapeIndices=[wheel_vis] * 4,
            linkPositions=[[x, y, z_wheel] for x, y in WHEEL_OFFSETS], linkOrientations=[[0, 0, 0, 1]] * 4,
            linkInertialFramePositions=[[0, 0, 0]] * 4, linkInertialFrameOrientations=[[0, 0, 0, 1]] * 4,
            linkParentIndices=[0] * 4, linkJointTypes=[p.JOINT_REVOLUTE] * 4, linkJointAxis=[[0, 1, 0]] * 4,
            **self._p,
        )
        for j in range(4):
            p.changeDynamics(robot, j, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0,
                             anisotropicFriction=[1.0, self.wheel_axle_friction, 1.0], **self._p)
            p.setJointMotorControl2(robot, j, p.VELOCITY_CONTROL, targetVelocity=0, force=0, **self._p)
        p.changeDynamics(robot, -1, lateralFriction=0.5, **self._p)
        return robot

    # ----------------------------------------------------------------------------------------------- world
    # pybullet frees neither the mesh data nor the renderer's copy of a removed body (≈1.8 MB per Map-A world
    # when bodies were created and removed per world). So bodies are pooled by shape: a new world re-poses and
    # re-tints the bodies it needs, and parks the rest far below the ground (out of the camera's far plane), each
    # on its own spot so the broadphase sees no overlapping pairs. Sizes are quantised (`_q`) so a bounded set of
    # shapes serves every world. The pool holds, per shape, the most bodies any one world needed, so it still
    # grows slowly with the number of worlds seen (Map A: 571 bodies after 1 world, 2005 after 200, 2340 after
    # 1000, with RSS +21 MiB over those last 800 worlds); benchmarks/soak.py and tests/test_leaks.py measure it.
    @staticmethod
    def _park_position(k: int) -> tuple[float, float, float]:
        return (5000.0 + 25.0 * (k % 200), 5000.0 + 25.0 * (k // 200), -500.0)

    def _acquire(self, key: tuple, create, position, orientation=(0, 0, 0, 1), obstacle: bool = False) -> int:
        pool = self._pool.setdefault(key, [])
        n = self._in_use.get(key, 0)
        if n < len(pool):
            body = pool[n]
        else:
            # Created unrotated, then posed like a reused body: pybullet's pose after createMultiBody differs in
            # the last bits from the one after resetBasePositionAndOrientation, and a grazing LiDAR ray turns that
            # into a range difference, so a world would not be bit-identical after a rebuild.
            body = create(position, (0, 0, 0, 1))
            pool.append(body)
        p.resetBasePositionAndOrientation(body, position, orientation, **self._p)
        self._in_use[key] = n + 1
        self._active.append(body)
        if obstacle:
            self.obstacle_ids.add(body)
        return body

    def _body(self, collision: int, visual: int):
        return lambda pos, orn: p.createMultiBody(0, collision, visual, basePosition=pos, baseOrientation=orn,
                                                  **self._p)

    def build(self, world: World) -> None:
        """Lay out ``world``, replacing the previous one (bodies, shapes and textures come from client pools)."""
        for k, body in enumerate(self._active):
            p.resetBasePositionAndOrientation(body, self._park_position(k), (0, 0, 0, 1), **self._p)
        self._active, self._in_use, self.obstacle_ids = [], {}, set()
        self.world = world
        rng = np.random.default_rng([world.seed, 7])
        pal = world.palette
        self._build_ground(world, rng)
        self.trail_texture = self.textures.pick("trail", rng)
        trail_ids: list[int] = []
        for trail in world.trails:
            trail_ids += self._build_trail(world, trail, rng)
        self.trail_ids = np.array(trail_ids, dtype=np.int64)
        self._build_trees(world, rng)
        self._build_discs(world.bushes, "bush", pal["bush"], rng, height_factor=0.7)
        self._build_discs(world.rocks, "rock", pal["rock"], rng, height_factor=0.55,
                          alt_rgb=pal["trail"], alt_probability=0.35)
        self._build_cylinders(world.logs, pal["log"], rng, obstacle=True, lift=1.0, material="bark")
        self._build_cylinders(world.roots, pal["log"] * 0.8, rng, obstacle=False, lift=0.35, material="bark")
        self._build_low_branches(world, pal["bark"], rng)
        self._build_dirt_patches(world, rng)
        self.lighting.build_world(world)

    def _tint(self, body: int, rgb, texture: int | None, rng, jitter: float = 0.08) -> None:
        h, s, v = colorsys.rgb_to_hsv(*np.clip(rgb, 0, 1))
        rgb = colorsys.hsv_to_rgb((h + rng.uniform(-0.02, 0.02)) % 1.0, np.clip(s + rng.uniform(-jitter, jitter), 0, 1),
                                  np.clip(v * rng.uniform(1 - jitter, 1 + jitter), 0, 1))
        kw = dict(rgbaColor=[*rgb, 1.0])
        if texture is not None:
            kw["textureUniqueId"] = texture
        p.changeVisualShape(body, -1, **kw, **self._p)

    def _build_ground(self, world: World, rng) -> None:
        """One ground mesh per terrain variant (flat maps share one), covering every world the spec can make."""
        half = terrain_half_extent_m(world.spec)
        key = ("ground", world.terrain.key, half)

        def create(pos, orn):
            step = 1.0
            xs = np.arange(-half, half + step, step)
            X, Y = np.meshgrid(xs, xs)
            Z = world.terrain.height(np.stack([X, Y], -1))
            verts = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
            nx = len(xs)
            a = (np.arange(nx - 1)[:, None] * nx + np.arange(nx - 1)[None, :]).ravel()
            idx = np.stack([a, a + 1, a + nx, a + 1, a + nx + 1, a + nx], 1).ravel()
            uvs = verts[:, :2] / 3.0  # texture tile every 3 m
            mesh = MeshFiles.path(verts, idx, uvs, self._grid_normals(world, verts))
            vis = p.createVisualShape(p.GEOM_MESH, fileName=mesh, **self._p)
            if world.terrain.amplitude > 0:
                col = p.createCollisionShape(p.GEOM_MESH, fileName=mesh, flags=p.GEOM_FORCE_CONCAVE_TRIMESH,
                                             **self._p)
            else:
                col = p.createCollisionShape(p.GEOM_PLANE, **self._p)
            body = p.createMultiBody(0, col, vis, basePosition=pos, baseOrientation=orn, **self._p)
            p.changeDynamics(body, -1, lateralFriction=1.0, **self._p)
            return body

        self.ground_id = self._acquire(key, create, (0, 0, 0))
        self._tint(self.ground_id, world.palette["ground"], self.textures.pick("ground", rng), rng)

    @staticmethod
    def _grid_normals(world: World, verts: np.ndarray) -> np.ndarray:
        e = 0.05
        h = world.terrain.height
        dx = (h(verts[:, :2] + [e, 0]) - h(verts[:, :2] - [e, 0])) / (2 * e)
        dy = (h(verts[:, :2] + [0, e]) - h(verts[:, :2] - [0, e])) / (2 * e)
        n = np.stack([-dx, -dy, np.ones_like(dx)], 1)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    TRAIL_UV_VARIANTS = 8  # pieces of one size share a mesh: random texture offsets hide the repeat

    def _trail_piece_visual(self, width: float, length: float, variant: int) -> int:
        def make():
            xs, ys = np.array([-0.5, 0.5]) * length, np.linspace(-0.5, 0.5, 3) * width
            verts = [[x, y, 0.0] for x in xs for y in ys]
            du, dv = (variant * 0.618) % 1.0, (variant * 0.377) % 1.0
            uvs = [[y / 1.5 + du, x / 1.5 + dv] for x in xs for y in ys]
            idx = [0, 3, 1, 1, 3, 4, 1, 4, 2, 2, 4, 5]
            return p.createVisualShape(p.GEOM_MESH, fileName=MeshFiles.path(verts, idx, uvs, [[0, 0, 1]] * 6),
                                       **self._p)

        return self._cached(("trail_vis", width, length, variant), make)

    def _build_trail(self, world: World, trail: Trail, rng) -> list[int]:
        """The trail surface as overlapping flat pieces (visual only), the source of ``trail_mask_gt``. Each piece
        is a rectangle along one 0.3 m chord, lengthened so consecutive pieces overlap and leave no gap at bends,
        and tilted to the terrain's local slope."""
        stride = max(1, int(round(PIECE_LENGTH_M / TRAIL_STEP_M)))
        pts, widths = trail.points, trail.widths
        lift = 0.02 if world.terrain.amplitude == 0 else 0.05
        tex = self.trail_texture
        colour = world.palette["trail"]
        bodies = []
        for i in range(0, len(pts) - 1, stride):
            j = min(i + stride, len(pts) - 1)
            a, b = pts[i], pts[j]
            centre = 0.5 * (a + b)
            yaw = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
            width = _q(max(widths[i], widths[j]), 0.05)
            # Overlap covers the wedge a bend opens at the outer edge: (w / 2) * kappa_max * chord, shared by two pieces.
            length = float(np.linalg.norm(b - a)) + 0.06 + 0.06 * width
            length = _q(length, 0.02)
            # Overlapping pieces sit 1 mm apart in height: coplanar ones would be drawn in body-id order, and
            # body ids depend on the worlds built before, so the same world would render differently.
            z = world.terrain.height(centre) + lift + 0.001 * (len(self._active) % 4)
            roll, pitch = self._terrain_tilt(world, centre, yaw)
            orn = p.getQuaternionFromEuler([roll, pitch, yaw])
            variant = int(rng.integers(self.TRAIL_UV_VARIANTS))
            body = self._acquire(("trail", width, length, variant),
                                 self._body(-1, self._trail_piece_visual(width, length, variant)),
                                 (centre[0], centre[1], z), orn)
            self._tint(body, colour, tex, rng, jitter=0.0)
            bodies.append(body)
        return bodies

    @staticmethod
    def _terrain_tilt(world: World, xy, yaw: float) -> tuple[float, float]:
        if world.terrain.amplitude == 0:
            return 0.0, 0.0
        e = 0.25
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        left = np.array([-fwd[1], fwd[0]])
        h = world.terrain.height
        slope_f = (h(xy + e * fwd) - h(xy - e * fwd)) / (2 * e)
        slope_l = (h(xy + e * left) - h(xy - e * left)) / (2 * e)
        return float(np.arctan(slope_l)), float(-np.arctan(slope_f))

    def _disc_visual(self, rx: float, ry: float) -> int:
        def make():
            ang = np.linspace(0, 2 * np.pi, 10, endpoint=False)
            wobble = 1.0 + 0.15 * np.sin(3 * ang + 0.7)  # irregular outline, not a perfect ellipse
            verts = [[0.0, 0.0, 0.0]] + [[rx * c * k, ry * s * k, 0.0] for c, s, k in zip(np.cos(ang), np.sin(ang), wobble)]
            uvs = [[v[0] / 1.5, v[1] / 1.5] for v in verts]
            idx = []
            for i in range(10):
                idx += [0, 1 + i, 1 + (i + 1) % 10]
            return p.createVisualShape(p.GEOM_MESH, fileName=MeshFiles.path(verts, idx, uvs, [[0, 0, 1]] * len(verts)),
                                       **self._p)

        return self._cached(("disc_vis", rx, ry), make)

    def _build_dirt_patches(self, world: World, rng) -> None:
        """Bare earth that looks like the trail (same texture and tint) but is not trail: 1.5 cm above the ground,
        below the trail surface (2 cm), so where a patch touches the trail the trail is drawn."""
        tex = self.trail_texture
        lift = 0.015 if world.terrain.amplitude == 0 else 0.035
        for cx, cy, yaw, r in world.dirt_patches:
            rx, ry = _q(r, 0.1), _q(r * rng.uniform(0.5, 1.0), 0.1)
            roll, pitch = self._terrain_tilt(world, np.array([cx, cy]), yaw)
            body = self._acquire(("dirt", rx, ry), self._body(-1, self._disc_visual(rx, ry)),
                                 (cx, cy, world.terrain.height(np.array([cx, cy])) + lift),
                                 p.getQuaternionFromEuler([roll, pitch, yaw]))
            self._tint(body, world.palette["trail"], tex, rng, jitter=0.1)

    def _ground_z(self, world: World, xy) -> float:
        return float(world.terrain.height(np.asarray(xy, dtype=np.float64)))

    def _build_trees(self, world: World, rng) -> None:
        pal = world.palette
        bark_tex, leaf_tex = self.textures.pick("bark", rng), self.textures.pick("foliage", rng)
        for x, y, r, h in world.trees:
            z0 = self._ground_z(world, (x, y))
            r, h = _q(r, 0.03), _q(h, 1.0)
            trunk = self._acquire(("trunk", r, h), self._body(self._cylinder_collision(r, h),
                                                              self._mesh_visual("prism", (r, r, h))),
                                  (x, y, z0 + h / 2 - 0.05), obstacle=True)
            self._tint(trunk, pal["bark"], bark_tex, rng)
            crown = _q(rng.uniform(1.2, 2.6) * (0.6 + r * 2), 0.25)
            crown_h = _q(crown * rng.uniform(0.7, 1.3), 0.25)
            canopy = self._acquire(("canopy", crown, crown_h), self._body(-1, self._mesh_visual(
                "ico", (crown, crown, crown_h))), (x, y, z0 + h - 0.3 * crown_h))
            self._tint(canopy, pal["canopy"], leaf_tex, rng, jitter=0.12)

    def _build_discs(self, discs: np.ndarray, kind: str, rgb, rng, height_factor: float, alt_rgb=None,
                     alt_probability: float = 0.0) -> None:
        """Bushes or rocks; with ``alt_rgb``, that share of them takes the other tint (rocks in the trail's
        colour: look-alikes off the trail for a colour threshold)."""
        tex = self.textures.pick("foliage" if kind == "bush" else "rock", rng)
        base_rgb = rgb
        for x, y, r in discs:
            rgb = alt_rgb if alt_rgb is not None and rng.random() < alt_probability else base_rgb
            z0 = self._ground_z(self.world, (x, y))
            r = _q(r, 0.05)
            hz = _q(r * height_factor, 0.05)
            body = self._acquire((kind, r, hz), self._body(self._sphere_collision(r),
                                                           self._mesh_visual("ico", (r, r, hz))),
                                 (x, y, z0 + hz * 0.6), obstacle=True)
            self._tint(body, rgb, tex, rng, jitter=0.12)

    def _build_cylinders(self, items: np.ndarray, rgb, rng, obstacle: bool, lift: float, material: str) -> None:
        tex = self.textures.pick(material, rng)
        for cx, cy, yaw, length, r in items:
            r, length = _q(r, 0.01), _q(length, 0.25)
            # Lay the cylinder along the ground: on a slope a level 3 m log or root would stand up to 0.3 m clear
            # of the ground at its upper end, a bar across the trail at chassis height. The tilt follows the ends,
            # the height the ground at the centre (on the trail): a chord between the ends floats up to 4 cm over
            # a hollow, which would lift a 2.7 cm root over the robot's 5.4 cm climb limit.
            axis = 0.5 * length * np.array([np.cos(yaw), np.sin(yaw)])
            z_a = self._ground_z(self.world, (cx - axis[0], cy - axis[1]))
            z_b = self._ground_z(self.world, (cx + axis[0], cy + axis[1]))
            tilt = float(np.arctan2(z_b - z_a, length))
            key = ("log" if obstacle else "root", r, length)
            body = self._acquire(key, self._body(self._cylinder_collision(r, length),
                                                 self._mesh_visual("prism", (r, r, length))),
                                 (cx, cy, self._ground_z(self.world, (cx, cy)) + r * lift),
                                 p.getQuaternionFromEuler([0, np.pi / 2 - tilt, yaw]), obstacle=obstacle)
            if not obstacle:
                p.changeDynamics(body, -1, lateralFriction=1.0, **self._p)
            self._tint(body, rgb, tex, rng)

    def _build_low_branches(self, world: World, rgb, rng) -> None:
        tex = self.textures.pick("bark", rng)
        for cx, cy, yaw, length, r, height in world.low_branches:
            z0 = self._ground_z(world, (cx, cy))
            r, length = _q(r, 0.01), _q(length, 0.25)
            orn = p.getQuaternionFromEuler([rng.uniform(-0.2, 0.2), np.pi / 2, yaw])
            body = self._acquire(("branch", r, length), self._body(-1, self._mesh_visual("prism", (r, r, length))),
                                 (cx, cy, z0 + height), orn)
            self._tint(body, rgb, tex, rng)

    # ----------------------------------------------------------------------------------------------- episode
    def set_lighting(self, rng, shadow_probability: float = 0.0) -> None:
        elev = rng.uniform(np.deg2rad(25), np.deg2rad(75))
        azim = rng.uniform(0, 2 * np.pi)
        warm = rng.uniform(-0.2, 0.2)  # colour cast: morning warm to overcast cool
        self.light = dict(
            lightDirection=[np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)],
            lightColor=[1.0, 1.0 - abs(warm) * 0.5, 1.0 - warm],
            lightAmbientCoeff=rng.uniform(0.25, 0.75), lightDiffuseCoeff=rng.uniform(0.2, 0.8),
            lightSpecularCoeff=rng.uniform(0.0, 0.08), shadow=int(rng.random() < shadow_probability),
        )
        self.lighting.build_episode(self.world, rng, np.asarray(self.light["lightDirection"]))

    def reset_robot(self, pose_xy_yaw) -> None:
        x, y, yaw = (float(v) for v in pose_xy_yaw)
        z = self._ground_z(self.world, (x, y)) + CHASSIS_CENTRE_HEIGHT_M + 0.01
        p.resetBasePositionAndOrientation(self.robot, [x, y, z], p.getQuaternionFromEuler([0, 0, yaw]), **self._p)
        p.resetBaseVelocity(self.robot, [0, 0, 0], [0, 0, 0], **self._p)
        for j in range(4):
            p.resetJointState(self.robot, j, 0.0, 0.0, **self._p)
        # The motors keep the last command of the previous episode unless told otherwise: send them what a fresh
        # robot has (zero target, no torque), so an episode never depends on the one before it.
        p.setJointMotorControlArray(self.robot, [0, 1, 2, 3], p.VELOCITY_CONTROL, targetVelocities=[0.0] * 4,
                                    forces=[0.0] * 4, **self._p)
        self._wheel_targets = np.zeros(4)
        # Let the suspension settle so the first observation is not of a falling robot.
        for _ in range(int(self.physics_hz * 0.1)):
            p.stepSimulation(**self._p)

    def step(self, v: float, omega: float) -> None:
        """Run one control tick with wheel velocity targets from the (v, omega) command."""
        half_track = 0.5 * TRACK_M * self.track_scale
        w_left = (v - omega * half_track) / WHEEL_RADIUS_M
        w_right = (v + omega * half_track) / WHEEL_RADIUS_M
        targets = [w_left, w_left, w_right, w_right]
        p.setJointMotorControlArray(self.robot, [0, 1, 2, 3], p.VELOCITY_CONTROL, targetVelocities=targets,
                                    forces=[self.wheel_force_n] * 4, **self._p)
        for _ in range(self.substeps):
            p.stepSimulation(**self._p)

    # ----------------------------------------------------------------------------------------------- sensors
    def base_state(self):
        """(ground point under the chassis centre (3,), rotation robot->world (3, 3), linear vel (3,), angular vel (3,))."""
        pos, orn = p.getBasePositionAndOrientation(self.robot, **self._p)
        lin, ang = p.getBaseVelocity(self.robot, **self._p)
        rot = _quat_to_matrix(orn)
        ground = np.asarray(pos) - rot @ np.array([0.0, 0.0, CHASSIS_CENTRE_HEIGHT_M])
        return ground, rot, np.asarray(lin), np.asarray(ang)

    def wheel_speeds(self) -> np.ndarray:
        """Wheel angular velocities (rad/s), FL, RL, FR, RR: what the wheel encoders measure."""
        return np.array([s[1] for s in p.getJointStates(self.robot, [0, 1, 2, 3], **self._p)])

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera image (H, W, 3) uint8 and the exact trail mask (H, W) bool from the segmentation buffer."""
        ground, rot, _, _ = self.base_state()
        eye, target, up = self.camera.view_target_up(ground, rot)
        view = p.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
        w, h = self.camera.width_px, self.camera.height_px
        _, _, rgba, depth, seg = p.getCameraImage(w, h, view, self._proj, renderer=p.ER_TINY_RENDERER,
                                                  **self.light, **self._p)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[:, :, :3]
        seg = np.asarray(seg).reshape(h, w)
        # Segmentation values are objectUid + (linkIndex + 1) << 24; world bodies have no links.
        mask = np.isin(seg, self.trail_ids)
        if self.lighting.enabled:
            rgb = self._light_frame(rgb, mask, np.asarray(depth, dtype=np.float64).reshape(h, w), seg, eye, rot,
                                    ground)
        return rgb, mask

    def _light_frame(self, rgb, mask, depth_buffer, seg, eye, rot, ground) -> np.ndarray:
        """World points of every pixel from the depth buffer, then the lighting layer."""
        cam = self.camera
        near, far = cam.near_m, cam.far_m
        z = far * near / (far - (far - near) * depth_buffer)  # linear depth along the optical axis
        axes = rot @ cam.rotation_robot_from_camera
        points = eye + (self._pixel_rays * z[..., None]) @ axes.T
        hit = seg >= 0
        ground_h = self.world.terrain.height(points[..., :2]) if self.world.terrain.amplitude else np.zeros(z.shape)
        return self.lighting.apply(rgb, mask, points, hit, ground_h, ground[:2])

    def lidar(self, rng=None) -> np.ndarray:
        ground, rot, _, _ = self.base_state()
        origin = ground + rot @ np.array([0.0, 0.0, self.lidar_height_m])
        dirs_robot = np.stack([np.cos(self.lidar_angles_rad), np.sin(self.lidar_angles_rad),
                               np.zeros(self.lidar_rays)], 1)
        dirs = dirs_robot @ rot.T
        r0 = self._lidar_start_radius_m
        starts, ends = origin + r0 * dirs, origin + self.lidar_max_range_m * dirs
        hits = p.rayTestBatch(starts.tolist(), ends.tolist(), **self._p)
        frac = np.array([h[2] if h[0] >= 0 else 1.0 for h in hits])
        ranges = r0 + frac * (self.lidar_max_range_m - r0)
        if rng is not None and self.lidar_noise_std_m > 0:
            hit = frac < 1.0
            ranges[hit] += rng.normal(0.0, self.lidar_noise_std_m, hit.sum())
        return np.clip(ranges, 0.0, self.lidar_max_range_m)

    def obstacle_contacts(self) -> set[int]:
        """Ids of obstacle bodies (trunks, bushes, rocks, logs) touching the robot now."""
        return {c[2] for c in p.getContactPoints(bodyA=self.robot, **self._p) if c[2] in self.obstacle_ids}

    def add_test_obstacle(self, xy, radius: float, height: float = 1.0) -> int:
        """A trunk-like cylinder obstacle (for tests and demos): counted in collisions, seen by the LiDAR. It lives
        until the next ``build``."""
        r, h = round(float(radius), 2), round(float(height), 2)
        z0 = self._ground_z(self.world, xy)
        return self._acquire(("test_obstacle", r, h), self._body(self._cylinder_collision(r, h),
                                                                 self._mesh_visual("prism", (r, r, h))),
                             (float(xy[0]), float(xy[1]), z0 + h / 2), obstacle=True)

    def close(self) -> None:
        self._finalizer()  # disconnects once; later calls do nothing
        self.client = None
        self._p = dict(physicsClientId=-1)  # a closed sim cannot touch the client another sim now uses
