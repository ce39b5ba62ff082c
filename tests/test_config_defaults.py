"""One source for every default: a keyword-argument block of ``configs/train_sac.yaml`` restates the class
default of every key it sets, except the keys declared in ``RECIPE_OVERRIDES`` (each with the reason the recipes
differ from the class), and the parameter tables in the docstrings give the same defaults as the code.

So a default changes in one place, the class; the YAML shows it for ``--help`` and for command-line overrides
(Hydra refuses a key the config does not have), and this test keeps the two from drifting apart."""

from __future__ import annotations

import ast
import dataclasses
import inspect
import re

import pytest
from omegaconf import OmegaConf

from tr_forest.envs import ForestTrailEnv
from tr_forest.modules import (
    ActionBlend,
    GapFollower,
    LidarGridPlanner,
    NaiveWaypointController,
    OraclePlanner,
    PurePursuit,
    RuleBasedPolicy,
)
from tr_forest.segmenters import HSVSegmenter
from tr_forest.trail.centerline_extractor import CenterlineExtractor
from tr_forest.trail.fork_decider import ForkDecider
from tr_forest.training.curves import plot_training_curve
from tr_forest.training.factories import compose_config
from tr_forest.transforms import CenterlineCarryOver, ForkChoice, TrailCenterline, TrailFeatures, TrailReward

# config block -> what its keyword arguments configure (several: the first that has the parameter)
BLOCKS = {
    "env": [ForestTrailEnv],
    "perception.hsv": [HSVSegmenter],
    "perception.centerline": [TrailCenterline, CenterlineExtractor],  # the transform passes the rest on
    "perception.carry_over": [CenterlineCarryOver],
    "perception.fork": [ForkDecider],  # ForkChoice passes its keyword arguments to the decider
    "perception.features": [TrailFeatures],
    "reward": [TrailReward],
    "policy.rule_based": [RuleBasedPolicy],
    "policy.gap_follower": [GapFollower],
    "policy.lidar_grid": [LidarGridPlanner],
    "policy.oracle": [OraclePlanner],
    "controller.pure_pursuit": [PurePursuit],
    "controller.naive_waypoint": [NaiveWaypointController],
    "blend": [ActionBlend],
    "curve": [plot_training_curve],
}
# (block, key): why the recipes set another value than the class default
RECIPE_OVERRIDES = {
    ("env", "lidar_beams_deg"): "four beams: the 2-D plane at 0.22 m misses the rocks under it (Map B)",
    ("env", "lidar_ground_clearance_m"): "the lower beams see the ground: returns under 10 cm are ground",
    ("perception.centerline", "max_range_m"): "beyond ~3.5 m the flat-ground view of B's slopes bends the fit",
    ("perception.centerline", "half_width_range_m"): "the map family's known trail width",
    ("perception.centerline", "max_abs_curvature"): "straight extension to the robot: lower lateral error",
    ("perception.centerline", "near_curvature_window_m"): "the heading of the near 0.8 m of the fit",
    ("reward", "goal_absorbing_gamma"): "the goal as an absorbing state at the loss's gamma (class: paper-literal)",
    ("controller.pure_pursuit", "use_obstacle_avoidance"): "the recipes' obstacle stack (class: the paper's law)",
    ("controller.pure_pursuit", "avoid_range_m"): "the shift starts ~4 s before a return on the path",
    ("controller.pure_pursuit", "avoid_clearance_m"): "half width 0.28 m plus tracking error",
    ("controller.pure_pursuit", "avoid_max_shift_m"): "Map B trails are 1.4-2.2 m wide",
    ("controller.pure_pursuit", "avoid_behind_m"): "the shift holds until the chassis is past",
    ("controller.pure_pursuit", "avoid_best_effort"): "the widest squeeze, not straight on into a log",
    ("controller.pure_pursuit", "avoid_speed_mps"): "slow while the path is blocked",
    ("controller.pure_pursuit", "use_arc_check"): "the robot's own arc swept against the LiDAR",
    ("controller.pure_pursuit", "arc_best_effort"): "beside a rock, hold the gap rather than turn the rear into it",
    ("controller.pure_pursuit", "arc_margin_m"): "at 0.05 m the robot scraped along rocks it saw",
    ("blend", "mode"): "the confidence blend (class: the paper's static blend)",
}


def params_class(target):
    """The frozen parameter dataclass of ``target`` (``PurePursuit`` -> ``PurePursuitParams``), or None."""
    found = getattr(inspect.getmodule(target), f"{target.__name__}Params", None)
    return found if dataclasses.is_dataclass(found) else None


def defaults(target) -> dict:
    """Every parameter of ``target`` with its default: its constructor's, and its parameter dataclass's fields."""
    params = inspect.signature(target if inspect.isfunction(target) else target.__init__).parameters
    out = {k: p.default for k, p in params.items()
           if k not in ("self", "params") and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}
    if (dc := params_class(target)) is not None:
        out.update({f.name: f.default for f in dataclasses.fields(dc)})
    return out


def same(a, b) -> bool:
    norm = (lambda v: list(v) if isinstance(v, tuple) else v)
    return norm(a) == norm(b)


def yaml_blocks() -> dict:
    cfg = OmegaConf.to_container(compose_config("train_sac"), resolve=False)
    out = {}
    for name in BLOCKS:
        block = cfg
        for part in name.split("."):
            block = block[part]
        out[name] = block or {}
    return out


def test_yaml_restates_class_defaults_except_the_declared_overrides():
    unknown, drifted, stale, compared = [], [], [], 0
    blocks = yaml_blocks()
    for name, targets in BLOCKS.items():
        for key, value in blocks[name].items():
            found = [d[key] for d in map(defaults, targets) if key in d]
            if not found:
                # the transform's own key; the factory's (make_blend puts ActionShield after the blend)
                if (name, key) not in (("perception.centerline", "reuse_stale"), ("blend", "shield")):
                    unknown.append(f"{name}.{key}")
                continue
            default, declared = found[0], (name, key) in RECIPE_OVERRIDES
            compared += 1
            if not declared and not same(value, default):
                drifted.append(f"{name}.{key}: yaml {value!r}, class {default!r}")
            if declared and same(value, default):
                stale.append(f"{name}.{key}")
    assert compared >= 80, compared  # the blocks were found and read
    assert not unknown, f"keys no class takes: {unknown}"
    assert not drifted, "yaml differs from the class default without a declared reason: " + "; ".join(drifted)
    assert not stale, f"declared overrides that equal the class default (drop them): {stale}"
    assert all(key in blocks[name] for name, key in RECIPE_OVERRIDES), "a declared override the yaml lacks"


# where a class's parameter table lives when not in its own docstring: the transform that passes them on
DOC_HOME = {ForkDecider: ForkChoice, CenterlineExtractor: TrailCenterline}


def table_defaults(target) -> dict:
    """``{parameter: default}`` of the rows of the docstring table whose default cell is a Python literal (a row
    of ``a`` / ``b`` with ``x / y``, or ``a``, ``b`` with ``x, y``, gives both)."""
    home = DOC_HOME.get(target, target)
    doc = (home.__doc__ or "") + (inspect.getmodule(home).__doc__ or "") + (params_class(target).__doc__ or ""
                                                                            if params_class(target) else "")
    out = {}
    for row in re.findall(r"^\s*\|(.*)\|\s*$", doc, re.MULTILINE):
        cells = [c.strip() for c in row.split("|")]
        names = re.findall(r"``\**(\w+)``", cells[0]) if len(cells) == 4 else []
        default = cells[1].split(" (")[0]
        values = next((v for v in (default.split(" / "), default.split(", ")) if len(v) == len(names)), None)
        if not names or values is None:
            continue
        for name, value in zip(names, values):
            try:
                out[name] = ast.literal_eval(value.strip().strip("`"))
            except (ValueError, SyntaxError):
                continue  # "None -> the env's camera", "(required)": said in words
    return out


TABLED = sorted({t for targets in BLOCKS.values() for t in targets if t is not plot_training_curve},
                key=lambda t: t.__name__)


@pytest.mark.parametrize("target", TABLED, ids=lambda t: t.__name__)
def test_docstring_tables_give_the_code_defaults(target):
    code, table = defaults(target), table_defaults(target)
    compared = {k: v for k, v in table.items() if k in code}
    wrong = {k: (v, code[k]) for k, v in compared.items() if not same(v, code[k])}
    assert not wrong, f"{target.__name__}: table default != code default: {wrong}"
    # the table was found and read: most parameters with a literal default are compared
    literal = [k for k, v in code.items() if isinstance(v, (bool, int, float, str, tuple)) or v is None]
    assert len(compared) >= 0.6 * len(literal), f"{target.__name__}: {len(compared)} of {len(literal)} compared"


def test_policy_controller_and_collector_are_config_groups():
    """``policy=rule_based`` composes the same config as ``policy.name=rule_based`` (each group option is the
    base file with another name), and likewise for the controller and the collector."""
    def composed(*overrides):
        cfg = OmegaConf.to_container(compose_config("train_sac", list(overrides)), resolve=False)
        cfg.pop("checkpoint")  # its run directory holds the time of composition
        return cfg

    for group, dotted in (("policy=rule_based", "policy.name=rule_based"), ("policy=oracle", "policy.name=oracle"),
                          ("policy=pixel_policy", "policy.name=pixel_policy"),
                          ("controller=naive_waypoint", "controller.name=naive_waypoint"),
                          ("collector=async", "collector.mode=async")):
        assert composed(group) == composed(dotted), group
    assert composed()["policy"]["name"] == "sac" and composed()["collector"]["mode"] == "sync"
