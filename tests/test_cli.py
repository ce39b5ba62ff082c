"""tr-forest console script: every option documented in --help; preview lays out every map's aspect ratio."""

import argparse

import pytest

from tr_forest.cli import build_parser, main


def test_every_option_has_help_text():
    parser = build_parser()
    subparsers = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(subparsers.choices) == {"preview", "drive", "difficulty"}
    for name, sub in subparsers.choices.items():
        assert sub.description, name
        for action in sub._actions:
            assert action.help and len(action.help) > 10, (name, action.dest)


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_preview_for_every_map(map_name, tmp_path):
    from PIL import Image

    out = tmp_path / f"p{map_name}.png"
    assert main(["preview", "--map", map_name, "--seed", "3", "--out", str(out)]) == 0
    w, h = Image.open(out).size
    assert 1.2 < w / h < 2.6  # neither squashed nor a strip, whatever the map's own aspect ratio


def test_every_argparse_option_of_the_scripts_has_help():
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    for path in [*root.glob("benchmarks/*.py"), *root.glob("recipes/*.py"), root / "tr_forest/cli.py"]:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "add_argument":
                assert any(k.arg == "help" for k in node.keywords), f"{path.name}:{node.lineno} has no help="


@pytest.mark.parametrize("recipe", ["train_sac", "rollout", "make_dataset", "train_segmenter", "eval_segmenter",
                                    "evaluate", "report", "residual_figures"])
def test_recipe_help_header_points_to_the_commented_config(recipe):
    """``python recipes/<recipe>.py --help`` prints ``hydra.help.header`` above the resolved config."""
    from pathlib import Path

    from omegaconf import OmegaConf

    root = Path(__file__).resolve().parents[1]
    cfg = OmegaConf.load(root / f"configs/{recipe}.yaml")
    header = cfg.hydra.help.header
    assert header.startswith(f"recipes/{recipe}.py:") and "configs/" in header and cfg.hydra.help.footer


def test_difficulty_prints_three_decimals(capsys):
    import json

    assert main(["difficulty", "--map", "B", "--first", "0", "--count", "3"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["map"] == "B" and out["seeds"] == [0, 2]
    values = [v for stats in out["metrics"].values() for v in stats.values()]
    assert len(values) == 5 * len(out["metrics"]) and len(values) >= 35
    for v in values:
        assert v == round(v, 3), v  # no 16-digit floats
    assert any(v != round(v) for v in values)  # rounded, not truncated to integers


@pytest.mark.parametrize("argv", [["-m", "tr_forest.cli", "--help"],
                                  ["-m", "tr_forest.cli", "difficulty", "--map", "A", "--count", "1"],
                                  ["-c", "import tr_forest.envs.robot, tr_forest.envs.scene, pybullet; print('ok')"]])
def test_no_pybullet_banner(argv):
    """pybullet prints "pybullet build time: ..." at import; the package imports it with the banner silenced."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
    res = subprocess.run([sys.executable, *argv], check=False, capture_output=True, text=True, cwd=root, env=env,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    assert "build time" not in res.stdout + res.stderr
    assert res.stdout.strip()  # what the command prints still gets through
    assert res.stderr == ""


def test_preview_legend_explains_every_mark_in_the_map_colours(monkeypatch, tmp_path):
    import matplotlib.colors as mcolors
    import torch

    from tr_forest.envs import ForestTrailEnv
    from tr_forest.reporting import viz

    torch.set_num_threads(1)
    figures = []
    monkeypatch.setattr(viz, "save_figure", lambda fig, path, **kw: figures.append(fig))
    monkeypatch.setattr(viz.plt, "close", lambda fig=None: None)
    env = ForestTrailEnv(map="B", map_seeds=3, start_noise=False)
    env.set_seed(3)
    viz.preview_figure(env, env.reset(), str(tmp_path / "p.png"))
    env.close()
    (legend,) = [leg for ax in figures[0].axes if (leg := ax.get_legend()) is not None]
    labels = [t.get_text() for t in legend.get_texts()]
    assert labels == ["start", "goal", "trail", "side trail", "route", "trunk", "bush", "rock", "log", "root"]
    colour = {t.get_text(): h for t, h in zip(legend.get_texts(), legend.legend_handles)}
    face = lambda h: mcolors.to_hex(h.get_facecolor() if hasattr(h, "get_facecolor") else h.get_color())
    assert face(colour["trail"]) == "#c8a173" and face(colour["side trail"]) == "#d9b98f"
    for name in ("trunk", "bush", "rock", "log", "root"):
        assert face(colour[name]) == viz.MAP_COLOURS[name], name
    assert face(colour["route"]) == "#7a5a32" and colour["route"].get_linestyle() == "--"


HYDRA_DIR_CONFIGS = ["rollout", "make_dataset", "train_segmenter", "eval_segmenter", "evaluate", "report",
                     "export_policy", "train_image_steering", "train_pixel_policy", "train_sac", "select_snapshot",
                     "residual_figures"]


@pytest.mark.parametrize("recipe", HYDRA_DIR_CONFIGS)
def test_hydra_writes_under_runs_not_outputs(recipe):
    from pathlib import Path

    import yaml

    root = Path(__file__).resolve().parents[1]
    assert sorted(p.stem for p in root.glob("configs/*.yaml")) == sorted(HYDRA_DIR_CONFIGS)
    hydra = yaml.safe_load((root / f"configs/{recipe}.yaml").read_text())["hydra"]
    run_dir = hydra["run"]["dir"]
    assert run_dir.startswith(f"runs/hydra/{recipe}/") and run_dir.endswith("${now:%Y-%m-%d_%H-%M-%S}")
    assert hydra["sweep"]["dir"] == f"runs/hydra/{recipe}/multirun/${{now:%Y-%m-%d_%H-%M-%S}}"


def test_a_recipe_run_leaves_no_outputs_tree(tmp_path):
    """report.py with no row files stops at once; Hydra has made its folder by then."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    work = tmp_path / "checkout"
    shutil.copytree(root / "configs", work / "configs")
    shutil.copytree(root / "recipes", work / "recipes")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(root), os.environ.get("PYTHONPATH")]))}
    res = subprocess.run([sys.executable, "recipes/report.py", f"report.eval_dir={tmp_path / 'none'}"], check=False,
                         capture_output=True, text=True, cwd=work, env=env, timeout=120)
    assert res.returncode != 0 and "holds no row files" in res.stderr
    assert not (work / "outputs").exists()
    (run_dir,) = (work / "runs/hydra/report").iterdir()
    assert (run_dir / ".hydra/config.yaml").is_file()
