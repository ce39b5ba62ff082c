"""No committed file names a path of the machine it was made on: reports, row files, artifacts' configs and
benchmarks give paths relative to the repository root, as a user types them there."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
# a home, temporary or work-tree directory of Linux, macOS or Windows, followed by a name in it
MACHINE_PATH = re.compile(r"(?<![\w.~-])(?:/(?:home|Users|root|work|tmp|var/folders|private/var)/[\w.-]+"
                          r"|[A-Za-z]:\\(?:Users|Temp)\\)")
# (file, text) pairs allowed to match: ignore patterns are not paths of a machine
ALLOWED = {(".gitignore", "/tmp/")}
SELF = Path(__file__).resolve().relative_to(ROOT).as_posix()  # its examples below are machine paths
MAX_BYTES = 5_000_000  # larger files are weights or media, not text


def committed_text_files() -> list[Path]:
    if shutil.which("git") is None or not (ROOT / ".git").exists():
        pytest.skip("not a git checkout: the committed files are unknown")
    names = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, check=True).stdout
    files = []
    for name in names.decode().split("\0"):
        path = ROOT / name
        if name and name != SELF and path.is_file() and path.stat().st_size <= MAX_BYTES:
            files.append(path)
    return files


def machine_paths(path: Path) -> list[str]:
    data = path.read_bytes()
    if b"\0" in data[:8192]:  # binary
        return []
    text = data.decode("utf-8", errors="replace")
    name = path.relative_to(ROOT).as_posix()
    return [f"{name}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)}" for m in MACHINE_PATH.finditer(text)
            if (name, m.group(0)) not in ALLOWED]


def test_the_pattern_finds_machine_paths_and_not_repository_paths():
    found = [bool(MACHINE_PATH.search(s)) for s in (
        "python /home/alice/tr-forest/recipes/evaluate.py", '"sys_executable": "/work/main/.venv/bin/python"',
        "C:\\Users\\bob\\runs", "/tmp/pytest-of-ci/x.json", "/Users/carol/runs")]
    assert found == [True] * 5
    kept = [bool(MACHINE_PATH.search(s)) for s in (
        "artifacts/map_b/eval_90abcf3/pp_defaults_B.json", ".venv/bin/python recipes/report.py",
        "see docs/USAGE.md", "runs/sac/<exp>/<time>/last.pt", "a/tmp/b is relative")]
    assert kept == [False] * 5


def test_no_committed_file_names_a_path_of_the_machine_it_was_made_on():
    hits = [hit for path in committed_text_files() for hit in machine_paths(path)]
    assert not hits, "absolute paths of a machine in committed files:\n" + "\n".join(hits[:20])
