"""ActionBlend: eq. 13 arithmetic, per-step lambda modes, clipping, and the policy chain."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from tr_forest.modules import ActionBlend, PurePursuit, make_policy, make_sac_actor

torch.set_num_threads(1)

SAC = torch.tensor([[1.0, -1.0], [0.5, 2.0], [0.0, 0.5]])
PP = torch.tensor([[0.2, 0.4], [0.8, -2.0], [1.2, 0.0]])


def blend_td(**extra: torch.Tensor) -> TensorDict:
    return TensorDict({"sac_action": SAC, "pp_action": PP, **extra}, [3])


@pytest.mark.parametrize("lam", [0.0, 1.0, 0.3])
def test_static_blend_arithmetic(lam):
    out = ActionBlend(mode="static", lambda_static=lam)(blend_td())
    torch.testing.assert_close(out["action"], lam * SAC + (1 - lam) * PP)
    torch.testing.assert_close(out["blend_lambda"], torch.full((3, 1), lam))


def test_lambda_zero_and_one_are_exactly_one_controller():
    assert torch.equal(ActionBlend(lambda_static=0.0)(blend_td())["action"], PP)
    assert torch.equal(ActionBlend(lambda_static=1.0)(blend_td())["action"], SAC)


def test_confidence_mode_per_step_lambda():
    # lam = 1.0 - 0.8 * c, c = confidence when the centerline is valid, else 0; NaN counts as 0
    blend = ActionBlend(mode="confidence", lambda_min=0.2, lambda_max=1.0)
    td = blend_td(
        trail_confidence=torch.tensor([[1.0], [0.5], [0.9]]),
        centerline_valid=torch.tensor([[True], [True], [False]]),
    )
    lam = torch.tensor([[0.2], [0.6], [1.0]])
    out = blend(td)
    torch.testing.assert_close(out["blend_lambda"], lam)
    torch.testing.assert_close(out["action"], lam * SAC + (1 - lam) * PP)
    nan_td = blend_td(
        trail_confidence=torch.full((3, 1), float("nan")), centerline_valid=torch.ones(3, 1, dtype=bool)
    )
    torch.testing.assert_close(blend(nan_td)["blend_lambda"], torch.ones(3, 1))


def test_curvature_mode_per_step_lambda():
    blend = ActionBlend(mode="curvature", lambda_min=0.2, lambda_max=1.0, curvature_ref_inv_m=1.0)
    td = blend_td(
        pp_curvature=torch.tensor([[0.0], [0.5], [-3.0]]), centerline_valid=torch.ones(3, 1, dtype=bool)
    )
    torch.testing.assert_close(blend(td)["blend_lambda"], torch.tensor([[1.0], [0.6], [0.2]]))


def test_clip_only_when_configured():
    wide_pp = PP * 3
    td = TensorDict({"sac_action": SAC, "pp_action": wide_pp}, [3])
    unclipped = ActionBlend(lambda_static=0.0)(td.clone())["action"]
    assert torch.equal(unclipped, wide_pp)
    spec = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))
    clipped = ActionBlend(lambda_static=0.0, action_spec=spec)(td)["action"]
    torch.testing.assert_close(
        clipped, torch.maximum(torch.minimum(wide_pp, spec.space.high), spec.space.low)
    )


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"mode": "adaptive"}, "mode"),
        ({"lambda_static": 1.5}, "lambda_static"),
        ({"lambda_min": 0.9, "lambda_max": 0.5}, "lambda_min"),
        ({"curvature_ref_inv_m": 0.0}, "curvature_ref_inv_m"),
    ],
)
def test_bad_config_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name):
        ActionBlend(**kwargs)


def test_make_policy_chain_writes_action_within_env_bounds():
    spec = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))
    policy = make_policy(make_sac_actor(12, spec, hidden=(32,)), PurePursuit(), ActionBlend(mode="static"))
    x = torch.linspace(0, 5, 20)
    td = TensorDict(
        {
            "observation": torch.randn(4, 12),
            "centerline": torch.stack([x, 0.1 * x], -1).expand(4, 20, 2),
            "centerline_valid": torch.ones(4, 1, dtype=torch.bool),
            "goal_rel": torch.randn(4, 2),
        },
        [4],
    )
    out = policy(td)
    for key in ("sac_action", "pp_action", "action", "blend_lambda"):
        assert key in out
    assert ((out["action"] >= spec.space.low) & (out["action"] <= spec.space.high)).all()
    torch.testing.assert_close(out["action"], 0.5 * out["sac_action"] + 0.5 * out["pp_action"])


def test_make_policy_rejects_a_module_writing_the_wrong_key():
    spec = Bounded(low=-1.0, high=1.0, shape=(2,))
    with pytest.raises(ValueError, match="controller"):
        make_policy(make_sac_actor(4, spec, hidden=(8,)), ActionBlend(), ActionBlend())


def test_make_policy_with_a_controller_prior_actor_takes_no_second_controller():
    spec = Bounded(low=-1.0, high=1.0, shape=(2,))
    prior_actor = make_sac_actor(4, spec, hidden=(8,), controller=PurePursuit())
    assert len(make_policy(prior_actor, None, ActionBlend()).module) == 2
    with pytest.raises(ValueError, match="controller=None"):
        make_policy(prior_actor, PurePursuit(), ActionBlend())
    with pytest.raises(ValueError, match="pass the controller"):
        make_policy(make_sac_actor(4, spec, hidden=(8,)), None, ActionBlend())


def test_per_dimension_weights_scale_lambda_for_each_action():
    blend = ActionBlend(mode="static", lambda_static=0.5, sac_dim_weights=[1.0, 0.2])
    td = TensorDict({"sac_action": torch.tensor([[1.0, 2.0]]), "pp_action": torch.tensor([[0.0, 0.0]])}, [1])
    out = blend(td)
    torch.testing.assert_close(out["action"], torch.tensor([[0.5, 0.2]]))  # 0.5 * 1.0 and 0.1 * 2.0
    torch.testing.assert_close(out["blend_lambda"], torch.tensor([[0.5]]))
    with pytest.raises(ValueError, match="sac_dim_weights"):
        ActionBlend(sac_dim_weights=[1.0, 1.5])
