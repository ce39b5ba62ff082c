"""recipes/evaluate.py and its parts (tr_forest.evaluation: episodes, runs, rows): the metrics on hand-made
episodes, the seeding of every episode, the cheap rows on every map through the recipe, one worker against two,
resuming a row file, and the errors for missing files."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule

from tr_forest.evaluation.episodes import EpisodeRecord, records_to_json, run_episode, summarize
from tr_forest.evaluation.nav_metrics import wilson_interval
from tr_forest.evaluation.rows import (
    check_targets,
    command_line_overrides,
    differing_keys,
    resolve_path,
    row_config,
    validate_evaluate_config,
)
from tr_forest.evaluation.runs import episode_seed, make_tasks

ROOT = Path(__file__).resolve().parents[1]
STAND_IN = ROOT / "artifacts/sac_mapA_gt_prior_confidence"  # a committed run with actor.pt and config.yaml
CHEAP_ROWS = ["pure_pursuit", "oracle", "no_sac"]


def record(success=True, steps=200, collisions=0, lateral=0.1, route=20.0, path=20.0, reward=10.0, status=None):
    return EpisodeRecord(map_seed=400000, status=status or ("goal" if success else "time_limit"), steps=steps,
                         duration_s=steps / 10, collisions=collisions, reward=reward, mean_abs_lateral_m=lateral,
                         success=success, route_length_m=route, path_length_m=path, trajectory=np.zeros((steps, 2)))


def test_summary_of_hand_made_episodes():
    records = [record(True, 200, 0, 0.10, path=19.3),  # short of the route (goal radius): SPL 1
               record(True, 300, 0, 0.20, path=25.0),  # a 25 m detour of a 20 m route: SPL 0.8
               record(False, 100, 2, 0.40, path=8.0, status="stuck"),  # two collisions, then stuck
               record(False, 600, 1, 0.30, path=30.0, status="goal")]  # at the goal with a collision: no success
    s = summarize(records, v_ref_mps=2.4)
    assert s["episodes"] == 4 and s["successes"] == 2 and s["success_rate"] == 0.5
    assert s["success_interval"] == pytest.approx(list(wilson_interval(2, 4)))
    assert s["time_to_goal_s"] == pytest.approx(25.0)  # successes only: (20 + 30) / 2
    assert s["time_to_goal_std_s"] == pytest.approx(5.0)
    # pooled over steps: (0.1 * 200 + 0.2 * 300 + 0.4 * 100 + 0.3 * 600) / 1200
    assert s["lateral_deviation_m"] == pytest.approx(0.25)
    assert s["lateral_deviation_std_m"] == pytest.approx(np.std([0.1, 0.2, 0.4, 0.3]))
    assert s["collisions_per_episode"] == pytest.approx(0.75)
    assert s["spl"] == pytest.approx((1.0 + 0.8) / 4)
    # t_ref = 20 / 2.4 = 8.33 s: 20 s lies in [2 t_ref, 8 t_ref] -> 8.33 / 20; 30 s -> 8.33 / 30
    assert s["time_score"] == pytest.approx((20 / 2.4 / 20 + 20 / 2.4 / 30) / 4)
    assert s["status_counts"] == {"goal": 3, "stuck": 1}
    assert "time_score" not in summarize(records)  # no reference speed, no time score


def test_no_success_has_no_time_to_goal_and_records_round_trip_through_json():
    records = [record(False, 50, 1, 0.5, path=3.0)]
    s = summarize(records, v_ref_mps=2.4)
    assert math.isnan(s["time_to_goal_s"]) and s["spl"] == 0.0 and s["time_score"] == 0.0
    rec = record(True, 3, path=19.0)
    rec.trajectory = np.array([[0.0, 0.0], [0.5, 0.0004], [1.0, 0.0]])
    d = records_to_json([rec], v_ref_mps=2.4, trajectories=True)[0]
    assert d["trajectory_xy"] == [[0.0, 0.0], [0.5, 0.0], [1.0, 0.0]]  # mm rounded
    back = EpisodeRecord.from_json(json.loads(json.dumps(d)))
    assert back.success and back.spl == 1.0 and back.trajectory.shape == (3, 2)
    with pytest.raises(ValueError, match="at least one episode"):
        summarize([])


def test_run_episode_measures_the_route_and_the_path_from_the_start():
    from tr_forest.training.factories import make_env

    env = make_env({"map": "A", "map_seeds": [400000], "max_episode_s": 1.0, "start_noise": False},
                   {"segmenter": "gt"})
    env.set_seed(0)
    straight = TensorDictModule(lambda goal: torch.tensor([0.6, 0.0]), in_keys=["goal_rel"], out_keys=["action"])
    rec, td = run_episode(env, straight)
    world = env.base_env.world
    env.close()
    assert rec.route_length_m == pytest.approx(world.goal_s - world.start_s) and 19.0 < rec.route_length_m < 21.0
    xy = np.concatenate([td["privileged", "pose"][:1, :2].numpy(), rec.trajectory])
    assert rec.path_length_m == pytest.approx(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())
    assert 0.3 < rec.path_length_m < 0.7  # ~0.6 m/s for 1 s from a standstill
    assert rec.trajectory.shape == (rec.steps, 2) and rec.status == "time_limit" and not rec.success


def test_episode_seeds_depend_on_map_episode_and_seed_only():
    assert episode_seed(0, "A", 0) == episode_seed(0, "A", 0)
    seeds = {episode_seed(s, m, i) for s in (0, 1) for m in "ABC" for i in range(5)}
    assert len(seeds) == 30  # all different
    tasks = make_tasks(["x", "y"], ["A", "C"], 3, 400000, seed=0)
    assert [(t.row, t.map, t.episode) for t in tasks[:4]] == [("x", "A", 0), ("x", "A", 1), ("x", "A", 2),
                                                               ("x", "C", 0)]
    by_row = {row: [(t.map, t.world_seed, t.seed) for t in tasks if t.row == row] for row in ("x", "y")}
    assert by_row["x"] == by_row["y"]  # every row: the same worlds and the same starts
    assert [t.world_seed for t in tasks if t.row == "x" and t.map == "C"] == [400000, 400001, 400002]


def evaluate(tmp_path, name, check=True, **overrides):
    """The recipe on short ground-truth episodes with the stand-in full system; ``overrides`` as key=value (None:
    leave the key out)."""
    args = {"perception.segmenter": "gt", "env.max_episode_s": 1.5, "evaluate.full_system_dir": STAND_IN,
            "evaluate.out_dir": tmp_path / name, "hydra.run.dir": tmp_path / f"hydra_{name}", **overrides}
    cmd = [sys.executable, str(ROOT / "recipes/evaluate.py"), *(f"{k}={v}" for k, v in args.items() if v is not None)]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=900, check=False)
    if check:
        assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    """The cheap rows, one short episode on every map each, in one process."""
    tmp = tmp_path_factory.mktemp("eval")
    evaluate(tmp, "w1", **{"evaluate.rows": f"[{','.join(CHEAP_ROWS)}]", "evaluate.maps": "[A,B,C]",
                           "evaluate.episodes": 1, "evaluate.workers": 1})
    return tmp


def test_cheap_rows_on_every_map_through_the_recipe(one_worker):
    out = one_worker / "w1"
    docs = {(r, m): json.loads((out / f"{r}_{m}.json").read_text()) for r in CHEAP_ROWS for m in "ABC"}
    for m in "ABC":
        seeds = {(tuple(docs[(r, m)]["world_seeds"]), tuple(docs[(r, m)]["episode_seeds"])) for r in CHEAP_ROWS}
        assert seeds == {((400000,), (episode_seed(0, m, 0),))}
    for doc in docs.values():
        assert doc["summary"]["episodes"] == 1 and len(doc["episodes"]) == 1
        for ep in doc["episodes"]:
            assert len(ep["trajectory_xy"]) == ep["steps"] == 15 and ep["status"] == "time_limit"
            assert 0.3 < ep["path_length_m"] < 2.0 and ep["wall_s"] > 0 and ep["cpu_s"] > 0
        assert doc["config"]["perception"]["segmenter"] == "gt"  # the command line beats the rows' maskrcnn
        assert doc["environment"]["versions"]["torchrl"] and doc["environment"]["cpu_cores"] >= 1
        assert doc["command"].startswith("python recipes/evaluate.py")
    pp, rule, oracle = docs[("pure_pursuit", "A")], docs[("no_sac", "A")], docs[("oracle", "A")]
    # the rows derived from the full system take its policy blocks, then their own overrides
    assert pp["config"]["network"]["controller_prior"] is True and pp["config_from"].endswith("config.yaml")
    assert pp["config"]["blend"]["mode"] == "static" and pp["config"]["blend"]["lambda_static"] == 0.0
    assert rule["config"]["policy"]["name"] == "rule_based" and rule["config"]["blend"]["mode"] == "confidence"
    assert oracle["config"]["policy"]["name"] == "oracle" and oracle["checkpoint"] is None
    with open(out / "summary.csv") as f:
        lines = {(line["row"], line["map"]): line for line in csv.DictReader(f)}
    assert set(lines) == {(r, m) for r in CHEAP_ROWS for m in ["A", "B", "C", "all"]}
    for (r, m), doc in docs.items():
        assert float(lines[(r, m)]["reward_per_episode"]) == pytest.approx(doc["summary"]["reward_per_episode"])
    pooled = sum(e["reward"] for m in "ABC" for e in docs[("oracle", m)]["episodes"]) / 3
    assert float(lines[("oracle", "all")]["reward_per_episode"]) == pytest.approx(pooled)
    assert int(lines[("oracle", "all")]["episodes"]) == 3


def strip_timing(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in ("wall_s", "cpu_s")}


def test_one_and_two_workers_give_identical_episodes(one_worker):
    """In one process episode 1 runs in the env that ran episode 0; over two workers each may start fresh: the
    records are the same, and the same as the recipe's (its subprocess, its own builds)."""
    from tr_forest.evaluation.runs import iter_results
    from tr_forest.training.factories import compose_config

    cli = ["perception.segmenter=gt", "env.max_episode_s=1.5", f"evaluate.full_system_dir={STAND_IN}"]
    spec = row_config(compose_config("evaluate", cli), "pure_pursuit", cli[:2])
    rows = {"pure_pursuit": {"config": spec["config"], "checkpoint": spec["checkpoint"]}}
    tasks = make_tasks(["pure_pursuit"], ["A"], 2, 400000, seed=0)
    one, two = ([strip_timing(d) for d in records_to_json([r.record for r in iter_results(tasks, rows, workers=w)],
                                                          trajectories=True)] for w in (1, 2))
    assert one == two
    assert one[0]["path_length_m"] != one[1]["path_length_m"]  # two different episodes
    doc = json.loads((one_worker / "w1" / "pure_pursuit_A.json").read_text())
    from_recipe = doc["episodes"][0]
    assert {k: from_recipe[k] for k in one[0]} == one[0]
    # given as an absolute path, the training config is recorded as a user types it from the repository root
    assert doc["config_from"] == "artifacts/sac_mapA_gt_prior_confidence/config.yaml"


def test_existing_results_are_refused_and_a_missing_checkpoint_names_its_row(one_worker, tmp_path):
    from tr_forest.training.factories import compose_config

    with pytest.raises(FileExistsError, match=r"oracle_B.json.*evaluate.overwrite=true"):
        check_targets(one_worker / "w1", ["pure_pursuit", "oracle"], ["B"], overwrite=False)
    assert len(check_targets(one_worker / "w1", ["oracle"], ["A", "B"], overwrite=True)) == 2
    cfg = compose_config("evaluate", [f"evaluate.full_system_dir={tmp_path}"])
    validate_evaluate_config(cfg)
    assert row_config(cfg, "oracle", [])["checkpoint"] is None
    for row, missing in [("sac_alone", "checkpoint"), ("full_system", "checkpoint"), ("no_sac", "config_from"),
                         ("pure_pursuit", "config_from")]:
        with pytest.raises(FileNotFoundError, match=f"row {row}: {missing} {tmp_path}/.* does not exist"):
            row_config(cfg, row, [])
    (tmp_path / "actor.pt").write_bytes(b"")  # weights without the run's config.yaml beside them
    with pytest.raises(FileNotFoundError, match=f"row sac_alone: config_from {tmp_path / 'config.yaml'}"):
        row_config(cfg, "sac_alone", [])
    for key, value, match in [("evaluate.rows", ["nope"], "unknown row 'nope'"),
                              ("evaluate.maps", ["A", "A"], "distinct map names"),
                              ("evaluate.world_seed_first", 5, "evaluate.world_seed_first"),
                              ("evaluate.workers", 0, "evaluate.workers")]:
        bad = compose_config("evaluate", [f"{key}={value}".replace("'", "")])
        with pytest.raises(ValueError, match=match):
            validate_evaluate_config(bad)


def test_row_paths_resume_keys_and_command_line_overrides(tmp_path):
    assert resolve_path("runs/a/actor.pt", tmp_path) == tmp_path / "runs/a/actor.pt"
    assert resolve_path(tmp_path / "x.pt", "/elsewhere") == tmp_path / "x.pt"  # absolute: as given
    assert resolve_path("x.pt") == Path.cwd() / "x.pt"
    a = {"env": {"map": "A", "max_episode_s": 1.5}, "seed": 0, "blend": {"mode": "static"}}
    b = {"env": {"map": "A", "max_episode_s": 2.0}, "seed": 0, "extra": 1}
    assert differing_keys(a, b, "config") == ["config.blend", "config.env.max_episode_s", "config.extra"]
    assert differing_keys(a, a, "config") == []
    task = ["perception.segmenter=gt", "+env.map_overrides={goal_distance_m:8.0}", "~logger", "evaluate.episodes=3",
            "row_specs.oracle.doc=x", "seed=1"]
    assert command_line_overrides(task) == ["perception.segmenter=gt", "seed=1"]


def test_resume_extends_a_row_file_to_the_records_of_one_longer_run(one_worker, tmp_path):
    """A 1-episode file extended to 2 with evaluate.resume=true holds what a 2-episode run writes; a file made with
    another config is refused, naming it and what differs."""
    import shutil

    (tmp_path / "resumed").mkdir()
    shutil.copy(one_worker / "w1" / "oracle_A.json", tmp_path / "resumed" / "oracle_A.json")
    one = dict(**{"evaluate.rows": "[oracle]", "evaluate.maps": "[A]", "evaluate.episodes": 2,
                  "evaluate.workers": 1})
    proc = evaluate(tmp_path, "resumed", **one, **{"evaluate.resume": "true"})
    assert "1 episodes to run (1 kept from earlier row files)" in proc.stdout
    evaluate(tmp_path, "fresh", **one)
    resumed, fresh = (json.loads((tmp_path / d / "oracle_A.json").read_text()) for d in ("resumed", "fresh"))
    first = json.loads((one_worker / "w1" / "oracle_A.json").read_text())
    assert [strip_timing(e) for e in resumed["episodes"]] == [strip_timing(e) for e in fresh["episodes"]]
    assert resumed["episodes"][0] == first["episodes"][0]  # kept as it was, timings included
    assert resumed["episode_seeds"] == fresh["episode_seeds"] and len(set(fresh["episode_seeds"])) == 2
    for key in ("success_rate", "reward_per_episode", "lateral_deviation_m", "spl", "success_interval"):
        assert resumed["summary"][key] == pytest.approx(fresh["summary"][key]), key
    assert resumed["extends"]["episodes"] == 1 and resumed["extends"]["command"] == first["command"]
    proc = evaluate(tmp_path, "resumed", check=False, **{**one, "evaluate.resume": "true", "env.max_episode_s": 2.0,
                                                         "evaluate.episodes": 3})
    assert proc.returncode != 0 and "oracle_A.json was made with other ['config.env.max_episode_s']" in proc.stderr
    proc = evaluate(tmp_path, "resumed", check=False, **{**one, "evaluate.resume": "true",
                                                         "evaluate.overwrite": "true"})
    assert proc.returncode != 0 and "evaluate.overwrite and evaluate.resume are both true" in proc.stderr


@pytest.mark.slow
def test_cheap_rows_reach_the_goal_on_a_short_route(tmp_path):
    """Full episodes on 8 m routes: the oracle and Pure Pursuit on ground truth succeed on Map A."""
    evaluate(tmp_path, "short", **{"evaluate.rows": "[oracle,pure_pursuit]", "evaluate.maps": "[A]",
                                   "evaluate.episodes": 2, "env.max_episode_s": 30.0, "evaluate.workers": 2,
                                   "+env.map_overrides": "{goal_distance_m:8.0}"})
    for row in ("oracle", "pure_pursuit"):
        doc = json.loads((tmp_path / "short" / f"{row}_A.json").read_text())
        s = doc["summary"]
        assert s["successes"] == 2 and s["spl"] > 0.9 and 0 < s["time_score"] <= 0.5, row
        assert all(7.0 < e["route_length_m"] < 9.0 for e in doc["episodes"])


@pytest.mark.slow
def test_every_row_with_weights_runs_one_episode_per_map(tmp_path):
    """The rows with their own segmenters (Mask R-CNN, HSV), the stand-in weights for the retrained ablations,
    and the baselines once their policies exist."""
    from tr_forest.training.factories import compose_config

    rows = ["full_system", "no_sac", "no_maskrcnn", "no_pure_pursuit", "oracle", "pure_pursuit", "sac_alone",
            "pp_hsv"]
    policy = compose_config("train_sac").policy
    rows += [name for name in ("gap_follower", "lidar_grid", "image_steering", "pixel_policy") if name in policy]
    evaluate(tmp_path, "all", **{"perception.segmenter": None, "env.max_episode_s": 3.0,
                                 "evaluate.rows": f"[{','.join(rows)}]", "evaluate.maps": "[A,B,C]",
                                 "evaluate.episodes": 1, "evaluate.workers": 2,
                                 "row_specs.no_maskrcnn.checkpoint": STAND_IN / "actor.pt",
                                 "row_specs.no_pure_pursuit.checkpoint": STAND_IN / "actor.pt"})
    for row in rows:
        for m in "ABC":
            doc = json.loads((tmp_path / "all" / f"{row}_{m}.json").read_text())
            assert doc["summary"]["episodes"] == 1 and doc["episodes"][0]["path_length_m"] > 0.5, (row, m)
    config = lambda row: json.loads((tmp_path / "all" / f"{row}_A.json").read_text())["config"]
    assert config("no_pure_pursuit")["controller"]["name"] == "naive_waypoint"
    assert config("no_maskrcnn")["perception"]["segmenter"] == "hsv"
    assert config("pp_hsv")["perception"]["segmenter"] == "hsv" and config("pp_hsv")["blend"]["lambda_static"] == 0
    assert config("full_system")["perception"]["segmenter"] == "maskrcnn"
