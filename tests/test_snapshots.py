"""Snapshot selection (tr_forest.evaluation.snapshots, recipes/select_snapshot.py) on validation worlds."""

import pytest
import torch
from omegaconf import OmegaConf

from tr_forest.evaluation.snapshots import (
    best_snapshot,
    check_validation_worlds,
    score_snapshots,
    snapshot_paths,
)
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError


def make_run(tmp_path):
    """A run directory with two snapshots of the residual actor: at 1000 frames the actor as built (Pure Pursuit
    through a zero residual: it drives), at 2000 one whose speed residual is pushed far negative (it backs
    away). Scored with SAC alone in charge (lambda 1)."""
    cfg = F.compose_config("train_sac", ["perception.segmenter=gt"])
    OmegaConf.save(cfg, tmp_path / "config.yaml")
    env = F.make_env({**OmegaConf.to_container(cfg.env), "map_seeds": [100000]}, cfg.perception, cfg.reward)
    try:
        actor, policy = F.make_policy_parts(cfg, env)
        policy(env.fake_tensordict())
    finally:
        env.close()
    torch.save(actor.state_dict(), tmp_path / "actor_1000.pt")
    last = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias[0] = -20.0  # the loc of v: tanh saturates at the lowest speed command
    torch.save(actor.state_dict(), tmp_path / "actor_2000.pt")
    (tmp_path / "actor.pt").write_bytes((tmp_path / "actor_2000.pt").read_bytes())  # not a snapshot: ignored


@pytest.mark.slow  # four short episodes, ~40 s
def test_the_snapshot_that_drives_is_selected(tmp_path):
    make_run(tmp_path)
    assert [f for f, _ in snapshot_paths(tmp_path)] == [1000, 2000]
    table = score_snapshots(tmp_path, ["A"], episodes=1, world_seed_first=100000,
                            overrides=["+env.map_overrides={goal_distance_m: 6.0}", "env.max_episode_s=15.0",
                                       "blend.mode=static", "blend.lambda_static=1.0"])
    by_frames = {r["frames"]: r for r in table}
    assert by_frames[1000]["success"] == 1.0 and by_frames[2000]["success"] == 0.0
    assert best_snapshot(table)["checkpoint"] == "actor_1000.pt"


def test_ties_go_to_fewer_collisions_then_fewer_frames():
    rows = [{"frames": 3000, "success": 0.9, "collisions_per_episode": 0.1},
            {"frames": 2000, "success": 0.9, "collisions_per_episode": 0.1},
            {"frames": 1000, "success": 0.9, "collisions_per_episode": 0.2},
            {"frames": 4000, "success": 0.8, "collisions_per_episode": 0.0}]
    assert best_snapshot(rows)["frames"] == 2000
    with pytest.raises(ValueError, match="at least one"):
        best_snapshot([])


def test_selection_refuses_worlds_outside_the_validation_range_and_runs_without_snapshots(tmp_path):
    with pytest.raises(ConfigError, match=r"validation worlds are \[100000, 200000\)"):
        check_validation_worlds(500000, 10)
    with pytest.raises(ConfigError, match="199995..200004"):
        check_validation_worlds(199995, 10)
    with pytest.raises(FileNotFoundError, match="config.yaml"):
        snapshot_paths(tmp_path)
    (tmp_path / "config.yaml").write_text("seed: 0\n")
    with pytest.raises(FileNotFoundError, match="checkpoint.actor_snapshots=true"):
        snapshot_paths(tmp_path)


def _run_with_history(tmp_path, evals):
    import json

    (tmp_path / "config.yaml").write_text("seed: 0\n")
    for frames in (10000, 20000, 30000, 40000):
        (tmp_path / f"actor_{frames}.pt").write_bytes(b"")
    (tmp_path / "history.json").write_text(json.dumps({"eval": evals}))


def test_the_shortlist_ranks_the_runs_own_evaluations_and_frames_narrow_the_snapshots(tmp_path):
    from tr_forest.evaluation.snapshots import shortlist_from_history

    ev = lambda f, s, c, r: {"frames": f, "success_rate": s, "collisions_per_episode": c, "reward_per_episode": r,
                             "episodes": 6}
    _run_with_history(tmp_path, [ev(10000, 5 / 6, 0.0, 900.0), ev(20000, 1.0, 0.0, 880.0),
                                 ev(30000, 1.0, 0.17, 950.0), ev(40000, 1.0, 0.0, 920.0),
                                 ev(50000, 1.0, 0.0, 990.0)])  # no actor_50000.pt: not a candidate
    ranked = shortlist_from_history(tmp_path, 3)
    # 6/6 and no collision first, the higher reward of those first; then 6/6 with a collision
    assert [e["frames"] for e in ranked] == [40000, 20000, 30000]
    assert [e["frames"] for e in shortlist_from_history(tmp_path, 10)] == [40000, 20000, 30000, 10000]
    assert [f for f, _ in snapshot_paths(tmp_path, [40000, 10000])] == [10000, 40000]
    with pytest.raises(ConfigError, match=r"snapshots at \[10000, 20000, 30000, 40000\] frames only"):
        snapshot_paths(tmp_path, [15000])
    for k in (0, 2.0, True):
        with pytest.raises(ConfigError, match="shortlist must be an int >= 1"):
            shortlist_from_history(tmp_path, k)
    (tmp_path / "history.json").unlink()
    with pytest.raises(ConfigError, match="no history.json"):
        shortlist_from_history(tmp_path, 2)


def test_select_snapshot_refuses_frames_and_shortlist_together(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    _run_with_history(tmp_path, [])
    proc = subprocess.run([sys.executable, str(root / "recipes/select_snapshot.py"), f"select.run_dir={tmp_path}",
                           "select.frames=[10000]", "select.shortlist=2", f"hydra.run.dir={tmp_path / 'hydra'}"],
                          cwd=root, capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 2 and "select.frames and select.shortlist" in proc.stderr


def test_earlier_rows_are_reused_only_with_the_same_settings_and_files_and_the_choice_is_packaged(tmp_path):
    import json

    from tr_forest.evaluation.rows import file_sha256
    from tr_forest.evaluation.snapshots import package_selection, reusable_rows

    _run_with_history(tmp_path, [])
    (tmp_path / "actor_20000.pt").write_bytes(b"twenty")
    (tmp_path / "eval_20000.mp4").write_bytes(b"video")
    settings = {"maps": ["A", "B"], "episodes": 10, "world_seed_first": 100000, "seed": 0, "overrides": []}
    row = lambda f, s, sha: {"frames": f, "checkpoint": f"actor_{f}.pt", "success": s, "collisions_per_episode": 0.0,
                             **({"sha256": sha} if sha else {})}
    assert reusable_rows(tmp_path, settings) == []  # no earlier selection
    rows = [row(10000, 0.8, None),  # written before rows had a sha256: matched by name
            row(20000, 0.9, file_sha256(tmp_path / "actor_20000.pt")),
            row(30000, 1.0, "0" * 64)]  # the file changed since: scored again
    (tmp_path / "snapshot_selection.json").write_text(json.dumps({"settings": settings, "snapshots": rows}))
    kept = reusable_rows(tmp_path, {**settings, "workers": 2, "package_dir": "x"})  # other keys do not matter
    assert [r["frames"] for r in kept] == [10000, 20000]
    # every named snapshot already scored: nothing is driven, the table comes back in frame order
    table = score_snapshots(tmp_path, ["A", "B"], 10, frames=[20000, 10000], scored=kept)
    assert [r["frames"] for r in table] == [10000, 20000] and best_snapshot(table)["frames"] == 20000
    with pytest.raises(ConfigError, match=r"other episodes, seed \(episodes=10, seed=0\)"):
        reusable_rows(tmp_path, {**settings, "episodes": 5, "seed": 1})

    out = tmp_path / "package"
    written = package_selection(tmp_path, best_snapshot(table), out)
    assert (out / "actor.pt").read_bytes() == b"twenty" and (out / "eval_20000.mp4").read_bytes() == b"video"
    assert sorted(p.name for p in written) == ["actor.pt", "config.yaml", "eval_20000.mp4", "history.json",
                                               "snapshot_selection.json"]  # no training_curve.png in this run
    with pytest.raises(ConfigError, match="package_overwrite=true"):
        package_selection(tmp_path, table[0], out)
    package_selection(tmp_path, table[0], out, overwrite=True)
    assert (out / "actor.pt").read_bytes() == b"" and not list(out.glob("eval_*.mp4"))  # the old video is gone


def test_each_snapshot_is_handed_over_when_its_last_episode_is_in_so_a_killed_selection_keeps_it(tmp_path,
                                                                                                 monkeypatch):
    """score_snapshots(on_snapshot=...) sees the table grow by one row as each snapshot's episodes (every map)
    are all in, whatever order the workers return them in; the earlier rows of ``scored`` ride along."""
    import numpy as np

    from tr_forest.evaluation import snapshots as S
    from tr_forest.evaluation.episodes import EpisodeRecord
    from tr_forest.evaluation.runs import EpisodeResult

    _run_with_history(tmp_path, [])
    for f in (10000, 20000, 30000):
        (tmp_path / f"actor_{f}.pt").write_bytes(str(f).encode())

    def fake_results(tasks, rows, workers=1, progress=False):
        # snapshot 30000 succeeds only on Map A; the others everywhere; returned interleaved, 20000's last first
        assert {t.row for t in tasks} == {"actor_20000", "actor_30000"}  # 10000 is kept, not driven
        order = sorted(tasks, key=lambda t: (t.episode, t.row == "actor_20000", t.map))
        for t in order:
            ok = t.row != "actor_30000" or t.map == "A"
            rec = EpisodeRecord(map_seed=t.world_seed, status="goal" if ok else "stuck", steps=100, duration_s=10.0,
                                collisions=0 if ok else 1, reward=1.0, mean_abs_lateral_m=0.1, success=ok,
                                route_length_m=20.0, path_length_m=21.0, trajectory=np.zeros((1, 2)))
            yield EpisodeResult(task=t, record=rec, wall_s=1.0, cpu_s=1.0, notes=())

    monkeypatch.setattr(S, "iter_results", fake_results)
    kept = [{"frames": f, "checkpoint": f"actor_{f}.pt", "success": 0.5, "collisions_per_episode": 0.0}
            for f in (10000, 40000)]  # 40000 is not among the frames asked for: neither handed over nor returned
    seen = []
    table = score_snapshots(tmp_path, ["A", "B"], 2, frames=[10000, 20000, 30000], scored=kept,
                            on_snapshot=lambda t: seen.append(list(t)))
    assert [[r["frames"] for r in t] for t in seen] == [[10000, 30000], [10000, 20000, 30000]]
    assert seen[-1] == table
    rows = {r["frames"]: r for r in table}
    assert rows[30000]["success_A"] == 1.0 and rows[30000]["success_B"] == 0.0 and rows[30000]["success"] == 0.5
    assert rows[30000]["collisions_B"] == 1.0 and rows[20000]["success"] == 1.0
    assert best_snapshot(table)["frames"] == 20000
