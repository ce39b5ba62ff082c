"""What a plain install gets: the dependencies and extras of pyproject.toml, the README saying the same, the
configs inside the wheel."""

import os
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


def test_package_list_holds_every_subpackage_and_the_configs():
    from setuptools import find_packages

    setuptools_cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    found = sorted(find_packages(str(ROOT), include=["tr_forest*"]))
    config_groups = sorted(p.name for p in (ROOT / "configs").iterdir() if p.is_dir())
    configs = ["tr_forest.configs", *(f"tr_forest.configs.{g}" for g in config_groups)]
    assert sorted(setuptools_cfg["packages"]) == sorted([*found, *configs])
    assert all(setuptools_cfg["package-data"].get(c) == ["*.yaml"] for c in configs)
    assert setuptools_cfg["package-dir"] == {"tr_forest.configs": "configs"}


def test_compose_config_finds_the_checkout_configs():
    from tr_forest.training import factories as F

    assert F.config_dir() == (ROOT / "configs").resolve()
    assert F.compose_config("train_sac", ["blend.mode=static"]).blend.mode == "static"


def test_wheel_ships_the_configs_and_composes_them_when_installed(tmp_path):
    """Build the wheel offline from a copy of the sources, install it (no dependencies) into a folder of its own
    and compose the recipes' config from there, with no checkout in sight."""
    import shutil
    import zipfile

    src = tmp_path / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(ROOT / name, src / name)
    for name in ("tr_forest", "configs"):
        shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", str(src), "-w",
                    str(tmp_path / "dist")], check=True, cwd=src, timeout=300)
    (wheel,) = (tmp_path / "dist").glob("tr_forest-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    configs = sorted(p.relative_to(ROOT / "configs").as_posix() for p in (ROOT / "configs").rglob("*.yaml"))
    assert {f"tr_forest/configs/{c}" for c in configs} <= names
    assert "tr_forest/configs/segmenter/realtime.yaml" in names and "tr_forest/envs/scene.py" in names
    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--no-index", "--target", str(site), str(wheel)], check=True,
                   timeout=300)
    code = ("import tr_forest, tr_forest.training.factories as F; print(tr_forest.__file__); print(F.config_dir()); "
            "c = F.compose_config('train_sac', ['blend.mode=static']); print(c.blend.mode, c.perception.segmenter)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    res = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, cwd=tmp_path,
                         env=env, timeout=300)
    assert res.returncode == 0, res.stderr
    module_file, folder, composed = res.stdout.strip().splitlines()
    assert Path(module_file) == site / "tr_forest/__init__.py"
    assert Path(folder) == site / "tr_forest/configs"
    assert composed.split()[0] == "static"
