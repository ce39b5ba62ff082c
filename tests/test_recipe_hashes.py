"""What the recipes drive stays bit-identical through refactors: a fixed episode per map of the evaluation
rows, hashed key by key (every observation, action and reward of the rollout) with the evaluation record,
against ``tests/recipe_hashes.json``.

A failure names the row, map and part that changed. Refresh the file only for an intended change of behaviour,
and say so in the CHANGELOG:

    python tests/test_recipe_hashes.py --write
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
HASHES = Path(__file__).parent / "recipe_hashes.json"
# (row of configs/evaluate.yaml, map[, command-line overrides]): the recipes' own stack (Mask R-CNN, fork rule,
# LiDAR avoidance, arc check) on every map, and the committed full system (SAC blended with Pure Pursuit) on one,
# as it trained (SAC at 5 Hz over the 10 Hz loop, ControlLoop) and deciding every tick (the path of a run from
# before policy.decision_period)
CASES = [("pp_defaults", "A"), ("pp_defaults", "B"), ("pp_defaults", "C"), ("full_system", "B"),
         ("full_system", "B", ("policy.decision_period=1",))]
EPISODE_S = 3.0  # 30 control steps: enough for the fork rule, the obstacle stack and the actor to act
WORLD_SEED_FIRST = 500000
TIMING_KEYS = ("wall_s", "cpu_s")


def _row_config(row: str, cli: tuple = ()) -> dict:
    """The row as ``recipes/evaluate.py`` builds it (``tr_forest.evaluation.rows``), with short episodes and the
    command line's ``cli`` overrides."""
    from tr_forest.evaluation.rows import episode_row_configs, row_config
    from tr_forest.training.factories import compose_config

    cfg = compose_config("evaluate", [f"env.max_episode_s={EPISODE_S}"])
    return episode_row_configs({row: row_config(cfg, row, list(cli), base_dir=ROOT)})[row]


def case_name(row: str, map_name: str, cli: tuple = ()) -> str:
    """The case's key in ``recipe_hashes.json``: ``row/map``, the overrides in brackets after the row."""
    return f"{row}[{','.join(cli)}]/{map_name}" if cli else f"{row}/{map_name}"


def _digest(tensors) -> str:
    h = hashlib.sha256()
    for key, value in tensors:
        h.update(repr(key).encode())
        h.update(value.contiguous().view(torch.uint8).numpy().tobytes() if value.dtype != torch.bool
                 else value.to(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def episode_hashes(row: str, map_name: str, cli: tuple = ()) -> dict:
    """Hashes of one episode of ``row`` (with the overrides ``cli``) on ``map_name`` (world 500000, episode 0,
    evaluation seed 0)."""
    from tr_forest.evaluation.episodes import records_to_json
    from tr_forest.evaluation.runs import EpisodeRunner, make_tasks

    torch.set_num_threads(1)
    task = make_tasks([row], [map_name], 1, WORLD_SEED_FIRST, seed=0)[0]
    runner = EpisodeRunner({row: _row_config(row, cli)}, keep_rollout=True)
    try:
        result = runner(task)
        td = runner.last_rollout
    finally:
        runner.close()
    keys = sorted(td.keys(include_nested=True, leaves_only=True), key=repr)
    record = records_to_json([result.record], 2.4, trajectories=True)[0]
    for k in TIMING_KEYS:
        record.pop(k, None)
    out = {"keys": {repr(k): _digest([(k, td.get(k))]) for k in keys}, "steps": int(td.shape[-1])}
    out["record"] = hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]
    return out


def compare(expected: dict, got: dict) -> list[str]:
    """What differs: a stored key that is missing or hashes differently, the step count, the record. A key
    the rollout has beyond the stored ones (a module that writes one more) is allowed."""
    changed = [f"key {k}" + ("" if k in got["keys"] else " (missing)") for k, h in expected["keys"].items()
               if got["keys"].get(k) != h]
    changed += [part for part in ("steps", "record") if got[part] != expected[part]]
    return changed


@pytest.mark.parametrize("case", CASES, ids=lambda c: case_name(*c))
def test_recipe_episode_is_bit_identical_to_the_stored_one(case):
    expected = json.loads(HASHES.read_text())[case_name(*case)]
    changed = compare(expected, episode_hashes(*case))
    assert not changed, f"{case_name(*case)}: changed {changed}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_recipe_hashes.py --write")
    hashes = {case_name(*case): episode_hashes(*case) for case in CASES}
    HASHES.write_text(json.dumps(hashes, indent=1) + "\n")
    print(json.dumps(hashes))
