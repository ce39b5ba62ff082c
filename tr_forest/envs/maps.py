"""Map families A, B and C: one `MapSpec` each. A spec plus a seed gives one forest (see `generator.generate_world`).

Every field has a unit; ranges are ``(low, high)`` sampled uniformly per world (or per trail segment for widths).

| field | A | B | C | unit | effect |
|---|---|---|---|---|---|
| ``trail_width_m`` | 0.6–1.2 | 1.4–2.2 | 1.0–1.5 | m | width of the trail surface, varied smoothly along the trail |
| ``max_curvature_per_m`` | 0.35 | 0.15 | 0.22 | 1/m | bound of the random trail curvature (0.35 ⇒ radius ≥ 2.9 m) |
| ``curvature_knot_spacing_m`` | 3.5 | 7.0 | 5.0 | m | distance between random curvature knots: shorter is more winding |
| ``tree_density_per_m2`` | 0.45 | 0.12 | 0.25 | 1/m² | trunks in the corridor beside the trail |
| ``bush_density_per_m2`` | 0.55 | 0.08 | 0.25 | 1/m² | low bushes and undergrowth (obstacles) |
| ``trail_clearance_m`` | 0.15 | 0.4 | 0.3 | m | free space kept between the trail edge and any trunk or bush |
| ``low_branches_per_10m`` | 3.0 | 0.5 | 1.0 | 1/10 m | thin branches across the trail above the robot (camera occluders, no collision) |
| ``rocks_per_10m`` | 1.0 | 3.0 | 1.0 | 1/10 m | rocks beside (and in B on) the trail |
| ``logs_per_10m`` | 0.0 | 1.2 | 0.0 | 1/10 m | fallen logs reaching into the trail from one edge (obstacles to steer around) |
| ``roots_per_10m`` | 0.0 | 4.0 | 0.0 | 1/10 m | low roots across the trail, 2.7–4 cm high (under the measured 5.4 cm limit on an 11° uphill, steering), driven over |
| ``dirt_patches_per_m2`` | 0.08 | 0.06 | 0.08 | 1/m² | bare-earth patches off the trail with the trail's texture and colour (look-alike distractors; not trail in the mask) |
| ``terrain_amplitude_m`` | 0.0 | 1.6 | 0.0 | m | height bound of the rolling heightfield (the slope cap below usually binds first) |
| ``terrain_max_slope_deg`` | – | 8 | – | ° | steepest ground gradient anywhere: half the robot's cross-slope limit (15.9° driving straight); at 11° the oracle failed to turn on cross-slopes (1 world in 100) |
| ``num_false_branches`` | 0 | 0 | 3 | – | side trails off the route: false paths and dead ends, same look as the route |
| ``false_branch_length_m`` | – | – | 5–14 | m | length of each side trail |
| ``corridor_half_width_m`` | 7 | 8 | 8 | m | how far from the trail the forest is built (beyond it nothing is rendered) |

Common to every map: the route starts 3 m behind the robot and runs ``goal_distance_m`` (default 20 m) to the
goal plus ``trail_after_goal_m`` beyond it, so the trail does not visibly end at the goal.
"""

from __future__ import annotations

from dataclasses import dataclass, replace


@dataclass(frozen=True)
class MapSpec:
    name: str
    trail_width_m: tuple[float, float]
    max_curvature_per_m: float
    curvature_knot_spacing_m: float
    tree_density_per_m2: float
    bush_density_per_m2: float
    trail_clearance_m: float
    low_branches_per_10m: float
    rocks_per_10m: float
    logs_per_10m: float
    roots_per_10m: float
    terrain_amplitude_m: float
    num_false_branches: int
    terrain_max_slope_deg: float = 8.0
    false_branch_length_m: tuple[float, float] = (5.0, 14.0)
    dirt_patches_per_m2: float = 0.08
    corridor_half_width_m: float = 7.0
    goal_distance_m: float = 20.0
    trail_before_start_m: float = 3.0
    trail_after_goal_m: float = 6.0

    def __post_init__(self):
        lo, hi = self.trail_width_m
        if not 0.3 <= lo <= hi <= 4.0:
            raise ValueError(f"trail_width_m must satisfy 0.3 <= low <= high <= 4.0 m, got {self.trail_width_m}")
        if not 5.0 <= self.goal_distance_m <= 200.0:
            raise ValueError(f"goal_distance_m must be within [5, 200] m, got {self.goal_distance_m}")
        for name in ("tree_density_per_m2", "bush_density_per_m2", "low_branches_per_10m", "rocks_per_10m",
                     "logs_per_10m", "roots_per_10m", "terrain_amplitude_m", "max_curvature_per_m",
                     "dirt_patches_per_m2"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def with_overrides(self, **overrides) -> MapSpec:
        """A copy with some fields replaced, e.g. ``MAPS["A"].with_overrides(goal_distance_m=30)``."""
        unknown = set(overrides) - set(self.__dataclass_fields__)
        if unknown:
            raise ValueError(f"unknown MapSpec fields {sorted(unknown)}; allowed: {sorted(self.__dataclass_fields__)}")
        return replace(self, **overrides)


MAP_A = MapSpec(
    name="A", trail_width_m=(0.6, 1.2), max_curvature_per_m=0.35, curvature_knot_spacing_m=3.5,
    tree_density_per_m2=0.45, bush_density_per_m2=0.55, trail_clearance_m=0.15, low_branches_per_10m=3.0,
    rocks_per_10m=1.0, logs_per_10m=0.0, roots_per_10m=0.0, terrain_amplitude_m=0.0, num_false_branches=0,
    corridor_half_width_m=7.0,
)
MAP_B = MapSpec(
    name="B", trail_width_m=(1.4, 2.2), max_curvature_per_m=0.15, curvature_knot_spacing_m=7.0,
    tree_density_per_m2=0.12, bush_density_per_m2=0.08, trail_clearance_m=0.4, low_branches_per_10m=0.5,
    rocks_per_10m=3.0, logs_per_10m=1.2, roots_per_10m=4.0, terrain_amplitude_m=1.6, num_false_branches=0,
    corridor_half_width_m=8.0, dirt_patches_per_m2=0.06,
)
MAP_C = MapSpec(
    name="C", trail_width_m=(1.0, 1.5), max_curvature_per_m=0.22, curvature_knot_spacing_m=5.0,
    tree_density_per_m2=0.25, bush_density_per_m2=0.25, trail_clearance_m=0.3, low_branches_per_10m=1.0,
    rocks_per_10m=1.0, logs_per_10m=0.0, roots_per_10m=0.0, terrain_amplitude_m=0.0, num_false_branches=3,
    corridor_half_width_m=8.0,
)

MAPS: dict[str, MapSpec] = {"A": MAP_A, "B": MAP_B, "C": MAP_C}


def get_map_spec(map_name: str | MapSpec) -> MapSpec:
    if isinstance(map_name, MapSpec):
        return map_name
    key = str(map_name).upper()
    if key not in MAPS:
        raise ValueError(f"map must be one of {sorted(MAPS)} or a MapSpec, got {map_name!r}")
    return MAPS[key]
