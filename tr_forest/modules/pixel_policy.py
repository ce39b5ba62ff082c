"""End-to-end pixels-to-action policy: the stand-in for the paper's reference [25] (learned vision navigation
from pixels, a comparison row of Tables 3-4).

A small CNN maps the camera frame, the goal in the robot frame and the measured velocity straight to the wheel
command (v, omega): no segmentation, no centerline, no Pure Pursuit in between. [25] learns its policy with RL
from pixels; ours is trained by behaviour cloning plus DAgger from the privileged ``OraclePlanner``
(``recipes/train_pixel_policy.py``, ``tr_forest.training.dagger``): the oracle's command at every state the
learner visits is its label. That is a far cheaper teacher signal than a reward, and what a one-hour CPU budget
allows; the network is small (~0.1 M parameters) and sees one frame, no memory.

``PixelPolicyNet`` (the network; the camera trunk is ``image_steering.FrameNet``, shared with the Giusti-style
classifier):

| parameter | default | unit | effect |
|---|---|---|---|
| ``input_hw`` | (60, 80) | px | frames are area-resized to this (rows, columns) before the first convolution |
| ``channels`` | (8, 16, 32, 32) | – | output channels of the four 3x3 conv + batch-norm + ReLU blocks (``FrameNet``) |
| ``pool_hw`` | (3, 4) | cells | adaptive average pool after the convolutions: keeps where in the image things are |
| ``hidden`` | 128 | – | width of the hidden layer of the head (frame features and vector features together) |
| ``vector_hidden`` | 32 | – | width of the layer that embeds the vector input (goal direction and distance, velocity) |
| ``dropout`` | 0.0 | – | dropout before the last layer (training only) |
| ``goal_scale_m`` | 10.0 | m | the goal distance enters as min(d, goal_scale_m) / goal_scale_m (its direction as a unit vector) |
| ``v_limits_mps`` | (-0.3, 1.2) | m/s | bounds of v: the output is ``low + (tanh(z) + 1) / 2 * (high - low)`` (the env's action bounds) |
| ``omega_limit_rps`` | 2.0 | rad/s | bounds of omega, +-this, scaled the same way |

``PixelPolicy`` (the driver; ``policy.pixel_policy`` in configs/train_sac.yaml, ``policy.name=pixel_policy``):

| parameter | default | unit | effect |
|---|---|---|---|
| ``model`` / ``checkpoint`` | (required) | – | a ``PixelPolicyNet``, or the ``model.pt`` it was saved to (``from_checkpoint``) |
| ``v_limits_mps`` | (-0.3, 1.2) | m/s | the env's speed bounds (the factory passes them); the model's must lie within them |
| ``omega_limit_rps`` | 2.0 | rad/s | the env's turn-rate bound (the factory passes it); the model's must not exceed it |
| ``out_key`` | "action" | – | it drives alone: no controller, no blend |

Keys read: ``pixels`` [..., H, W, 3] uint8, ``goal_rel`` [..., 2] (m, robot frame), ``velocity`` [..., 2]
(m/s, rad/s). Writes ``out_key`` [..., 2] = (v m/s, omega rad/s), always within the action bounds.

Training (``train_regressor``): Adam on the squared error of the normalised command (each of v and omega scaled
to [-1, 1] by its bounds), over random minibatches of a labelled set, with DrQ's random shifts (pad by
``shift_px`` with the edge pixels, crop back at a random offset), a random brightness factor and, with
``hflip``, the mirror image with omega and the lateral goal and turn rate negated (the forest is left-right
symmetric).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn

from tr_forest import validation as V
from tr_forest.io import load_torch, save_torch
from tr_forest.modules.image_steering import FrameNet, FrozenModelPolicy

FORMAT = "tr-forest pixel policy 1"
IN_KEYS = ("pixels", "goal_rel", "velocity")


# ------------------------------------------------------------------------------------------------- the network
class PixelPolicyNet(FrameNet):
    def __init__(self, input_hw: Sequence[int] = (60, 80), channels: Sequence[int] = (8, 16, 32, 32),
                 pool_hw: Sequence[int] = (3, 4), hidden: int = 128, vector_hidden: int = 32,
                 dropout: float = 0.0, goal_scale_m: float = 10.0, v_limits_mps: Sequence[float] = (-0.3, 1.2),
                 omega_limit_rps: float = 2.0) -> None:
        super().__init__(input_hw, channels, pool_hw)
        V.check_int("hidden", hidden, 1, 4096)
        V.check_int("vector_hidden", vector_hidden, 1, 1024)
        V.check_float("dropout", dropout, 0.0, 1.0, high_open=True)
        V.check_float("goal_scale_m", goal_scale_m, 0.0, low_open=True)
        v_lo, v_hi = V.check_pair("v_limits_mps", v_limits_mps)
        if not v_lo < 0.0 < v_hi:
            raise ValueError(f"v_limits_mps must be (low < 0, high > 0), got {list(v_limits_mps)!r}")
        V.check_float("omega_limit_rps", omega_limit_rps, 0.0, low_open=True)
        self.config = {**self.layout, "hidden": int(hidden), "vector_hidden": int(vector_hidden),
                       "dropout": float(dropout), "goal_scale_m": float(goal_scale_m),
                       "v_limits_mps": [v_lo, v_hi], "omega_limit_rps": float(omega_limit_rps)}
        self.vector = nn.Sequential(nn.Linear(5, vector_hidden), nn.ReLU(inplace=True))
        self.head = nn.Sequential(nn.Linear(self.feature_size + vector_hidden, hidden), nn.ReLU(inplace=True),
                                  nn.Dropout(dropout), nn.Linear(hidden, 2))
        self.register_buffer("low", torch.tensor([v_lo, -omega_limit_rps]), persistent=False)
        self.register_buffer("high", torch.tensor([v_hi, omega_limit_rps]), persistent=False)

    def vector_input(self, goal_rel: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        """[N, 5]: the goal's direction (unit vector, robot frame), its distance over ``goal_scale_m`` (capped at
        1), v over the speed bound and omega over the turn-rate bound."""
        distance = goal_rel.norm(dim=-1, keepdim=True)
        direction = goal_rel / distance.clamp_min(1e-6)
        scale = self.config["goal_scale_m"]
        return torch.cat([direction, (distance / scale).clamp(max=1.0), velocity / self.high], dim=-1)

    def normalized(self, pixels: torch.Tensor, goal_rel: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        """tanh output [N, 2] in (-1, 1): -1 is the lower bound of (v, omega), +1 the upper."""
        frame = self.frame_features(pixels).flatten(1)
        vector = self.vector(self.vector_input(goal_rel.to(torch.float32), velocity.to(torch.float32)))
        return torch.tanh(self.head(torch.cat([frame, vector], dim=-1)))

    def forward(self, pixels: torch.Tensor, goal_rel: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        """(v, omega) [N, 2] within the bounds, of frames [N, H, W, 3] (any size), ``goal_rel`` and ``velocity``
        [N, 2]."""
        return self.denormalize(self.normalized(pixels, goal_rel, velocity))

    def denormalize(self, unit: torch.Tensor) -> torch.Tensor:
        return self.low + (unit + 1.0) * 0.5 * (self.high - self.low)

    def normalize(self, action: torch.Tensor) -> torch.Tensor:
        """(v, omega) -> [-1, 1] per dimension (the inverse of ``denormalize``): the units of the loss."""
        return (action - self.low) / (self.high - self.low) * 2.0 - 1.0


def save_model(model: PixelPolicyNet, path: str | Path, **extra) -> Path:
    """``model.pt``: ``actor`` (the state dict of ``PixelPolicy(model)``, what the evaluation's checkpoint loading
    expects), ``model_config`` (the constructor arguments) and ``extra`` (iteration, metrics); loads with
    ``weights_only=True``."""
    actor = {f"model.{k}": v for k, v in model.state_dict().items()}
    return save_torch({"format": FORMAT, "actor": actor, "model_config": model.config, **extra}, path)


def load_model(path: str | Path) -> PixelPolicyNet:
    state = load_torch(path, what="pixel policy model")
    if not isinstance(state, dict) or state.get("format") != FORMAT or "model_config" not in state:
        raise ValueError(f"{path} is not a pixel policy model (recipes/train_pixel_policy.py writes one)")
    model = PixelPolicyNet(**state["model_config"])
    model.load_state_dict({k.removeprefix("model."): v for k, v in state["actor"].items()})
    return model.eval()


# ------------------------------------------------------------------------------------------------- the policy
class PixelPolicy(FrozenModelPolicy):
    def __init__(self, model: PixelPolicyNet, v_limits_mps: Sequence[float] = (-0.3, 1.2),
                 omega_limit_rps: float = 2.0, out_key: str = "action") -> None:
        super().__init__()
        if not isinstance(model, PixelPolicyNet):
            raise TypeError(f"model must be a PixelPolicyNet, got {type(model).__name__}")
        v_lo, v_hi = V.check_pair("v_limits_mps", v_limits_mps)
        omega_limit_rps = V.check_float("omega_limit_rps", omega_limit_rps, 0.0, low_open=True)
        (m_lo, m_hi), m_omega = model.config["v_limits_mps"], model.config["omega_limit_rps"]
        if m_lo < v_lo or m_hi > v_hi:
            raise ValueError(f"v_limits_mps {[v_lo, v_hi]} must contain the model's speed bounds {[m_lo, m_hi]}")
        if m_omega > omega_limit_rps:
            raise ValueError(f"omega_limit_rps {omega_limit_rps} must be >= the model's turn-rate bound {m_omega}")
        self.model = model.eval()
        self.register_buffer("low", torch.tensor([v_lo, -omega_limit_rps]), persistent=False)
        self.register_buffer("high", torch.tensor([v_hi, omega_limit_rps]), persistent=False)
        self.in_keys = list(IN_KEYS)
        self.out_keys = [out_key]

    @classmethod
    def from_checkpoint(cls, checkpoint: str | Path, **kwargs) -> PixelPolicy:
        return cls(load_model(checkpoint), **kwargs)

    def act(self, pixels: torch.Tensor, goal_rel: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        """(v, omega) [..., 2] of frames [..., H, W, 3] and ``goal_rel``, ``velocity`` [..., 2]."""
        batch = pixels.shape[:-3]
        with torch.no_grad():
            action = self.model(pixels.reshape(-1, *pixels.shape[-3:]), goal_rel.reshape(-1, 2),
                                velocity.reshape(-1, 2))
        return torch.minimum(torch.maximum(action, self.low), self.high).reshape(*batch, 2)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self.act(*(tensordict.get(k) for k in IN_KEYS))
        tensordict.set(self.out_keys[0], action.to(torch.float32))
        return tensordict


# ------------------------------------------------------------------------------------------------- training
def augment(frames: torch.Tensor, goal_rel: torch.Tensor, velocity: torch.Tensor, action: torch.Tensor,
            generator: torch.Generator, shift_px: int = 4, brightness: float = 0.2,
            hflip: bool = True) -> tuple[torch.Tensor, ...]:
    """A randomly augmented copy of a minibatch: frames [N, h, w, 3] uint8 -> float [0, 255], shifted by up to
    ``shift_px`` pixels each way (DrQ: edge padding, random crop), scaled by a brightness factor in
    1 +- ``brightness``, and with ``hflip`` half of them mirrored (omega, the goal's lateral coordinate and the
    measured turn rate negated with them). Returns ``(frames, goal_rel, velocity, action)``."""
    n, h, w, _ = frames.shape
    x = frames.to(torch.float32)
    if shift_px > 0:
        padded = F.pad(x.permute(0, 3, 1, 2), (shift_px,) * 4, mode="replicate").permute(0, 2, 3, 1)
        dy, dx = (torch.randint(0, 2 * shift_px + 1, (2, n), generator=generator)).tolist()
        x = torch.stack([padded[i, dy[i]:dy[i] + h, dx[i]:dx[i] + w] for i in range(n)])
    if brightness > 0:
        x = (x * (1.0 + brightness * (2.0 * torch.rand(n, 1, 1, 1, generator=generator) - 1.0))).clamp(0, 255)
    if hflip:
        flip = torch.rand(n, generator=generator) < 0.5
        sign = torch.ones(n, 2)
        sign[flip, 1] = -1.0  # (x, y) of the goal, (v, omega) measured and commanded: the second one flips
        x = torch.where(flip[:, None, None, None], x.flip(2), x)
        goal_rel, velocity, action = goal_rel * sign, velocity * sign, action * sign
    return x, goal_rel, velocity, action


def action_loss(model: PixelPolicyNet, frames, goal_rel, velocity, action,
                weights: Sequence[float] = (1.0, 1.0)) -> torch.Tensor:
    """Mean weighted squared error of the normalised command (``PixelPolicyNet.normalize``) against ``action``."""
    error = (model.normalized(frames, goal_rel, velocity) - model.normalize(action)) ** 2
    return (error * torch.as_tensor(weights, dtype=torch.float32)).sum(-1).mean()


def train_regressor(model: PixelPolicyNet, data: dict, steps: int, batch_size: int = 64, lr: float = 1e-3,
                    weight_decay: float = 1e-5, shift_px: int = 4, brightness: float = 0.2, hflip: bool = True,
                    loss_weights: Sequence[float] = (1.0, 1.0), seed: int = 0, log_every: int = 250,
                    log: Callable = print) -> list[dict]:
    """``steps`` Adam steps (learning rate cosine-annealed from ``lr`` to 0) on minibatches drawn uniformly from
    ``data`` (``frames`` [N, h, w, 3] uint8 at ``input_hw``, ``goal_rel``, ``velocity``, ``action`` [N, 2]: the
    labels), each augmented by :func:`augment`. Returns one record every ``log_every`` steps: the step and the mean
    loss since the previous record."""
    V.check_int("steps", steps, low=1)
    V.check_int("batch_size", batch_size, low=1)
    V.check_float("lr", lr, 0.0, low_open=True)
    V.check_int("shift_px", shift_px, low=0)
    V.check_float("brightness", brightness, 0.0, 1.0, high_open=True)
    n = len(data["action"])
    if n == 0:
        raise ValueError("data holds no labelled steps")
    generator = torch.Generator().manual_seed(seed)
    optimizer = torch.optim.Adam(model.parameters(), lr=lr, weight_decay=weight_decay)
    scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=steps)
    history, total, seen = [], 0.0, 0
    model.train()
    for step in range(1, steps + 1):
        idx = torch.randint(0, n, (min(batch_size, n),), generator=generator)
        batch = augment(*(data[k][idx] for k in ("frames", "goal_rel", "velocity", "action")), generator,
                        shift_px=shift_px, brightness=brightness, hflip=hflip)
        loss = action_loss(model, *batch, weights=loss_weights)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
        total, seen = total + float(loss.detach()), seen + 1
        if step % log_every == 0 or step == steps:
            history.append({"step": step, "loss": total / seen})
            log(f"step {step}/{steps} loss {total / seen:.4f}")
            total, seen = 0.0, 0
    model.eval()
    return history
