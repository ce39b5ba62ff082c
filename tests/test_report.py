"""recipes/report.py on a small fixture of hand-made evaluation files: the tables' numbers, the verdict on each of
the paper's claims, the rows reported missing, and the figures."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from tr_forest.evaluation.files import FORMAT, load_results
from tr_forest.reporting.report import (
    AGREE,
    CANNOT_TELL,
    DISAGREE,
    beats,
    build_report,
    claim_verdicts,
    matches_rate,
)

ROOT = Path(__file__).resolve().parents[1]
ENVIRONMENT = {"versions": {"python": "3.11.7", "torch": "2.14.1"}, "git_commit": "abc123", "platform": "Linux",
               "cpu_model": "Test CPU", "cpu_cores": 2, "python_executable": "python"}

# (row, map): (successes of 30, segmenter); every failure is one collision, every success takes 25 s
FIXTURE = {
    **{("full_system", m): (k, "maskrcnn") for m, k in {"A": 30, "B": 29, "C": 30}.items()},  # 89/90
    **{("no_sac", m): (15, "maskrcnn") for m in "ABC"},  # 45/90: well below
    **{("no_maskrcnn", m): (28, "hsv") for m in "ABC"},  # 84/90: the intervals overlap
    **{("gap_follower", m): (k, "gt") for m, k in {"A": 20, "B": 30, "C": 10}.items()},
    **{("pure_pursuit", m): (27, "maskrcnn") for m in "AB"},  # no Map C: no "all maps" figure
    **{("sac_alone", m): (25, "maskrcnn") for m in "ABC"},  # the full system's policy at lambda 1
}
SHARE_THE_CHECKPOINT = ("full_system", "sac_alone")


def row_file(row, m, successes, segmenter, n=30, checkpoint=None):
    """One hand-made row file: the summary is written by hand, as evaluate.py would, and agrees with the
    episodes."""
    episodes = []
    for i in range(n):
        ok = i < successes
        episodes.append({"map_seed": 400000 + i, "status": "goal" if ok else "stuck", "steps": 250 if ok else 100,
                         "duration_s": 25.0 if ok else 10.0, "collisions": 0 if ok else 1, "reward": 100.0 if ok else 0.0,
                         "mean_abs_lateral_m": 0.1, "success": ok, "route_length_m": 20.0,
                         "path_length_m": 20.0 if ok else 8.0, "spl": 1.0 if ok else 0.0,
                         "trajectory_xy": [[0.0, 0.0], [float(i % 3), 1.0], [2.0, 2.0]], "episode": i, "seed": i,
                         "wall_s": 5.0, "cpu_s": 2.0})
    from tr_forest.evaluation.nav_metrics import wilson_interval

    p = successes / n
    summary = {"episodes": n, "successes": successes, "success_rate": p,
               "success_interval": list(wilson_interval(successes, n)), "confidence": 0.95,
               "time_to_goal_s": 25.0 if successes else None, "time_to_goal_std_s": 0.0 if successes else None,
               "lateral_deviation_m": 0.1, "lateral_deviation_std_m": 0.0,
               "collisions_per_episode": 1 - p, "collisions_std": (p * (1 - p)) ** 0.5,
               "reward_per_episode": 100 * p, "reward_std": 100 * (p * (1 - p)) ** 0.5, "spl": p,
               "spl_std": (p * (1 - p)) ** 0.5, "time_score": p * (20 / 2.4) / 25.0,
               "time_score_std": (20 / 2.4) / 25.0 * (p * (1 - p)) ** 0.5, "v_ref_mps": 2.4,
               "status_counts": {"goal": successes, "stuck": n - successes}}
    return {"format": FORMAT, "row": row, "map": m, "doc": f"hand-made {row}", "summary": summary,
            "episodes": episodes, "world_seeds": [400000 + i for i in range(n)], "episode_seeds": list(range(n)),
            "checkpoint": checkpoint, "config_from": None, "overrides": [f"perception.segmenter={segmenter}"],
            "command_line_overrides": [], "notes": [], "evaluate": {"world_seed_first": 400000},
            "config": {"perception": {"segmenter": segmenter}, "env": {}}, "seed": 0,
            "command": f"python recipes/evaluate.py evaluate.rows=[{row}]", "environment": ENVIRONMENT,
            "workers": 2}


@pytest.fixture
def fixture_dir(tmp_path):
    run = tmp_path / "runs/full"
    run.mkdir(parents=True)
    (run / "history.json").write_text(json.dumps({"frames": list(range(100, 6100, 100)),
                                                  "episode_reward": [float(i) for i in range(60)],
                                                  "converged_at_frames": 4200,
                                                  "frames_to_90pct_success": {"A": 3000, "B": None}}))
    for (row, m), (k, seg) in FIXTURE.items():
        doc = row_file(row, m, k, seg, checkpoint=str(run / "actor.pt") if row in SHARE_THE_CHECKPOINT else None)
        (tmp_path / "eval").mkdir(exist_ok=True)
        (tmp_path / "eval" / f"{row}_{m}.json").write_text(json.dumps(doc))
    (tmp_path / "iou").mkdir()
    (tmp_path / "iou/maskrcnn.json").write_text(json.dumps({"overall": {"iou": 0.9134}}))
    (tmp_path / "iou/hsv.json").write_text(json.dumps({"test": {"overall": {"iou": 0.6959}}}))
    return tmp_path


def report_config(tmp_path) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "configs/report.yaml").report)
    cfg["segmentation_iou"]["maskrcnn"]["file"] = str(tmp_path / "iou/maskrcnn.json")
    cfg["segmentation_iou"]["hsv"]["file"] = str(tmp_path / "iou/hsv.json")
    return cfg


def lines_of(table: str) -> dict:
    """Table rows by their first cell."""
    return {cells[0]: cells for cells in ([c.strip() for c in line.strip("|").split("|")]
                                          for line in table.splitlines()[2:])}


def test_interval_verdicts():
    s = lambda lo, hi: {"success_interval": [lo, hi]}
    assert beats(s(0.8, 0.95), s(0.5, 0.7)) == AGREE
    assert beats(s(0.5, 0.7), s(0.8, 0.95)) == DISAGREE
    assert beats(s(0.6, 0.85), s(0.5, 0.7)) == CANNOT_TELL
    assert beats(None, s(0.5, 0.7)) == CANNOT_TELL
    assert matches_rate(s(0.8, 0.95), 0.867) == AGREE and matches_rate(s(0.9, 1.0), 0.867) == DISAGREE


def test_tables_and_verdicts_of_the_fixture(fixture_dir):
    results = load_results(fixture_dir / "eval")
    cfg = report_config(fixture_dir)
    report = build_report(results, cfg, fixture_dir / "REPORT.md", "python recipes/report.py")
    t1 = lines_of(report["table1"])
    assert t1["A"][1] == "30/30 = 100.0 % [88.6, 100.0]"
    assert t1["B"][1] == "29/30 = 96.7 % [83.3, 99.4]"
    assert t1["all"][1] == "89/90 = 98.9 % [94.0, 99.8]"
    # time to goal (successes), lateral, collisions, reward, SPL, time score; mean ± std
    assert t1["B"][2:] == ["25.0 ± 0.0", "0.100 ± 0.000", "0.03 ± 0.18", "96.7 ± 18.0", "0.967 ± 0.180",
                           "0.322 ± 0.060"]
    assert t1["all"][4] == "0.01 ± 0.10"  # 1 collision in 90 episodes, pooled from the episodes
    t2 = lines_of(report["table2"])
    assert t2["full system"][1:3] == ["maskrcnn", "0.913"]
    assert t2["without Mask R-CNN"][1:3] == ["hsv", "0.696"]
    assert t2["without SAC"][3:7] == ["50.0 % [33.2, 66.8]"] * 3 + ["45/90 = 50.0 % [39.9, 60.1]"]
    assert t2["without Pure Pursuit"][1:] == ["missing"] * (len(t2["without Pure Pursuit"]) - 1)
    t3 = lines_of(report["table3"])
    assert t3["gap follower (LiDAR)"][1:] == ["20/30 = 66.7 % [48.8, 80.8]", "30/30 = 100.0 % [88.6, 100.0]",
                                              "10/30 = 33.3 % [19.2, 51.2]", "60/90 = 66.7 % [56.4, 75.5]"]
    assert t3["Pure Pursuit alone"][3:] == ["missing", "missing"]  # no Map C, so no overall rate either
    assert t3["image steering (CNN)"][1:] == ["missing"] * 4 and t3["oracle"][1:] == ["missing"] * 4
    t4 = lines_of(report["table4"])
    assert t4["gap follower (LiDAR)"][1:3] == ["gt", "60/90 = 66.7 % [56.4, 75.5]"]

    verdicts = {v["claim"]: v for v in claim_verdicts(results, cfg)}
    paper = verdicts["full system: 86.7 % success"]
    assert paper["verdict"] == DISAGREE and "higher" in paper["text"]  # [94.0, 99.8] lies above 86.7 %
    assert verdicts["full system beats without SAC"]["verdict"] == AGREE
    assert verdicts["full system beats without Mask R-CNN"]["text"] == "cannot tell (intervals overlap)"
    assert verdicts["full system beats without Pure Pursuit"]["text"] == ("cannot tell (not evaluated: "
                                                                          "no_pure_pursuit)")
    assert verdicts["full system beats every ablation"]["verdict"] == CANNOT_TELL
    forks = verdicts["vision wins at forks (map C: full system beats gap follower (LiDAR))"]
    assert forks["verdict"] == AGREE and forks["ours"] == "100.0 % [88.6, 100.0] vs 33.3 % [19.2, 51.2]"
    rugged = verdicts["LiDAR wins on rugged ground (map B: gap follower (LiDAR) beats full system)"]
    assert rugged["verdict"] == CANNOT_TELL
    md = report["markdown"]
    assert "**without Pure Pursuit** (`no_pure_pursuit`): missing (not evaluated)" in md
    assert "python recipes/evaluate.py evaluate.rows=[full_system]" in md and "Test CPU, 2 cores" in md
    assert "worlds 400000..400029" in md
    assert ("Map B, full system beats Pure Pursuit alone outside the intervals (96.7 % [83.3, 99.4] vs 90.0 % "
            "[74.4, 96.5]): not met (cannot tell (intervals overlap))") in md
    assert "Map B, full system beats without SAC outside the intervals" in md and "): met (agree)." in md
    sac_alone = next(line for line in md.splitlines() if line.startswith("- **SAC alone**"))
    assert "the same trained policy as full_system (reused, not retrained)" in sac_alone


def test_a_disagreeing_ablation_makes_the_every_ablation_claim_disagree(fixture_dir):
    results = load_results(fixture_dir / "eval")
    for m in "ABC":
        results[("no_pure_pursuit", m)] = row_file("no_pure_pursuit", m, 30, "maskrcnn")
        results[("full_system", m)] = row_file("full_system", m, 20, "maskrcnn")
    verdicts = {v["claim"]: v["verdict"] for v in claim_verdicts(results, report_config(fixture_dir))}
    assert verdicts["full system beats without Pure Pursuit"] == DISAGREE
    assert verdicts["full system beats every ablation"] == DISAGREE
    assert verdicts["full system: 86.7 % success"] == DISAGREE  # 60/90 [56.4, 75.5]: lower


def test_report_recipe_writes_the_report_and_its_figures(fixture_dir):
    out = fixture_dir / "results"
    cmd = [sys.executable, str(ROOT / "recipes/report.py"), f"report.eval_dir={fixture_dir / 'eval'}",
           f"report.out={out / 'REPORT.md'}", f"report.figures_dir={out / 'figures'}", "report.print=[table1,claims]",
           f"report.segmentation_iou.maskrcnn.file={fixture_dir / 'iou/maskrcnn.json'}",
           "report.figures.segmentation=[hsv]", f"hydra.run.dir={fixture_dir / 'hydra'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| all | 89/90 = 98.9 % [94.0, 99.8] |" in proc.stdout  # Table 1 printed
    md = (out / "REPORT.md").read_text()
    for m in "ABC":
        assert (out / f"figures/trajectories_map{m}.png").stat().st_size > 10_000
        assert f"![map {m}](figures/trajectories_map{m}.png)" in md
    assert (out / "figures/training_full_system.png").is_file()  # plotted from the run's history.json
    assert ("(rows full_system, sac_alone): converged at 4200 frames; frames to 90 % success: A 3000, "
            "B not reached") in md and "figures/segmentation_examples.png" in md
    assert "hsv" in md.split("Fig. 4")[1].split("\n")[0]


def test_frames_to_90_is_computed_from_an_older_history_with_the_runs_maps(tmp_path):
    """A history from before frames_to_90pct_success was recorded: per map, the frames at the end of the first
    episode whose trailing 20-episode success rate reaches 90 %, with the maps of the run's config.yaml."""
    from tr_forest.reporting.figures import frames_to_90

    n = 60  # episodes alternate A, B; A succeeds from its 5th episode on, B never
    index = [i % 2 for i in range(n)]
    success = [bool(m == 0 and i >= 8) for i, m in enumerate(index)]
    history = {"frames": [100 * (i + 1) for i in range(n)], "success": success, "map_index": index}
    (tmp_path / "config.yaml").write_text("env:\n  map: AB\n")
    # A drives episodes 0, 2, 4, ... and fails its first 4; A's window of 20 holds only 2 of those failures
    # (18/20 = 90 %) from A's episode 21 on, which is episode 42, ending at 4300 frames
    assert frames_to_90(history, tmp_path, window=20) == {"A": 4300, "B": None}
    assert frames_to_90({**history, "frames_to_90pct_success": {"A": 1}}, tmp_path, 20) == {"A": 1}
    assert frames_to_90(history, tmp_path / "nowhere", 20) is None


def test_an_extended_row_file_names_both_commands_and_both_code_revisions(fixture_dir):
    """A row file that evaluate.resume extended: the report says which command ran which episodes, and lists the
    code revision of each."""
    path = fixture_dir / "eval" / "gap_follower_A.json"
    doc = json.loads(path.read_text())
    old_env = {**doc["environment"], "git_commit": "0ld0c0de"}
    doc["extends"] = {"episodes": 10, "command": "python recipes/evaluate.py evaluate.episodes=10",
                      "created_utc": "2026-12-15T05:24:34+00:00", "environment": old_env}
    path.write_text(json.dumps(doc))
    md = build_report(load_results(fixture_dir / "eval"), report_config(fixture_dir), fixture_dir / "REPORT.md",
                      "python recipes/report.py")["markdown"]
    n = len(doc["episodes"])
    assert "gap_follower/A (episodes 0-9)" in md.split("python recipes/evaluate.py evaluate.episodes=10\n```\n")[1]
    assert f"gap_follower/A (episodes 10-{n - 1})" in md
    assert "- code 0ld0c0de;" in md and f"- code {doc['environment']['git_commit']};" in md
