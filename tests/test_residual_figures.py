"""SAC's residual against Pure Pursuit (tr_forest.reporting.figures.residual_figure, tr_forest.evaluation.replay,
recipes/residual_figures.py): the numbers of hand-made rollouts, the figure, the errors for bad input, and one
short episode of the full system written as a row file and replayed to the same outcome."""

import json
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tr_forest.evaluation.episodes import row_of_tick
from tr_forest.evaluation.files import FORMAT
from tr_forest.evaluation.replay import (
    episode_indices,
    load_row_file,
    outcome_check,
    replay_episodes,
    replay_row_config,
    row_timing,
)
from tr_forest.reporting import figures
from tr_forest.reporting.figures import residual_figure, residual_summary
from tr_forest.validation import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def rollout(rows: int, dv, domega, lam=0.5, period: int | None = 2, status: int | None = None) -> TensorDict:
    """``rows`` decisions with Pure Pursuit at (0.8, 0.1), SAC at Pure Pursuit + (dv, domega) (per row or one
    value) and the executed blend at lambda ``lam``; ``step_count`` of ``period`` ticks a row (None: left out)."""
    pp = torch.tensor([[0.8, 0.1]]).repeat(rows, 1)
    delta = torch.stack([torch.as_tensor(dv, dtype=torch.float32).expand(rows),
                         torch.as_tensor(domega, dtype=torch.float32).expand(rows)], -1)
    sac = pp + delta
    td = TensorDict({"pp_action": pp, "sac_action": sac, "action": pp + lam * delta,
                     "blend_lambda": torch.full((rows, 1), lam)}, batch_size=[rows])
    if period is not None:
        td["step_count"] = (torch.arange(rows) * period).unsqueeze(-1)
    if status is not None:
        td["next", "privileged", "status"] = torch.full((rows, 1), status)
    return td


def test_a_constant_residual_averages_to_itself():
    s = residual_summary(rollout(20, 0.1, -0.2, lam=0.5), control_hz=10.0, decision_period=2)
    assert s["rows"] == 20 and s["row_dt_s"] == pytest.approx(0.2) and s["duration_s"] == pytest.approx(4.0)
    e = s["episode"]
    assert e["rows"] == 20
    assert e["mean_abs_dv_mps"] == pytest.approx(0.1) and e["mean_abs_domega_radps"] == pytest.approx(0.2)
    assert e["mean_blend_lambda"] == pytest.approx(0.5)
    # executed minus Pure Pursuit: lambda times the residual
    assert e["mean_abs_executed_dv_mps"] == pytest.approx(0.05)
    assert e["mean_abs_executed_domega_radps"] == pytest.approx(0.1)
    assert s["contacts"] == 0 and s["first_contact_s"] is None and s["before_first_contact"] is None


def test_the_window_before_the_first_contact():
    # 30 decisions of 2 ticks at 10 Hz (0.2 s each); dv grows 0.01 per row, domega alternates -0.2 / +0.4
    dv = torch.arange(30) * 0.01
    domega = torch.tensor([-0.2, 0.4] * 15)
    td = rollout(30, dv, domega, lam=0.2)
    contacts = [{"step": 41, "kind": "log"}, {"step": 50, "kind": "rock"}]  # tick 41: 4.1 s, in row 20's decision
    s = residual_summary(td, 10.0, 2, contacts=contacts, window_s=2.0)
    assert s["contacts"] == 2 and s["first_contact_s"] == pytest.approx(4.1)
    b = s["before_first_contact"]
    # rows decided in [2.1, 4.1) s: 2.2 .. 4.0 s, rows 11 .. 20 (the contact's own decision, row 20, included)
    assert row_of_tick(td, 41) == 20
    assert b["rows"] == 10
    assert b["mean_abs_dv_mps"] == pytest.approx(np.mean(np.arange(11, 21)) * 0.01)  # 0.155
    assert b["mean_abs_domega_radps"] == pytest.approx(0.3)  # five of 0.2, five of 0.4
    assert b["mean_blend_lambda"] == pytest.approx(0.2)
    assert s["episode"]["mean_abs_dv_mps"] == pytest.approx(np.mean(np.arange(30)) * 0.01)  # 0.145
    # a contact 0.3 s in: the window holds what there is, rows 0 and 1
    early = residual_summary(td, 10.0, 2, contacts=[{"step": 3}], window_s=2.0)["before_first_contact"]
    assert early["rows"] == 2 and early["mean_abs_dv_mps"] == pytest.approx(0.005)
    # at one tick per row (10 Hz decisions) the same window is 20 rows
    s1 = residual_summary(rollout(60, 0.1, 0.1, period=1), 10.0, 1, contacts=[{"step": 41}])
    assert s1["row_dt_s"] == pytest.approx(0.1) and s1["before_first_contact"]["rows"] == 20


def test_the_figure_is_written_and_says_how_the_episode_ended(tmp_path, monkeypatch):
    from PIL import Image

    td = rollout(25, 0.1, -0.2, status=2)
    contacts = [{"step": 31, "kind": "log"}]
    path = tmp_path / "ep.png"
    s = residual_figure(td, path, 10.0, 2, title="full_system map B, episode 3", contacts=contacts)
    assert path.is_file() and path.stat().st_size > 10_000
    w, h = Image.open(path).size
    assert w > 600 and h > 500
    assert s == residual_summary(td, 10.0, 2, contacts=contacts)
    shown = []
    monkeypatch.setattr(figures, "save_figure", lambda fig, p, **kw: shown.append(fig))
    residual_figure(td, tmp_path / "x.png", 10.0, 2, title="ep 3", contacts=contacts)
    (fig,) = shown
    assert fig._suptitle.get_text() == "ep 3: stuck, 1 contact(s)"  # the rollout's last status
    panels = fig.axes[:3]
    assert [ax.get_ylabel() for ax in panels] == ["v (m/s)", "omega (rad/s)", "blend_lambda (-)"]
    assert panels[2].get_xlabel() == "time (s)"
    for ax in panels:  # the contact at 3.1 s in every panel
        assert any(np.allclose(line.get_xdata(), 3.1) for line in ax.get_lines())
    assert [line.get_label() for line in panels[0].get_lines()[:3]] == [
        "Pure Pursuit (pp_action)", "SAC (sac_action)", "executed blend (action)"]
    residual_figure(td, tmp_path / "y.png", 10.0, 2, status="goal")
    assert shown[-1]._suptitle.get_text() == "goal, 0 contact(s)"


def test_bad_rollouts_and_timing_are_refused():
    with pytest.raises(ValueError, match="lacks \\['sac_action'\\]"):
        residual_summary(rollout(5, 0.1, 0.1).exclude("sac_action"), 10.0, 2)
    with pytest.raises(ValueError, match="decision_period must be the rollout's control ticks per row: 1 given"):
        residual_summary(rollout(5, 0.1, 0.1, period=2), 10.0, 1)
    with pytest.raises(ConfigError, match="decision_period must be an int >= 1"):
        residual_summary(rollout(5, 0.1, 0.1), 10.0, 0)
    with pytest.raises(ConfigError, match="control_hz must be"):
        residual_summary(rollout(5, 0.1, 0.1), 0.0, 2)
    with pytest.raises(ConfigError, match="window_s must be"):
        residual_summary(rollout(5, 0.1, 0.1), 10.0, 2, window_s=-1.0)


def row_doc(row: str = "full_system", successes=(True, False, True, False)) -> dict:
    return {"format": FORMAT, "row": row, "map": "B", "command_line_overrides": [],
            "episodes": [{"success": s, "status": "goal" if s else "stuck", "steps": 100, "collisions": 0}
                         for s in successes],
            "evaluate": {"world_seed_first": 400000, "deterministic": True}, "seed": 0}


def test_bad_row_files_and_episode_indices_are_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"residuals.row_file must be an evaluation row file .*no such file"):
        load_row_file(tmp_path / "full_system_B.json", "residuals.row_file")
    (tmp_path / "metrics.json").write_text(json.dumps({"episodes": []}))
    with pytest.raises(ConfigError, match="its format is None"):
        load_row_file(tmp_path / "metrics.json", "residuals.row_file")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ConfigError, match="not JSON"):
        load_row_file(tmp_path / "bad.json", "residuals.row_file")
    doc = row_doc()
    assert episode_indices(doc, None) == [1, 3]  # the episodes that did not succeed
    assert episode_indices(row_doc(successes=(True, True)), None) == []
    assert episode_indices(doc, [2, 0]) == [2, 0]
    for bad in ([4], [-1], [1, 1], [], "1", [1.0], [True]):
        with pytest.raises(ConfigError, match=r"residuals.episodes must be null \(every failed episode\) or a "
                                              r"non-empty list of distinct episode indices in \[0, 3\]"):
            episode_indices(doc, bad, "residuals.episodes")


def test_rows_without_sac_in_the_action_are_refused():
    for row in ("pp_defaults", "pure_pursuit", "no_sac", "oracle"):
        with pytest.raises(ConfigError, match=rf"residuals.row_file must be the file of a row with SAC in its "
                                              rf"action .*got row '{row}'"):
            replay_row_config(row_doc(row), [], ROOT, "residuals.row_file")
    with pytest.raises(ConfigError, match=r"row 'no_such_row' is not a row of configs/evaluate.yaml; allowed: "
                                          r"\[.*'full_system'"):
        replay_row_config(row_doc("no_such_row"), [], ROOT, "residuals.row_file")


def run_recipe(*args, cwd=ROOT):
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
           "OMP_NUM_THREADS": "1", "WANDB_MODE": "offline"}
    return subprocess.run([sys.executable, str(ROOT / "recipes/residual_figures.py"), *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=300, check=False)


def test_the_recipe_names_a_bad_row_file_in_one_line(tmp_path):
    res = run_recipe(f"residuals.row_file={tmp_path / 'none.json'}", f"hydra.run.dir={tmp_path / 'hydra'}")
    assert res.returncode == 2, res.stderr
    assert res.stderr.strip().splitlines()[-1].startswith("error: residuals.row_file must be an evaluation row file")
    (tmp_path / "pp_defaults_B.json").write_text(json.dumps(row_doc("pp_defaults")))
    res = run_recipe(f"residuals.row_file={tmp_path / 'pp_defaults_B.json'}", "residuals.episodes=[7]",
                     f"hydra.run.dir={tmp_path / 'hydra'}")
    assert res.returncode == 2 and "error: residuals.episodes must be null" in res.stderr, res.stderr


SHORT = ["perception.segmenter=gt", "env.max_episode_s=3"]


def test_a_full_system_episode_written_as_a_row_file_replays_to_the_same_outcome(tmp_path):
    """The committed full system on ground truth, one 3 s episode on Map B through evaluate's own parts into a
    row file; replayed from that file it ends the same, with every key the figure reads."""
    from tr_forest.evaluation.rows import row_config, run_provenance, write_row_file
    from tr_forest.evaluation.runs import iter_results, make_tasks
    from tr_forest.training.factories import compose_config

    torch.set_num_threads(1)
    cfg = compose_config("evaluate", [*SHORT, "evaluate.maps=[B]", "evaluate.episodes=1", "evaluate.workers=1"])
    spec = row_config(cfg, "full_system", SHORT, ROOT)
    (result,) = iter_results(make_tasks(["full_system"], ["B"], 1, 400000, 0),
                             {"full_system": {"config": spec["config"], "checkpoint": spec["checkpoint"]}})
    path = tmp_path / "full_system_B.json"
    write_row_file([result], spec, path, cfg.evaluate, run_provenance(cfg.evaluate, cfg.seed, "test"))
    doc = load_row_file(path)
    assert doc["command_line_overrides"] == SHORT and episode_indices(doc, None) == [0]  # a time limit: failed
    replay = replay_row_config(doc, [], ROOT)
    control_hz, period = row_timing(replay)
    assert control_hz == 10.0 and period == 2  # artifacts/full_system: SAC at 5 Hz over the 10 Hz control loop
    ((i, again, td),) = list(replay_episodes(doc, [0], replay))
    check = outcome_check(doc, i, again.record, replay)
    assert check["matches"], check
    assert check["replay"] == {"status": result.record.status, "steps": result.record.steps,
                               "collisions": result.record.collisions} == check["row_file"]
    assert td.batch_size[0] == result.record.steps // period
    s = residual_figure(td, tmp_path / "ep.png", control_hz, period, contacts=again.record.contacts)
    assert (tmp_path / "ep.png").stat().st_size > 10_000
    assert s["rows"] == td.batch_size[0] and 0.2 <= s["episode"]["mean_blend_lambda"] <= 1.0
    # an override changes the row: the check says so, and why
    shorter = SimpleNamespace(**{**again.record.__dict__, "steps": again.record.steps - 1})
    check = outcome_check(doc, 0, shorter, replay, ["env.max_episode_s=2.9"])
    assert not check["matches"] and check["differ"] == ["steps"]
    assert any("env.max_episode_s=2.9" in why for why in check["why_it_may_differ"])
