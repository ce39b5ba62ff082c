"""The commanded arc checked against the LiDAR returns, DWA-style: pure functions on tensors, no state.

Pure Pursuit steers at a point on its path, but the robot is seldom on that path: on rugged ground it slides, and
entering a bend it cuts inside. Of the 12 contacts of Pure Pursuit with ground-truth masks on Map B's held-out
worlds 500000-500099 (code ae618f0), 11 came with the path it followed 0.26-0.69 m clear of the body touched (the
robot is 0.28 m half wide): the path was right, the robot's own arc was not. So the command is checked where the
robot will be, not where the path is.

:func:`safe_command` sweeps the robot's footprint (a rectangle, chassis plus wheels, plus a margin) along the
arc the command (v, omega) drives for ``check_m`` of travel and tests every LiDAR return against it. A return
inside means that arc touches something. Then it tries other curvatures, nearest the commanded one first, at the
speed ``evade_speed_mps``, and takes the first clear one. If none is clear, it drives the commanded arc at that
speed: the robot touches softly and does not stall in front of a bush it merely brushes. With ``best_effort`` it
drives instead the arc that keeps its footprint farthest from the returns: beside a rock with no arc clear, the
commanded arc (a slow turn back to the trail) swings the rear corner into it, where the straight arc holds the gap.
A rotation in place (a turn-back) is not checked. The rear swings out in a turn: checking the whole rectangle, not
a point or a circle, catches the rear corner cutting into a rock beside the robot as it steers back to the trail.
"""

from __future__ import annotations

import math

import torch

__all__ = ["FOOTPRINT_HALF_LENGTH_M", "FOOTPRINT_HALF_WIDTH_M", "arc_poses", "footprint_clearance", "footprint_hits",
           "safe_command"]

# The robot of tr_forest.envs.robot seen from above: wheels of 0.1 m radius at x = +-0.17 m reach 0.27 m fore and
# aft (the chassis 0.25 m); 0.08 m wide wheels at y = +-0.24 m reach 0.28 m. A test checks these against robot.py.
FOOTPRINT_HALF_LENGTH_M = 0.27
FOOTPRINT_HALF_WIDTH_M = 0.28
_EPS = 1e-6


def arc_poses(curvature: torch.Tensor, length_m: float, samples: int) -> torch.Tensor:
    """Poses (x, y, yaw) [..., samples, 3] along arcs of ``curvature`` [...] (1/m, left positive) from the robot,
    at arc lengths 0 .. ``length_m``: x = sin(k s) / k, y = (1 - cos(k s)) / k, yaw = k s (straight at k = 0)."""
    s = torch.linspace(0.0, length_m, samples, dtype=curvature.dtype, device=curvature.device)
    k = curvature.unsqueeze(-1)
    ks = k * s
    small = k.abs() < _EPS
    k_safe = torch.where(small, torch.ones_like(k), k)
    x = torch.where(small, s.expand_as(ks), torch.sin(ks) / k_safe)
    y = torch.where(small, torch.zeros_like(ks), (1.0 - torch.cos(ks)) / k_safe)
    return torch.stack([x, y, ks], dim=-1)


def footprint_clearance(points: torch.Tensor, counted: torch.Tensor, poses: torch.Tensor, half_length_m: float,
                        half_width_m: float) -> torch.Tensor:
    """The smallest distance (m) [..., C] from any counted point [..., N, 2] (robot frame; ``counted`` [..., N]
    bool) to the rectangle footprint at any of ``poses`` [..., C, T, 3]; a point inside counts as minus its depth
    (its distance to the nearest side), so the value is > 0 exactly when no counted point is inside. No counted
    point: +inf."""
    rel = points[..., None, None, :, :] - poses[..., :, :, None, :2]  # [..., C, T, N, 2]
    c, s = torch.cos(poses[..., 2]).unsqueeze(-1), torch.sin(poses[..., 2]).unsqueeze(-1)  # [..., C, T, 1]
    along = (rel[..., 0] * c + rel[..., 1] * s).abs() - half_length_m
    across = (-rel[..., 0] * s + rel[..., 1] * c).abs() - half_width_m
    dx, dy = along.clamp_min(0.0), across.clamp_min(0.0)
    outside = (dx * dx + dy * dy).sqrt()  # not torch.hypot: the exported ONNX policy runs this check
    inside = (along <= 0.0) & (across <= 0.0)
    distance = torch.where(inside, torch.maximum(along, across), outside)
    distance = torch.where(counted[..., None, None, :], distance, torch.full_like(distance, math.inf))
    return distance.flatten(-2).amin(-1)


def footprint_hits(points: torch.Tensor, counted: torch.Tensor, poses: torch.Tensor, half_length_m: float,
                   half_width_m: float) -> torch.Tensor:
    """Whether any counted point [..., N, 2] (robot frame; ``counted`` [..., N] bool) lies inside the rectangle
    footprint at any of ``poses`` [..., C, T, 3] (robot frame). Returns [..., C] bool."""
    return footprint_clearance(points, counted, poses, half_length_m, half_width_m) <= 0.0


def safe_command(v: torch.Tensor, omega: torch.Tensor, points: torch.Tensor, counted: torch.Tensor, *,
                 half_length_m: float, half_width_m: float, check_m: float, curvatures: torch.Tensor,
                 evade_speed_mps: float, spacing_m: float = 0.04, best_effort: bool = False,
                 tie_m: float = 0.01) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(v [..., 1], omega [..., 1], whether the commanded arc was blocked [..., 1] bool) for the command ``v``,
    ``omega`` [..., 1] and the LiDAR returns ``points`` [..., N, 2] (robot frame; ``counted`` [..., N] bool).

    Driving (v > 0): the commanded arc (curvature omega / v) is swept for ``check_m``. If it is blocked,
    ``curvatures`` [M] (1/m) are tried nearest the commanded one first, at ``min(v, evade_speed_mps)``, and the
    first clear one is taken; with none clear, the commanded arc at that speed, or with ``best_effort`` the arc
    whose footprint stays farthest from the returns (of those within ``tie_m`` of the farthest, the one nearest the
    commanded curvature). A command that does not drive (v = 0: stopped, or rotating in place at a turn-back)
    passes unchanged. The footprint is placed every
    ``spacing_m`` of arc (at most 0.1 rad of turn at 2.5 1/m): coarser, a tight arc steps over a rock."""
    samples = max(2, math.ceil(check_m / spacing_m) + 1)
    driving = v > _EPS
    kappa = torch.where(driving, omega / v.clamp_min(_EPS), torch.zeros_like(v))  # [..., 1]
    cands = torch.cat([kappa, curvatures.to(kappa).expand(*kappa.shape[:-1], -1)], dim=-1)  # [..., 1 + M]
    clearance = footprint_clearance(points, counted, arc_poses(cands, check_m, samples), half_length_m,
                                    half_width_m)  # [..., 1 + M]
    clear = clearance > 0.0
    blocked = driving & ~clear[..., :1]
    # the clear arc nearest the commanded one (the commanded arc itself first); an argmin, not a sort, so the
    # exported ONNX policy has it: 0 (the commanded arc) when none is clear
    nearness = torch.cat([torch.full_like(kappa, -1.0), (cands[..., 1:] - kappa).abs()], dim=-1)
    first = torch.where(clear, nearness, torch.full_like(nearness, math.inf)).argmin(-1, keepdim=True)
    if best_effort:
        # none clear: of the arcs within tie_m of the largest clearance, the one nearest the commanded arc
        roomy = clearance >= clearance.amax(-1, keepdim=True) - tie_m
        widest = torch.where(roomy, nearness, torch.full_like(nearness, math.inf)).argmin(-1, keepdim=True)
        first = torch.where(clear.any(-1, keepdim=True), first, widest)
    slow = v.clamp(max=evade_speed_mps)
    v_out = torch.where(blocked, slow, v)
    omega_out = torch.where(blocked, slow * cands.gather(-1, first), omega)
    return v_out, omega_out, blocked
