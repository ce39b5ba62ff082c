"""Parameter docs come in one format: the markdown table ``| parameter | default | unit | effect |`` in the
docstring of the class (or factory) they configure; no Google ``Args:``, numpydoc ``Parameters / ----------``,
RST ``=====`` tables or ``* ``name`` (default): ...`` bullet lists. The main configurable classes document every
constructor parameter there."""

from __future__ import annotations

import ast
import dataclasses
import importlib
import inspect
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEADER = "| parameter | default | unit | effect |"
OTHER_FORMATS = {
    "Google Args:": re.compile(r"^\s*Args:\s*$", re.MULTILINE),
    "numpydoc Parameters": re.compile(r"^\s*Parameters\s*\n\s*-{3,}\s*$", re.MULTILINE),
    "RST table": re.compile(r"^\s*={3,}(\s+={3,})+\s*$", re.MULTILINE),
    "bullet parameter list": re.compile(r"Parameters[^\n]*:\s*\n\s*\* ``\w+`` \(", re.MULTILINE),
}


def docstrings(path: Path):
    tree = ast.parse(path.read_text())
    for node in [tree, *ast.walk(tree)]:
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=True)
            if doc:
                yield getattr(node, "name", path.stem), doc


FILES = sorted((ROOT / "tr_forest").rglob("*.py"))


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_parameter_docs_are_markdown_tables(path):
    problems = []
    for name, doc in docstrings(path):
        if name == "_fail":
            continue
        problems += [f"{name}: {fmt}" for fmt, pattern in OTHER_FORMATS.items() if pattern.search(doc)]
        rows = [line.strip() for line in doc.splitlines() if line.strip().startswith("|")]
        if HEADER in rows:
            start = rows.index(HEADER)
            for row in rows[start:]:
                cells = len(re.findall(r"(?<!\\)\|", row)) - 1
                if cells != 4 and row != HEADER:
                    problems.append(f"{name}: row with {cells} cells: {row[:60]}")
    assert not problems, problems


# (module, class): every constructor parameter is a row of the class's (or its module's) table.
DOCUMENTED = [
    ("tr_forest.modules.pure_pursuit", "PurePursuit"),
    ("tr_forest.modules.pure_pursuit", "PurePursuitParams"),
    ("tr_forest.trail.centerline_extractor", "CenterlineExtractor"),
    ("tr_forest.trail.centerline_extractor", "CenterlineExtractorParams"),
    ("tr_forest.modules.blend", "ActionBlend"),
    ("tr_forest.modules.control_loop", "ControlLoop"),
    ("tr_forest.transforms.centerline", "TrailCenterline"),
    ("tr_forest.transforms.carry_over", "CenterlineCarryOver"),
    ("tr_forest.transforms.fork", "ForkChoice"),
    ("tr_forest.transforms.features", "TrailFeatures"),
    ("tr_forest.transforms.reward", "TrailReward"),
    ("tr_forest.segmenters.hsv", "HSVSegmenter"),
    ("tr_forest.envs.sim", "ForestSim"),
    ("tr_forest.trail.camera", "CameraModel"),
    ("tr_forest.trail.fork_decider", "ForkDeciderParams"),
    ("tr_forest.modules.lidar_grid", "LidarGridPlanner"),
    ("tr_forest.modules.lidar_grid", "LidarGridPlannerParams"),
    ("tr_forest.modules.pixel_policy", "PixelPolicyNet"),
    ("tr_forest.modules.pixel_policy", "PixelPolicy"),
]


@pytest.mark.parametrize(("module", "cls"), DOCUMENTED)
def test_every_constructor_parameter_is_in_the_table(module, cls):
    mod = importlib.import_module(module)
    klass = getattr(mod, cls)
    doc = (klass.__doc__ or "") + (mod.__doc__ or "")
    if cls == "ForkChoice":  # its other keyword arguments are the fields of ForkDeciderParams, documented there
        from tr_forest.trail.fork_decider import ForkDeciderParams
        doc += ForkDeciderParams.__doc__ or ""
    if HEADER not in doc:
        doc = ""
    documented = set(re.findall(r"^\s*\|([^|]*)\|", doc, re.MULTILINE))
    names = {n for cell in documented for n in re.findall(r"``\**(\w+)``", cell)}
    params = [p.name for p in inspect.signature(klass).parameters.values()
              if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)]
    if cls == "ForkChoice":
        params += [f.name for f in dataclasses.fields(ForkDeciderParams)]
    missing = [p for p in params if p not in names]
    assert params and not missing, f"{cls}: parameters without a row: {missing}"
