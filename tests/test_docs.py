"""The python snippets of README.md, docs/USAGE.md and docs/EXTENDING.md run as written (each file's blocks in order, in one
namespace, as a reader pastes them into one session)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SLOW_MARK = "<!-- slow snippet -->"  # a block right after this comment runs only with -m slow


def python_blocks(path: Path, slow: bool) -> list[str]:
    text = path.read_text()
    blocks = []
    for m in re.finditer(r"(<!-- slow snippet -->\s*)?```python\n(.*?)```", text, re.DOTALL):
        if bool(m.group(1)) == slow:
            blocks.append(m.group(2))
    return blocks


def run_blocks(path: Path, blocks: list[str], monkeypatch, tmp_path) -> dict:
    monkeypatch.chdir(tmp_path)  # snippets that write files write them here
    namespace = {"__name__": "__snippet__"}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"{path.name} block {i}", "exec"), namespace)  # noqa: S102 (our own docs)
        except Exception as err:
            raise AssertionError(f"{path.name}, python block {i} failed:\n{code}") from err
    return namespace


@pytest.mark.parametrize("name", ["README.md", "docs/USAGE.md", "docs/EXTENDING.md"])
def test_snippets_run(name, monkeypatch, tmp_path):
    path = ROOT / name
    blocks = python_blocks(path, slow=False)
    assert blocks, f"no python blocks in {name}"
    namespace = run_blocks(path, blocks, monkeypatch, tmp_path)
    if name == "docs/EXTENDING.md":  # Pure Pursuit alone as a policy: it reaches the goal of world 100000
        (record,) = namespace["records"]
        assert record.status == "goal" and record.success and record.collisions == 0
        assert namespace["summary"]["success_rate"] == 1.0


def test_readme_lists_every_recipe_and_cli_command():
    text = (ROOT / "README.md").read_text()
    pieces = next(line for line in text.splitlines() if line.startswith("| recipes |"))
    for recipe in sorted(p.stem for p in (ROOT / "recipes").glob("*.py")):
        assert f"`{recipe}`" in pieces, recipe
        assert f"recipes/{recipe}.py" in text, recipe
    from tr_forest.cli import build_parser

    for command in ("preview", "drive", "difficulty"):
        assert f"tr-forest {command} --" in text, command
    assert build_parser().parse_args(["drive", "--map", "A", "--seed", "3", "--episodes", "2"]).episodes == 2


@pytest.mark.slow
def test_slow_usage_snippets_run(monkeypatch, tmp_path):
    path = ROOT / "docs/USAGE.md"
    blocks = python_blocks(path, slow=True)
    assert blocks
    run_blocks(path, blocks, monkeypatch, tmp_path)


def test_packaging_metadata():
    import tomllib

    import yaml

    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT" and "MIT License" in (ROOT / "LICENSE").read_text()
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["license"] == "MIT" and cff["version"] == project["version"]
    assert cff["preferred-citation"]["title"].startswith("Autonomous navigation in unstructured outdoor")
    assert "## [Unreleased]" in (ROOT / "CHANGELOG.md").read_text()
    assert "@article{" in (ROOT / "README.md").read_text()


def test_readme_stays_an_overview():
    """README.md is the overview (what it is, the commands, the pieces, one results table, links); the rest lives
    in docs/."""
    assert len((ROOT / "README.md").read_text().splitlines()) <= 220
