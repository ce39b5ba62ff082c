"""Procedural forest layout: a `MapSpec` and a seed give one `World` (`generate_world`), deterministic in
``(spec, seed)``. Pure numpy, no pybullet. The route and its side trails, terrain, trees, bushes, rocks, logs,
roots, low branches and dirt patches are drawn here; `open_blocked_passages` then clears what would leave no
passable gap (checked with `tr_forest.envs.difficulty`).
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial import cKDTree

from tr_forest.envs.difficulty import MIN_PASSAGE_M, clearance, free_widths, log_segments, route_stations
from tr_forest.envs.maps import MapSpec
from tr_forest.envs.world import (
    MIN_TRAIL_OBSTACLE_SPACING_M,
    TERRAIN_VARIANTS,
    TRAIL_STEP_M,
    TRAIL_WIDTH_STEP_M,
    Terrain,
    Trail,
    TrailIndex,
    World,
    terrain_half_extent_m,
)


# ----------------------------------------------------------------------------- trail geometry
def _integrate_curvature(start_xy, start_yaw, curvature: np.ndarray) -> np.ndarray:
    yaw = start_yaw + np.concatenate([[0.0], np.cumsum(curvature[:-1] * TRAIL_STEP_M)])
    steps = np.stack([np.cos(yaw), np.sin(yaw)], 1) * TRAIL_STEP_M
    pts = np.concatenate([[start_xy], start_xy + np.cumsum(steps[:-1], axis=0)])
    return pts


def _random_curvature(rng, length_m: float, knot_spacing_m: float, max_curvature: float) -> np.ndarray:
    n = int(round(length_m / TRAIL_STEP_M)) + 1
    n_knots = max(2, int(np.ceil(length_m / knot_spacing_m)) + 1)
    knots_s = np.linspace(0.0, length_m, n_knots)
    knots_k = rng.uniform(-max_curvature, max_curvature, n_knots)
    s = np.linspace(0.0, length_m, n)
    return np.clip(CubicSpline(knots_s, knots_k)(s), -max_curvature, max_curvature)


def _random_widths(rng, n: int, width_range: tuple[float, float], knot_spacing_m: float = 3.0) -> np.ndarray:
    length = (n - 1) * TRAIL_STEP_M
    n_knots = max(2, int(np.ceil(length / knot_spacing_m)) + 1)
    knots = rng.uniform(*width_range, n_knots)
    w = np.interp(np.linspace(0, length, n), np.linspace(0, length, n_knots), knots)
    return np.round(w / TRAIL_WIDTH_STEP_M) * TRAIL_WIDTH_STEP_M


def _self_clear(points: np.ndarray, min_gap_m: float, min_arc_m: float) -> bool:
    """True when no two points further apart than ``min_arc_m`` along the trail come closer than ``min_gap_m``."""
    tree = cKDTree(points)
    pairs = tree.query_pairs(min_gap_m, output_type="ndarray")
    if len(pairs) == 0:
        return True
    return bool(np.all(np.abs(pairs[:, 0] - pairs[:, 1]) * TRAIL_STEP_M < min_arc_m))


def _make_route(rng, spec: MapSpec) -> Trail:
    total = spec.trail_before_start_m + spec.goal_distance_m + spec.trail_after_goal_m
    for _ in range(200):
        k = _random_curvature(rng, total, spec.curvature_knot_spacing_m, spec.max_curvature_per_m)
        # The route passes through the origin heading +x at s = trail_before_start_m: integrate from there
        # both ways so the start pose is exact.
        i0 = int(round(spec.trail_before_start_m / TRAIL_STEP_M))
        fwd = _integrate_curvature(np.zeros(2), 0.0, k[i0:])
        back = _integrate_curvature(np.zeros(2), np.pi, -k[: i0 + 1][::-1])
        pts = np.concatenate([back[::-1][:-1], fwd])
        if _self_clear(pts, min_gap_m=spec.trail_width_m[1] + 2.5, min_arc_m=8.0):
            widths = _random_widths(rng, len(pts), spec.trail_width_m)
            return Trail(pts, widths, is_route=True)
    raise RuntimeError(f"could not draw a non-self-intersecting route for map {spec.name}")


def _make_branches(rng, spec: MapSpec, route: Trail, start_s: float, goal_s: float) -> list[Trail]:
    branches: list[Trail] = []
    s_route = route.arc_length
    psi = route.tangents
    candidates = np.arange(start_s + 4.0, goal_s - 3.0, 0.5)
    rng.shuffle(candidates)
    used: list[float] = []
    for s_fork in candidates:
        if len(branches) >= spec.num_false_branches:
            break
        if any(abs(s_fork - u) < 5.0 for u in used):
            continue
        i = int(np.searchsorted(s_route, s_fork))
        side = rng.choice([-1.0, 1.0])
        angle = psi[i] + side * rng.uniform(np.deg2rad(30), np.deg2rad(55))
        length = rng.uniform(*spec.false_branch_length_m)
        k = _random_curvature(rng, length, spec.curvature_knot_spacing_m * 1.5, spec.max_curvature_per_m * 0.6)
        pts = _integrate_curvature(route.points[i], angle, k)
        # A branch must leave the route for good (no rejoining) and keep clear of the other branches.
        far_part = pts[int(4.0 / TRAIL_STEP_M):]
        others = np.concatenate([route.points] + [b.points for b in branches])
        d, _ = cKDTree(others).query(far_part)
        if len(far_part) == 0 or np.min(d) < spec.trail_width_m[1] + 0.5:
            continue
        widths = np.round(route.widths[i] * rng.uniform(0.85, 1.05) / TRAIL_WIDTH_STEP_M) * TRAIL_WIDTH_STEP_M
        widths = np.full(len(pts), widths)
        branches.append(Trail(pts, widths, is_route=False))
        used.append(s_fork)
    return branches


# ----------------------------------------------------------------------------- scatter


def _scatter(rng, index: TrailIndex, lo, hi, density, radius_range, min_edge_gap, max_dist, placed: list):
    """Place discs of random radius at ``density`` per m² between ``min_edge_gap`` off the trail edge and
    ``max_dist`` from the centerline, not overlapping anything in ``placed`` (list of (x, y, r))."""
    area = float(np.prod(hi - lo))
    n_cand = rng.poisson(density * area * 1.0)
    xy = rng.uniform(lo, hi, size=(n_cand, 2))
    r = rng.uniform(*radius_range, size=n_cand)
    d, hw = index.query(xy)
    keep = (d - hw - r >= min_edge_gap) & (d <= max_dist)
    out = []
    occupied = [tuple(p) for p in placed]
    tree = cKDTree(np.array([p[:2] for p in occupied])) if occupied else None
    max_r = max([p[2] for p in occupied], default=0.0)
    for (x, y), ri in zip(xy[keep], r[keep]):
        if tree is not None:
            near = tree.query_ball_point((x, y), ri + max_r + 0.1)
            if any(np.hypot(x - occupied[j][0], y - occupied[j][1]) < ri + occupied[j][2] + 0.1 for j in near):
                continue
        if any(np.hypot(x - ox, y - oy) < ri + orr + 0.1 for ox, oy, orr in out):
            continue
        out.append((x, y, ri))
    return out


def _along_route(rng, route: Trail, s_lo: float, s_hi: float, per_10m: float) -> list[int]:
    """Indices of route points for features placed at ``per_10m`` per 10 m of route between s_lo and s_hi."""
    n = rng.poisson(per_10m * max(0.0, s_hi - s_lo) / 10.0)
    s = np.sort(rng.uniform(s_lo, s_hi, n))
    return [int(i) for i in np.searchsorted(route.arc_length, s)]


def _palette(rng) -> dict[str, np.ndarray]:
    """Per-world colour tints (RGB in [0, 1]). Trail and leaf litter overlap in hue on purpose: colour alone
    should not separate the trail (the paper's colour-threshold ablation scores IoU 0.48)."""

    def hsv(h, s, v):
        import colorsys

        return np.array(colorsys.hsv_to_rgb(h, s, v))

    return {
        "trail": hsv(rng.uniform(0.05, 0.11), rng.uniform(0.25, 0.55), rng.uniform(0.45, 0.75)),
        "ground": hsv(rng.uniform(0.08, 0.30), rng.uniform(0.35, 0.7), rng.uniform(0.30, 0.55)),
        "bark": hsv(rng.uniform(0.04, 0.10), rng.uniform(0.3, 0.6), rng.uniform(0.18, 0.40)),
        "canopy": hsv(rng.uniform(0.17, 0.36), rng.uniform(0.45, 0.85), rng.uniform(0.25, 0.55)),
        "bush": hsv(rng.uniform(0.16, 0.34), rng.uniform(0.4, 0.8), rng.uniform(0.25, 0.55)),
        "rock": hsv(rng.uniform(0.0, 0.15), rng.uniform(0.0, 0.15), rng.uniform(0.35, 0.6)),
        "log": hsv(rng.uniform(0.05, 0.10), rng.uniform(0.3, 0.5), rng.uniform(0.25, 0.45)),
    }


def _make_terrain(spec: MapSpec, variant: int) -> Terrain:
    """Four rolling sinusoids of 14-30 m wavelength, of total height ``terrain_amplitude_m``, scaled down where
    needed so the steepest gradient anywhere on the ground mesh is ``terrain_max_slope_deg`` (the robot's
    measured limits, `tr_forest.envs.limits`, are the reason for the cap)."""
    trng = np.random.default_rng([variant, 99])
    n_waves = 4
    wavelengths = trng.uniform(14.0, 30.0, n_waves)
    dirs = trng.uniform(0, 2 * np.pi, n_waves)
    wave_vectors = np.stack([np.cos(dirs), np.sin(dirs)], 1) * (2 * np.pi / wavelengths)[:, None]
    phases = trng.uniform(0, 2 * np.pi, n_waves)
    weights = np.full(n_waves, spec.terrain_amplitude_m / n_waves)
    half = terrain_half_extent_m(spec)
    xs = np.arange(-half, half + 0.25, 0.5)
    grid = np.stack(np.meshgrid(xs, xs), -1).reshape(-1, 2)
    grad = (np.cos(grid @ wave_vectors.T + phases) * weights) @ wave_vectors  # (N, 2) dh/dx, dh/dy
    max_slope = float(np.max(np.linalg.norm(grad, axis=1)))
    cap = np.tan(np.deg2rad(spec.terrain_max_slope_deg))
    if max_slope > cap:
        weights = weights * (cap / max_slope)
    return Terrain(amplitude=float(weights.sum()), key=variant, wave_vectors=wave_vectors, phases=phases,
                   weights=weights)


def generate_world(spec: MapSpec, seed: int) -> World:
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"map seed must be a non-negative int, got {seed!r}")
    rng = np.random.default_rng([int(seed), ord(spec.name[0])])
    route = _make_route(rng, spec)
    s = route.arc_length
    start_s = spec.trail_before_start_m
    goal_s = start_s + spec.goal_distance_m
    i_goal = int(np.searchsorted(s, goal_s))
    branches = _make_branches(rng, spec, route, start_s, goal_s) if spec.num_false_branches else []
    trails = [route, *branches]
    index = TrailIndex(trails)
    pts = np.concatenate([t.points for t in trails])
    lo, hi = pts.min(0) - spec.corridor_half_width_m, pts.max(0) + spec.corridor_half_width_m

    if spec.terrain_amplitude_m > 0:
        terrain = _make_terrain(spec, int(seed) % TERRAIN_VARIANTS)
    else:
        terrain = Terrain(amplitude=0.0)

    # Keep the start and goal areas free of obstacles that would make an episode impossible.
    start_xy, goal_xy = route.points[int(np.searchsorted(s, start_s))], route.points[i_goal]
    placed: list = [(start_xy[0], start_xy[1], 0.6)]
    trees = _scatter(rng, index, lo, hi, spec.tree_density_per_m2, (0.08, 0.3), spec.trail_clearance_m,
                     spec.corridor_half_width_m, placed)
    placed += trees
    bushes = _scatter(rng, index, lo, hi, spec.bush_density_per_m2, (0.2, 0.55), spec.trail_clearance_m,
                      spec.corridor_half_width_m * 0.6, placed)
    placed += bushes

    # Look-alike distractors: bare earth off the trail, drawn with the trail's own texture and colour, so that
    # colour alone cannot tell trail from not-trail (the paper's colour thresholding scores IoU 0.48).
    dirt = _scatter(rng, index, lo, hi, spec.dirt_patches_per_m2, (0.3, 1.2), 0.25,
                    spec.corridor_half_width_m * 0.8, [])
    dirt_patches = np.array([(x, y, rng.uniform(0, np.pi), r) for x, y, r in dirt]).reshape(-1, 4)

    rocks, trail_obstacle_s = _place_rocks(rng, spec, route, start_s, goal_s, start_xy)
    logs = _place_logs(rng, spec, route, start_s, goal_s, trail_obstacle_s)
    roots, low_branches = _place_roots_and_branches(rng, spec, route, start_s, goal_s)

    trees_arr = np.array([(x, y, r, rng.uniform(4.0, 9.0)) for x, y, r in trees]).reshape(-1, 4)
    world = World(
        spec=spec, seed=int(seed), route=route, branches=branches,
        start_pose=np.array([0.0, 0.0, 0.0]), goal_xy=goal_xy.copy(), start_s=start_s, goal_s=float(s[i_goal]),
        terrain=terrain, trees=trees_arr, bushes=np.array(bushes).reshape(-1, 3), rocks=np.array(rocks).reshape(-1, 3),
        logs=np.array(logs).reshape(-1, 5), roots=np.array(roots).reshape(-1, 5),
        low_branches=np.array(low_branches).reshape(-1, 6), dirt_patches=dirt_patches, palette=_palette(rng),
    )
    # Logs and on-trail rocks (both only where logs_per_10m > 0) may together close the trail: reopen every gap to
    # the robot's width plus a margin.
    if spec.logs_per_10m > 0:
        open_blocked_passages(world)
    return world


def _place_rocks(rng, spec: MapSpec, route: Trail, start_s: float, goal_s: float, start_xy: np.ndarray):
    """Rocks along the route beside it and, on maps with logs, some against a trail edge; with the arc length of
    each one placed in the trail."""
    s = route.arc_length
    rocks = []
    trail_obstacle_s: list[float] = []  # arc length of every obstacle placed in the trail (on-trail rocks, logs)
    for i in _along_route(rng, route, 0.0, s[-1], spec.rocks_per_10m):
        normal = np.array([-np.sin(route.tangents[i]), np.cos(route.tangents[i])])
        hw = route.widths[i] / 2
        radius = rng.uniform(0.12, 0.3)
        on_trail = spec.logs_per_10m > 0 and rng.random() < 0.35 and start_s + 2 < s[i] < goal_s - 1.5
        # On-trail rocks (map B) sit against one edge and leave at least 0.75 m to pass.
        offset = (hw - radius * 0.5) if on_trail else (hw + radius + rng.uniform(0.1, 0.8))
        xy = route.points[i] + rng.choice([-1, 1]) * offset * normal
        if np.hypot(*(xy - start_xy)) > 1.2:
            rocks.append((xy[0], xy[1], radius))
            if on_trail:
                trail_obstacle_s.append(s[i])
    return rocks, trail_obstacle_s


def _place_logs(rng, spec: MapSpec, route: Trail, start_s: float, goal_s: float, trail_obstacle_s: list) -> list:
    """Logs reaching into the trail from one edge, never within ``MIN_TRAIL_OBSTACLE_SPACING_M`` of another
    obstacle in the trail (``trail_obstacle_s`` grows with each one placed)."""
    s = route.arc_length
    logs = []
    for i in _along_route(rng, route, start_s + 3.0, goal_s - 2.0, spec.logs_per_10m):
        psi, hw = route.tangents[i], route.widths[i] / 2
        # One obstacle in the trail at a time: two logs (or a log and a rock) from opposite edges within a few
        # metres make a diagonal chicane the robot cannot turn through, though every cross-section is wide enough.
        crowded = any(abs(s[i] - other) < MIN_TRAIL_OBSTACLE_SPACING_M for other in trail_obstacle_s)
        side = rng.choice([-1, 1])
        normal = np.array([-np.sin(psi), np.cos(psi)]) * side
        reach = rng.uniform(0.25, 0.45) * 2 * hw  # how far into the trail the log end reaches
        yaw = psi + np.pi / 2 + rng.uniform(-0.4, 0.4)
        axis = np.array([np.cos(yaw), np.sin(yaw)])
        axis = axis if axis @ normal > 0 else -axis
        inner_end = route.points[i] + normal * (hw - reach)
        length = rng.uniform(2.5, 4.0)
        centre = inner_end + axis * length / 2
        log_radius = rng.uniform(0.12, 0.2)
        if not crowded:
            logs.append((centre[0], centre[1], float(np.arctan2(axis[1], axis[0])), length, log_radius))
            trail_obstacle_s.append(s[i])
    return logs


def _place_roots_and_branches(rng, spec: MapSpec, route: Trail, start_s: float, goal_s: float):
    """Roots across the trail (driven over) and low branches across it (driven under)."""
    s = route.arc_length
    roots = []
    for i in _along_route(rng, route, start_s + 1.5, goal_s, spec.roots_per_10m):
        psi, w = route.tangents[i], route.widths[i]
        # Radius 2-3 cm: the top stands 2.7-4 cm over the ground, under the 4.7 cm root the robot climbs on Map B's
        # steepest uphill at slow speed (`tr_forest.envs.limits.climb_root`).
        roots.append((*route.points[i], psi + np.pi / 2 + rng.uniform(-0.5, 0.5), w + 0.8, rng.uniform(0.02, 0.03)))

    low_branches = []
    for i in _along_route(rng, route, start_s + 1.0, s[-1], spec.low_branches_per_10m):
        psi, w = route.tangents[i], route.widths[i]
        low_branches.append((*route.points[i], psi + np.pi / 2 + rng.uniform(-0.6, 0.6), w + rng.uniform(0.8, 2.0),
                             rng.uniform(0.02, 0.05), rng.uniform(0.55, 1.1)))
    return roots, low_branches


def open_blocked_passages(world: World, max_removals: int = 50) -> int:
    """Remove logs and rocks (nearest first) where the free width along the route falls under ``MIN_PASSAGE_M``,
    until every gap is passable. Trunks and bushes are kept clear of the trail by ``trail_clearance_m`` already.
    Returns how many obstacles were removed (``world`` is changed in place)."""
    removed = 0
    _, xy, _, _ = route_stations(world)
    for _ in range(max_removals):
        widths = free_widths(world)
        if widths.min() >= MIN_PASSAGE_M:
            break
        where = xy[int(np.argmin(widths))]
        d_rock = (np.linalg.norm(world.rocks[:, :2] - where, axis=1) - world.rocks[:, 2]
                  if len(world.rocks) else np.zeros(0))
        d_log = np.array([clearance(world, where[None], discs=np.zeros((0, 3)), segments=seg[None])[0]
                          for seg in log_segments(world)]) if len(world.logs) else np.zeros(0)
        best_rock = d_rock.min() if len(d_rock) else np.inf
        best_log = d_log.min() if len(d_log) else np.inf
        if min(best_rock, best_log) > 1.5:
            break  # the gap is narrowed by something else: leave the world as it is
        if best_rock <= best_log:
            world.rocks = np.delete(world.rocks, int(np.argmin(d_rock)), axis=0)
        else:
            world.logs = np.delete(world.logs, int(np.argmin(d_log)), axis=0)
        removed += 1
    return removed
