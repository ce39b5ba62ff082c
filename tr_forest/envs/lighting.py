"""`LightingLayer`: the ways real trails defeat colour thresholds, drawn over the rendered camera frame.

pybullet's TinyRenderer shades each body with one light and (at +50 % render time) hard shadows, and colours come
from one tint per body. Real forest trails look nothing like that to a colour threshold: canopy shadow and sun
flecks cut across them, soil is dark where wet, leaves cover parts of the tread, and exposure swings between a
dark stand and a clearing. This layer adds all of it, anchored in the world (so it stays put as the robot moves
and every frame of a world agrees), at about 1 ms a frame:

* the depth buffer gives every pixel's world point; ground-level pixels (within ``GROUND_BAND_M`` of the terrain)
  read a per-episode **light field** on a 0.1 m grid: dappled canopy shade, the long shadows of the trunks cast
  away from the sun, and bright sun flecks;
* trail pixels read a per-world **surface field**: dark wet-soil patches and leaf-litter patches (brown, ochre or
  green) on the tread. They stay trail in ``trail_mask_gt``: they are the trail, looking unlike it;
* the whole frame is scaled by an **exposure** that varies per episode (x0.55 to x1.7, so bright frames clip to
  white) and along the way (±30 % over 6 to 16 m, stands and clearings).

Trail-coloured bare ground and rock off the trail come from the world generator (dirt patches, rock tints).

Strengths are drawn per world and per episode from the ranges below; ``enabled=False`` gives the plain render.

| per | quantity | range |
|---|---|---|
| episode | canopy shade: cover fraction / darkening | 0.15-0.55 / x0.35-0.7 |
| episode | trunk shadows (length = trunk height / tan(sun elevation), capped at 8 m) | on with probability 0.8 |
| episode | sun flecks: cover fraction / brightening | 0.03-0.15 / x1.3-1.8 |
| world | wet patches on the trail / darkening | 0-4 per 10 m, 0.3-1.0 m across / x0.4-0.65 |
| world | leaf-litter cover of the trail | 0-35 % |
| episode | exposure gain, and its variation along the route | x0.55-1.7 (log-uniform), ±0-30 % |
"""

from __future__ import annotations

import cv2
import numpy as np

GRID_M = 0.1
GROUND_BAND_M = 0.12  # a pixel within this height of the terrain is ground (trail, soil, dirt patches)


def _blob_field(rng, shape: tuple[int, int], cell_px: float, cover: float, soft_px: float) -> np.ndarray:
    """A [0, 1] field of irregular blobs covering about ``cover`` of the area, blobs ~``cell_px`` across."""
    h, w = shape
    coarse = rng.random((max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2))).astype(np.float32)
    fine = rng.random((max(2, int(h / cell_px * 3) + 2), max(2, int(w / cell_px * 3) + 2))).astype(np.float32)
    field = 0.75 * cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC) + \
        0.25 * cv2.resize(fine, (w, h), interpolation=cv2.INTER_CUBIC)
    thr = np.quantile(field, 1.0 - cover) if 0 < cover < 1 else (2.0 if cover <= 0 else -1.0)
    out = (field > thr).astype(np.float32)
    if soft_px > 0:
        out = cv2.GaussianBlur(out, (0, 0), soft_px)
    return out


class LightingLayer:
    def __init__(self, enabled: bool = True):
        self.enabled = bool(enabled)
        self._light = None  # (H, W) float32 multiplier on ground pixels
        self._wet = None  # (H, W) float32 in [0, 1], trail only
        self._litter = None  # (H, W) float32 in [0, 1], trail only
        self._litter_rgb = np.ones(3, np.float32)
        self._origin = np.zeros(2)
        self._world_seed = None
        self.exposure = 1.0
        self._exp_amp, self._exp_k, self._exp_phase = 0.0, np.zeros(2), 0.0

    # ------------------------------------------------------------------------------------------------ fields
    def _grid(self, world):
        lo, hi = world.bounds(world.spec.corridor_half_width_m + 1.0)
        self._origin = lo
        n = np.ceil((hi - lo) / GRID_M).astype(int) + 1
        return int(n[1]), int(n[0])  # rows (y), cols (x)

    def _to_px(self, xy: np.ndarray) -> np.ndarray:
        return (np.asarray(xy) - self._origin) / GRID_M

    def build_world(self, world) -> None:
        """Per-world trail surface: wet patches and leaf litter (deterministic in the world's seed)."""
        if not self.enabled:
            return
        self._world_seed = world.seed
        rng = np.random.default_rng([world.seed, 31])
        shape = self._grid(world)
        wet = np.zeros(shape, np.float32)
        for trail in world.trails:
            length = float(trail.arc_length[-1])
            n = rng.poisson(rng.uniform(0.0, 4.0) * length / 10.0)
            for i in rng.integers(0, len(trail.points), n):
                c = self._to_px(trail.points[i] + rng.normal(0, 0.2, 2))
                axes = (rng.uniform(0.15, 0.5, 2) / GRID_M).astype(int) + 1
                cv2.ellipse(wet, (int(c[0]), int(c[1])), (int(axes[0]), int(axes[1])), float(rng.uniform(0, 180)),
                            0, 360, float(rng.uniform(0.5, 1.0)), -1)
        self._wet = cv2.GaussianBlur(wet, (0, 0), 1.0) * rng.uniform(0.35, 0.6)
        self._litter = _blob_field(rng, shape, cell_px=rng.uniform(3, 10), cover=rng.uniform(0.0, 0.35),
                                   soft_px=0.8) * rng.uniform(0.5, 0.9)
        self._litter_rgb = np.array([(0.75, 0.45, 0.2), (0.8, 0.62, 0.25), (0.45, 0.55, 0.25),
                                     (0.55, 0.35, 0.2)][int(rng.integers(4))], np.float32) * 255

    def build_episode(self, world, rng, sun_direction: np.ndarray) -> None:
        """Per-episode light: canopy shade, trunk shadows, sun flecks and exposure (drawn from ``rng``)."""
        if not self.enabled:
            return
        if self._world_seed != world.seed:
            self.build_world(world)
        shape = self._grid(world)
        shade = _blob_field(rng, shape, cell_px=rng.uniform(8, 25), cover=rng.uniform(0.15, 0.55), soft_px=1.5)
        light = 1.0 - shade * (1.0 - rng.uniform(0.35, 0.7))
        sun = np.asarray(sun_direction, dtype=np.float64)
        horiz = np.hypot(sun[0], sun[1])
        if rng.random() < 0.8 and horiz > 1e-3 and len(world.trees):
            away = -sun[:2] / horiz
            tan_elev = max(sun[2] / horiz, 0.2)
            trunks = np.zeros(shape, np.float32)
            for x, y, r, h in world.trees:
                length = min(h / tan_elev, 8.0)
                a = self._to_px((x, y))
                b = self._to_px(np.array([x, y]) + away * length)
                cv2.line(trunks, (int(a[0]), int(a[1])), (int(b[0]), int(b[1])), 1.0,
                         max(1, int(round(2 * r * 1.3 / GRID_M))))
            trunks = cv2.GaussianBlur(trunks, (0, 0), 0.8)
            light *= 1.0 - trunks * (1.0 - rng.uniform(0.35, 0.6))
        flecks = _blob_field(rng, shape, cell_px=rng.uniform(2, 5), cover=rng.uniform(0.03, 0.15), soft_px=0.6)
        light *= 1.0 + flecks * (1.0 - shade) * (rng.uniform(1.3, 1.8) - 1.0)
        self._light = light.astype(np.float32)
        self.exposure = float(np.exp(rng.uniform(np.log(0.55), np.log(1.7))))
        wavelength = rng.uniform(6.0, 16.0)
        ang = rng.uniform(0, 2 * np.pi)
        self._exp_k = 2 * np.pi / wavelength * np.array([np.cos(ang), np.sin(ang)])
        self._exp_amp, self._exp_phase = rng.uniform(0.0, 0.3), rng.uniform(0, 2 * np.pi)

    # ------------------------------------------------------------------------------------------------ apply
    def apply(self, rgb: np.ndarray, trail_mask: np.ndarray, points_world: np.ndarray, hit: np.ndarray,
              ground_height: np.ndarray, robot_xy: np.ndarray) -> np.ndarray:
        """``rgb`` (H, W, 3) uint8 lit by the fields. ``points_world`` (H, W, 3) are the pixels' world points,
        ``hit`` marks pixels that see a surface (not the sky), ``ground_height`` (H, W) the terrain under them."""
        if not self.enabled or self._light is None:
            return rgb
        img = rgb.astype(np.float32)
        px = self._to_px(points_world[..., :2]).astype(np.float32)
        sample = lambda f: cv2.remap(f, px[..., 0], px[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        ground = hit & (np.abs(points_world[..., 2] - ground_height) < GROUND_BAND_M)
        on_trail = trail_mask & ground
        if on_trail.any():
            litter = sample(self._litter) * on_trail
            img += litter[..., None] * (self._litter_rgb * (0.6 + 0.4 * img.mean(-1, keepdims=True) / 255) - img)
            img *= (1.0 - sample(self._wet) * on_trail)[..., None]
        light = np.where(ground, sample(self._light), 1.0)
        gain = self.exposure * (1.0 + self._exp_amp * np.sin(float(self._exp_k @ robot_xy) + self._exp_phase))
        img *= (light * gain)[..., None]
        return np.clip(img, 0, 255).astype(np.uint8)
