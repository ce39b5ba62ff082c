"""Image-steering baseline (Giusti et al. 2016): probabilities to omega, labels from the route, training on a
learnable toy task, the committed checkpoint classifies rendered validation frames above chance, bad config."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tr_forest.envs.world import Trail
from tr_forest.modules.image_steering import (
    CLASSES,
    LEFT,
    RIGHT,
    STRAIGHT,
    ImageSteeringNet,
    ImageSteeringPolicy,
    confusion_matrix,
    load_model,
    render_dataset,
    route_bearing,
    save_model,
    steering_label,
    train_classifier,
)

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "artifacts" / "image_steering"


def small_net(**kw) -> ImageSteeringNet:
    return ImageSteeringNet(input_hw=(24, 32), channels=(4, 8, 8, 8), hidden=16, **kw)


def test_class_probabilities_set_the_sign_of_omega():
    policy = ImageSteeringPolicy(small_net(), speed_mps=0.5, omega_gain_radps=1.2)
    cmd = policy.command(torch.tensor([[0.7, 0.2, 0.1], [0.1, 0.2, 0.7], [0.2, 0.6, 0.2]]))
    assert torch.allclose(cmd[:, 0], torch.full((3,), 0.5))
    assert torch.allclose(cmd[:, 1], torch.tensor([1.2 * 0.6, -1.2 * 0.6, 0.0]), atol=1e-6)  # CCW (left) positive


def test_forward_reads_pixels_and_writes_the_action():
    net = small_net()
    with torch.no_grad():  # a classifier that is sure the frame says "turn right"
        net.classifier[-1].weight.zero_()
        net.classifier[-1].bias.copy_(torch.tensor([0.0, 0.0, 8.0]))
    policy = ImageSteeringPolicy(net, speed_mps=0.4, omega_gain_radps=1.0)
    pixels = torch.randint(0, 256, (2, 3, 120, 160, 3), dtype=torch.uint8)
    action = policy(TensorDict({"pixels": pixels}, [2, 3]))["action"]
    assert action.shape == (2, 3, 2) and action.dtype == torch.float32
    assert torch.allclose(action[..., 0], torch.tensor(0.4)) and (action[..., 1] < -0.99).all()
    policy.train()
    assert not policy.model.training  # a collector's train() never turns dropout on


class StraightWorld:
    """A route along +x: enough of a World for route_bearing."""

    route = Trail(points=np.stack([np.arange(0, 20, 0.1), np.zeros(200)], 1), widths=np.full(200, 1.5),
                  is_route=True)


@pytest.mark.parametrize("yaw_deg, expected", [(30.0, RIGHT), (-30.0, LEFT), (5.0, STRAIGHT)])
def test_labels_come_from_the_route_bearing_ahead(yaw_deg, expected):
    bearing = route_bearing(StraightWorld(), (5.0, 0.0, math.radians(yaw_deg)), lookahead_m=1.5)
    assert bearing == pytest.approx(-math.radians(yaw_deg), abs=1e-6)  # looking left of the trail: it lies right
    assert steering_label(bearing, math.radians(15.0)) == expected
    offset_left = route_bearing(StraightWorld(), (5.0, 0.5, 0.0), lookahead_m=1.5)
    assert offset_left == pytest.approx(-math.atan2(0.5, 1.5), abs=1e-6)  # left of the trail, facing along it


def bar_frames(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Noise frames with a bright vertical bar on the left, middle or right third: the class."""
    g = torch.Generator().manual_seed(seed)
    labels = torch.randint(0, 3, (n,), generator=g)
    frames = torch.randint(0, 100, (n, 24, 32, 3), generator=g, dtype=torch.uint8)
    for i, c in enumerate(labels.tolist()):
        frames[i, :, 3 + 11 * c: 7 + 11 * c] = 250
    return frames, labels


def test_training_learns_a_spatial_task_with_mirrored_labels():
    torch.manual_seed(0)
    net = small_net(dropout=0.0)
    frames, labels = bar_frames(240, seed=0)
    history = train_classifier(net, frames, labels, epochs=6, batch_size=32, lr=3e-3, weight_decay=0.0,
                               hflip=True, seed=0, val=bar_frames(90, seed=1), log=lambda *_: None)
    assert history[-1]["val_accuracy"] > 0.9  # a mirrored bar with its left / right label swapped is consistent
    cm = confusion_matrix(net, *bar_frames(90, seed=2))
    assert cm.sum() == 90 and np.trace(cm) / 90 > 0.9


def test_checkpoint_round_trip_and_bad_files(tmp_path):
    net = small_net()
    save_model(net, tmp_path / "model.pt", label={"lookahead_m": 1.5})
    loaded = load_model(tmp_path / "model.pt")
    x = torch.randint(0, 256, (2, 120, 160, 3), dtype=torch.uint8)
    assert torch.equal(loaded(x), net.eval()(x))
    with pytest.raises(FileNotFoundError, match="image steering model"):
        load_model(tmp_path / "missing.pt")
    torch.save({"weights": 1}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="not an image steering model"):
        load_model(tmp_path / "other.pt")


@pytest.mark.parametrize("kwargs, match", [
    ({"speed_mps": 2.0}, "speed_mps"),
    ({"speed_mps": -0.1}, "speed_mps"),
    ({"omega_gain_radps": 3.0}, "omega_gain_radps"),
    ({"omega_gain_radps": 0.0}, "omega_gain_radps"),
    ({"v_limits_mps": [0.5]}, "v_limits_mps"),
])
def test_bad_policy_config_raises(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ImageSteeringPolicy(small_net(), **kwargs)


def test_bad_model_and_data_config_raise():
    with pytest.raises(ValueError, match="channels"):
        ImageSteeringNet(channels=(8, 8))
    with pytest.raises(ValueError, match="dropout"):
        ImageSteeringNet(dropout=1.0)
    with pytest.raises(ValueError, match="training worlds"):
        render_dataset(small_net(), ["A"], [100000], 2, 0.5, 30.0, 1.5, 15.0)
    with pytest.raises(TypeError, match="ImageSteeringNet"):
        ImageSteeringPolicy(torch.nn.Linear(2, 3))


def test_factory_wires_image_steering_and_refuses_a_missing_checkpoint(tmp_path):
    from tr_forest.training import factories as F

    save_model(small_net(), tmp_path / "model.pt")
    cfg = F.compose_config("train_sac", ["policy.name=image_steering", "env.map_seeds=3",
                                         f"policy.image_steering.checkpoint={tmp_path / 'model.pt'}"])
    env = F.make_env(cfg.env, cfg.perception, cfg.reward)
    actor, policy = F.make_policy_parts(cfg, env)
    assert actor is policy and isinstance(policy, ImageSteeringPolicy)
    assert policy.speed_mps == cfg.policy.image_steering.speed_mps
    td = env.rollout(3, policy)
    assert torch.allclose(td["action"][:, 0], torch.tensor(policy.speed_mps))
    for checkpoint, error in (("null", ValueError), (str(tmp_path / "none.pt"), FileNotFoundError)):
        bad = F.compose_config("train_sac", ["policy.name=image_steering",
                                             f"policy.image_steering.checkpoint={checkpoint}"])
        with pytest.raises(error, match="checkpoint|image steering model"):
            F.make_actor(bad, env)
    env.close()


def test_committed_checkpoint_beats_chance_on_rendered_validation_frames():
    metrics = json.loads((COMMITTED / "metrics.json").read_text())
    config = json.loads(json.dumps(__import__("yaml").safe_load((COMMITTED / "config.yaml").read_text())))
    model = load_model(COMMITTED / "model.pt")
    first, count = config["splits"]["val"]
    seeds = [first + count - 1]  # a validation world, with poses and lighting the training run never drew
    data = render_dataset(model, config["maps"], seeds, 12, seed=12345, camera=config["camera"],
                          shadow_probability=0.0, **config["pose"], **config["label"])
    cm = confusion_matrix(model, data["frames"], data["labels"])
    accuracy = np.trace(cm) / cm.sum()
    chance = np.bincount(data["labels"].numpy(), minlength=len(CLASSES)).max() / cm.sum()
    assert cm.sum() == 12 * len(config["maps"])
    assert accuracy >= chance + 0.2, (accuracy, chance, cm.tolist())
    assert metrics["val_accuracy"] > metrics["chance_accuracy"] + 0.2
    assert (COMMITTED / "model.pt").stat().st_size < 10e6
