"""The complexity budget of the package and the recipes: no function body over ``MAX_LINES`` lines (its
docstring not counted), ruff's
cyclomatic complexity (C901) over ``MAX_COMPLEXITY`` or statement count (PLR0915) over ``MAX_STATEMENTS``,
except the functions listed in ``EXCEPTIONS`` with the reason each is one piece. A listed function that is back
within the budget must leave the list."""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES, MAX_COMPLEXITY, MAX_STATEMENTS = 60, 12, 50
# "<file>::<function>": why it stays one function
EXCEPTIONS: dict[str, str] = {
}


def paths() -> list[Path]:
    return sorted([*(ROOT / "tr_forest").rglob("*.py"), *(ROOT / "recipes").glob("*.py")])


def body_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines of a function's body, its docstring left out (a parameter table is documentation, not code)."""
    body = node.body
    if len(body) > 1 and isinstance(body[0], ast.Expr) and isinstance(getattr(body[0], "value", None), ast.Constant) \
            and isinstance(body[0].value.value, str):
        body = body[1:]
    return node.end_lineno - body[0].lineno + 1


def long_functions() -> set[str]:
    out = set()
    for path in paths():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and body_lines(node) > MAX_LINES:
                out.add(f"{path.relative_to(ROOT)}::{node.name}")
    return out


def ruff_findings() -> set[str]:
    """``file::function`` of every C901 / PLR0915 finding."""
    ruff = Path(sys.executable).parent / "ruff"
    cmd = [str(ruff) if ruff.exists() else "ruff", "check", "--select", "C901,PLR0915", "--output-format", "concise",
           "--config", f"lint.mccabe.max-complexity={MAX_COMPLEXITY}",
           "--config", f"lint.pylint.max-statements={MAX_STATEMENTS}", "tr_forest", "recipes"]
    out = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    assert out.returncode in (0, 1), out.stderr
    found = set()
    for line in out.stdout.splitlines():
        m = re.match(r"(\S+?):\d+:\d+: (?:C901 `(\w+)` is too complex|PLR0915 Too many statements)", line)
        if not m:
            continue
        path, name = m.group(1), m.group(2)
        if name is None:  # PLR0915 names no function: the def on that line does
            lineno = int(line.split(":")[1])
            name = _def_at(ROOT / path, lineno)
        found.add(f"{path}::{name}")
    return found


def _def_at(path: Path, lineno: int) -> str:
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.lineno == lineno:
            return node.name
    raise AssertionError(f"no function at {path}:{lineno}")


def test_functions_stay_within_the_budget():
    over = long_functions() | ruff_findings()
    new = sorted(over - set(EXCEPTIONS))
    stale = sorted(set(EXCEPTIONS) - over)
    assert not new, f"over the budget ({MAX_LINES} lines, complexity {MAX_COMPLEXITY}, {MAX_STATEMENTS} " \
                    f"statements): {new}; split them, or list them in EXCEPTIONS with the reason"
    assert not stale, f"back within the budget, drop them from EXCEPTIONS: {stale}"
