"""On-disk trail segmentation dataset: simulator frames with their exact trail masks, split by map seed.

Layout of a dataset folder
--------------------------
``manifest.json``
    ``format``/``version``, image ``height``/``width``, frame counts per split and per map, the shard list and
    one entry per frame: ``{"shard", "index", "map", "seed", "split", "info"}`` (``info``: what the writer's
    caller attached, e.g. episode and step). ``attrs`` keeps the generator's settings.
``<split>_<k>.npz`` (one shard per at most ``shard_size`` frames of one split)
    ``images`` uint8 ``[N, H, W, 3]``; ``masks`` uint8 ``[N, ceil(H*W/8)]``: the bool masks bit-packed
    row-major (``np.packbits``), an eighth of their bytes.

Frames of one ``(map, seed)`` always go to one split: the same procedural world must never be seen in training
and in evaluation (the paper's split likewise avoids "overlap of trail sections between training and
testing"). The writer enforces it. Shards hold one split each, so a reader of ``val`` never opens the training
shards.

The manifest is written last, by :meth:`DatasetWriter.close`: a folder without one is an interrupted write and
the reader refuses it.
"""

from __future__ import annotations

import json
import os
import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Self

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from tr_forest.io import atomic_write, save_json

DATASET_FORMAT = "tr_forest.trailseg"
DATASET_VERSION = 1
MANIFEST = "manifest.json"
_SPLIT_RE = re.compile(r"^[a-z0-9_]+$")


def _as_numpy(x: torch.Tensor | np.ndarray) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def _atomic_write(path: Path, write) -> None:
    atomic_write(path, write)


class DatasetWriter:
    """Write frames into a dataset folder (see the module docstring for the layout).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``root`` | (required) | - | Dataset folder; created if missing. |
    | ``shard_size`` | 256 | - | Frames per shard file (about 15 MB of images at 160 x 120 before compression). |
    | ``compress`` | True | - | ``np.savez_compressed``: simulator frames shrink two to four times; readers decode each shard once. |
    | ``overwrite`` | False | - | Allow writing into a folder that already holds a manifest (its old shards are removed first). |
    | ``attrs`` | None | - | JSON-serialisable settings of whatever produced the frames, kept in the manifest. |

    Use as a context manager or call :meth:`close`; the manifest is written only on a clean close.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        shard_size: int = 256,
        compress: bool = True,
        overwrite: bool = False,
        attrs: Mapping[str, Any] | None = None,
    ):
        if shard_size < 1:
            raise ValueError(f"shard_size must be >= 1, got {shard_size}")
        self.root = Path(root)
        if (self.root / MANIFEST).exists():
            if not overwrite:
                raise FileExistsError(
                    f"{self.root} already holds a dataset ({MANIFEST}); pass overwrite=True"
                )
            for old in self.root.glob("*.npz"):
                old.unlink()
            (self.root / MANIFEST).unlink()
        self.root.mkdir(parents=True, exist_ok=True)
        self.shard_size = int(shard_size)
        self.compress = bool(compress)
        self.attrs = dict(attrs or {})
        self._hw: tuple[int, int] | None = None
        self._buffers: dict[str, list[tuple[np.ndarray, np.ndarray, int]]] = {}
        self._shards: list[dict[str, Any]] = []
        self._frames: list[dict[str, Any]] = []
        self._split_of: dict[tuple[str, int], str] = {}
        self._closed = False

    def add(
        self,
        image: torch.Tensor | np.ndarray,
        mask: torch.Tensor | np.ndarray,
        map_name: str,
        map_seed: int,
        split: str,
        info: Mapping[str, Any] | None = None,
    ) -> int:
        """Queue one frame (uint8 ``[H, W, 3]`` image, bool ``[H, W]`` mask); returns its frame index."""
        if self._closed:
            raise RuntimeError("DatasetWriter is closed")
        image, mask = _as_numpy(image), _as_numpy(mask)
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"image must be uint8 [H, W, 3], got dtype {image.dtype} shape {image.shape}")
        if mask.dtype != np.bool_ or mask.shape != image.shape[:2]:
            raise ValueError(
                f"mask must be bool [H, W] = {image.shape[:2]}, got dtype {mask.dtype} shape {mask.shape}"
            )
        if self._hw is None:
            self._hw = image.shape[:2]
        elif image.shape[:2] != self._hw:
            raise ValueError(f"all frames must share one size {self._hw}, got image shape {image.shape}")
        if not _SPLIT_RE.match(split):
            raise ValueError(f"split must match {_SPLIT_RE.pattern} (it names files), got {split!r}")
        key = (str(map_name), int(map_seed))
        if self._split_of.setdefault(key, split) != split:
            raise ValueError(
                f"map {key[0]!r} seed {key[1]} is already in split {self._split_of[key]!r}, "
                "cannot also go to "
                f"{split!r}: splits are by map seed"
            )
        buf = self._buffers.setdefault(split, [])
        buf.append((image.copy(), mask.copy(), len(self._frames)))
        self._frames.append(
            {
                "shard": None,
                "index": None,
                "map": key[0],
                "seed": key[1],
                "split": split,
                "info": dict(info or {}),
            }
        )
        if len(buf) >= self.shard_size:
            self._flush(split)
        return len(self._frames) - 1

    def _flush(self, split: str) -> None:
        buf = self._buffers.pop(split, [])
        if not buf:
            return
        k = sum(s["split"] == split for s in self._shards)
        name = f"{split}_{k:05d}.npz"
        images = np.stack([b[0] for b in buf])
        packed = np.packbits(np.stack([b[1] for b in buf]).reshape(len(buf), -1), axis=1)
        save = np.savez_compressed if self.compress else np.savez
        _atomic_write(self.root / name, lambda f: save(f, images=images, masks=packed))
        for j, (_, _, frame) in enumerate(buf):
            self._frames[frame]["shard"], self._frames[frame]["index"] = len(self._shards), j
        self._shards.append({"file": name, "split": split, "count": len(buf)})

    def close(self) -> Path:
        """Flush the last shards and write ``manifest.json``; returns its path."""
        if self._closed:
            return self.root / MANIFEST
        for split in list(self._buffers):
            self._flush(split)
        if not self._frames:
            raise ValueError(f"no frames were added to {self.root}; nothing to write")
        h, w = self._hw
        manifest = {
            "format": DATASET_FORMAT,
            "version": DATASET_VERSION,
            "height": h,
            "width": w,
            "num_frames": len(self._frames),
            "splits": dict(Counter(f["split"] for f in self._frames)),
            "maps": dict(Counter(f["map"] for f in self._frames)),
            "seeds": {
                s: sorted({seed for (_, seed), sp in self._split_of.items() if sp == s})
                for s in sorted(set(self._split_of.values()))
            },
            "attrs": self.attrs,
            "shards": self._shards,
            "frames": self._frames,
        }
        save_json(manifest, self.root / MANIFEST)
        self._closed = True
        return self.root / MANIFEST

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()


def read_manifest(root: str | os.PathLike) -> dict[str, Any]:
    path = Path(root) / MANIFEST
    if not path.is_file():
        raise FileNotFoundError(f"{path} not found: not a trail dataset, or its writer was never closed")
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON: {e}") from e
    if manifest.get("format") != DATASET_FORMAT or manifest.get("version") != DATASET_VERSION:
        raise ValueError(
            f"{path}: format {manifest.get('format')!r} v{manifest.get('version')!r}, expected "
            f"{DATASET_FORMAT!r} v{DATASET_VERSION}"
        )
    return manifest


class TrailSegDataset(Dataset):
    """Frames of one or more splits of a dataset folder, optionally of some maps only.

    ``dataset[i]`` is ``(pixels uint8 [H, W, 3], trail_mask_gt bool [H, W])`` (the env's keys);
    ``frame_info(i)`` gives its map, seed and the writer's ``info``. Shards are decoded on first use and kept
    in memory (160 x 120 frames take about 77 KB each, so 10 000 frames fit in under 1 GB).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``root`` | (required) | - | Dataset folder. |
    | ``split`` | "train" | - | Split(s) to read; None reads all. |
    | ``maps`` | None | - | Keep only frames of these maps (``["A"]``); None keeps all. |
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str | Sequence[str] | None = "train",
        maps: Iterable[str] | None = None,
    ):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.height, self.width = int(self.manifest["height"]), int(self.manifest["width"])
        available = sorted(self.manifest["splits"])
        splits = available if split is None else [split] if isinstance(split, str) else list(split)
        unknown = [s for s in splits if s not in available]
        if unknown:
            raise ValueError(f"split {unknown} not in dataset {self.root} (splits: {available})")
        all_maps = sorted(self.manifest["maps"])
        maps = None if maps is None else [str(m) for m in maps]
        if maps is not None and (missing := [m for m in maps if m not in all_maps]):
            raise ValueError(f"maps {missing} not in dataset {self.root} (maps: {all_maps})")
        self.frames = [
            f for f in self.manifest["frames"] if f["split"] in splits and (maps is None or f["map"] in maps)
        ]
        if not self.frames:
            raise ValueError(f"no frames of split {splits} and maps {maps} in {self.root}")
        self.splits = splits
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def map_names(self) -> list[str]:
        return [f["map"] for f in self.frames]

    def frame_info(self, i: int) -> dict[str, Any]:
        return dict(self.frames[i])

    def _shard(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        if k not in self._cache:
            entry = self.manifest["shards"][k]
            path = self.root / entry["file"]
            try:
                with np.load(path) as z:
                    images, packed = z["images"], z["masks"]
            except (OSError, ValueError, KeyError) as e:
                raise ValueError(f"shard {path} is missing or corrupt: {type(e).__name__}: {e}") from e
            n, h, w = entry["count"], self.height, self.width
            if images.shape != (n, h, w, 3) or images.dtype != np.uint8 or packed.shape[0] != n:
                raise ValueError(
                    f"shard {path}: images {images.shape} {images.dtype} / masks {packed.shape} "
                    "do not match the "
                    f"manifest ({n} frames of {h}x{w})"
                )
            masks = np.unpackbits(packed, axis=1, count=h * w).reshape(n, h, w).astype(bool)
            self._cache[k] = (images, masks)
        return self._cache[k]

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        f = self.frames[i]
        images, masks = self._shard(f["shard"])
        return torch.from_numpy(images[f["index"]].copy()), torch.from_numpy(masks[f["index"]].copy())


def merge_datasets(
    out_root: str | os.PathLike, roots: Sequence[str | os.PathLike], overwrite: bool = False, shard_size: int = 256
) -> Path:
    """Write the frames of every dataset in ``roots`` into one dataset at ``out_root``; returns its manifest.

    For datasets rendered in parallel (e.g. one ``recipes/make_dataset.py`` process per split). Frames keep their
    split, map, seed and ``info``; the writer enforces the split-by-seed rule across the inputs too (a world in
    ``train`` of one and ``test`` of another is an error). All inputs must share one frame size. The merged
    manifest's ``attrs`` is ``{"merged_from": [{"root": ..., "attrs": ...}, ...]}``, so each input's generator
    settings stay with the frames."""
    if not roots:
        raise ValueError("roots must name at least one dataset folder, got none")
    out = Path(out_root).resolve()
    if any(Path(r).resolve() == out for r in roots):
        raise ValueError(f"out_root {out_root} must not be one of the datasets merged into it")
    sources = [(Path(r), read_manifest(r)) for r in roots]
    attrs = {"merged_from": [{"root": str(r), "attrs": m.get("attrs", {})} for r, m in sources]}
    with DatasetWriter(out_root, shard_size=shard_size, overwrite=overwrite, attrs=attrs) as writer:
        for root, _ in sources:
            data = TrailSegDataset(root, split=None)
            for i in range(len(data)):
                image, mask = data[i]
                f = data.frame_info(i)
                writer.add(image, mask, f["map"], f["seed"], f["split"], f["info"])
    return writer.root / MANIFEST


# ----------------------------------------------------------------------------------------------------------
# Synthetic frames, for tests and smoke runs that must not depend on the simulator


def synthetic_trail_frame(
    rng: np.random.Generator, height: int = 120, width: int = 160
) -> tuple[np.ndarray, np.ndarray]:
    """A forward-camera-like frame: a tapering brown/grey trail on green/brown noise, with occluding trunks.

    Returns ``(image uint8 [H, W, 3], mask bool [H, W])``. The trail runs from the bottom edge to a horizon
    with a random bend, sometimes forks, and brown leaf-litter blobs off the trail make colour alone ambiguous
    (as in the paper's HSV ablation). Tree trunks in front of the trail cut it into separate instances and are
    not trail.
    """
    h, w = height, width

    def noise(cells: int, amp: float) -> np.ndarray:
        # Smooth blotches (upsampled coarse noise) plus grain, mostly in brightness (shared by the channels)
        # with a little hue: a natural texture, not flat colour.
        coarse = rng.normal(0.0, 1.0, (max(2, h // cells), max(2, w // cells), 4)).astype(np.float32)
        coarse = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
        tex = coarse[..., :1] + 0.3 * coarse[..., 1:] + rng.normal(0, 0.3, (h, w, 1))
        return tex * amp

    ground = np.array([rng.uniform(40, 80), rng.uniform(75, 125), rng.uniform(25, 55)], dtype=np.float32)
    img = ground + noise(8, 18.0)
    horizon = int(h * rng.uniform(0.25, 0.45))
    img[:horizon] = np.array([30, 55, 30], dtype=np.float32) + noise(6, 12.0)[:horizon]
    litter = np.zeros((h, w), np.uint8)
    for _ in range(rng.integers(1, 5)):
        c = (int(rng.integers(0, w)), int(rng.integers(horizon, h)))
        ax = (int(rng.integers(4, w // 6)), int(rng.integers(3, h // 8)))
        cv2.ellipse(litter, c, ax, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    img[litter > 0] = np.array([95, 75, 50], dtype=np.float32) + noise(4, 15.0)[litter > 0]

    mask = np.zeros((h, w), np.uint8)

    def band(x_start: float, y_start: float, half_w: float, bend: float, drift: float) -> None:
        t = np.linspace(0.0, 1.0, 24)
        y = y_start + (horizon - y_start) * t
        x = x_start + drift * t + bend * t**2
        half = half_w * (1 - t) + rng.uniform(1.0, 3.0) * t  # perspective taper
        pts = np.concatenate([np.stack([x - half, y], 1), np.stack([x + half, y], 1)[::-1]])
        cv2.fillPoly(mask, [np.round(pts).astype(np.int32)], 1)

    x0 = rng.uniform(0.3, 0.7) * w
    band(x0, h + 2, rng.uniform(0.15, 0.35) * w, rng.uniform(-0.4, 0.4) * w, rng.uniform(-0.2, 0.2) * w)
    if rng.random() < 0.3:  # a fork leaving the main trail halfway up
        band(x0, (h + horizon) / 2, rng.uniform(0.05, 0.1) * w, rng.choice([-1, 1]) * 0.5 * w, 0.0)
    trail = mask > 0
    tone = np.array([rng.uniform(110, 170), rng.uniform(90, 135), rng.uniform(60, 100)], dtype=np.float32)
    img[trail] = tone + noise(10, 14.0)[trail]
    for _ in range(rng.integers(0, 3)):  # trunks in front of everything
        x0 = int(rng.integers(0, w))
        x1 = min(w, x0 + int(rng.integers(3, max(4, w // 12))))
        bottom = int(rng.integers(horizon, h + 1))
        img[:bottom, x0:x1] = np.array([55, 40, 30], dtype=np.float32) + rng.normal(
            0, 6, (bottom, x1 - x0, 3)
        )
        trail[:bottom, x0:x1] = False
    img *= rng.uniform(0.7, 1.25)  # lighting
    return np.clip(img, 0, 255).astype(np.uint8), trail


def write_synthetic_dataset(
    root: str | os.PathLike,
    seeds_by_split: Mapping[str, Sequence[int]],
    frames_per_seed: int = 8,
    height: int = 120,
    width: int = 160,
    map_names: Sequence[str] = ("A", "B", "C"),
    overwrite: bool = False,
) -> Path:
    """Write a synthetic dataset: for each split and seed, ``frames_per_seed`` frames of map
    ``map_names[seed % len(map_names)]``, all repeatable from the seed."""
    with DatasetWriter(root, overwrite=overwrite, attrs={"generator": "synthetic_trail_frame"}) as writer:
        for split, seeds in seeds_by_split.items():
            for seed in seeds:
                for k in range(frames_per_seed):
                    image, mask = synthetic_trail_frame(np.random.default_rng([int(seed), k]), height, width)
                    writer.add(
                        image, mask, map_names[int(seed) % len(map_names)], int(seed), split, {"frame": k}
                    )
    return Path(root)


__all__ = [
    "DatasetWriter",
    "TrailSegDataset",
    "merge_datasets",
    "read_manifest",
    "synthetic_trail_frame",
    "write_synthetic_dataset",
]
