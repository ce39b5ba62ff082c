"""Image-classification steering in the style of Giusti et al. 2016 ("A machine learning approach to visual
perception of forest trails for mobile robots"): a comparison row of Tables 3-4.

A small CNN, trained from scratch, classifies one camera frame as turn-left / go-straight / turn-right; the robot
drives at constant speed and turns by the class probabilities, omega = gain * (p_left - p_right), as Giusti's
quadrotor did. It sees the camera only: no LiDAR, no goal, no memory, so it cannot choose a branch at a fork or
avoid an obstacle on the trail; that is the point of the comparison.

Labels come from the true route (the simulator renders the data set, ``recipes/train_image_steering.py``): at poses
sampled along the route of a training world, with a lateral offset and a heading offset (Giusti's left, centre and
right cameras, here a continuous yaw offset), the label is the bearing of the route point ``lookahead_m`` ahead
(along the route, from the nearest route point) in the robot frame: left of ``straight_deg`` -> "left", right of
-``straight_deg`` -> "right", else "straight". A robot looking left of the trail is thus told to turn right.

``ImageSteeringNet`` (the classifier):

| parameter | default | unit | effect |
|---|---|---|---|
| ``input_hw`` | (60, 80) | px | frames are area-resized to this (rows, columns) before the first convolution |
| ``channels`` | (8, 16, 32, 32) | – | output channels of the four 3x3 conv + batch-norm + ReLU blocks (the first has stride 2, the next two a 2x2 max-pool after them) |
| ``pool_hw`` | (3, 4) | cells | adaptive average pool before the classifier: keeps where in the image the trail is |
| ``hidden`` | 128 | – | width of the hidden fully connected layer |
| ``dropout`` | 0.3 | – | dropout before the last layer (training only) |

``ImageSteeringPolicy`` (the driver; ``policy.image_steering`` in configs/train_sac.yaml):

| parameter | default | unit | effect |
|---|---|---|---|
| ``model`` / ``checkpoint`` | (required) | – | an ``ImageSteeringNet``, or the ``model.pt`` it was saved to (``from_checkpoint``) |
| ``speed_mps`` | 0.5 | m/s | constant forward speed; within ``v_limits_mps`` |
| ``omega_gain_radps`` | 1.0 | rad/s | omega = gain * (p_left - p_right); at most ``omega_limit_rps`` so no command is clipped |
| ``v_limits_mps`` | (-0.3, 1.2) | m/s | the env's speed bounds (the factory passes them) |
| ``omega_limit_rps`` | 2.0 | rad/s | the env's turn-rate bound (the factory passes it) |
| ``out_key`` | "action" | – | it drives alone: no controller, no blend |

Keys read: ``pixels`` [..., H, W, 3] uint8. Writes ``out_key`` [..., 2] = (v m/s, omega rad/s).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn

from tr_forest import validation as V
from tr_forest.io import load_torch

CLASSES = ("left", "straight", "right")
LEFT, STRAIGHT, RIGHT = range(3)


# ------------------------------------------------------------------------------------------------- camera CNNs
def check_frame_layout(input_hw: Sequence[int], channels: Sequence[int],
                       pool_hw: Sequence[int]) -> tuple[tuple[int, int], list[int], tuple[int, int]]:
    """``(input_hw, channels, pool_hw)`` of a camera CNN (``FrameNet``), checked: two sizes each, four channel
    counts. Errors name the parameter."""
    if len(input_hw) != 2 or len(pool_hw) != 2:
        raise ValueError(f"input_hw and pool_hw must be (rows, columns), got {input_hw!r}, {pool_hw!r}")
    input_hw = tuple(V.check_int("input_hw", int(v), 16, 1080) for v in input_hw)
    pool_hw = tuple(V.check_int("pool_hw", int(v), 1, 32) for v in pool_hw)
    if len(channels) != 4:
        raise ValueError(f"channels must list the output channels of 4 conv blocks, got {list(channels)!r}")
    return input_hw, [V.check_int("channels", int(c), 1, 512) for c in channels], pool_hw


class FrameNet(nn.Module):
    """What the camera CNNs share (``ImageSteeringNet``, ``tr_forest.modules.pixel_policy.PixelPolicyNet``): uint8
    frames [N, H, W, 3] of any size, area-resized to ``input_hw``, through four 3x3 conv + batch-norm + ReLU blocks
    (the first with stride 2, a 2x2 max-pool after the second and the third) and an adaptive average pool to
    ``pool_hw`` (``features``; ``feature_size`` values a frame once flattened)."""

    def __init__(self, input_hw: Sequence[int], channels: Sequence[int], pool_hw: Sequence[int]) -> None:
        super().__init__()
        self.input_hw, channels, pool_hw = check_frame_layout(input_hw, channels, pool_hw)
        layers, c_in = [], 3
        for i, c_out in enumerate(channels):
            layers += [nn.Conv2d(c_in, c_out, 3, stride=2 if i == 0 else 1, padding=1, bias=False),
                       nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
            if i in (1, 2):
                layers.append(nn.MaxPool2d(2))
            c_in = c_out
        layers.append(nn.AdaptiveAvgPool2d(pool_hw))
        self.features = nn.Sequential(*layers)
        self.feature_size = c_in * pool_hw[0] * pool_hw[1]
        self.layout = {"input_hw": list(self.input_hw), "channels": channels, "pool_hw": list(pool_hw)}

    def resize(self, pixels: torch.Tensor) -> torch.Tensor:
        """uint8 frames [N, H, W, 3] -> uint8 [N, h, w, 3] at ``input_hw`` (area averaging): how the data set is
        stored, so training sees what the policy's ``forward`` sees."""
        return self._to_input(pixels).round().clamp(0, 255).to(torch.uint8).permute(0, 2, 3, 1)

    def _to_input(self, pixels: torch.Tensor) -> torch.Tensor:
        if pixels.ndim != 4 or pixels.shape[-1] != 3:
            raise ValueError(f"pixels must be [N, H, W, 3], got shape {tuple(pixels.shape)}")
        x = pixels.permute(0, 3, 1, 2).to(torch.float32)
        if tuple(x.shape[-2:]) != self.input_hw:
            x = F.interpolate(x, size=self.input_hw, mode="area")
        return x

    def frame_features(self, pixels: torch.Tensor) -> torch.Tensor:
        """The pooled conv features [N, C, *pool_hw] of frames [N, H, W, 3] (uint8, or floats in [0, 255])."""
        return self.features(self._to_input(pixels) / 127.5 - 1.0)


class ImageSteeringNet(FrameNet):
    def __init__(self, input_hw: Sequence[int] = (60, 80), channels: Sequence[int] = (8, 16, 32, 32),
                 pool_hw: Sequence[int] = (3, 4), hidden: int = 128, dropout: float = 0.3) -> None:
        super().__init__(input_hw, channels, pool_hw)
        V.check_int("hidden", hidden, 1, 4096)
        V.check_float("dropout", dropout, 0.0, 1.0, high_open=True)
        self.config = {**self.layout, "hidden": int(hidden), "dropout": float(dropout)}
        self.classifier = nn.Sequential(nn.Flatten(), nn.Linear(self.feature_size, hidden),
                                        nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(hidden, len(CLASSES)))

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        """Logits [N, 3] (``CLASSES`` order) of uint8 frames [N, H, W, 3] of any size."""
        return self.classifier(self.frame_features(pixels))


def save_model(model: ImageSteeringNet, path: str | Path, **extra) -> Path:
    """``model.pt``: the weights, the constructor arguments and ``extra`` (labels, metrics); loads with
    ``weights_only=True``."""
    from tr_forest.io import save_torch

    return save_torch({"state_dict": model.state_dict(), "model_config": model.config, "classes": list(CLASSES),
                       **extra}, path)


def load_model(path: str | Path) -> ImageSteeringNet:
    state = load_torch(path, what="image steering model")
    if not isinstance(state, dict) or "state_dict" not in state or "model_config" not in state:
        raise ValueError(f"{path} is not an image steering model (recipes/train_image_steering.py writes one)")
    if list(state.get("classes", [])) != list(CLASSES):
        raise ValueError(f"{path} has classes {state.get('classes')}, expected {list(CLASSES)}")
    model = ImageSteeringNet(**state["model_config"])
    model.load_state_dict(state["state_dict"])
    return model.eval()


# ------------------------------------------------------------------------------------------------- the policy
class FrozenModelPolicy(TensorDictModuleBase):
    """A policy around a network (``self.model``) that its own recipe trains, never a collector: ``train()``
    leaves the network in eval mode (dropout off, batch-norm statistics frozen)."""

    def train(self, mode: bool = True):
        super().train(mode)
        self.model.eval()
        return self


class ImageSteeringPolicy(FrozenModelPolicy):
    def __init__(self, model: ImageSteeringNet, speed_mps: float = 0.5, omega_gain_radps: float = 1.0,
                 v_limits_mps: Sequence[float] = (-0.3, 1.2), omega_limit_rps: float = 2.0,
                 out_key: str = "action") -> None:
        super().__init__()
        if not isinstance(model, ImageSteeringNet):
            raise TypeError(f"model must be an ImageSteeringNet, got {type(model).__name__}")
        v_lo, v_hi = V.check_pair("v_limits_mps", v_limits_mps)
        omega_limit_rps = V.check_float("omega_limit_rps", omega_limit_rps, 0.0, low_open=True)
        self.speed_mps = V.check_float("speed_mps", speed_mps, max(v_lo, 0.0), v_hi)
        self.omega_gain_radps = V.check_float("omega_gain_radps", omega_gain_radps, 0.0, omega_limit_rps,
                                              low_open=True)
        self.model = model.eval()
        self.in_keys = ["pixels"]
        self.out_keys = [out_key]

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path, **kwargs) -> ImageSteeringPolicy:
        return cls(load_model(checkpoint), **kwargs)

    def probabilities(self, pixels: torch.Tensor) -> torch.Tensor:
        """Class probabilities [..., 3] (``CLASSES`` order) of frames [..., H, W, 3]."""
        batch = pixels.shape[:-3]
        with torch.no_grad():
            logits = self.model(pixels.reshape(-1, *pixels.shape[-3:]))
        return logits.softmax(-1).reshape(*batch, len(CLASSES))

    def command(self, probabilities: torch.Tensor) -> torch.Tensor:
        """(v, omega) [..., 2] from class probabilities [..., 3]: omega = gain * (p_left - p_right)."""
        omega = self.omega_gain_radps * (probabilities[..., LEFT] - probabilities[..., RIGHT])
        return torch.stack([torch.full_like(omega, self.speed_mps), omega], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        pixels = tensordict.get("pixels")
        tensordict.set(self.out_keys[0], self.command(self.probabilities(pixels)).to(torch.float32))
        return tensordict


# ------------------------------------------------------------------------------------------------- labels and data
def steering_label(bearing_rad: np.ndarray, straight_rad: float) -> np.ndarray:
    """Class of each route bearing (robot frame, left positive): left beyond +straight_rad, right beyond -it."""
    bearing = np.asarray(bearing_rad)
    return np.where(bearing > straight_rad, LEFT, np.where(bearing < -straight_rad, RIGHT, STRAIGHT))


def route_bearing(world, pose_xy_yaw, lookahead_m: float) -> float:
    """Bearing (rad, robot frame, left positive) of the route point ``lookahead_m`` along the route beyond the route
    point nearest to the robot at ``pose_xy_yaw``."""
    route, arc = world.route, world.route.arc_length
    x, y, yaw = (float(v) for v in pose_xy_yaw)
    i = int(np.argmin(np.linalg.norm(route.points - (x, y), axis=1)))
    j = min(int(np.searchsorted(arc, arc[i] + lookahead_m)), len(route.points) - 1)
    dx, dy = route.points[j, 0] - x, route.points[j, 1] - y
    return math.atan2(-math.sin(yaw) * dx + math.cos(yaw) * dy, math.cos(yaw) * dx + math.sin(yaw) * dy)


def render_world_frames(env, map_seed: int, rng: np.random.Generator, poses: int, lateral_fraction: float,
                        yaw_offset_rad: float, lookahead_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera frames [poses, H, W, 3] uint8 and route bearings [poses] (rad) of world ``map_seed`` of ``env``
    (a ``ForestTrailEnv``), at poses drawn between the start and the goal: a station uniform in arc length, a
    lateral offset uniform within ``lateral_fraction`` of the half width, a heading offset uniform within
    +-``yaw_offset_rad`` of the route's. ``env.reset`` loads the world and draws its lighting; the robot is then
    placed at each pose (the sim lets it settle on the ground) and the label is taken from where it settled."""
    env.set_map_seeds([int(map_seed)], "cycle")
    env.reset()
    world, route = env.world, env.world.route
    arc, tangents = route.arc_length, route.tangents
    frames, bearings = [], []
    for _ in range(poses):
        s = rng.uniform(world.start_s, world.goal_s)
        i = min(int(np.searchsorted(arc, s)), len(route.points) - 1)
        psi = float(tangents[i])
        lateral = rng.uniform(-1.0, 1.0) * lateral_fraction * 0.5 * float(route.widths[i])
        x, y = route.points[i] + lateral * np.array([-math.sin(psi), math.cos(psi)])
        env.sim.reset_robot((x, y, psi + rng.uniform(-yaw_offset_rad, yaw_offset_rad)))
        ground, rot, _, _ = env.sim.base_state()
        rgb, _ = env.sim.render()
        frames.append(rgb)
        bearings.append(route_bearing(world, (ground[0], ground[1], math.atan2(rot[1, 0], rot[0, 0])), lookahead_m))
    return np.stack(frames), np.asarray(bearings)


def render_dataset(model: ImageSteeringNet, maps: Sequence[str], seeds: Sequence[int], poses_per_world: int,
                   lateral_fraction: float, yaw_offset_deg: float, lookahead_m: float, straight_deg: float,
                   camera: dict | None = None, shadow_probability: float = 0.0, seed: int = 0,
                   progress: bool = False) -> dict:
    """Frames of the worlds ``seeds`` of every map family in ``maps`` (``render_world_frames``), resized to the
    model's input (``ImageSteeringNet.resize``), with their labels: ``{"frames": [N, h, w, 3] uint8, "labels": [N],
    "bearings_rad": [N], "map_index": [N] (into ``maps``), "map_seeds": [N]}``. Only training worlds (seeds < 10000) are allowed:
    the held-out evaluation worlds must never be seen in training."""
    from tr_forest.envs import ForestTrailEnv
    from tr_forest.envs.forest_env import TRAIN_SEED_POOL
    from tr_forest.trail.camera import CameraModel

    seeds = V.check_seeds("seeds", list(seeds), allow_none=False)
    if max(seeds) >= TRAIN_SEED_POOL:
        raise ValueError(f"seeds must be training worlds (< {TRAIN_SEED_POOL}), got {max(seeds)}")
    V.check_int("poses_per_world", poses_per_world, low=1)
    V.check_float("lateral_fraction", lateral_fraction, 0.0, 1.0)
    V.check_float("yaw_offset_deg", yaw_offset_deg, 0.0, 90.0)
    V.check_float("lookahead_m", lookahead_m, 0.0, low_open=True)
    V.check_float("straight_deg", straight_deg, 0.0, 90.0, low_open=True, high_open=True)
    rng = np.random.default_rng(seed)
    frames, bearings, map_index, world_seeds = [], [], [], []
    jobs = [(m, sd) for m in maps for sd in seeds]
    if progress:
        from tqdm import tqdm

        jobs = tqdm(jobs, desc="worlds")
    envs = {}
    try:
        for map_name, map_seed in jobs:
            if map_name not in envs:
                envs[map_name] = ForestTrailEnv(map=map_name, camera=CameraModel(**(camera or {})),
                                                shadow_probability=shadow_probability)
                envs[map_name].set_seed(seed)
            rgb, bearing = render_world_frames(envs[map_name], map_seed, rng, poses_per_world, lateral_fraction,
                                               math.radians(yaw_offset_deg), lookahead_m)
            frames.append(model.resize(torch.from_numpy(rgb)))
            bearings.append(bearing)
            map_index += [list(maps).index(map_name)] * poses_per_world
            world_seeds += [map_seed] * poses_per_world
    finally:
        for env in envs.values():
            env.close()
    bearings = np.concatenate(bearings)
    return {"frames": torch.cat(frames), "labels": torch.from_numpy(steering_label(bearings, math.radians(
        straight_deg))).long(), "bearings_rad": torch.from_numpy(bearings),
        "map_index": torch.tensor(map_index), "map_seeds": torch.tensor(world_seeds)}


def confusion_matrix(model: ImageSteeringNet, frames: torch.Tensor, labels: torch.Tensor,
                     batch_size: int = 256) -> np.ndarray:
    """[3, 3] counts, rows the true class, columns the predicted one (``CLASSES`` order)."""
    model.eval()
    counts = np.zeros((len(CLASSES), len(CLASSES)), dtype=np.int64)
    with torch.no_grad():
        for k in range(0, len(frames), batch_size):
            predicted = model(frames[k:k + batch_size]).argmax(-1).numpy()
            np.add.at(counts, (labels[k:k + batch_size].numpy(), predicted), 1)
    return counts


def train_classifier(model: ImageSteeringNet, frames: torch.Tensor, labels: torch.Tensor, epochs: int,
                     batch_size: int, lr: float, weight_decay: float, hflip: bool, seed: int,
                     val: tuple[torch.Tensor, torch.Tensor] | None = None, log=print) -> list[dict]:
    """Adam on the class-balanced cross-entropy over ``frames`` [N, h, w, 3] uint8 (already at ``input_hw``) and
    ``labels`` [N]; ``hflip`` mirrors half of every batch and swaps its left and right labels (the trail world is
    left-right symmetric, so this doubles the data for free). Returns one record per epoch (loss, accuracies)."""
    generator = torch.Generator().manual_seed(seed)
    counts = torch.bincount(labels, minlength=len(CLASSES)).clamp_min(1).to(torch.float32)
    weight = counts.sum() / (len(CLASSES) * counts)  # rare classes weigh more: the straight class dominates
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=epochs)
    swap = torch.tensor([RIGHT, STRAIGHT, LEFT])
    history = []
    for epoch in range(epochs):
        model.train()
        order = torch.randperm(len(frames), generator=generator)
        total, correct, seen = 0.0, 0, 0
        for k in range(0, len(order), batch_size):
            idx = order[k:k + batch_size]
            x, y = frames[idx], labels[idx]
            if hflip:
                flip = torch.rand(len(idx), generator=generator) < 0.5
                x = torch.where(flip[:, None, None, None], x.flip(2), x)
                y = torch.where(flip, swap[y], y)
            logits = model(x)
            loss = F.cross_entropy(logits, y, weight=weight)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(idx)
            correct += int((logits.argmax(-1) == y).sum())
            seen += len(idx)
        scheduler.step()
        record = {"epoch": epoch + 1, "train_loss": total / seen, "train_accuracy": correct / seen}
        if val is not None:
            cm = confusion_matrix(model, *val)
            record["val_accuracy"] = float(np.trace(cm) / cm.sum())
        history.append(record)
        log(" ".join(f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}" for k, v in record.items()))
    model.eval()
    return history
