"""What a plain install gets: the dependencies and extras of pyproject.toml, the README saying the same, the
configs inside the wheel."""

import re
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]


def _names(requirements) -> set[str]:
    return {re.split(r"[<>=!\[; ]", r, maxsplit=1)[0].lower() for r in requirements}


def test_video_packages_are_core_dependencies():
    """The default config logs videos to wandb (moviepy) and writes h264 mp4s (imageio-ffmpeg)."""
    core = _names(PROJECT["dependencies"])
    assert {"moviepy", "imageio-ffmpeg"} <= core


def test_psutil_is_in_the_bench_extra_only():
    extras = PROJECT["optional-dependencies"]
    assert "psutil" not in _names(PROJECT["dependencies"])
    assert "psutil" in _names(extras["bench"])
    assert "psutil" in _names(extras["dev"])  # tests/test_env.py and tests/test_leaks.py read RSS


def test_soak_without_psutil_says_how_to_install_it():
    code = ("import sys, runpy; sys.modules['psutil'] = None; "
            f"runpy.run_path({str(ROOT / 'benchmarks/soak.py')!r}, run_name='not_main')")
    res = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert res.returncode == 1
    assert "pip install -e '.[bench]'" in res.stderr and "psutil" in res.stderr


def test_dev_extra_runs_the_export_tests():
    dev = _names(PROJECT["optional-dependencies"]["dev"])
    assert _names(PROJECT["optional-dependencies"]["export"]) <= dev


def test_tensordict_range_is_the_same_in_pyproject_and_readme():
    (req,) = [r for r in PROJECT["dependencies"] if r.startswith("tensordict")]
    spec = req.split("#")[0].strip()[len("tensordict"):]
    assert spec == ">=0.14.3,<0.15"
    assert f"| tensordict | `{spec}` |" in (ROOT / "README.md").read_text()
