"""The python snippets of README.md and docs/EXTENDING.md run as written (each file's blocks in order, in one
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


def run_blocks(path: Path, blocks: list[str], monkeypatch, tmp_path) -> None:
    monkeypatch.chdir(tmp_path)  # snippets that write files write them here
    namespace = {"__name__": "__snippet__"}
    for i, code in enumerate(blocks):
        try:
            exec(compile(code, f"{path.name} block {i}", "exec"), namespace)  # noqa: S102 (our own docs)
        except Exception as err:
            raise AssertionError(f"{path.name}, python block {i} failed:\n{code}") from err


@pytest.mark.parametrize("name", ["README.md", "docs/EXTENDING.md"])
def test_snippets_run(name, monkeypatch, tmp_path):
    path = ROOT / name
    blocks = python_blocks(path, slow=False)
    assert blocks, f"no python blocks in {name}"
    run_blocks(path, blocks, monkeypatch, tmp_path)


@pytest.mark.slow
def test_slow_readme_snippets_run(monkeypatch, tmp_path):
    path = ROOT / "README.md"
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
