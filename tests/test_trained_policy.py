"""A checkpoint drives with the blocks it was trained with: configs of older runs are read as those runs behaved."""

import torch
from omegaconf import OmegaConf

from tr_forest.training import factories as F
from tr_forest.training.trained_policy import with_training_config

torch.set_num_threads(1)


def _write(tmp_path, perception: dict, pure_pursuit: dict):
    path = tmp_path / "config.yaml"
    OmegaConf.save(OmegaConf.create({"perception": perception, "controller": {"name": "pure_pursuit",
                                                                               "pure_pursuit": pure_pursuit}}), path)
    return path


def test_runs_from_before_avoidance_and_the_smoothing_default_keep_what_they_ran_with(tmp_path):
    cfg = F.compose_config("rollout", [])
    assert cfg.perception.carry_over.smoothing_gain == 0.1  # today's defaults
    assert cfg.controller.pure_pursuit.use_obstacle_avoidance is True
    old = _write(tmp_path, {"segmenter": "gt", "carry_over": {}, "fork": None}, {"lookahead_m": 1.0})
    merged = with_training_config(cfg, old)
    assert merged.perception.carry_over.smoothing_gain == 0.4  # the class default those runs had
    assert merged.controller.pure_pursuit.use_obstacle_avoidance is False
    assert merged.perception.fork is None
    # a run that set them keeps its own values, and the command line still wins
    new = _write(tmp_path, {"segmenter": "gt", "carry_over": {"smoothing_gain": 0.05}, "fork": {}},
                 {"use_obstacle_avoidance": True})
    merged = with_training_config(cfg, new, ["controller.pure_pursuit.use_obstacle_avoidance=false"])
    assert merged.perception.carry_over.smoothing_gain == 0.05
    assert merged.controller.pure_pursuit.use_obstacle_avoidance is False
    assert OmegaConf.to_container(merged.perception.fork) == {}


def test_runs_from_before_the_map_b_avoidance_keys_drive_with_the_class_defaults(tmp_path):
    cfg = F.compose_config("rollout", [])
    pp = cfg.controller.pure_pursuit
    assert (pp.avoid_behind_m, pp.avoid_best_effort, pp.avoid_speed_mps, pp.use_arc_check) == (0.5, True, 0.5, True)
    old = _write(tmp_path, {"segmenter": "gt", "carry_over": {"smoothing_gain": 0.1}, "fork": {}},
                 {"use_obstacle_avoidance": True, "avoid_range_m": 1.5})
    merged = with_training_config(cfg, old).controller.pure_pursuit
    assert (merged.avoid_behind_m, merged.avoid_best_effort, merged.avoid_speed_mps) == (0.3, False, None)
    assert merged.use_arc_check is False
    assert merged.avoid_range_m == 1.5
