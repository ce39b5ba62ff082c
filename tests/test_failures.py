"""recipes/failures.py: the failure-class table from episode records with contacts."""

import importlib.util
import json
from pathlib import Path

import pytest

from tr_forest.evaluation.episodes import EpisodeRecord, records_to_json

spec = importlib.util.spec_from_file_location("failures", Path(__file__).parents[1] / "recipes" / "failures.py")
failures = importlib.util.module_from_spec(spec)
spec.loader.exec_module(failures)


def record(seed, status, success, contacts, failure):
    import numpy as np

    return EpisodeRecord(map_seed=seed, status=status, steps=100, duration_s=10.0, collisions=len(contacts),
                         reward=1.0, mean_abs_lateral_m=0.1, success=success, route_length_m=20.0,
                         path_length_m=20.0, trajectory=np.zeros((0, 2)), contacts=contacts, failure=failure)


def contact(kind, shown_m):
    return {"step": 90, "kind": kind, "shown_m": shown_m}


def test_table_counts_failure_classes_and_shown_contacts(tmp_path, capsys):
    records = [record(1, "goal", True, [], ""),
               record(2, "stuck", False, [contact("log", 2.5)], "stuck after log"),
               record(3, "stuck", False, [contact("log", 1.0), contact("trail_rock", None)], "stuck after trail_rock"),
               record(4, "off_trail", False, [], "off_trail")]
    path = tmp_path / "metrics.json"
    path.write_text(json.dumps({"map": "B", "episodes": records_to_json(records)}))
    line = failures.failure_table(path)
    assert (line["episodes"], line["successes"], line["collisions_per_episode"]) == (4, 1, 0.75)
    assert line["failures"] == {"off_trail": 1, "stuck after log": 1, "stuck after trail_rock": 1}
    assert line["contact_kinds"] == {"log": 2, "trail_rock": 1}
    assert line["contacts_shown_rate"] == pytest.approx(1 / 3)  # only the log shown 2.5 m before
    assert failures.main([str(path), "--markdown"]) == 0
    out = capsys.readouterr().out
    assert "| metrics.json |" not in out and "1/4" in out and "2 log, 1 trail_rock (33%)" in out


def test_files_without_contact_records_are_refused(tmp_path, capsys):
    path = tmp_path / "old.json"
    path.write_text(json.dumps({"map": "B", "episodes": [{"map_seed": 1}]}))
    assert failures.main([str(path)]) == 2
    assert "no contact records" in capsys.readouterr().err
