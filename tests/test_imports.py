"""The package's import graph: every module imports, nothing imports in a circle (lazy imports inside functions
included: a circle they hide is still a circle), the world layer never imports perception, no module
imports from a higher layer, and the trail layer loads without TorchRL. (The size budget of functions:
tests/test_complexity.py.)"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "tr_forest"


def modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = modules()


def _type_checking_only(node: ast.AST, parents: dict) -> bool:
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            return True
    return False


def import_graph() -> dict[str, set[str]]:
    """module -> the tr_forest modules it imports (from a.b import c counts a.b.c when that is a module)."""
    def resolve(name):
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        return name or None

    graph = {}
    for name, path in MODULES.items():
        tree = ast.parse(path.read_text())
        parents = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
        deps = set()
        for node in ast.walk(tree):
            if _type_checking_only(node, parents):
                continue
            if isinstance(node, ast.Import):
                deps |= {resolve(a.name) for a in node.names if a.name.startswith("tr_forest")}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").startswith("tr_forest"):
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    deps.add(full if full in MODULES else resolve(node.module))
        graph[name] = deps - {None, name}
    return graph


def test_no_import_cycles():
    graph, state, cycles = import_graph(), {}, []

    def visit(node, stack):
        state[node] = "open"
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == "open":
                cycles.append(" -> ".join([*stack[stack.index(dep):], dep]))
            elif dep not in state:
                visit(dep, stack)
        stack.pop()
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [])
    assert not cycles, "import cycles:\n" + "\n".join(cycles)


def test_the_world_layer_imports_no_perception_or_control():
    graph = import_graph()
    for name, deps in graph.items():
        if name.startswith("tr_forest.envs"):
            bad = {d for d in deps if d.startswith(("tr_forest.transforms", "tr_forest.segmenters",
                                                    "tr_forest.modules", "tr_forest.training.factories"))}
            assert not bad, f"{name} imports {sorted(bad)}"


# The layers, lowest first: a module imports only from its own layer or lower ones (docs/ARCHITECTURE.md).
LAYERS = [
    ("tr_forest.validation", "tr_forest.io"),
    ("tr_forest.trail", "tr_forest.testing"),
    ("tr_forest.envs",),
    ("tr_forest.segmenters",),
    ("tr_forest.transforms",),
    ("tr_forest.modules",),
    ("tr_forest.training",),
    ("tr_forest.evaluation",),
    ("tr_forest.reporting",),
    ("tr_forest.export", "tr_forest.cli", "tr_forest.gym_envs", "tr_forest"),
]


def layer_of(module: str) -> int:
    """Index in LAYERS of the longest prefix naming ``module`` (its package, or the module itself)."""
    matches = [(len(p), i) for i, prefixes in enumerate(LAYERS) for p in prefixes
               if module == p or module.startswith(p + ".")]
    assert matches, f"{module} is in no layer of LAYERS"
    return max(matches)[1]


def test_no_module_imports_from_a_higher_layer():
    upward = [f"{name} -> {dep}" for name, deps in import_graph().items() for dep in sorted(deps)
              if layer_of(dep) > layer_of(name)]
    assert not upward, "imports from a higher layer:\n" + "\n".join(upward)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_every_module_imports(name):
    importlib.import_module(name)


def test_the_trail_layer_loads_without_torchrl():
    modules = [name for name in MODULES if name.startswith("tr_forest.trail")]
    code = f"import sys, tr_forest.testing, {', '.join(modules)}; print('torchrl' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "False"
