"""SAC factories: bounds of the actor, the loss on sac_action, learning on a fixed batch, the replay buffer."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.modules import (
    make_qvalue,
    make_replay_buffer,
    make_sac_actor,
    make_sac_loss,
    make_sac_optimizer,
    make_sac_update,
    sac_update,
)

torch.set_num_threads(1)

OBS_DIM = 30
ACTION_SPEC = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))


def transitions(n: int, seed: int = 0) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, OBS_DIM, generator=g),
            "sac_action": ACTION_SPEC.low
            + (ACTION_SPEC.high - ACTION_SPEC.low) * torch.rand(n, 2, generator=g),
            "next": {
                "observation": torch.randn(n, OBS_DIM, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def test_actor_samples_respect_action_bounds():
    torch.manual_seed(0)
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC)
    td = TensorDict({"observation": 50 * torch.randn(2000, OBS_DIM)}, [2000])  # far outside training range
    for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
        with set_exploration_type(mode), torch.no_grad():
            a = actor(td.clone())["sac_action"]
        assert a.shape == (2000, 2)
        assert torch.isfinite(a).all()
        assert ((a >= ACTION_SPEC.space.low) & (a <= ACTION_SPEC.space.high)).all()


def test_factories_accept_specs_and_build_the_paper_network():
    obs_spec = Composite(observation=Unbounded(shape=(OBS_DIM,)), lidar=Unbounded(shape=(72,)))
    actor = make_sac_actor(obs_spec, Composite(action=ACTION_SPEC))
    linears = [m for m in actor.modules() if isinstance(m, torch.nn.Linear)]
    assert [m.out_features for m in linears] == [256, 256, 256, 4]
    assert linears[0].in_features == OBS_DIM
    qnet = make_qvalue(obs_spec, ACTION_SPEC)
    assert qnet.in_keys == ["observation", "sac_action"]
    assert qnet.out_keys == ["state_action_value"]
    assert qnet(transitions(5))["state_action_value"].shape == (5, 1)


def test_loss_reads_sac_action_and_has_two_critics():
    actor, qnet = make_sac_actor(OBS_DIM, ACTION_SPEC), make_qvalue(OBS_DIM, ACTION_SPEC)
    loss, _ = make_sac_loss(actor, qnet, ACTION_SPEC)
    assert "sac_action" in loss.in_keys and "action" not in loss.in_keys
    assert loss.tensor_keys.action == "sac_action"
    assert loss.target_entropy.item() == -2.0
    first_q_weight = next(iter(loss.qvalue_network_params.flatten_keys().values()))
    assert first_q_weight.shape[0] == 2


def test_200_updates_on_a_fixed_batch_halve_the_critic_loss():
    torch.manual_seed(0)
    actor, qnet = make_sac_actor(OBS_DIM, ACTION_SPEC), make_qvalue(OBS_DIM, ACTION_SPEC)
    loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
    optimizer = make_sac_optimizer(loss)
    assert len(optimizer.param_groups) == 3
    batch = transitions(128)
    target_before = loss.target_qvalue_network_params.clone()
    first = sac_update(loss, optimizer, updater, batch.clone())
    history = [sac_update(loss, optimizer, updater, batch.clone())["loss_qvalue"].item() for _ in range(199)]
    start, end = first["loss_qvalue"].item(), sum(history[-10:]) / 10
    assert end < 0.1 * start, (start, end)  # measured: 6.9 -> 0.07
    assert not first["loss_qvalue"].requires_grad
    for key in ("loss_actor", "loss_alpha", "alpha", "entropy"):
        assert torch.isfinite(first[key])
    moved = loss.target_qvalue_network_params - target_before
    assert sum(v.abs().sum().item() for v in moved.values(True, True)) > 0  # SoftUpdate ran


@pytest.mark.parametrize("memmap", [False, True])
def test_replay_buffer_extend_and_sample_shapes(memmap, tmp_path):
    rb = make_replay_buffer(size=1000, batch_size=128, scratch_dir=str(tmp_path / "rb") if memmap else None)
    rb.extend(transitions(300))
    assert len(rb) == 300
    batch = rb.sample()
    assert batch.batch_size == (128,)
    assert batch["observation"].shape == (128, OBS_DIM)
    assert batch["sac_action"].shape == (128, 2)
    assert batch["next", "reward"].shape == (128, 1)
    assert "index" in batch
    if memmap:
        assert any((tmp_path / "rb").rglob("*.memmap"))


@pytest.mark.parametrize(
    ("build", "name"),
    [
        (lambda: make_sac_actor(OBS_DIM, Unbounded(shape=(2,))), "action_spec"),
        (lambda: make_sac_actor(0, ACTION_SPEC), "observation"),
        (lambda: make_sac_actor(Composite(lidar=Unbounded(shape=(3,))), ACTION_SPEC), "observation"),
        (lambda: make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=()), "hidden"),
        (lambda: make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(256, -1)), "hidden"),
        (lambda: make_replay_buffer(size=0), "size"),
    ],
)
def test_bad_factory_arguments_name_the_parameter(build, name):
    with pytest.raises(ValueError, match=name):
        build()


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [({"gamma": 1.5}, "gamma"), ({"tau": 0.0}, "tau"), ({"loss_function": "huber"}, "loss_function")],
)
def test_bad_loss_arguments_name_the_parameter(kwargs, name):
    actor, qnet = (
        make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(8,)),
        make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(8,)),
    )
    with pytest.raises(ValueError, match=name):
        make_sac_loss(actor, qnet, ACTION_SPEC, **kwargs)


# ------------------------------------------------------------------ controller-prior (residual) actor
def arc_batch(n: int, seed: int = 0) -> TensorDict:
    """Transitions on arcs of random curvature in [-0.6, 0.6] 1/m, with the keys Pure Pursuit reads."""
    g = torch.Generator().manual_seed(seed)

    def state():
        kappa = 1.2 * torch.rand(n, 1, 1, generator=g) - 0.6
        s = torch.linspace(0.2, 5.0, 20).expand(n, 1, 20)
        pts = torch.stack([torch.sin(kappa.squeeze(-1) * s.squeeze(1)) / kappa.squeeze(-1),
                           (1 - torch.cos(kappa.squeeze(-1) * s.squeeze(1))) / kappa.squeeze(-1)], -1)
        return {"observation": torch.randn(n, OBS_DIM, generator=g), "centerline": pts,
                "centerline_valid": torch.ones(n, 1, dtype=torch.bool), "goal_rel": torch.randn(n, 2, generator=g)}

    td = TensorDict(state(), [n])
    td["sac_action"] = ACTION_SPEC.low + (ACTION_SPEC.high - ACTION_SPEC.low) * torch.rand(n, 2, generator=g)
    td["next"] = TensorDict({**state(), "reward": torch.randn(n, 1, generator=g),
                             "done": torch.zeros(n, 1, dtype=torch.bool),
                             "terminated": torch.zeros(n, 1, dtype=torch.bool)}, [n])
    return td


def test_controller_prior_actor_starts_exactly_on_pure_pursuit():
    from tr_forest.modules import PurePursuit

    torch.manual_seed(0)
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, controller=PurePursuit())
    assert actor.out_keys[0] == "pp_action" and "sac_action" in actor.out_keys
    td = arc_batch(256)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = actor(td.clone())
    # 0.8 m/s and omega = v * kappa, up to 0.48 rad/s on these arcs; the prior's margin costs at most 0.1 %
    # of the half range.
    assert out["pp_action"][:, 1].abs().max() > 0.4
    assert torch.allclose(out["sac_action"], out["pp_action"], atol=1e-4)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        sampled = actor(td.clone())["sac_action"]
    assert ((sampled >= ACTION_SPEC.space.low) & (sampled <= ACTION_SPEC.space.high)).all()
    assert (sampled - out["pp_action"]).abs().mean() > 0.1  # it explores around the prior


def test_controller_prior_loss_recomputes_the_controller_on_next_states_and_learns():
    from tr_forest.modules import PurePursuit

    torch.manual_seed(0)
    actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(64, 64), controller=PurePursuit())
    qnet = make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(64, 64), observe_controller=True)
    assert qnet.in_keys == ["observation", "sac_action", "pp_action"]
    loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
    assert {("next", "centerline"), ("next", "centerline_valid"), "pp_action"} <= set(loss.in_keys)
    optimizer = make_sac_optimizer(loss)
    batch = arc_batch(128)
    with torch.no_grad():
        batch["pp_action"] = actor(batch.clone())["pp_action"]
    first = sac_update(loss, optimizer, updater, batch.clone())["loss_qvalue"].item()
    for _ in range(150):
        last = sac_update(loss, optimizer, updater, batch.clone())["loss_qvalue"].item()
    assert last < 0.2 * first, (first, last)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = actor(batch.clone())
    assert (out["sac_action"] - out["pp_action"]).abs().max() > 1e-3  # the residual head left zero


def test_the_prior_penalty_keeps_the_residual_actor_near_pure_pursuit():
    """optim.bc_weight: TD3+BC's term toward the controller. Zero at initialisation (the residual head is zero);
    after the same 150 updates on the same batch the actor's mean strays from Pure Pursuit's command far less
    with it than without."""
    from tr_forest.modules import PurePursuit
    from tr_forest.modules.sac import prior_penalty

    batch = arc_batch(128)
    bounds = (ACTION_SPEC.space.low, ACTION_SPEC.space.high)
    stray = {}
    for weight in (0.0, 0.4):
        torch.manual_seed(0)
        actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(64, 64), controller=PurePursuit())
        qnet = make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(64, 64), observe_controller=True)
        loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
        update = make_sac_update(loss, make_sac_optimizer(loss), updater, bc_weight=weight, action_spec=ACTION_SPEC)
        with torch.no_grad():
            batch["pp_action"] = actor(batch.clone())["pp_action"]
            assert prior_penalty(loss, batch.clone(), *bounds).item() < 1e-5  # centred on the command
        for _ in range(150):
            out = update(batch.clone())
        assert ("loss_prior" in out.keys()) == (weight > 0)  # noqa: SIM118
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            acted = actor(batch.clone())
        stray[weight] = (acted["sac_action"] - acted["pp_action"]).abs().mean().item()
    assert stray[0.4] < 0.5 * stray[0.0], stray
    with pytest.raises(ValueError, match="optim.bc_weight"):
        make_sac_update(loss, make_sac_optimizer(loss), updater, bc_weight=-1.0, action_spec=ACTION_SPEC)
    plain = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32,))
    plain_loss, _ = make_sac_loss(plain, make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(32,)), ACTION_SPEC)
    with pytest.raises(ValueError, match="needs the residual actor"):
        prior_penalty(plain_loss, transitions(8), *bounds)


def test_critic_warm_up_leaves_actor_and_alpha_unchanged():
    torch.manual_seed(0)
    actor, qnet = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(32,)), make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(32,))
    loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
    optimizer = make_sac_optimizer(loss)
    actor_before = loss.actor_network_params.clone()
    q_before = loss.qvalue_network_params.clone()
    alpha_before = loss.log_alpha.detach().clone()
    for _ in range(5):
        sac_update(loss, optimizer, updater, transitions(64), train_actor=False)
    assert all(torch.equal(a, b) for a, b in zip(actor_before.values(True, True),
                                                loss.actor_network_params.values(True, True)))
    assert torch.equal(loss.log_alpha.detach(), alpha_before)
    assert sum((a - b).abs().sum().item() for a, b in zip(q_before.values(True, True),
                                                        loss.qvalue_network_params.values(True, True))) > 0
    sac_update(loss, optimizer, updater, transitions(64), train_actor=True)
    assert not all(torch.equal(a, b) for a, b in zip(actor_before.values(True, True),
                                                    loss.actor_network_params.values(True, True)))


def test_controller_prior_rejects_a_module_without_pp_action():
    from tr_forest.modules import ActionBlend

    with pytest.raises(ValueError, match="controller must write 'pp_action'"):
        make_sac_actor(OBS_DIM, ACTION_SPEC, controller=ActionBlend())


def _train(n_updates: int, seed: int = 0, vmap_critics: bool = True, adam_impl: str = "for_loop", **update_kw):
    """The same nets, data and sampling noise, ``n_updates`` updates; returns (losses of the last, actor)."""
    torch.manual_seed(seed)
    actor, qnet = make_sac_actor(OBS_DIM, ACTION_SPEC), make_qvalue(OBS_DIM, ACTION_SPEC)
    loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC, vmap_critics=vmap_critics)
    update = make_sac_update(loss, make_sac_optimizer(loss, adam_impl=adam_impl), updater, **update_kw)
    batch = transitions(128)
    torch.manual_seed(seed + 1)
    for _ in range(n_updates):
        out = update(batch.clone())
    return out, actor


def _max_param_diff(a, b) -> float:
    return max((p - q).abs().max().item() for p, q in zip(a.parameters(), b.parameters(), strict=True))


@pytest.mark.parametrize("variant", [{"adam_impl": "foreach"}, {"adam_impl": "fused"}, {"vmap_critics": False}])
def test_faster_update_variants_compute_the_same_update(variant):
    """foreach / fused Adam and the looped critics are the same maths as the default: after 20 updates the
    losses and the actor's weights agree up to float rounding."""
    ref_out, ref_actor = _train(20)
    out, actor = _train(20, **variant)
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha"):
        assert torch.allclose(out[key], ref_out[key], rtol=1e-4, atol=1e-5), (key, out[key], ref_out[key])
    assert _max_param_diff(actor, ref_actor) < 1e-4


@pytest.mark.slow  # compile.autocast is off by default; 60 s of CPU updates
def test_bfloat16_autocast_update_learns_like_float32():
    """bfloat16 matmuls round more (8 mantissa bits), so the numbers differ, but the critic still fits the
    fixed batch: after 200 updates its loss is below a tenth of the first, as in float32."""
    first, _ = _train(1, amp_dtype="bfloat16")
    out, actor = _train(200, amp_dtype="bfloat16")
    assert out["loss_qvalue"].dtype == torch.float32
    assert out["loss_qvalue"].item() < 0.1 * first["loss_qvalue"].item(), (first["loss_qvalue"], out["loss_qvalue"])
    assert all(p.dtype == torch.float32 for p in actor.parameters())


def test_bad_update_options_name_the_parameter():
    actor, qnet = make_sac_actor(OBS_DIM, ACTION_SPEC), make_qvalue(OBS_DIM, ACTION_SPEC)
    loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
    with pytest.raises(ValueError, match="adam_impl"):
        make_sac_optimizer(loss, adam_impl="sgd")
    with pytest.raises(ValueError, match="amp_dtype"):
        make_sac_update(loss, make_sac_optimizer(loss), updater, amp_dtype="float64")


@pytest.mark.slow
def test_compiled_update_matches_eager():
    """torch.compile of the whole update (about a minute to compile on a CPU) gives the eager numbers."""
    ref_out, ref_actor = _train(5)
    out, actor = _train(5, compile=True)
    for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
        assert torch.allclose(out[key], ref_out[key], rtol=1e-4, atol=1e-5), (key, out[key], ref_out[key])
    assert _max_param_diff(actor, ref_actor) < 1e-4


@pytest.mark.parametrize("native", [False, True])
def test_bfloat16_on_a_cpu_without_it_warns(monkeypatch, native):
    """Without native bfloat16 (AVX2-only CPUs) oneDNN emulates it: an update ran 8x slower than in float32."""
    import warnings

    from tr_forest.modules import sac

    monkeypatch.setattr(sac, "_cpu_has_bf16", lambda: native)
    actor, qnet = make_sac_actor(OBS_DIM, ACTION_SPEC), make_qvalue(OBS_DIM, ACTION_SPEC)
    loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_sac_update(loss, make_sac_optimizer(loss), updater, amp_dtype="bfloat16")
        make_sac_update(loss, make_sac_optimizer(loss), updater)  # float32: never
    messages = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert len(messages) == (0 if native else 1)
    assert native or "amp_dtype=bfloat16" in messages[0]


def test_updates_reuse_the_stored_controller_command_and_give_the_same_losses():
    """With ``pp_action`` stored at the root and on ``next`` (``store_next_commands``), an update runs Pure Pursuit
    0 times instead of on every sampled state, and its losses are the ones recomputing it gives. Acting, the actor
    still runs it, even when a stale ``pp_action`` sits in the tensordict."""
    from tr_forest.modules import PurePursuit, store_next_commands

    class CountingPurePursuit(PurePursuit):
        calls = 0

        def forward(self, tensordict):
            CountingPurePursuit.calls += 1
            return super().forward(tensordict)

    def losses(store: bool):
        torch.manual_seed(0)
        actor = make_sac_actor(OBS_DIM, ACTION_SPEC, hidden=(64, 64), controller=CountingPurePursuit())
        qnet = make_qvalue(OBS_DIM, ACTION_SPEC, hidden=(64, 64), observe_controller=True)
        loss, updater = make_sac_loss(actor, qnet, ACTION_SPEC)
        optimizer = make_sac_optimizer(loss)
        batch = arc_batch(128)
        with torch.no_grad():
            batch["pp_action"] = actor(batch.clone())["pp_action"]
        if store:
            assert store_next_commands(actor, batch) == ["pp_action", ("next", "pp_action")]
        CountingPurePursuit.calls = 0
        out = [sac_update(loss, optimizer, updater, batch.clone()) for _ in range(3)]
        return out, CountingPurePursuit.calls, actor, batch

    recomputed, calls_recomputed, _, _ = losses(store=False)
    reused, calls_reused, actor, batch = losses(store=True)
    assert calls_recomputed >= 3 and calls_reused == 0
    for a, b in zip(recomputed, reused):
        for key in ("loss_actor", "loss_qvalue", "loss_alpha"):
            assert torch.allclose(a[key], b[key], atol=1e-6), key
    stale = batch.clone()
    stale["pp_action"] = torch.zeros_like(stale["pp_action"])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        acted = actor(stale)["pp_action"]
    assert (acted[:, 1].abs() > 0.01).any()  # recomputed, not the zeros left in the tensordict
    assert store_next_commands(make_sac_actor(OBS_DIM, ACTION_SPEC), batch) == []  # the paper's actor: nothing
