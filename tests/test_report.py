"""recipes/report.py on a small fixture of hand-made evaluation files: the tables' numbers, the verdict on each of
the paper's claims, the rows reported missing, and the figures."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from omegaconf import OmegaConf

from tr_forest.evaluation.files import FORMAT, load_results
from tr_forest.reporting import paper as P
from tr_forest.reporting.paper import AGREE, CANNOT_TELL, DISAGREE
from tr_forest.reporting.report import README_BEGIN, README_END, build_report, readme_with_results

ROOT = Path(__file__).resolve().parents[1]
ENVIRONMENT = {"versions": {"python": "3.11.7", "torch": "2.14.1"}, "git_commit": "abc123", "platform": "Linux",
               "cpu_model": "Test CPU", "cpu_cores": 2, "python_executable": "python"}
REWARD = {"w_trail": 1.0, "w_deviation": 0.75, "d_max_m": 1.0}

# (row, map): (successes of 30, segmenter); every failure is one collision with a log, every success takes 25 s
FIXTURE = {
    **{("full_system", m): (k, "maskrcnn") for m, k in {"A": 30, "B": 29, "C": 30}.items()},  # 89/90
    **{("no_sac", m): (15, "maskrcnn") for m in "ABC"},  # 45/90: well below
    **{("no_maskrcnn", m): (28, "hsv") for m in "ABC"},  # 84/90: the intervals overlap
    **{("gap_follower", m): (k, "gt") for m, k in {"A": 20, "B": 30, "C": 10}.items()},
    **{("lidar_grid", m): (k, "gt") for m, k in {"A": 25, "B": 30, "C": 10}.items()},  # the stand-in for [54]
    **{("pp_defaults", m): (27, "maskrcnn") for m in "AB"},  # [53]'s stand-in; no Map C: no "all maps" figure
    **{("sac_alone", m): (25, "maskrcnn") for m in "ABC"},  # the full system's policy at lambda 1
}
SHARE_THE_CHECKPOINT = ("full_system", "sac_alone")
SEGMENTATION = {"A": 0.86, "B": 0.92, "C": 0.94}  # Mask R-CNN's test-split IoU per map in the fixture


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
                         "wall_s": 5.0, "cpu_s": 2.0,
                         "contacts": [] if ok else [{"step": 90, "kind": "log", "shown_m": 2.0}],
                         "failure": "" if ok else "stuck after log"})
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


def segmentation_block(iou: float, per_map: dict) -> dict:
    metrics = lambda x: {"iou": x, "dice": 2 * x / (1 + x), "f1": 2 * x / (1 + x), "pixel_accuracy": 0.96}
    return {"overall": metrics(iou), "per_map": {m: metrics(v) for m, v in per_map.items()}}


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
    (tmp_path / "iou/maskrcnn.json").write_text(json.dumps({"test_split": segmentation_block(0.9134, SEGMENTATION)}))
    (tmp_path / "iou/hsv.json").write_text(json.dumps({"test": segmentation_block(0.6959, {"A": 0.61, "B": 0.7,
                                                                                          "C": 0.79})}))
    return tmp_path


def report_config(tmp_path) -> dict:
    cfg = OmegaConf.to_container(OmegaConf.load(ROOT / "configs/report.yaml").report)
    cfg["segmentation_metrics"]["maskrcnn"]["file"] = str(tmp_path / "iou/maskrcnn.json")
    cfg["segmentation_metrics"]["hsv"]["file"] = str(tmp_path / "iou/hsv.json")
    return cfg


def lines_of(table: str) -> dict:
    """Table rows by their first cell."""
    return {cells[0]: cells for cells in ([c.strip() for c in line.strip("|").split("|")]
                                          for line in table.splitlines()[2:])}


def report_of(fixture_dir, results=None, **cfg_changes) -> dict:
    cfg = {**report_config(fixture_dir), **cfg_changes}
    return build_report(results or load_results(fixture_dir / "eval"), cfg, fixture_dir / "REPORT.md",
                        "python recipes/report.py", reward=REWARD)


def test_interval_verdicts():
    e = lambda k, n=30: P.Estimate("success", [{"success": i < k} for i in range(n)])
    assert P.better(e(28), e(15)) == AGREE and P.better(e(15), e(28)) == DISAGREE
    assert P.better(e(25), e(22)) == CANNOT_TELL and P.better(None, e(22)) == CANNOT_TELL
    assert P.matches(e(26), 0.867)[0] == AGREE and P.matches(e(30), 0.867) == (DISAGREE, "ours is higher")
    # a mean: Student t over the episodes, cut at 0; lower is better for collisions
    one = P.Estimate("collisions_per_episode", [{"collisions": int(i == 0)} for i in range(30)])
    assert one.text == "0.03 [0.00, 0.10]"  # 1/30 +- t(0.975, 29) * 0.1826 / sqrt(30) = 0.068
    none = P.Estimate("collisions_per_episode", [{"collisions": 0}] * 30)
    assert P.better(none, P.Estimate("collisions_per_episode", [{"collisions": 1}] * 30)) == AGREE
    assert P.matches(one, 0.3) == (DISAGREE, "ours is lower") and P.matches(one, 0.08)[0] == AGREE


def test_rates_no_number_of_episodes_gives():
    assert P.possible_rate(0.867, 30) and P.possible_rate(0.711, 90) and P.possible_rate(0.9, 30)
    assert not P.possible_rate(0.634, 90) and not P.possible_rate(0.745, 90) and not P.possible_rate(0.883, 30)


def test_tables_of_the_fixture(fixture_dir):
    report = report_of(fixture_dir)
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
    assert t2["without SAC"][3:7] == ["15/30 = 50.0 % [33.2, 66.8]"] * 3 + ["45/90 = 50.0 % [39.9, 60.1]"]
    assert t2["without Pure Pursuit"][1:] == ["missing"] * (len(t2["without Pure Pursuit"]) - 1)
    t3 = lines_of(report["table3"])
    assert t3["gap follower (LiDAR)"][1:] == ["20/30 = 66.7 % [48.8, 80.8]", "30/30 = 100.0 % [88.6, 100.0]",
                                              "10/30 = 33.3 % [19.2, 51.2]", "60/90 = 66.7 % [56.4, 75.5]"]
    assert t3["Pure Pursuit + LiDAR avoidance"][3:] == ["missing", "missing"]  # no Map C, so no overall rate
    assert t3["image steering (CNN)"][1:] == ["missing"] * 4 and t3["oracle"][1:] == ["missing"] * 4
    t4 = lines_of(report["table4"])
    assert t4["gap follower (LiDAR)"][1:3] == ["gt", "60/90 = 66.7 % [56.4, 75.5]"]
    seg = report["segmentation"]
    assert "| maskrcnn | A | 0.860 | 0.925 | 0.925 | 0.960 |" in seg and "| hsv | all | 0.696 |" in seg
    fails = report["failures"]
    assert "| full system | B | 29/30 | 0.03 | 1 stuck after log | 1 log (100%) |" in fails
    assert "| without SAC | A | 15/30 | 0.50 | 15 stuck after log | 15 log (100%) |" in fails
    md = report["markdown"]
    assert "Every row ran on code `abc123`." in md
    assert "**without Pure Pursuit** (`no_pure_pursuit`): missing (not evaluated)" in md
    assert "python recipes/evaluate.py evaluate.rows=[full_system]" in md and "Test CPU, 2 cores" in md
    assert "worlds 400000..400029" in md
    assert ("Map B, full system beats Pure Pursuit + LiDAR avoidance outside the intervals (29/30 = 96.7 % "
            "[83.3, 99.4] vs 27/30 = 90.0 % [74.4, 96.5]): not met (cannot tell).") in md
    assert "Map B, full system beats without SAC outside the intervals" in md and "): met (agree)." in md
    assert "## Our targets (ours, not the paper's)" in md
    sac_alone = next(line for line in md.splitlines() if line.startswith("- **SAC alone**"))
    assert "the same trained policy as full_system (reused, not retrained)" in sac_alone


def test_every_claim_of_the_paper_has_its_number_ours_and_a_verdict(fixture_dir):
    report = report_of(fixture_dir)
    claims = {c["claim"]: c for c in report["verdicts"]}
    cfg = report_config(fixture_dir)
    paper = cfg["paper"]
    # every number of the paper's tables has its line: Table 1 (4 maps x 5), Table 2 (4 rows x 3 + 4 orderings),
    # segmentation (4), Table 3 (7 methods x 3 + 3 bests), Table 4 (7 x 4 + 5), modalities (3), training (1)
    assert len(claims) == len(report["verdicts"]) == 20 + 16 + 4 + 24 + 33 + 3 + 1
    for c in claims.values():
        assert c["paper"] and c["ours"] and c["verdict"] in (AGREE, DISAGREE, CANNOT_TELL)
    for m, metrics in paper["table1"].items():
        where = "all maps" if m == "all" else f"map {m}"
        for metric in metrics:
            assert f"full system, {where}: {P.METRICS[metric][0]}" in claims
    for ref in paper["table3"]:
        name = "ours (full system)" if ref == "ours" else f"[{ref}]"
        row = cfg["labels"][cfg["methods"][ref]["row"]]
        for m in "ABC":
            assert f"{name} ({row}), map {m}: success" in claims
        for metric in P.TABLE4_METRICS:
            assert f"{name} ({row}): {P.METRICS[metric][0]}, all maps" in claims

    def verdict(claim):
        return claims[claim]["verdict"], claims[claim]["text"]

    assert verdict("full system, all maps: success") == (DISAGREE, "disagree (ours is higher)")  # [94.0, 99.8]
    assert claims["full system, map B: collisions / episode"]["ours"] == "0.03 [0.00, 0.10]"
    assert verdict("full system, map B: collisions / episode")[0] == DISAGREE  # the paper's 0.3 lies above
    assert verdict("full system, map A: time to goal") == (DISAGREE, "disagree (ours is higher)")  # 25.0 s
    assert verdict("without SAC: success, all maps") == (DISAGREE, "disagree (ours is lower)")  # 45/90
    assert verdict("full system beats without SAC (success, all maps)")[0] == AGREE
    assert verdict("full system beats without Mask R-CNN (success, all maps)")[0] == CANNOT_TELL  # 84/90 overlaps
    assert claims["without Pure Pursuit: success, all maps"]["ours"] == "missing"
    assert verdict("full system beats every ablation")[0] == CANNOT_TELL
    assert verdict("without Mask R-CNN: trail IoU (hsv)") == (DISAGREE, "disagree (ours is higher)")  # vs 0.48
    assert claims["Mask R-CNN (maskrcnn): IoU"]["ours"] == "0.913 [0.860, 0.940]"
    assert verdict("Mask R-CNN (maskrcnn): IoU")[0] == AGREE  # 0.872 lies within our maps' spread
    lidar = claims["[54] (LiDAR grid planner), map B: success"]
    assert lidar["verdict"] == DISAGREE and lidar["differs"].startswith("a stand-in, not the original method")
    assert verdict("[54] (LiDAR grid planner), map A: success")[0] == AGREE  # 83.3 % in [66.4, 92.7]
    assert verdict("[21] (image steering (CNN)), map A: success") == (CANNOT_TELL, "cannot tell (not evaluated)")
    assert verdict("[53] is best on success, map B")[0] == CANNOT_TELL
    assert verdict("map C: ours (full system) beats [54] (vision wins where trails fork)")[0] == AGREE
    assert verdict("map B: [53] beats ours (full system) (LiDAR excels on rugged ground)")[0] == CANNOT_TELL
    assert verdict("ours (full system) is best on all four metrics")[0] == CANNOT_TELL  # most rows missing
    training = claims["the reward plateaus (converges) after about 120,000 steps"]
    assert training["verdict"] == DISAGREE and training["ours"].startswith("4200")  # beyond the 30k tolerance
    assert training["differs"] == "trained 6000 SAC decisions (the paper: about 150000)"
    md = report["markdown"]
    assert "### Table 1" in md and "### Table 4" in md and "| where our setup differs |" in md


def test_a_disagreeing_ablation_makes_the_every_ablation_claim_disagree(fixture_dir):
    results = load_results(fixture_dir / "eval")
    for m in "ABC":
        results[("no_pure_pursuit", m)] = row_file("no_pure_pursuit", m, 30, "maskrcnn")
        results[("full_system", m)] = row_file("full_system", m, 20, "maskrcnn")
    claims = {c["claim"]: c["verdict"] for c in report_of(fixture_dir, results)["verdicts"]}
    assert claims["full system beats without Pure Pursuit (success, all maps)"] == DISAGREE
    assert claims["full system beats every ablation"] == DISAGREE
    assert claims["full system, all maps: success"] == DISAGREE  # 60/90 [56.4, 75.5]: lower


def test_the_paper_contradicting_itself(fixture_dir):
    md = report_of(fixture_dir)["markdown"]
    section = md.split("## Where the paper contradicts itself")[1].split("## ")[0]
    assert "Table 2 no_maskrcnn 63.4 % of 90" in section and "Table 3 [53] map B 88.3 % of 30" in section
    assert "Table 1 map A" not in section  # 90.0 % of 30 is 27 episodes
    assert "implies a Dice coefficient of 0.932" in section and "F1 0.891 beside DSC 0.889" in section
    assert "has 106 steps" in section and "at least 0.93 per step" in section


def test_row_files_of_several_code_revisions_are_refused(fixture_dir):
    path = fixture_dir / "eval" / "no_sac_B.json"
    doc = json.loads(path.read_text())
    doc["environment"] = {**doc["environment"], "git_commit": "0ld0c0de"}
    path.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=r"2 code revisions .*0ld0c0de: no_sac_B.json"):
        report_of(fixture_dir)
    md = report_of(fixture_dir, require_one_commit=False)["markdown"]
    assert "The rows ran on several code revisions" in md and "- code 0ld0c0de;" in md


def test_the_readme_results_block_is_rewritten_and_the_committed_one_matches_the_report(fixture_dir):
    table = report_of(fixture_dir)["results"]
    assert lines_of(table)["full system"][1:] == ["30/30", "29/30", "30/30", "99 % [94, 100]", "0.00 / 0.03 / 0.00"]
    readme = f"# x\n\n{README_BEGIN}\nold\n{README_END}\n\nmore\n"
    assert readme_with_results(readme, table) == f"# x\n\n{README_BEGIN}\n{table}\n{README_END}\n\nmore\n"
    with pytest.raises(ValueError, match="no results block"):
        readme_with_results("# x\n", table)
    committed = (ROOT / "README.md").read_text()
    block = committed.split(README_BEGIN)[1].split(README_END)[0]
    assert block.strip() in (ROOT / "results/REPORT.md").read_text()  # written by the report, not by hand


def test_report_recipe_writes_the_report_and_its_figures(fixture_dir):
    out = fixture_dir / "results"
    readme = fixture_dir / "README.md"
    readme.write_text(f"# x\n{README_BEGIN}\n{README_END}\n")
    cmd = [sys.executable, str(ROOT / "recipes/report.py"), f"report.eval_dir={fixture_dir / 'eval'}",
           f"report.out={out / 'REPORT.md'}", f"report.figures_dir={out / 'figures'}", "report.print=[table1,claims]",
           f"report.segmentation_metrics.maskrcnn.file={fixture_dir / 'iou/maskrcnn.json'}",
           f"report.segmentation_metrics.hsv.file={fixture_dir / 'iou/hsv.json'}", f"report.readme={readme}",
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
    assert "| full system | 30/30 | 29/30 | 30/30 |" in readme.read_text()
    # row files of two code revisions: refused with the reason on stderr, exit status 2
    path = fixture_dir / "eval" / "no_sac_B.json"
    path.write_text(path.read_text().replace('"abc123"', '"0ld0c0de"'))
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 2 and "2 code revisions" in proc.stderr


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
    md = report_of(fixture_dir, require_one_commit=False)["markdown"]
    n = len(doc["episodes"])
    assert "gap_follower/A (episodes 0-9)" in md.split("python recipes/evaluate.py evaluate.episodes=10\n```\n")[1]
    assert f"gap_follower/A (episodes 10-{n - 1})" in md
    assert "- code 0ld0c0de;" in md and f"- code {doc['environment']['git_commit']};" in md


SEED_ROWS = {"full_system_seed0": {"A": 29, "B": 28, "C": 30},  # 87/90
             "full_system_seed1": {"A": 27, "B": 26, "C": 28},  # 81/90 = 90.0 %: the worst, at the target
             "full_system_seed2": {"A": 30, "B": 29, "C": 27}}  # 86/90
SEEDS_BLOCK = {"full_system": list(SEED_ROWS)}


def with_seed_rows(fixture_dir, rows=SEED_ROWS):
    for row, maps in rows.items():
        for m, k in maps.items():
            (fixture_dir / "eval" / f"{row}_{m}.json").write_text(json.dumps(row_file(row, m, k, "maskrcnn")))
    return fixture_dir


def seeds_lines(section: str) -> dict:
    return lines_of("\n".join(line for line in section.splitlines() if line.startswith("|")))


def test_no_seeds_block_no_training_seeds_section(fixture_dir):
    assert report_config(fixture_dir)["seeds"] == {}  # the default
    report = report_of(with_seed_rows(fixture_dir))
    assert report["seeds"] == "" and "Training seeds" not in report["markdown"]


def test_training_seeds_section(fixture_dir):
    report = report_of(with_seed_rows(fixture_dir), seeds=SEEDS_BLOCK)
    section = report["seeds"]
    assert section.startswith("### full system (`full_system`): 3 training seeds")
    t = seeds_lines(section)
    assert t["`full_system_seed0`"][1:] == ["29/30 = 96.7 %", "28/30 = 93.3 %", "30/30 = 100.0 %", "87/90 = 96.7 %",
                                            "0.03"]  # every failure of the fixture is one collision
    assert t["`full_system_seed1`"][4:] == ["81/90 = 90.0 %", "0.10"]
    # A: 29, 27, 30 of 30: mean 95.6 %, sample std sqrt(7/3) / 30 = 5.1 %; pooled: 87, 81, 86 of 90: mean
    # 94.1 %, std sqrt(31/3) / 90 = 3.6 %; collisions 3, 9, 4 of 90: 0.06 ± 0.04
    assert t["mean ± std (3 seeds)"][1:] == ["95.6 ± 5.1 %", "92.2 ± 5.1 %", "94.4 ± 5.1 %", "94.1 ± 3.6 %",
                                             "0.06 ± 0.04"]
    # IQM: 26 27 | 27 28 28 29 29 | 30 30 of 30 = 94.0 %
    assert ("- Interquartile mean of the per-map success rates over seeds × maps (Agarwal et al. 2021): 94.0 % "
            "[95 % interval 90.7, 98.0] (stratified bootstrap: the seeds resampled within each map, 2000 resamples, "
            "seed 0, percentile interval).") in section
    assert ("- Worst seed, success pooled over maps A, B, C: `full_system_seed1` 81/90 = 90.0 %, against our "
            "target (ours, not the paper's) of at least 90 %: met.") in section
    assert "Missing" not in section
    md = report["markdown"]
    assert "## Training seeds" in md and section in md
    assert md.index("\n## Table 1:") < md.index("\n## Training seeds") < md.index("\n## Table 2:")
    assert "full_system_seed2/C" in md  # its command is listed with the others


def test_training_seeds_target_and_bootstrap_come_from_the_config(fixture_dir):
    cfg = report_config(fixture_dir)
    strict = report_of(with_seed_rows(fixture_dir), seeds=SEEDS_BLOCK,
                       targets={**cfg["targets"], "worst_seed_success": 0.95})["seeds"]
    assert "of at least 95 %: not met." in strict
    again = report_of(fixture_dir, seeds=SEEDS_BLOCK, seed_bootstrap={"reps": 2000, "seed": 0})["seeds"]
    assert again == report_of(fixture_dir, seeds=SEEDS_BLOCK)["seeds"]  # the default: 2000 resamples, seed 0
    assert "2000 resamples, seed 0" in again
    other = report_of(fixture_dir, seeds=SEEDS_BLOCK, seed_bootstrap={"reps": 300, "seed": 4})["seeds"]
    assert "300 resamples, seed 4" in other


def test_training_seeds_with_missing_row_files(fixture_dir):
    with_seed_rows(fixture_dir)
    (fixture_dir / "eval" / "full_system_seed2_C.json").unlink()
    section = report_of(fixture_dir, seeds=SEEDS_BLOCK)["seeds"]
    t = seeds_lines(section)
    assert t["`full_system_seed2`"][1:] == ["30/30 = 100.0 %", "29/30 = 96.7 %", "missing", "missing", "missing"]
    assert ("- Missing row files: full_system_seed2_C.json; the figures below are over the 2 seeds with every "
            "map.") in section
    assert t["mean ± std (2 seeds)"][1] == "93.3 ± 4.7 %"  # 29, 27 of 30: sample std sqrt(2) / 30
    assert "against our target (ours, not the paper's) of at least 90 %: cannot tell (1 of 3 seeds not evaluated " \
           "on every map)." in section  # the evaluated seeds meet it; the third could fall below
    one = report_of(fixture_dir, seeds={"full_system": ["full_system_seed0", "nowhere"]})["seeds"]
    assert "- One seed: no spread across seeds (std not reported)." in one
    assert seeds_lines(one)["mean ± std (1 seed)"][1] == "96.7 ± – %"
    none = report_of(fixture_dir, seeds={"full_system": ["nowhere"]})["seeds"]
    assert seeds_lines(none)["`nowhere`"][1:] == ["missing"] * 5
    assert "- Missing row files: nowhere_A.json, nowhere_B.json, nowhere_C.json. No seed has a row file on every " \
           "map: no figures across seeds." in none


def test_a_seed_row_of_another_code_revision_is_refused(fixture_dir):
    with_seed_rows(fixture_dir)
    path = fixture_dir / "eval" / "full_system_seed1_B.json"
    path.write_text(path.read_text().replace('"abc123"', '"0ld0c0de"'))
    with pytest.raises(ValueError, match=r"2 code revisions .*0ld0c0de: full_system_seed1_B.json"):
        report_of(fixture_dir, seeds=SEEDS_BLOCK)
    assert "## Training seeds" in report_of(fixture_dir, seeds=SEEDS_BLOCK, require_one_commit=False)["markdown"]


@pytest.mark.parametrize(("change", "match"), [
    ({"seeds": ["full_system_seed0"]}, r"report.seeds must be a mapping"),
    ({"seeds": {"full_system": []}}, r"report.seeds.full_system must be a non-empty list of distinct row names"),
    ({"seeds": {"full_system": ["a", "a"]}}, r"report.seeds.full_system must be a non-empty list"),
    ({"seeds": {"full_system": "full_system_seed0"}}, r"report.seeds.full_system must be a non-empty list"),
    ({"seeds": SEEDS_BLOCK, "seed_bootstrap": {"reps": 0, "seed": 0}},
     r"report.seed_bootstrap.reps must be an int >= 1, got 0"),
    ({"seeds": SEEDS_BLOCK, "seed_bootstrap": {"reps": 10, "seed": -1}},
     r"report.seed_bootstrap.seed must be an int >= 0, got -1"),
])
def test_a_bad_seeds_block_is_refused(fixture_dir, change, match):
    with pytest.raises(ValueError, match=match):
        report_of(with_seed_rows(fixture_dir), **change)


def test_bad_worst_seed_target_is_refused(fixture_dir):
    targets = {**report_config(fixture_dir)["targets"], "worst_seed_success": 90}
    with pytest.raises(ValueError, match=r"report.targets.worst_seed_success must be a finite number in \[0.0, 1.0\]"):
        report_of(with_seed_rows(fixture_dir), seeds=SEEDS_BLOCK, targets=targets)


def test_the_seeds_block_can_be_set_on_the_command_line():
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base=None):
        cfg = compose("report", overrides=["+report.seeds.full_system=[full_system_seed0,full_system_seed1]"])
    assert OmegaConf.to_container(cfg.report.seeds) == {"full_system": ["full_system_seed0", "full_system_seed1"]}


def test_report_recipe_refuses_a_bad_seeds_block_before_drawing(fixture_dir):
    cmd = [sys.executable, str(ROOT / "recipes/report.py"), f"report.eval_dir={fixture_dir / 'eval'}",
           f"report.out={fixture_dir / 'REPORT.md'}", f"report.figures_dir={fixture_dir / 'figures'}",
           "+report.seeds.full_system=[]", f"hydra.run.dir={fixture_dir / 'hydra'}"]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, check=False)
    assert proc.returncode == 2, proc.stderr[-3000:]
    assert "report.seeds.full_system must be a non-empty list of distinct row names" in proc.stderr
    assert not (fixture_dir / "REPORT.md").exists()


def test_a_paragraph_per_paper_method_with_its_reference_original_stand_in_and_success(fixture_dir):
    md = report_of(fixture_dir)["markdown"]
    section = md.split("## The paper's methods and our stand-ins", 1)[1].split("\n## ", 1)[0]
    paragraphs = [p for p in section.strip().split("\n\n") if p]
    assert len(paragraphs) == 7  # [21], [24], [25], [46], [53], [54] and ours
    by_ref = {p.split("**")[1]: p for p in paragraphs}
    assert set(by_ref) == {"[21]", "[24]", "[25]", "[46]", "[53]", "[54]", "Ours"}
    lidar = by_ref["[54]"]
    assert "ForestTrav" in lidar and "Our row `lidar_grid` (LiDAR grid planner): hand-made lidar_grid." in lidar
    assert "How it differs: an occupancy grid" in lidar
    assert ("Success: map A 25/30 = 83.3 % [66.4, 92.7], map B 30/30 = 100.0 % [88.6, 100.0], "
            "map C 10/30 = 33.3 % [19.2, 51.2].") in lidar
    assert "Giusti et al." in by_ref["[21]"] and "Success: missing (not evaluated)." in by_ref["[21]"]
    assert "How it differs" not in by_ref["Ours"]  # the full system is the paper's method, not a stand-in
