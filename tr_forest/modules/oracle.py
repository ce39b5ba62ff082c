"""`OraclePlanner`: a privileged planner that knows the route and every obstacle, the upper bound of every table.

It regenerates the world of ``privileged/map_seed`` from the `MapSpec` (worlds are deterministic in their seed),
plans a collision-free path along the true route, and drives it with pure pursuit on the true pose
(``privileged/pose``). It reads privileged keys only, so no learned policy ever sees what it sees; it is a
reference for anyone who changes the world generator (``policy.name=oracle`` in the recipes).

Planning is dynamic programming over a lattice: stations every ``station_step_m`` along the route from the start
to past the goal, lateral offsets every ``lateral_step_m`` across the trail (± ``EDGE_ALLOWANCE_M`` past its
edges). The robot is two discs of radius ``robot_radius_m`` on its axis, ``disc_offset_m`` ahead of and behind
its centre; a node is feasible when both discs clear every trunk, bush, rock and log by ``margin_m``. The cost
of a path sums, per metre: ``w_center`` × offset², ``w_clearance`` × (``comfort_clearance_m`` − clearance)₊²,
and ``w_smooth`` × (lateral slope)², with the slope capped at ``max_lateral_slope`` (a heading change of ~39° from the trail's).

| parameter | default | unit | effect |
|---|---|---|---|
| ``map_spec`` | – | – | the env's `MapSpec` (with its overrides): the oracle regenerates worlds from it |
| ``station_step_m`` | 0.25 | m | distance between lattice stations along the route |
| ``lateral_step_m`` | 0.05 | m | distance between lattice offsets across the trail |
| ``robot_radius_m`` | 0.30 | m | radius of each footprint disc (the robot is 0.56 m wide over its wheels, 0.5 m long) |
| ``disc_offset_m`` | 0.12 | m | the footprint discs sit this far ahead of and behind the centre |
| ``margin_m`` | 0.04 | m | clearance every footprint disc keeps from every obstacle |
| ``comfort_clearance_m`` | 0.3 | m | clearance below which the path pays ``w_clearance`` |
| ``w_center`` / ``w_clearance`` / ``w_smooth`` | 1.0 / 20.0 / 4.0 | – | cost weights (see above) |
| ``max_lateral_slope`` | 0.8 | – | largest offset change per metre of route between stations |
| ``lookahead_m`` | 0.9 | m | pure-pursuit lookahead on the planned path |
| ``cruise_speed_mps`` | 0.8 | m/s | speed on open, straight stretches |
| ``slow_speed_mps`` | 0.45 | m/s | speed where the path passes within ``comfort_clearance_m`` of an obstacle, or bends sharply |
| ``max_lateral_accel_mps2`` | 0.8 | m/s² | speed cap ``sqrt(a / kappa)`` from the path curvature at the lookahead point |
| ``omega_limit_rps`` | 2.0 | rad/s | turn-rate bound of the command (the env's ``omega_limit_rps``) |
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from tr_forest import validation as V
from tr_forest.envs.difficulty import (
    EDGE_ALLOWANCE_M,
    clearance,
    log_segments,
    obstacle_discs,
    route_stations,
)
from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import MapSpec
from tr_forest.envs.world import World


class OraclePlanner(TensorDictModuleBase):
    def __init__(
        self,
        map_spec: MapSpec,
        station_step_m: float = 0.25,
        lateral_step_m: float = 0.05,
        robot_radius_m: float = 0.30,
        disc_offset_m: float = 0.12,
        margin_m: float = 0.04,
        comfort_clearance_m: float = 0.3,
        w_center: float = 1.0,
        w_clearance: float = 20.0,
        w_smooth: float = 4.0,
        max_lateral_slope: float = 0.8,
        lookahead_m: float = 0.9,
        cruise_speed_mps: float = 0.8,
        slow_speed_mps: float = 0.45,
        max_lateral_accel_mps2: float = 0.8,
        omega_limit_rps: float = 2.0,
        out_key: str = "action",
    ):
        super().__init__()
        if not isinstance(map_spec, MapSpec):
            raise TypeError(f"map_spec must be a MapSpec, got {type(map_spec).__name__}")
        positive = dict(station_step_m=station_step_m, lateral_step_m=lateral_step_m, robot_radius_m=robot_radius_m,
                        lookahead_m=lookahead_m, cruise_speed_mps=cruise_speed_mps, slow_speed_mps=slow_speed_mps,
                        max_lateral_accel_mps2=max_lateral_accel_mps2, omega_limit_rps=omega_limit_rps,
                        max_lateral_slope=max_lateral_slope)
        non_negative = dict(disc_offset_m=disc_offset_m, margin_m=margin_m, comfort_clearance_m=comfort_clearance_m,
                            w_center=w_center, w_clearance=w_clearance, w_smooth=w_smooth)
        for name, val in positive.items():
            V.check_float(name, val, low=0.0, low_open=True)
        for name, val in non_negative.items():
            V.check_float(name, val, low=0.0)
        if slow_speed_mps > cruise_speed_mps:
            raise ValueError(f"slow_speed_mps ({slow_speed_mps}) must be <= cruise_speed_mps ({cruise_speed_mps})")
        self.map_spec = map_spec
        self.station_step_m, self.lateral_step_m = float(station_step_m), float(lateral_step_m)
        self.robot_radius_m, self.disc_offset_m, self.margin_m = float(robot_radius_m), float(disc_offset_m), float(margin_m)
        self.comfort_clearance_m = float(comfort_clearance_m)
        self.w_center, self.w_clearance, self.w_smooth = float(w_center), float(w_clearance), float(w_smooth)
        self.max_lateral_slope = float(max_lateral_slope)
        self.lookahead_m, self.cruise_speed_mps, self.slow_speed_mps = float(lookahead_m), float(cruise_speed_mps), float(slow_speed_mps)
        self.max_lateral_accel_mps2, self.omega_limit_rps = float(max_lateral_accel_mps2), float(omega_limit_rps)
        self.in_keys = [("privileged", "map_seed"), ("privileged", "pose")]
        self.out_keys = [out_key]
        self._plans: dict[int, dict] = {}

    # ------------------------------------------------------------------------------------------------ planning
    def plan(self, world: World) -> dict:
        """The planned path of ``world``: ``xy`` (n, 2), ``clearance`` (n,) of the footprint, ``feasible`` (every
        station had a collision-free node) and ``min_clearance_m``."""
        s_end = min(world.goal_s + 2.0, world.route.arc_length[-1])
        st, xy, psi, hw = route_stations(world, self.station_step_m, world.start_s - 1.0, s_end)
        normal = np.stack([-np.sin(psi), np.cos(psi)], 1)
        reach = float(hw.max() + EDGE_ALLOWANCE_M)
        offs = np.arange(-reach, reach + 1e-9, self.lateral_step_m)
        n, m = len(st), len(offs)
        nodes = xy[:, None, :] + offs[None, :, None] * normal[:, None, :]
        tangent = np.stack([np.cos(psi), np.sin(psi)], 1)[:, None, :]
        discs, segs = obstacle_discs(world), log_segments(world)
        clear = np.minimum(
            clearance(world, nodes + self.disc_offset_m * tangent, discs, segs),
            clearance(world, nodes - self.disc_offset_m * tangent, discs, segs),
        ) - self.robot_radius_m
        allowed = np.abs(offs)[None, :] <= (hw + EDGE_ALLOWANCE_M)[:, None]
        feasible = (clear >= self.margin_m) & allowed
        ds = self.station_step_m
        node_cost = ds * (self.w_center * offs[None, :] ** 2
                          + self.w_clearance * np.clip(self.comfort_clearance_m - clear, 0.0, None) ** 2)
        # Infeasible nodes cost a lot but not infinity, so a world with a blocked station still gets the
        # least-bad path (and `feasible` says it was blocked).
        node_cost = np.where(feasible, node_cost, 1e6 + 1e3 * np.clip(self.margin_m - clear, 0, None))
        node_cost = np.where(allowed, node_cost, 1e9)
        dj = offs[None, :] - offs[:, None]  # [from, to]
        step_cost = np.where(np.abs(dj) <= self.max_lateral_slope * ds + 1e-9, self.w_smooth * dj ** 2 / ds, np.inf)
        cost = node_cost[0].copy()
        back = np.zeros((n, m), dtype=np.int64)
        for i in range(1, n):
            total = cost[:, None] + step_cost
            back[i] = np.argmin(total, axis=0)
            cost = total[back[i], np.arange(m)] + node_cost[i]
        j = int(np.argmin(cost))
        path_j = np.zeros(n, dtype=np.int64)
        for i in range(n - 1, -1, -1):
            path_j[i] = j
            j = back[i, j]
        rows = np.arange(n)
        path = nodes[rows, path_j]
        path_clear = clear[rows, path_j]
        return {"xy": path, "clearance": path_clear, "feasible": bool(feasible[rows, path_j].all()),
                "min_clearance_m": float(path_clear.min())}

    def plan_for_seed(self, map_seed: int) -> dict:
        if map_seed not in self._plans:
            if len(self._plans) > 64:
                self._plans.clear()
            self._plans[map_seed] = self.plan(generate_world(self.map_spec, map_seed))
        return self._plans[map_seed]

    # ------------------------------------------------------------------------------------------------ control
    def command(self, plan: dict, pose: np.ndarray) -> tuple[float, float]:
        """(v, omega) pure pursuit on the planned path from the true pose (x, y, yaw)."""
        path, x, y, yaw = plan["xy"], float(pose[0]), float(pose[1]), float(pose[2])
        d = np.linalg.norm(path - (x, y), axis=1)
        i = int(np.argmin(d))
        steps = max(1, int(round(self.lookahead_m / self.station_step_m)))
        j = min(i + steps, len(path) - 1)
        dx, dy = path[j, 0] - x, path[j, 1] - y
        c, s = math.cos(yaw), math.sin(yaw)
        x_l, y_l = c * dx + s * dy, -s * dx + c * dy
        dist2 = max(x_l * x_l + y_l * y_l, 1e-6)
        kappa = 2.0 * y_l / dist2
        window = plan["clearance"][i: j + steps + 1]
        tight = window.size and window.min() < self.comfort_clearance_m
        v = self.slow_speed_mps if tight else self.cruise_speed_mps
        v = min(v, math.sqrt(self.max_lateral_accel_mps2 / max(abs(kappa), 1e-6)))
        v = max(v, 0.25 * self.slow_speed_mps)
        if x_l < 0.2 * math.sqrt(dist2):  # lookahead point beside or behind: turn on the spot first
            return 0.0, math.copysign(self.omega_limit_rps * 0.6, y_l)
        omega = max(-self.omega_limit_rps, min(self.omega_limit_rps, v * kappa))
        return v, omega

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        seeds = tensordict.get(("privileged", "map_seed")).reshape(-1).tolist()
        poses = tensordict.get(("privileged", "pose")).reshape(-1, 3).detach().cpu().numpy()
        actions = [self.command(self.plan_for_seed(int(sd)), pose) for sd, pose in zip(seeds, poses)]
        action = torch.tensor(actions, dtype=torch.float32).reshape(*tensordict.batch_size, 2)
        tensordict.set(self.out_keys[0], action)
        return tensordict
