"""The forest laid out in one pybullet client: the builders that create, pose and tint the bodies of a `World`.

`Scene.build(world)` lays out the world's bodies: ground mesh, trail surface pieces (the source of the exact
trail mask), trees, bushes, rocks, logs, roots, low branches and dirt patches. `Scene.set_lighting` draws the
episode's sun and the lighting layer. A scene holds one world: `ForestSim.build` gives every world a new client
and scene, so what a world senses never depends on the worlds built before it. Shapes are cached within the
client (many bodies of a world share one).

One module because the builders and the obstacle table share one client's bodies and their ids: each builder
creates bodies and records what each obstacle body is (`Scene.obstacles`).
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass

import numpy as np
import pybullet as p

from tr_forest.envs.assets import MeshFiles, TextureLibrary, icosahedron, prism
from tr_forest.envs.lighting import LightingLayer
from tr_forest.envs.world import TRAIL_STEP_M, Trail, TrailIndex, World, terrain_half_extent_m

PIECE_LENGTH_M = 0.3  # chord length of one trail-surface piece
TRAIL_LAYER_M = 0.0005  # height step between overlapping flat pieces (trail, dirt patches), so none tie in depth


def _q(x: float, step: float) -> float:
    """Quantise a size so that bodies of similar size share one cached shape."""
    return round(max(step, round(float(x) / step) * step), 4)


@dataclass(frozen=True)
class Obstacle:
    """What one obstacle body is, for contact records and sensor audits: its ``kind`` (one of
    ``OBSTACLE_KINDS``), its footprint on the ground (a capsule from ``a`` to ``b``, radius ``radius_m``; a circle
    when ``a == b``) and the height of its top above the ground (m)."""

    kind: str
    a: tuple[float, float]
    b: tuple[float, float]
    radius_m: float
    top_m: float

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m) from points ``xy`` [..., 2] to the footprint's edge (negative inside)."""
        a, b = np.asarray(self.a), np.asarray(self.b)
        ab = b - a
        t = np.clip(((xy - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        return np.linalg.norm(xy - (a + t[..., None] * ab), axis=-1) - self.radius_m


# Kinds of obstacle body: "trail_rock" is a rock whose centre lies on a trail (Map B's rocks against a trail edge).
OBSTACLE_KINDS = ("trunk", "bush", "rock", "trail_rock", "log", "test")


class Scene:
    """Every body of the world in client ``client``: ``build(world)`` lays one out, ``set_lighting`` lights it.

    After ``build``: ``world``, ``trail_ids`` (bodies of the trail surface, for the trail mask), ``obstacle_ids``
    (bodies that count as collisions), ``obstacles`` (body id -> `Obstacle`: kind and footprint of each of
    them), ``light`` (pybullet's light arguments for the camera) and ``lighting`` (the frame-space
    `LightingLayer`).

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``client`` | - | - | the pybullet client id. |
    | ``lighting_effects`` | True | - | the frame-space lighting layer (`LightingLayer(enabled=...)`). |
    """

    def __init__(self, client: int, lighting_effects: bool = True):
        self._p = {"physicsClientId": client}
        self.textures = TextureLibrary(client)
        self.lighting = LightingLayer(enabled=lighting_effects)
        self._shape_cache: dict[tuple, int] = {}
        self.obstacle_ids: set[int] = set()
        self.obstacles: dict[int, Obstacle] = {}
        self.trail_ids: np.ndarray = np.zeros(0, dtype=np.int64)
        self.world: World | None = None
        self.light = {"lightDirection": [1, 1, 2], "lightColor": [1, 1, 1], "lightAmbientCoeff": 0.5,
                      "lightDiffuseCoeff": 0.5, "lightSpecularCoeff": 0.05, "shadow": 0}

    # ----------------------------------------------------------------------------------------------- shapes
    def _cached(self, key: tuple, make):
        if key not in self._shape_cache:
            self._shape_cache[key] = make()
        return self._shape_cache[key]

    def _mesh_visual(self, kind: str, scale: tuple[float, float, float]) -> int:
        scale = tuple(round(float(s), 2) for s in scale)

        def make():
            v, i, n, uv = prism() if kind == "prism" else icosahedron()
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

    # ----------------------------------------------------------------------------------------------- world
    def _add_body(self, create, position, orientation=(0, 0, 0, 1), obstacle: bool = False) -> int:
        """Create a body (``create(position, orientation)``) and pose it at ``position``, ``orientation``."""
        # Created unrotated, then posed: pybullet's pose after createMultiBody differs in the last bits from the
        # one after resetBasePositionAndOrientation, and a grazing LiDAR ray turns that into a range difference.
        # Posing every body the same way keeps worlds bit-identical to those of earlier releases.
        body = create(position, (0, 0, 0, 1))
        p.resetBasePositionAndOrientation(body, position, orientation, **self._p)
        if obstacle:
            self.obstacle_ids.add(body)
        return body

    def _body(self, collision: int, visual: int):
        return lambda pos, orn: p.createMultiBody(0, collision, visual, basePosition=pos, baseOrientation=orn,
                                                  **self._p)

    def build(self, world: World) -> None:
        """Lay out ``world``. A scene holds one world: build the next one in a new client (`ForestSim.build`)."""
        if self.world is not None:
            raise RuntimeError(f"this scene already holds world {self.world.seed}; build the next world in a new "
                               "client (ForestSim.build does)")
        self.obstacle_ids, self.obstacles = set(), {}
        self.world = world
        rng = np.random.default_rng([world.seed, 7])
        pal = world.palette
        self._build_ground(world, rng)
        self.trail_texture = self.textures.pick("trail", rng)
        trail_ids: list[int] = []
        for layer, trail in enumerate(world.trails):
            trail_ids += self._build_trail(world, trail, layer, rng)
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
        kw = {"rgbaColor": [*rgb, 1.0]}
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
            vis = self._cached(("ground_vis", *key), lambda: p.createVisualShape(p.GEOM_MESH, fileName=mesh,
                                                                                 **self._p))
            if world.terrain.amplitude > 0:
                col = self._cached(("ground_col", *key), lambda: p.createCollisionShape(
                    p.GEOM_MESH, fileName=mesh, flags=p.GEOM_FORCE_CONCAVE_TRIMESH, **self._p))
            else:
                col = self._cached(("ground_col", *key), lambda: p.createCollisionShape(p.GEOM_PLANE, **self._p))
            body = p.createMultiBody(0, col, vis, basePosition=pos, baseOrientation=orn, **self._p)
            p.changeDynamics(body, -1, lateralFriction=1.0, **self._p)
            return body

        self.ground_id = self._add_body(create, (0, 0, 0))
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

    def _build_trail(self, world: World, trail: Trail, layer: int, rng) -> list[int]:
        """The trail surface as overlapping flat pieces (visual only), the source of ``trail_mask_gt``. Each piece
        is a rectangle along one 0.3 m chord, lengthened so consecutive pieces overlap and leave no gap at bends,
        and tilted to the terrain's local slope. ``layer`` is the trail's index in ``world.trails``."""
        stride = max(1, round(PIECE_LENGTH_M / TRAIL_STEP_M))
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
            # Overlapping pieces must never be coplanar: TinyRenderer draws a depth tie in body-id order, so the
            # pixels would hang on the order bodies were created in (a few pixels of trail texture at 3-4 m are
            # enough to change a Mask R-CNN drive). Consecutive pieces alternate between two heights, and each
            # trail has its own pair (route and branch overlap at a junction), TRAIL_LAYER_M apart.
            z = world.terrain.height(centre) + lift + TRAIL_LAYER_M * (2 * layer + (i // stride) % 2)
            roll, pitch = self._terrain_tilt(world, centre, yaw)
            orn = p.getQuaternionFromEuler([roll, pitch, yaw])
            variant = int(rng.integers(self.TRAIL_UV_VARIANTS))
            body = self._add_body(self._body(-1, self._trail_piece_visual(width, length, variant)),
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
        for k, (cx, cy, yaw, r) in enumerate(world.dirt_patches):
            rx, ry = _q(r, 0.1), _q(r * rng.uniform(0.5, 1.0), 0.1)
            roll, pitch = self._terrain_tilt(world, np.array([cx, cy]), yaw)
            # Overlapping patches at one height would tie in depth (see _build_trail): 8 heights, < 4 mm in all.
            z = world.terrain.height(np.array([cx, cy])) + lift + TRAIL_LAYER_M * (k % 8)
            body = self._add_body(self._body(-1, self._disc_visual(rx, ry)), (cx, cy, z),
                                 p.getQuaternionFromEuler([roll, pitch, yaw]))
            self._tint(body, world.palette["trail"], tex, rng, jitter=0.1)

    def ground_z(self, xy) -> float:
        """Height of the current world's ground at ``xy`` (m)."""
        return float(self.world.terrain.height(np.asarray(xy, dtype=np.float64)))

    def _build_trees(self, world: World, rng) -> None:
        pal = world.palette
        bark_tex, leaf_tex = self.textures.pick("bark", rng), self.textures.pick("foliage", rng)
        for x, y, r, h in world.trees:
            z0 = self.ground_z((x, y))
            r, h = _q(r, 0.03), _q(h, 1.0)
            trunk = self._add_body(self._body(self._cylinder_collision(r, h),
                                                              self._mesh_visual("prism", (r, r, h))),
                                  (x, y, z0 + h / 2 - 0.05), obstacle=True)
            self.obstacles[trunk] = Obstacle("trunk", (x, y), (x, y), r, h - 0.05)
            self._tint(trunk, pal["bark"], bark_tex, rng)
            crown = _q(rng.uniform(1.2, 2.6) * (0.6 + r * 2), 0.25)
            crown_h = _q(crown * rng.uniform(0.7, 1.3), 0.25)
            canopy = self._add_body(self._body(-1, self._mesh_visual(
                "ico", (crown, crown, crown_h))), (x, y, z0 + h - 0.3 * crown_h))
            self._tint(canopy, pal["canopy"], leaf_tex, rng, jitter=0.12)

    def _build_discs(self, discs: np.ndarray, kind: str, rgb, rng, height_factor: float, alt_rgb=None,
                     alt_probability: float = 0.0) -> None:
        """Bushes or rocks; with ``alt_rgb``, that share of them takes the other tint (rocks in the trail's
        colour: look-alikes off the trail for a colour threshold)."""
        tex = self.textures.pick("foliage" if kind == "bush" else "rock", rng)
        base_rgb = rgb
        on_trail = (TrailIndex(self.world.trails).edge_distance(discs[:, :2]) <= 0.0 if kind == "rock" and len(discs)
                    else np.zeros(len(discs), dtype=bool))
        for (x, y, r), trail_rock in zip(discs, on_trail):
            rgb = alt_rgb if alt_rgb is not None and rng.random() < alt_probability else base_rgb
            z0 = self.ground_z((x, y))
            r = _q(r, 0.05)
            hz = _q(r * height_factor, 0.05)
            body = self._add_body(self._body(self._sphere_collision(r),
                                                           self._mesh_visual("ico", (r, r, hz))),
                                 (x, y, z0 + hz * 0.6), obstacle=True)
            self.obstacles[body] = Obstacle("trail_rock" if trail_rock else kind, (x, y), (x, y), r, hz * 0.6 + r)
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
            z_a = self.ground_z((cx - axis[0], cy - axis[1]))
            z_b = self.ground_z((cx + axis[0], cy + axis[1]))
            tilt = float(np.arctan2(z_b - z_a, length))
            body = self._add_body(self._body(self._cylinder_collision(r, length),
                                             self._mesh_visual("prism", (r, r, length))),
                                  (cx, cy, self.ground_z((cx, cy)) + r * lift),
                                  p.getQuaternionFromEuler([0, np.pi / 2 - tilt, yaw]), obstacle=obstacle)
            if obstacle:
                self.obstacles[body] = Obstacle("log", (cx - axis[0], cy - axis[1]), (cx + axis[0], cy + axis[1]), r,
                                                r * (lift + 1.0))
            else:
                p.changeDynamics(body, -1, lateralFriction=1.0, **self._p)
            self._tint(body, rgb, tex, rng)

    def _build_low_branches(self, world: World, rgb, rng) -> None:
        tex = self.textures.pick("bark", rng)
        for cx, cy, yaw, length, r, height in world.low_branches:
            z0 = self.ground_z((cx, cy))
            r, length = _q(r, 0.01), _q(length, 0.25)
            orn = p.getQuaternionFromEuler([rng.uniform(-0.2, 0.2), np.pi / 2, yaw])
            body = self._add_body(self._body(-1, self._mesh_visual("prism", (r, r, length))),
                                 (cx, cy, z0 + height), orn)
            self._tint(body, rgb, tex, rng)

    # ----------------------------------------------------------------------------------------------- episode
    def set_lighting(self, rng, shadow_probability: float = 0.0) -> None:
        elev = rng.uniform(np.deg2rad(25), np.deg2rad(75))
        azim = rng.uniform(0, 2 * np.pi)
        warm = rng.uniform(-0.2, 0.2)  # colour cast: morning warm to overcast cool
        self.light = {
            "lightDirection": [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)],
            "lightColor": [1.0, 1.0 - abs(warm) * 0.5, 1.0 - warm],
            "lightAmbientCoeff": rng.uniform(0.25, 0.75), "lightDiffuseCoeff": rng.uniform(0.2, 0.8),
            "lightSpecularCoeff": rng.uniform(0.0, 0.08), "shadow": int(rng.random() < shadow_probability),
        }
        self.lighting.build_episode(self.world, rng, np.asarray(self.light["lightDirection"]))


    def add_test_obstacle(self, xy, radius: float, height: float = 1.0) -> int:
        """A trunk-like cylinder obstacle (for tests and demos): counted in collisions, seen by the LiDAR. It lives
        until the next ``build``."""
        r, h = round(float(radius), 2), round(float(height), 2)
        z0 = self.ground_z(xy)
        body = self._add_body(self._body(self._cylinder_collision(r, h),
                                                                 self._mesh_visual("prism", (r, r, h))),
                             (float(xy[0]), float(xy[1]), z0 + h / 2), obstacle=True)
        self.obstacles[body] = Obstacle("test", (float(xy[0]), float(xy[1])), (float(xy[0]), float(xy[1])), r, h)
        return body

