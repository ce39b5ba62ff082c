"""The training presets (configs/preset/): the full system's run and the ablations that start from it differ
from it in exactly the keys each ablation is about, so every row gets the same budget, validation and snapshots."""

import pytest
from omegaconf import OmegaConf

from tr_forest.training.factories import compose_config


def _flat(preset: str) -> dict:
    cfg = OmegaConf.to_container(compose_config("train_sac", [f"+preset={preset}"]), resolve=True)

    def walk(node, prefix=""):
        if isinstance(node, dict):
            for k, v in node.items():
                yield from walk(v, f"{prefix}{k}.")
        else:
            yield prefix[:-1], node

    return dict(walk(cfg))


def _diff(a: dict, b: dict) -> dict:
    return {k: (a.get(k), b.get(k)) for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)}


def test_full_system_preset_is_the_long_run_on_all_maps():
    c = _flat("full_system")
    assert c["env.map"] == "ABC"
    assert c["perception.segmenter"] == "maskrcnn"
    assert c["collector.total_frames"] == 150_000
    assert c["collector.total_frames"] % c["collector.frames_per_batch"] == 0
    assert c["checkpoint.actor_snapshots"] is True
    assert c["logger.eval_every_frames"] == 10_000
    assert min(c["eval_env.map_seeds"]) >= 100_000  # validation worlds, never the evaluation range 400000+
    assert max(c["eval_env.map_seeds"]) < 200_000
    assert c["demonstrations.frames"] == 5000
    assert c["network.hidden"] == [256, 256, 256]  # the paper's network
    assert c["policy.decision_period"] == 2  # SAC at 5 Hz over the 10 Hz control loop
    assert c["optim.bc_weight"] == 0.1  # the actor held near Pure Pursuit where the critic does not pay to leave it
    assert c["network.controller_prior"] is True  # which bc_weight needs
    assert c["blend.shield"] is True


@pytest.mark.parametrize("preset, expected", [
    ("no_maskrcnn", {"perception.segmenter": "hsv"}),
    ("no_pure_pursuit", {"controller.name": "naive_waypoint", "blend.shield": False}),
    ("recurrent_sac", {"network.recurrent.hidden_size": 64}),
    ("paper_literal", {"network.controller_prior": False, "blend.mode": "static", "blend.lambda_static": 0.5,
                       "blend.shield": False,
                       "optim.actor_delay_frames": 0, "optim.bc_weight": 0.0, "demonstrations.frames": 0,
                       "reward.goal_absorbing_gamma": None}),
])
def test_ablation_presets_differ_from_the_full_system_only_where_they_say(preset, expected):
    full, ablation = _flat("full_system"), _flat(preset)
    diff = _diff(full, ablation)
    diff.pop("logger.exp_name")
    diff.pop("checkpoint.dir", None)  # runs/sac/<exp_name>/<time>
    if preset == "no_pure_pursuit":  # the controller group swaps its whole block: its own keys come and go
        diff = {k: v for k, v in diff.items() if not k.startswith("controller.")}
        assert ablation["controller.name"] == "naive_waypoint"
        expected = {"blend.shield": False}
    if preset == "paper_literal":  # lambda_static 0.5 is also the class default: only the mode changes it
        expected = {k: v for k, v in expected.items() if full[k] != v}
    assert {k: b for k, (_, b) in diff.items()} == expected
    for key in ("collector.total_frames", "checkpoint.every_frames", "logger.eval_every_frames",
                "eval_env.map_seeds", "env.map", "seed"):
        assert ablation[key] == full[key]
