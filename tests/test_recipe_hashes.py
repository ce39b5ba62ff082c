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
# (row of configs/evaluate.yaml, map): the recipes' own stack (Mask R-CNN, fork rule, LiDAR avoidance, arc
# check) on every map, and the committed full system (SAC blended with Pure Pursuit) on one
CASES = [("pp_defaults", "A"), ("pp_defaults", "B"), ("pp_defaults", "C"), ("full_system", "B")]
EPISODE_S = 3.0  # 30 control steps: enough for the fork rule, the obstacle stack and the actor to act
WORLD_SEED_FIRST = 500000
TIMING_KEYS = ("wall_s", "cpu_s")


def _row_config(row: str) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from tr_forest.training.trained_policy import with_training_config

    with initialize_config_dir(str(ROOT / "configs"), version_base=None):
        cfg = compose("evaluate", overrides=[f"env.max_episode_s={EPISODE_S}"])
    spec = cfg.row_specs[row]
    checkpoint = None if spec.checkpoint is None else ROOT / spec.checkpoint
    if checkpoint is not None:
        cfg = with_training_config(cfg, checkpoint.parent / "config.yaml", list(spec.overrides),
                                   blocks=tuple(cfg.evaluate.trained_blocks))
    else:
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(spec.overrides)))
    plain = OmegaConf.to_container(cfg, resolve=True)
    for block in ("evaluate", "row_specs"):
        plain.pop(block)
    return {"config": plain, "checkpoint": None if checkpoint is None else str(checkpoint)}


def _digest(tensors) -> str:
    h = hashlib.sha256()
    for key, value in tensors:
        h.update(repr(key).encode())
        h.update(value.contiguous().view(torch.uint8).numpy().tobytes() if value.dtype != torch.bool
                 else value.to(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def episode_hashes(row: str, map_name: str) -> dict:
    """Hashes of one episode of ``row`` on ``map_name`` (world 500000, episode 0, evaluation seed 0)."""
    from tr_forest.evaluation.episodes import records_to_json
    from tr_forest.evaluation.runs import EpisodeRunner, make_tasks

    torch.set_num_threads(1)
    task = make_tasks([row], [map_name], 1, WORLD_SEED_FIRST, seed=0)[0]
    runner = EpisodeRunner({row: _row_config(row)}, keep_rollout=True)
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


@pytest.mark.parametrize(("row", "map_name"), CASES)
def test_recipe_episode_is_bit_identical_to_the_stored_one(row, map_name):
    expected = json.loads(HASHES.read_text())[f"{row}/{map_name}"]
    changed = compare(expected, episode_hashes(row, map_name))
    assert not changed, f"{row} on map {map_name}: changed {changed}"


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        raise SystemExit("usage: python tests/test_recipe_hashes.py --write")
    hashes = {f"{row}/{m}": episode_hashes(row, m) for row, m in CASES}
    HASHES.write_text(json.dumps(hashes, indent=1) + "\n")
    print(json.dumps(hashes))
