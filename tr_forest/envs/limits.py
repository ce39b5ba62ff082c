"""The robot's physical limits, measured in the simulator (not assumed): the highest step it climbs, the steepest
slope it drives up, down and across, and whether any command within the action limits flips it.

Each probe builds a bare, flat, obstacle-free world in its own `ForestSim`, drives one fixed command for a few
seconds, and reports whether the robot got through. Slopes are made by tilting gravity, which for a rigid body on
a plane is the same as tilting the plane (same normal force, same friction cone), without a new ground mesh.

The numbers these probes give are written in `tr_forest.envs.maps` (``ROBOT_LIMITS``) and the map generator keeps
every root, log and slope of Map B under them with a margin; ``tests/test_limits.py`` drives the robot just under
and just over each limit. Re-measure with ``python -m tr_forest.envs.limits`` after changing the robot.

| probe | passes when | measured limit (defaults of `ForestSim`) |
|---|---|---|
| `climb_step` | the chassis centre gets 1 m past a full-width box step (a curb) of ``height_m`` at 0.6 m/s on flat ground | 0.11 m |
| `climb_root` | the same over a round root, sunk as the generator lays roots, on an 11° uphill (steeper than Map B's 8° cap) at 0.45 m/s | radius 0.04 m (top 5.4 cm); fails at 0.045 m |
| `drive_slope` up | on a slope of ``deg`` it makes ≥ 60 % of the flat-ground distance at 0.6 m/s | 33° |
| `drive_slope` down | it stays upright and its speed stays ≤ 1.5 × the command | 36° |
| `drive_slope` across | it stays upright, slides sideways < 0.5 m and makes ≥ 50 % of the flat distance in 6 s at 0.6 m/s | 15.9° |
| `turn_flip` | full speed, full turn rate on flat ground keeps it upright | never flips within the action limits (1.2 m/s, 2 rad/s): the wheels slide first. On Map B a flip needs an obstacle climbed |
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from tr_forest.envs.generator import generate_world
from tr_forest.envs.maps import MAPS
from tr_forest.envs.sim import ForestSim

_FLAT = MAPS["A"].with_overrides(
    max_curvature_per_m=0.0, tree_density_per_m2=0.0, bush_density_per_m2=0.0, low_branches_per_10m=0.0,
    rocks_per_10m=0.0, dirt_patches_per_m2=0.0,
)


def _bare_sim() -> ForestSim:
    sim = ForestSim(lighting_effects=False)
    sim.build(generate_world(_FLAT, 0))
    return sim


def _pose(sim: ForestSim):
    ground, rot, lin, _ = sim.base_state()
    return ground, rot, lin


def _gravity(pitch_deg: float, roll_deg: float = 0.0) -> tuple[float, float, float]:
    """Gravity as on a slope: ``pitch_deg`` > 0 uphill along +x, ``roll_deg`` > 0 the left (+y) side up."""
    g = 9.81
    th, ph = np.deg2rad(pitch_deg), np.deg2rad(roll_deg)
    gx, gy = -g * np.sin(th), -g * np.sin(ph) * np.cos(th)
    gz = -g * np.sqrt(max(0.0, 1.0 - np.sin(th) ** 2 - (np.sin(ph) * np.cos(th)) ** 2))
    return gx, gy, gz


def _drive_over(sim: ForestSim, body: int, speed_mps: float, uphill_deg: float, omega_rps: float = 0.0) -> bool:
    """Drive straight at ``speed_mps`` from the origin towards an obstacle 1 m ahead; True when the chassis centre
    gets 2 m (1 m past the obstacle) within the time the distance takes plus 3 s."""
    p.changeDynamics(body, -1, lateralFriction=1.0, **sim._p)
    sim.reset_robot((0.0, 0.0, 0.0))
    p.setGravity(*_gravity(uphill_deg), **sim._p)
    for _ in range(int((2.0 / speed_mps + 3.0) * sim.control_hz)):
        sim.step(speed_mps, omega_rps)
        ground, rot, _ = _pose(sim)
        if ground[0] > 2.0:
            return bool(rot[2, 2] > 0.5)
    return False


def climb_step(height_m: float, speed_mps: float = 0.6, uphill_deg: float = 0.0) -> bool:
    """A 2 m wide, 0.6 m deep box step (a curb) of ``height_m`` across the path, its face 1 m ahead."""
    if not 0.0 < height_m < 0.5:
        raise ValueError(f"height_m must be within (0, 0.5) m, got {height_m}")
    sim = _bare_sim()
    try:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=(0.3, 1.0, height_m / 2), **sim._p)
        box = p.createMultiBody(0, col, -1, basePosition=[1.3, 0.0, height_m / 2], **sim._p)
        return _drive_over(sim, box, speed_mps, uphill_deg)
    finally:
        sim.close()


def climb_root(radius_m: float, speed_mps: float = 0.45, uphill_deg: float = 11.0, omega_rps: float = 0.2) -> bool:
    """A round root of ``radius_m`` across the path, sunk as the map generator lays them (top at 1.35 × radius),
    1 m ahead, on an uphill of ``uphill_deg`` (steeper than Map B) at the oracle's slow speed, steering gently
    (``omega_rps``) as a path follower does: a skidding turn takes traction from the climb."""
    if not 0.0 < radius_m < 0.3:
        raise ValueError(f"radius_m must be within (0, 0.3) m, got {radius_m}")
    sim = _bare_sim()
    try:
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=radius_m, height=2.0, **sim._p)
        root = p.createMultiBody(0, col, -1, basePosition=[1.0, 0.0, 0.35 * radius_m],
                                 baseOrientation=p.getQuaternionFromEuler([np.pi / 2, 0, 0]), **sim._p)
        return _drive_over(sim, root, speed_mps, uphill_deg, omega_rps)
    finally:
        sim.close()


def _tilted_run(pitch_deg: float, roll_deg: float, speed_mps: float, seconds: float):
    """Drive straight on flat ground under gravity tilted as on a slope: ``pitch_deg`` > 0 is uphill along the
    heading, ``roll_deg`` > 0 is the left side up. Returns (distance along x, sideways drift, upright, peak speed)."""
    sim = _bare_sim()
    try:
        sim.reset_robot((0.0, 0.0, 0.0))  # settles under normal gravity first, as on arrival at the slope
        p.setGravity(*_gravity(pitch_deg, roll_deg), **sim._p)
        peak, upright = 0.0, True
        for _ in range(int(seconds * sim.control_hz)):
            sim.step(speed_mps, 0.0)
            _, rot, lin = _pose(sim)
            peak = max(peak, float(np.linalg.norm(lin[:2])))
            upright = upright and rot[2, 2] > 0.5
        ground, _, _ = _pose(sim)
        return float(ground[0]), float(ground[1]), upright, peak
    finally:
        sim.close()


def drive_slope(deg: float, direction: str, speed_mps: float = 0.6, seconds: float = 6.0) -> bool:
    """Whether the robot drives a slope of ``deg`` degrees ``direction`` "up", "down" or "across" (see the table
    in the module docstring for each pass condition)."""
    if direction not in ("up", "down", "across"):
        raise ValueError(f"direction must be 'up', 'down' or 'across', got {direction!r}")
    if not 0.0 <= deg < 80.0:
        raise ValueError(f"deg must be within [0, 80) degrees, got {deg}")
    flat_distance = speed_mps * seconds
    if direction == "up":
        x, _, upright, _ = _tilted_run(deg, 0.0, speed_mps, seconds)
        return bool(upright and x >= 0.6 * flat_distance)
    if direction == "down":
        x, _, upright, peak = _tilted_run(-deg, 0.0, speed_mps, seconds)
        return bool(upright and peak <= 1.5 * speed_mps and x > 0)
    x, y, upright, _ = _tilted_run(0.0, deg, speed_mps, seconds)
    return bool(upright and abs(y) < 0.5 and x > 0.5 * flat_distance)


def turn_flip(speed_mps: float, omega_rps: float, seconds: float = 4.0) -> bool:
    """True when the robot *flips* (tilt over 60°) under a constant (v, omega) on flat ground."""
    sim = _bare_sim()
    try:
        sim.reset_robot((0.0, 0.0, 0.0))
        for _ in range(int(seconds * sim.control_hz)):
            sim.step(speed_mps, omega_rps)
            _, rot, _ = _pose(sim)
            if rot[2, 2] < np.cos(np.deg2rad(60)):
                return True
        return False
    finally:
        sim.close()


def _bisect(passes, lo: float, hi: float, tol: float) -> float:
    """Largest value in [lo, hi] for which ``passes`` holds, assuming it holds at lo and fails at hi."""
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if passes(mid) else (lo, mid)
    return lo


def measure(tol_step_m: float = 0.005, tol_deg: float = 1.0) -> dict:
    """Bisect every limit (about a minute of CPU). Returns the largest passing value of each."""
    return {
        "step_m": _bisect(climb_step, 0.01, 0.3, tol_step_m),
        "root_radius_on_11deg_uphill_m": _bisect(climb_root, 0.01, 0.1, tol_step_m / 2),
        "slope_up_deg": _bisect(lambda d: drive_slope(d, "up"), 0.0, 60.0, tol_deg),
        "slope_down_deg": _bisect(lambda d: drive_slope(d, "down"), 0.0, 60.0, tol_deg),
        "slope_across_deg": _bisect(lambda d: drive_slope(d, "across"), 0.0, 60.0, tol_deg),
        "flips_at_full_turn": turn_flip(1.2, 2.0),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(measure()))
