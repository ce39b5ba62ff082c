"""`TrailReward`: the paper's five-term reward, each term kept in the tensordict for logging."""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Composite, Unbounded

from tr_forest.transforms._common import PerceptionTransform, base_env_attribute

__all__ = ["TERMS", "TrailReward"]

TERMS = ("trail", "progress", "goal", "collision", "deviation")


class TrailReward(PerceptionTransform):
    r"""r = w1·φ_trail + w2·φ_progress + w3·φ_goal − w4·φ_collision − w5·φ_deviation (paper, "Reward function").

    The terms, exactly as in the paper:

    * φ_trail = 1[x_t ∈ M_trail], the robot position lies on the trail region;
    * φ_progress = max(0, v_t · cos(θ_t − ψ_t)), ψ the trail tangent angle;
    * φ_goal = 1[‖x_t − x_g‖ < ε];
    * φ_collision = 1[∃ d_i ≤ d_min], d_i the proximity (LiDAR) readings;
    * φ_deviation = (d⊥ / d_max)², d⊥ the perpendicular distance to the trail centerline.

    Where each quantity comes from, by ``source``:

    | quantity | ``source="privileged"`` (simulator truth) | ``source="perception"`` (robot only) |
    |---|---|---|
    | x_t ∈ M_trail | ``("privileged", "on_trail")`` | ``centerline_valid`` and \|``trail_lateral_offset``\| ≤ ``centerline_half_width`` (the robot within the estimated half width of the perceived centerline) |
    | v_t | ``("privileged", "speed")`` | ``velocity[..., 0]`` (wheel odometry) |
    | θ_t − ψ_t | ``("privileged", "heading_error")`` | ``trail_heading_error``; φ_progress = 0 while the trail is not visible |
    | ‖x_t − x_g‖ < ε | ``("privileged", "goal_reached")`` (env: ε = ``goal_radius_m``) | ‖``goal_rel``‖ < ``goal_radius_m`` (odometry) |
    | d_i ≤ d_min | ``lidar`` (both sources: it is the paper's proximity sensor) | ``lidar`` |
    | d⊥ | ``("privileged", "lateral_offset")`` | ``trail_lateral_offset``; d⊥ = d_max (φ_deviation = 1) while the trail is not visible |

    "privileged" is the default for training: the reward may use the simulator's truth (the policy never sees it),
    which keeps perception errors out of the learning signal. "perception" is what a robot could compute on its
    own (reward from the robot's own estimates, e.g. for fine-tuning without a simulator).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``w_trail``, ``w_progress``, ``w_goal``, ``w_collision``, ``w_deviation`` | 1.0, 0.5, 5.0, 1.0, 0.75 | - | the paper's weights w1..w5, all >= 0. |
    | ``source`` | "privileged" | - | see the table. |
    | ``d_min_m`` | 0.45 | m | collision threshold on the LiDAR ranges. The env's rays start 0.34 m from the chassis centre (outside the 0.5 x 0.4 m body, half-diagonal 0.32 m), so no reading is shorter and a threshold at or below 0.34 m could never fire; 0.45 m means an obstacle about 0.1 m from the body's corners and 0.2 m from the bumper, i.e. contact is imminent. |
    | ``d_max_m`` | 1.0 | m | maximum allowed deviation; φ_deviation = 1 at d⊥ = d_max. The env ends an episode when the robot centre is ``off_trail_limit_m`` = 1.0 m outside the trail edge; on the maps' trails (half widths 0.3-1.1 m) 1 m from the centerline is at or past the edge, so the penalty reaches its weight there. |
    | ``goal_radius_m`` | None → ``parent.base_env.goal_radius_m`` (0.75 in the env), else 0.75 | m | the paper's ε for ``source="perception"`` (the privileged flag uses the env's own radius). |
    | ``goal_absorbing_gamma`` | None | - | None is the paper's reward, term by term. A discount γ (the recipe passes ``optim.gamma``) treats the goal as an *absorbing* state in which the paper's indicators keep holding, and pays its discounted value once, on arrival: r += (w1 + w3)·γ/(1 − γ) (= 594 at γ = 0.99, the weights above). See below why. |
    | ``terms_key`` | "reward_terms" | - | where the unweighted terms are written (``(terms_key, name)``). |

    Why ``goal_absorbing_gamma``: ``ForestTrailEnv`` ends the episode at the goal, so φ_goal fires once (+5) while
    φ_trail pays +1 on every step the robot stays on the trail. With γ = 0.99 an on-trail step is worth
    1/(1 − γ) = 100 if it never ends, so twenty steps from the goal, arriving at 0.8 m/s is worth ≈ 30 and crawling
    on the trail until the time limit ≈ 100: the literal reward teaches SAC to dawdle before the goal. With the
    absorbing value, arriving is worth ≈ 510 from there, and the episode semantics (stop at the goal) stay the env's.

    Writes ``reward`` [*B, 1] on steps, and on steps and resets the unweighted terms
    ``("reward_terms", name)`` [*B, 1] float32 for name in ``trail, progress, goal, collision, deviation`` (these
    are registered in the observation spec, so logging and check_env_specs see them; they are not in
    ``reward_keys``, so RewardSum and the losses see only ``reward``).
    """

    def __init__(
        self,
        *,
        w_trail: float = 1.0,
        w_progress: float = 0.5,
        w_goal: float = 5.0,
        w_collision: float = 1.0,
        w_deviation: float = 0.75,
        source: str = "privileged",
        d_min_m: float = 0.45,
        d_max_m: float = 1.0,
        goal_radius_m: float | None = None,
        goal_absorbing_gamma: float | None = None,
        terms_key: str = "reward_terms",
    ):
        weights = {
            "trail": w_trail, "progress": w_progress, "goal": w_goal, "collision": w_collision, "deviation": w_deviation
        }
        for name, value in weights.items():
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise ValueError(f"w_{name} must be a finite number >= 0, got {value!r}")
        if source not in ("privileged", "perception"):
            raise ValueError(f"source must be 'privileged' or 'perception', got {source!r}")
        if not (isinstance(d_min_m, (int, float)) and d_min_m > 0):
            raise ValueError(f"d_min_m must be > 0, got {d_min_m!r}")
        if not (isinstance(d_max_m, (int, float)) and d_max_m > 0):
            raise ValueError(f"d_max_m must be > 0, got {d_max_m!r}")
        if goal_radius_m is not None and not goal_radius_m > 0:
            raise ValueError(f"goal_radius_m must be None or > 0, got {goal_radius_m!r}")
        if goal_absorbing_gamma is not None and not 0.0 < goal_absorbing_gamma < 1.0:
            raise ValueError(f"goal_absorbing_gamma must be None or in (0, 1), got {goal_absorbing_gamma!r}")
        super().__init__(in_keys=self._needed_keys(source), out_keys=["reward"])
        self.goal_absorbing_gamma = goal_absorbing_gamma
        self.weights = {k: float(v) for k, v in weights.items()}
        self.source = source
        self.d_min_m, self.d_max_m = float(d_min_m), float(d_max_m)
        self._goal_radius_m = goal_radius_m
        self.terms_key = terms_key

    @staticmethod
    def _needed_keys(source: str) -> list:
        if source == "privileged":
            return [
                ("privileged", "on_trail"),
                ("privileged", "speed"),
                ("privileged", "heading_error"),
                ("privileged", "goal_reached"),
                ("privileged", "lateral_offset"),
                "lidar",
            ]
        return [
            "centerline_valid",
            "centerline_half_width",
            "trail_lateral_offset",
            "trail_heading_error",
            "velocity",
            "goal_rel",
            "lidar",
        ]

    @property
    def goal_radius_m(self) -> float:
        if self._goal_radius_m is None:
            self._goal_radius_m = float(base_env_attribute(self, "goal_radius_m") or 0.75)
        return self._goal_radius_m

    def terms(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        """The five unweighted terms, each float32 [*B, 1]."""
        lidar = td.get("lidar")
        batch_shape = lidar.shape[:-1]

        def col(key):
            return td.get(key).reshape(*batch_shape, 1)

        lidar = torch.nan_to_num(lidar.to(torch.float32), nan=float("inf"), posinf=float("inf"))
        collision = (lidar <= self.d_min_m).any(-1, keepdim=True)
        if self.source == "privileged":
            on_trail = col(("privileged", "on_trail")).to(torch.bool)
            speed = col(("privileged", "speed")).to(torch.float32)
            cos_err = torch.cos(col(("privileged", "heading_error")).to(torch.float32))
            goal = col(("privileged", "goal_reached")).to(torch.bool)
            d_perp = col(("privileged", "lateral_offset")).to(torch.float32).abs()
        else:
            visible = col("centerline_valid").to(torch.bool)
            lateral = col("trail_lateral_offset").to(torch.float32)
            half_width = col("centerline_half_width").to(torch.float32)
            on_trail = visible & (lateral.abs() <= half_width)
            speed = td.get("velocity")[..., 0:1].to(torch.float32)
            cos_err = torch.where(visible, torch.cos(col("trail_heading_error").to(torch.float32)), 0.0)
            goal = td.get("goal_rel").to(torch.float32).norm(dim=-1, keepdim=True) < self.goal_radius_m
            d_perp = torch.where(visible, lateral.abs(), torch.full_like(lateral, self.d_max_m))
        return {
            "trail": on_trail.to(torch.float32),
            "progress": (speed * cos_err).clamp_min(0.0),
            "goal": goal.to(torch.float32),
            "collision": collision.to(torch.float32),
            "deviation": (d_perp / self.d_max_m) ** 2,
        }

    def reward(self, terms: dict[str, torch.Tensor]) -> torch.Tensor:
        w = self.weights
        r = (
            w["trail"] * terms["trail"]
            + w["progress"] * terms["progress"]
            + w["goal"] * terms["goal"]
            - w["collision"] * terms["collision"]
            - w["deviation"] * terms["deviation"]
        )
        if self.goal_absorbing_gamma is not None:
            g = self.goal_absorbing_gamma
            r = r + (w["trail"] + w["goal"]) * g / (1.0 - g) * terms["goal"]
        return r

    def _write_terms(self, td: TensorDictBase) -> dict[str, torch.Tensor]:
        terms = self.terms(td)
        for name, value in terms.items():
            td.set((self.terms_key, name), value)
        return terms

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        terms = self._write_terms(next_tensordict)
        next_tensordict.set("reward", self.reward(terms))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self._write_terms(tensordict_reset)  # no reward at reset (TorchRL convention), but the terms are logged
        return tensordict_reset

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Relabel stored transitions (e.g. a replay buffer's ``next`` sub-tensordict) with this reward."""
        return self._call(tensordict)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        missing = [k for k in self.in_keys if k not in observation_spec.keys(True)]
        if missing:
            raise KeyError(f"TrailReward(source={self.source!r}) needs {missing} in the observation spec")
        b, dev = observation_spec.shape, observation_spec.device
        observation_spec[self.terms_key] = Composite(
            {name: Unbounded(shape=(*b, 1), dtype=torch.float32, device=dev) for name in TERMS}, shape=b, device=dev
        )
        return observation_spec

    def transform_reward_spec(self, reward_spec: Composite) -> Composite:
        reward_spec["reward"] = Unbounded(shape=(*reward_spec.shape, 1), dtype=torch.float32, device=reward_spec.device)
        return reward_spec
