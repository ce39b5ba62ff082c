"""What the forest is made of: procedural textures and the mesh files pybullet loads. Knows nothing of a world.

`TextureLibrary` draws a few variants per material once per client; `MeshFiles` writes each mesh once per process
as an OBJ file; `prism` and `icosahedron` are the unit meshes trunks, logs, canopies, bushes and rocks scale.
"""

from __future__ import annotations

import atexit
import hashlib
import os
import shutil
import tempfile
from typing import ClassVar

import cv2
import numpy as np
import pybullet as p


def prism(sides: int = 6):
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    verts = [[np.cos(a), np.sin(a), z] for z in (-0.5, 0.5) for a in ang]
    idx = []
    for i in range(sides):
        j = (i + 1) % sides
        idx += [i, j, sides + i, j, sides + j, sides + i]
    normals = [[np.cos(a), np.sin(a), 0.0] for _ in (0, 1) for a in ang]
    uvs = [[i / sides * 2, z + 0.5] for z in (-0.5, 0.5) for i in range(sides)]
    return verts, idx, normals, uvs


def icosahedron():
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
    alike (see artifacts/soak/README.md). So every mesh goes through a file: identical meshes share one, and the directory is removed at exit."""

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

