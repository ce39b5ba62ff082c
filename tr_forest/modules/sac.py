"""Soft Actor-Critic for tr-forest: actor, critics, loss, optimiser, replay buffer and one update step.

One module because the whole algorithm should read in one sitting (CleanRL's rule): the networks, the loss keys,
the replay buffer and its checkpoint state are one contract.

The paper's SAC (Section "Network architectures and parameters"): one stochastic actor and two Q-networks,
each three fully connected layers of 256 ReLU units; automatic entropy tuning; gamma 0.99; a replay buffer of
1M transitions; mini-batches of 128; Adam with lr 3e-4. Every default below is one of those numbers, or
TorchRL's ``sota-implementations/sac`` choice where the paper says nothing (tau 0.005, scale_lb 0.1).

Key contract (docs/KEYS.md): the actor reads ``observation`` and writes ``sac_action`` (not
``action``), the critics read ``observation`` + ``sac_action``, and the loss is told so with
``SACLoss.set_keys(action="sac_action")``. The env executes the *blended* ``action``; SAC learns Q(s, a_SAC)
of the MDP whose dynamics include the deterministic Pure Pursuit blend (a residual policy), so the actor's
log-probabilities refer to the action it actually sampled.

Typical use (one factory call per part, as in the recipe)::

    actor = make_sac_actor(env.observation_spec, env.action_spec)
    qnet = make_qvalue(env.observation_spec, env.action_spec)
    loss, updater = make_sac_loss(actor, qnet, env.action_spec)
    optimizer = make_sac_optimizer(loss)
    rb = make_replay_buffer(scratch_dir="runs/rb")
    rb.extend(data.reshape(-1).select(*loss.in_keys))
    metrics = sac_update(loss, optimizer, updater, rb.sample())
"""

from __future__ import annotations

import contextlib
import functools
import warnings
from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import (
    Bounded,
    Composite,
    LazyMemmapStorage,
    LazyTensorStorage,
    TensorDictReplayBuffer,
    TensorSpec,
)
from torchrl.data.replay_buffers import RandomSampler
from torchrl.envs import TensorDictPrimer
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, LSTMModule, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate, group_optimizers

from tr_forest import validation as V

OBSERVATION_KEY = "observation"
SAC_ACTION_KEY = "sac_action"
CONTROLLER_ACTION_KEY = "pp_action"
# the recurrent actor (make_sac_actor(recurrent_hidden_size > 0)): the LSTM's output, and its state carried across
# steps by the env's TensorDictPrimer (recurrent_primer) and zeroed by LSTMModule where InitTracker's is_init is set
MEMORY_KEY = "observation_memory"
RECURRENT_STATE_KEYS = ("recurrent_state_h", "recurrent_state_c")
LOSS_FUNCTIONS = ("l1", "l2", "smooth_l1")
# torch.optim.Adam implementations: the per-parameter loop (torch's default on CPU tensors), one multi-tensor
# kernel per step (foreach), or one fused kernel (fused). Same algorithm; they differ in float rounding only.
AMP_DTYPES = ("bfloat16", "float16")  # torch.autocast dtypes of the loss forward (sac_update)
ADAM_IMPLS = {"for_loop": {"foreach": False}, "foreach": {"foreach": True}, "fused": {"fused": True}}


# Bad config, wrong spec types included, raises ValueError naming the parameter (project convention), hence
# the TRY004 waivers below.
def _feature_dim(spec_or_dim: int | TensorSpec, name: str, key: str) -> int:
    """Last-dim size of a flat input, from an int, a spec, or a Composite holding ``key``."""
    if isinstance(spec_or_dim, bool):
        raise ValueError(f"{name} must be an int or a TensorSpec, got a bool")  # noqa: TRY004
    if isinstance(spec_or_dim, int):
        dim = spec_or_dim
    elif isinstance(spec_or_dim, Composite):
        if key not in spec_or_dim.keys(True):
            raise ValueError(
                f"{name} is a Composite without a {key!r} entry (has {list(spec_or_dim.keys())})"
            )
        dim = spec_or_dim[key].shape[-1]
    elif isinstance(spec_or_dim, TensorSpec):
        if len(spec_or_dim.shape) == 0:
            raise ValueError(f"{name} must have at least one dimension, got shape {tuple(spec_or_dim.shape)}")
        dim = spec_or_dim.shape[-1]
    else:
        raise ValueError(f"{name} must be an int or a TensorSpec, got {type(spec_or_dim).__name__}")  # noqa: TRY004
    if dim <= 0:
        raise ValueError(f"{name} must give a positive feature size, got {dim}")
    return int(dim)


def _bounded_action_spec(action_spec: TensorSpec) -> Bounded:
    """The Bounded (v, omega) spec; TanhNormal needs finite bounds, so anything else is a config error."""
    if isinstance(action_spec, Composite):
        if "action" not in action_spec.keys(True):
            raise ValueError("action_spec is a Composite without an 'action' entry")
        action_spec = action_spec["action"]
    if not isinstance(action_spec, Bounded):
        raise ValueError(  # noqa: TRY004
            f"action_spec must be a torchrl.data.Bounded spec (TanhNormal needs finite bounds), "
            f"got {type(action_spec).__name__}"
        )
    return action_spec


class ControllerPriorNet(nn.Module):
    """(observation, controller command) -> (loc, scale) of a TanhNormal centred on the controller's command.

    The residual-policy form of the actor (Silver et al. 2018, "Residual Policy Learning"; Johannink et al.
    2019): the pre-tanh mean is ``atanh(u_c) + f(observation, u_c)``, where ``u_c`` is the controller's command
    (Pure Pursuit's ``pp_action``) mapped to [-1, 1] over the action box, and ``f`` is the paper's 3x256 MLP
    with its last layer zero-initialised. So at initialisation the deterministic action tanh(loc) *is* the
    controller's command and SAC learns a correction to it, instead of starting from an arbitrary tanh(loc)
    that the convex blend then averages with Pure Pursuit (what made the plain actor under-steer, see
    artifacts/SAC_RESULTS.md). Samples are still a TanhNormal over the action box, so SACLoss, its
    log-probabilities and the critics are unchanged.

    ``u_c`` is kept ``prior_margin`` inside (-1, 1) before atanh because a saturated command (|omega| at its
    limit) has an infinite pre-tanh value; 1e-3 caps the prior's pre-tanh mean at +-3.8, i.e. 99.9 % of the
    half range, a loss of at most 0.1 % of the command.
    """

    def __init__(
        self,
        obs_dim: int,
        action_spec: Bounded,
        hidden: Sequence[int],
        scale_lb: float,
        prior_margin: float = 1e-3,
    ) -> None:
        super().__init__()
        V.check_float("prior_margin", prior_margin, 0, 0.5, low_open=True, high_open=True)
        action_dim = action_spec.shape[-1]
        self.mlp = MLP(in_features=obs_dim + action_dim, out_features=2 * action_dim, num_cells=list(hidden),
                       activation_class=nn.ReLU)
        last = [m for m in self.mlp.modules() if isinstance(m, nn.Linear)][-1]
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.extractor = NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=scale_lb)
        self.register_buffer("low", action_spec.space.low.clone().float())
        self.register_buffer("high", action_spec.space.high.clone().float())
        self.prior_margin = float(prior_margin)

    def forward(self, observation: torch.Tensor, prior_action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        unit = 2.0 * (prior_action.to(self.low) - self.low) / (self.high - self.low) - 1.0
        unit = unit.clamp(-1.0 + self.prior_margin, 1.0 - self.prior_margin)
        residual_loc, scale = self.extractor(self.mlp(observation, unit))
        return torch.atanh(unit) + residual_loc, scale


class StoredCommandController(TensorDictModuleBase):
    """The controller inside a controller-prior actor (``make_sac_actor(controller=...)``). Acting, it runs the
    controller. Inside an update (:func:`reuse_stored_commands`), it reuses a ``pp_action`` already in the
    tensordict: the command stored with the transition (the collector's, at the root; the training loop's,
    :func:`store_next_commands`, on ``next``).

    Why: Pure Pursuit has no parameters, so its command on a stored state never changes. Recomputing it in every
    update meant 256 runs of its obstacle avoidance and arc check per gradient step, for batch 128, root and
    ``next``. That was most of a training step's time (``benchmarks/sac_speed.py``). A transition without a
    stored command (a replay buffer saved before this) is computed as before."""

    def __init__(self, controller: TensorDictModuleBase):
        super().__init__()
        self.controller = controller
        self.in_keys, self.out_keys = list(controller.in_keys), list(controller.out_keys)
        self.reuse_stored = False

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.reuse_stored and CONTROLLER_ACTION_KEY in tensordict:
            return tensordict
        return self.controller(tensordict)


def _stored_command_controllers(module: nn.Module) -> list[StoredCommandController]:
    # SACLoss keeps its actor_network outside its registered submodules (its parameters are functional copies)
    actor = getattr(module, "actor_network", None)
    modules = [*module.modules(), *(actor.modules() if isinstance(actor, nn.Module) else ())]
    return list({id(m): m for m in modules if isinstance(m, StoredCommandController)}.values())


@contextlib.contextmanager
def reuse_stored_commands(module: nn.Module):
    """Inside the block, the controllers of ``module`` (an actor, or a loss holding one) reuse stored commands."""
    controllers = _stored_command_controllers(module)
    for c in controllers:
        c.reuse_stored = True
    try:
        yield
    finally:
        for c in controllers:
            c.reuse_stored = False


@torch.no_grad()
def store_next_commands(actor: nn.Module, data: TensorDictBase) -> list:
    """Write the controller's command on the ``next`` states of ``data`` (flat batch of transitions) as
    ``("next", "pp_action")``, once per transition before ``rb.extend``, so updates reuse it. Returns the keys to
    store beside ``loss.in_keys`` (none when ``actor`` runs no controller)."""
    controllers = _stored_command_controllers(actor)
    if not controllers:
        return []
    nxt = data.get("next")
    data.set(("next", CONTROLLER_ACTION_KEY), controllers[0].controller(nxt.clone(False))[CONTROLLER_ACTION_KEY])
    return [CONTROLLER_ACTION_KEY, ("next", CONTROLLER_ACTION_KEY)]


def make_recurrent_memory(obs_dim: int, hidden_size: int) -> LSTMModule:
    """The recurrent actor's memory: TorchRL's ``LSTMModule`` (one layer of ``hidden_size`` cells) over
    ``observation``, writing ``observation_memory`` (its output, what the actor's MLP reads) and the next state
    ``("next", "recurrent_state_h" / "recurrent_state_c")``. Where ``is_init`` (InitTracker) is True it starts from
    zeros. The env carries the state from one step to the next: :func:`recurrent_primer`.

    Why the loss runs it one step from a stored state (R2D2's "stored state", without burn-in) and not over
    sequences (``set_recurrent_mode(True)`` on ``[batch, time]`` slices): each transition the collector writes
    holds the state the actor acted from (``recurrent_state_h/c`` at the root) and the one it handed on
    (``("next", ...)``), so a flat transition is a complete input of the actor at both states and everything that
    samples transitions (the uniform replay buffer, the demonstrations' mixed batches, checkpoints of the buffer)
    stays as it is. What it costs: the gradient reaches the LSTM through one step only (what the current step
    makes of the stored state and observation, not how earlier steps should have written the state), and a
    stored state was written by an older actor (R2D2's staleness; it has no burn-in to refresh it). Sequence
    training would need a ``SliceSampler`` over trajectories and the recurrent mode in the loss.
    """
    obs_dim = V.check_int("observation size", obs_dim, low=1)
    hidden_size = V.check_int("recurrent_hidden_size", hidden_size, low=1)
    return LSTMModule(input_size=obs_dim, hidden_size=hidden_size,
                      in_keys=[OBSERVATION_KEY, *RECURRENT_STATE_KEYS],
                      out_keys=[MEMORY_KEY, *(("next", k) for k in RECURRENT_STATE_KEYS)])


def recurrent_primer(hidden_size: int) -> TensorDictPrimer:
    """The env's ``TensorDictPrimer`` of the recurrent actor's state (``recurrent_state_h``, ``recurrent_state_c``,
    each ``(1, hidden_size)``): zeros at reset, the actor's ``("next", ...)`` carried to the next step. TorchRL's
    own ``LSTMModule.make_tensordict_primer``, of an LSTM of the same size (the primer does not depend on the
    input size), so the env can be built before the actor."""
    return make_recurrent_memory(1, hidden_size).make_tensordict_primer()


def actor_is_recurrent(actor: nn.Module) -> bool:
    """Whether ``actor`` (or a policy chain holding it) has the recurrent memory (an ``LSTMModule``)."""
    return any(isinstance(m, LSTMModule) for m in actor.modules())


@torch.no_grad()
def write_recurrent_states(actor: nn.Module, data: TensorDictBase) -> TensorDictBase:
    """Fill the LSTM states of a time-ordered flat rollout ``data`` ([T], one env, episodes marked by ``is_init``)
    driven by another policy (the demonstrations: Pure Pursuit alone, whose steps leave the primer's zeros): the
    state at each step is what ``actor``'s memory makes of the observations since the episode began, as if it had
    ridden along, and ``("next", ...)`` the state after the step. So a demonstration transition reads to the loss
    as an online one does (stored states, :func:`make_recurrent_memory`). ``data`` unchanged without a memory."""
    lstms = [m for m in actor.modules() if isinstance(m, LSTMModule)]
    if not lstms:
        return data
    lstm = lstms[0]
    h_key, c_key = lstm.in_keys[1], lstm.in_keys[2]
    n = data.shape[0]
    hidden = lstm.lstm.hidden_size
    h = torch.zeros(1, hidden)
    c = torch.zeros(1, hidden)
    hs, cs, next_hs, next_cs = [], [], [], []
    for t in range(n):
        step = data[t].select(OBSERVATION_KEY, "is_init").clone(False)
        if bool(step.get("is_init").any()):
            h, c = torch.zeros_like(h), torch.zeros_like(c)
        step.set(h_key, h)
        step.set(c_key, c)
        lstm(step)
        hs.append(h)
        cs.append(c)
        h, c = step.get(("next", h_key)), step.get(("next", c_key))
        next_hs.append(h)
        next_cs.append(c)
    data.set(h_key, torch.stack(hs))
    data.set(c_key, torch.stack(cs))
    data.set(("next", h_key), torch.stack(next_hs))
    data.set(("next", c_key), torch.stack(next_cs))
    return data


def make_sac_actor(
    observation: int | TensorSpec,
    action_spec: TensorSpec,
    hidden: Sequence[int] = (256, 256, 256),
    scale_lb: float = 0.1,
    controller: TensorDictModuleBase | None = None,
    recurrent_hidden_size: int = 0,
) -> ProbabilisticActor:
    """Build the SAC actor: ``observation`` -> TanhNormal over the action box -> ``sac_action``.

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``observation`` | (required) | - | the observation size, or a spec whose last dim is it (a Composite such as ``env.observation_spec`` is searched for its ``"observation"`` entry). |
    | ``action_spec`` | (required) | - | a ``Bounded`` spec for (v m/s, omega rad/s) (or a Composite holding ``"action"``); the TanhNormal is squashed to exactly these bounds, so samples always respect them. |
    | ``hidden`` | (256, 256, 256) | - | hidden layer widths; the paper's three layers of 256 ReLU units. |
    | ``scale_lb`` | 0.1 | - | lower bound of the Gaussian scale (before tanh): keeps early exploration from collapsing. |
    | ``controller`` | None | - | ``None`` (the paper's actor: an MLP of ``observation``), or a module writing ``pp_action`` (``PurePursuit``, ``NaiveWaypointController``): the actor then runs it first and centres its distribution on that command (``ControllerPriorNet``). The controller becomes part of the actor, so SACLoss recomputes ``pp_action`` on ``next`` states too, and the policy chain is ``make_policy(actor, None, blend)``. |
    | ``recurrent_hidden_size`` | 0 | cells | 0: no memory. > 0: a recurrent actor (the stand-in for the paper's reference [46]): an LSTM of this many cells over ``observation`` first (:func:`make_recurrent_memory`), and the MLP (or ``ControllerPriorNet``, with ``pp_action``) reads its output ``observation_memory`` instead of ``observation``. The actor then also reads ``recurrent_state_h``, ``recurrent_state_c`` and ``is_init`` and writes their ``next`` values; the env needs :func:`recurrent_primer` (``factories.env_blocks`` adds it). |

    Returns:
        A ``ProbabilisticActor`` reading ``observation`` (plus the controller's inputs) and writing ``loc``,
        ``scale`` and ``sac_action`` (plus ``pp_action``); it samples under ``ExplorationType.RANDOM``
        (training) and returns ``tanh(loc)`` scaled to the bounds under ``DETERMINISTIC`` (evaluation).
    """
    obs_dim = _feature_dim(observation, "observation", OBSERVATION_KEY)
    action_spec = _bounded_action_spec(action_spec)
    hidden = V.check_int_list("hidden", hidden, low=1)
    V.check_float("scale_lb", scale_lb, 0, low_open=True)
    recurrent_hidden_size = V.check_int("recurrent_hidden_size", recurrent_hidden_size, low=0)
    action_dim = action_spec.shape[-1]
    memory = [] if recurrent_hidden_size == 0 else [make_recurrent_memory(obs_dim, recurrent_hidden_size)]
    net_in, net_dim = (MEMORY_KEY, recurrent_hidden_size) if memory else (OBSERVATION_KEY, obs_dim)
    if controller is None:
        net = nn.Sequential(
            MLP(in_features=net_dim, out_features=2 * action_dim, num_cells=hidden, activation_class=nn.ReLU),
            NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=scale_lb),
        )
        parts = [TensorDictModule(net, in_keys=[net_in], out_keys=["loc", "scale"])]
    else:
        if CONTROLLER_ACTION_KEY not in controller.out_keys:
            raise ValueError(
                f"controller must write {CONTROLLER_ACTION_KEY!r}, but its out_keys are {controller.out_keys}"
            )
        prior_net = ControllerPriorNet(net_dim, action_spec, hidden, scale_lb)
        parts = [
            StoredCommandController(controller),
            TensorDictModule(prior_net, in_keys=[net_in, CONTROLLER_ACTION_KEY], out_keys=["loc", "scale"]),
        ]
    module = parts[0] if len(parts) == 1 and not memory else TensorDictSequential(*memory, *parts)
    return ProbabilisticActor(
        module,
        in_keys=["loc", "scale"],
        out_keys=[SAC_ACTION_KEY],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={
            "low": action_spec.space.low,
            "high": action_spec.space.high,
            "tanh_loc": False,
        },
        default_interaction_type=ExplorationType.RANDOM,
        return_log_prob=False,
    )


def make_qvalue(
    observation: int | TensorSpec,
    action: int | TensorSpec,
    hidden: Sequence[int] = (256, 256, 256),
    observe_controller: bool = False,
    layer_norm: bool = False,
) -> ValueOperator:
    """Build one soft Q-network Q(observation, sac_action) -> ``state_action_value`` [..., 1].

    ``SACLoss`` copies it into ``num_qvalue_nets`` (two, as in the paper) independently initialised,
    vmapped critics and keeps their target copies.

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``observation`` | (required) | - | the observation size or a spec (see ``make_sac_actor``). |
    | ``action`` | (required) | - | the action size or the action spec (its last dim is used). |
    | ``hidden`` | (256, 256, 256) | - | hidden layer widths; the paper's three layers of 256 ReLU units. |
    | ``observe_controller`` | False | - | also read ``pp_action``, i.e. Q(observation, sac_action, pp_action). Use it with a controller-prior actor (``make_sac_actor(controller=...)``), which writes ``pp_action`` on every state SACLoss scores, ``next`` included: the critic then sees directly how far SAC's action is from the controller's, instead of having to infer the controller's command from the observation. |
    | ``layer_norm`` | False | - | a ``LayerNorm`` after each hidden ``Linear`` (Linear -> LayerNorm -> ReLU, TorchRL's ``MLP(norm_class=)``): RLPD's critics (Ball et al. 2023), which keep Q-values from blowing up when many updates per frame (``optim.utd_ratio``) extrapolate from little data. False: the paper's plain critics, as before. |
    """
    obs_dim = _feature_dim(observation, "observation", OBSERVATION_KEY)
    action_dim = _feature_dim(action, "action", "action")
    hidden = V.check_int_list("hidden", hidden, low=1)
    layer_norm = V.check_bool("layer_norm", layer_norm)
    in_keys = [OBSERVATION_KEY, SAC_ACTION_KEY] + ([CONTROLLER_ACTION_KEY] if observe_controller else [])
    # LayerNorm has no random init (weight 1, bias 0): the Linear layers draw the same numbers with it or without
    norm = {"norm_class": nn.LayerNorm, "norm_kwargs": [{"normalized_shape": h} for h in hidden]} if layer_norm else {}
    return ValueOperator(
        MLP(in_features=obs_dim + action_dim * len(in_keys[1:]), out_features=1, num_cells=hidden,
            activation_class=nn.ReLU, **norm),
        in_keys=in_keys,
        # ValueOperator names its output "state_value" unless an in_key is literally "action"; SACLoss reads
        # "state_action_value", so without this the critic output is silently missing from the loss.
        out_keys=["state_action_value"],
    )


def make_sac_loss(
    actor: ProbabilisticActor,
    qnet: TensorDictModule,
    action_spec: TensorSpec,
    gamma: float = 0.99,
    alpha_init: float = 1.0,
    target_entropy: str | float = "auto",
    loss_function: str = "l2",
    tau: float = 0.005,
    vmap_critics: bool = True,
) -> tuple[SACLoss, SoftUpdate]:
    """Build the SAC v2 loss (no V-network) trained on ``sac_action``, and its Polyak target updater.

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``actor`` | (required) | - | from ``make_sac_actor``. |
    | ``qnet`` | (required) | - | from ``make_qvalue``; the loss holds two copies (the paper's twin critics, min of both in eq. 7). |
    | ``action_spec`` | (required) | - | the action spec; used by ``target_entropy="auto"`` (= -action_dim). |
    | ``gamma`` | 0.99 | - | discount factor (paper: 0.99), set through ``make_value_estimator`` because ``SACLoss(gamma=)`` raises in TorchRL 0.14. Its TD(0) estimator discounts the bootstrap by ``gamma ** steps_to_next_obs`` where a batch has that key (n-step transitions, ``tr_forest.training.n_step``), by ``gamma`` otherwise. |
    | ``alpha_init`` | 1.0 | - | initial entropy temperature; alpha is learned (the paper's automatic tuning). |
    | ``target_entropy`` | "auto" | - | ``"auto"`` or a float. |
    | ``loss_function`` | "l2" | - | critic regression loss, ``"l2"`` is the paper's squared soft Bellman residual (eq. 6). |
    | ``tau`` | 0.005 | - | Polyak rate of the target critics (target <- (1 - tau) target + tau online). |
    | ``vmap_critics`` | True | - | True (TorchRL's default): SACLoss runs the two critics as one ``torch.vmap``-ed ensemble (batched matmuls); False: a plain loop over them (``SACLoss(deactivate_vmap=True)``). The same maths; on one CPU thread the loop is faster because the batched matmul of the vmapped critics' transposed weights runs at about a third of the speed of a plain matmul (benchmarks/sac_speed.py). |

    Returns:
        ``(loss, updater)``; call ``updater.step()`` after every optimiser step (``sac_update`` does).
    """
    V.check_float("gamma", gamma, 0, 1, low_open=True)
    V.check_float("tau", tau, 0, 1, low_open=True)
    V.check_float("alpha_init", alpha_init, 0, low_open=True)
    V.check_choice("loss_function", loss_function, LOSS_FUNCTIONS)
    if not (target_entropy == "auto" or isinstance(target_entropy, (int, float))):
        raise ValueError(f"target_entropy must be 'auto' or a number, got {target_entropy!r}")
    loss = SACLoss(
        actor_network=actor,
        qvalue_network=qnet,
        num_qvalue_nets=2,
        loss_function=loss_function,
        alpha_init=alpha_init,
        fixed_alpha=False,
        target_entropy=target_entropy,
        action_spec=_bounded_action_spec(action_spec),
        deactivate_vmap=not vmap_critics,
    )
    loss.set_keys(action=SAC_ACTION_KEY)
    loss.make_value_estimator(gamma=gamma)
    return loss, SoftUpdate(loss, tau=tau)


def make_sac_optimizer(loss: SACLoss, lr: float = 3e-4, adam_impl: str = "for_loop") -> torch.optim.Optimizer:
    """Three Adams (actor, critics, log-alpha) grouped so one ``step()``/``zero_grad()`` drives them all.

    Separate optimisers keep the per-group Adam statistics apart, as in TorchRL's SAC recipe; the paper uses
    the same lr (3e-4) for all three.

    ``adam_impl`` (one of ``ADAM_IMPLS``): "for_loop" (torch's default for CPU tensors: a Python loop over the
    parameters, ~2.5 ms of a 1-thread update), "foreach" or "fused" (one kernel for all parameters, ~0.3 ms;
    benchmarks/sac_speed.py). The same Adam; the float rounding differs, so a run is not bit-identical to a
    "for_loop" run.
    """
    V.check_float("lr", lr, 0, low_open=True)
    V.check_choice("adam_impl", adam_impl, tuple(ADAM_IMPLS))
    kw = {"lr": lr, **ADAM_IMPLS[adam_impl]}
    optimizers = [
        torch.optim.Adam(list(loss.actor_network_params.flatten_keys().values()), **kw),
        torch.optim.Adam(list(loss.qvalue_network_params.flatten_keys().values()), **kw),
    ]
    if loss.log_alpha.requires_grad:
        optimizers.append(torch.optim.Adam([loss.log_alpha], **kw))
    return group_optimizers(*optimizers)


def make_replay_buffer(
    size: int = 1_000_000,
    batch_size: int = 128,
    scratch_dir: str | None = None,
) -> TensorDictReplayBuffer:
    """Uniform replay buffer of transitions (paper: 1M capacity, batches of 128).

    Parameters:

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``size`` | 1000000 | - | capacity in transitions. |
    | ``batch_size`` | 128 | - | transitions per ``sample()``. |
    | ``scratch_dir`` | None | - | if given, a ``LazyMemmapStorage`` backed by files there (1M transitions need not fit in RAM; files are sparse until written). ``existsok=True`` so a re-run with the same directory does not fail. ``None`` keeps everything in memory (``LazyTensorStorage``, fastest to sample). |

    Extend it with ``data.reshape(-1).select(*loss.in_keys)``: only the keys the loss reads are worth 1M
    copies. ``sample()`` returns a TensorDict of ``[batch_size]`` with an extra ``index`` entry.
    """
    V.check_int("size", size, low=1)
    V.check_int("batch_size", batch_size, low=1)
    if scratch_dir is None:
        storage = LazyTensorStorage(size)
    else:
        storage = LazyMemmapStorage(size, scratch_dir=scratch_dir, existsok=True)
    return TensorDictReplayBuffer(storage=storage, sampler=RandomSampler(), batch_size=batch_size)


def replay_buffer_state(rb: TensorDictReplayBuffer) -> dict:
    """What a checkpoint needs of ``rb``: the filled part of its storage only (``len(rb)`` transitions, copied),
    the writer's cursor and the sampler's state. ``rb.state_dict()`` holds the whole preallocated storage (a
    1M-slot buffer after 600 frames wrote a 1.2 GB ``last.pt``); this is about ``len(rb)`` x the bytes of one
    transition. Plain tensors, numbers and dicts: it loads with ``weights_only=True``."""
    storage = rb._storage
    n = len(storage)
    state = {k: v for k, v in rb.state_dict().items() if k != "_storage"}
    data = None
    if n:  # a copy (not a view: torch.save would write the whole underlying storage of a view)
        data = storage.get(torch.arange(n)).apply(lambda t: t.as_subclass(torch.Tensor).clone())
        data = data.to_dict()
    state["_filled_storage"] = {"len": n, "max_size": storage.max_size, "data": data}
    return state


def load_replay_buffer_state(rb: TensorDictReplayBuffer, state: dict) -> None:
    """Restore what :func:`replay_buffer_state` saved into an empty ``rb`` of the same capacity: the same
    transitions at the same indices, the same cursor, so sampling continues exactly (given the same torch RNG
    state). A full ``rb.state_dict()`` (older checkpoints) loads as TorchRL loads it."""
    if "_filled_storage" not in state:
        rb.load_state_dict(state)
        return
    filled = state["_filled_storage"]
    storage = rb._storage
    if filled["max_size"] != storage.max_size:
        raise ValueError(f"the checkpoint's replay buffer holds {filled['max_size']} slots but this one "
                         f"{storage.max_size} (replay_buffer.size must be the run's)")
    if len(storage):
        raise ValueError(f"load_replay_buffer_state needs an empty buffer, this one holds {len(storage)} items")
    n = filled["len"]
    if n:
        storage.set(torch.arange(n), TensorDict(filled["data"], batch_size=[n]))
    rb.load_state_dict({**{k: v for k, v in state.items() if k != "_filled_storage"},
                        "_storage": storage.state_dict()})


def prior_penalty(loss: SACLoss, batch: TensorDictBase, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
    """The mean over ``batch`` of ``|tanh(loc) - u_c|^2``: the actor's deterministic action against the
    controller's command ``u_c`` (``pp_action``), both mapped to [-1, 1] over the action box [``low``, ``high``].
    TD3+BC's behaviour-cloning term (Fujimoto & Gu 2021) with Pure Pursuit as the behaviour: it keeps the actor's
    mean near the controller wherever the critic does not pay for leaving it. Needs the residual actor
    (``ControllerPriorNet``), which writes the command it is centred on."""
    actor = loss.actor_network
    td = batch.select(*actor.in_keys, strict=False).clone(False)
    with loss.actor_network_params.to_module(actor):
        actor.get_dist(td)
    if CONTROLLER_ACTION_KEY not in td.keys():  # noqa: SIM118 (a TensorDict has no __contains__)
        raise ValueError("optim.bc_weight > 0 needs the residual actor (network.controller_prior=true): the plain "
                         "actor is not centred on the controller's command")
    unit = 2.0 * (td.get(CONTROLLER_ACTION_KEY).detach() - low) / (high - low) - 1.0
    return (torch.tanh(td.get("loc")) - unit).pow(2).sum(-1).mean()


def sac_update(
    loss: SACLoss,
    optimizer: torch.optim.Optimizer,
    updater: SoftUpdate,
    batch: TensorDictBase,
    train_actor: bool = True,
    amp_dtype: torch.dtype | None = None,
    bc_weight: float = 0.0,
    action_bounds: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> TensorDictBase:
    """One SAC gradient step on ``batch``: losses -> backward -> Adam steps -> Polyak target update.

    The three losses touch disjoint parameters (SACLoss detaches the critics inside the actor loss and the
    entropy inside the alpha loss), so one backward of their sum equals three separate backwards.

    ``train_actor=False`` backpropagates the critic loss only, so the actor and alpha keep their values (Adam
    skips parameters without a gradient): the recipe's critic warm-up (``optim.actor_delay_frames``). Why:
    Adam moves every parameter by about lr per step whatever the gradient's size, so an actor following the
    action-gradient of a critic that has seen a few hundred transitions drifts fast (an example in
    ``artifacts/SAC_RESULTS.md``, "Why the critic warm-up").

    ``bc_weight`` > 0 (``optim.bc_weight``) adds ``bc_weight * |loss_actor| * prior_penalty`` to the actor's
    loss, ``action_bounds`` = (low, high) of the action box. Scaling by ``|loss_actor|`` (about the mean |Q|) is
    TD3+BC's normalisation: its objective ``-alpha_bc Q / mean|Q| + penalty`` times ``mean|Q| / alpha_bc`` is this one
    with ``bc_weight = 1 / alpha_bc``, so the weight does not depend on the reward's scale (TD3+BC's alpha_bc = 2.5
    is ``bc_weight`` 0.4). Logged as ``loss_prior`` (the penalty alone).

    ``amp_dtype`` (e.g. ``torch.bfloat16``): run the loss forward under ``torch.autocast`` with that dtype, so
    the matmuls run in it (bfloat16 uses the CPU's AMX/AVX-512-BF16 units where it has them) while parameters,
    gradients and Adam stay float32. ``None``: float32 throughout.

    Returns:
        The detached loss TensorDict: ``loss_actor``, ``loss_qvalue``, ``loss_alpha``, ``alpha``, ``entropy``
        (and ``loss_prior`` with ``bc_weight`` > 0 when the actor trains).
    """
    with reuse_stored_commands(loss), torch.autocast(loss.log_alpha.device.type, dtype=amp_dtype,
                                                     enabled=amp_dtype is not None):
        loss_td = loss(batch)
        penalty = (prior_penalty(loss, batch, *action_bounds) if train_actor and bc_weight > 0 else None)
    if train_actor:
        total = loss_td["loss_actor"] + loss_td["loss_qvalue"] + loss_td["loss_alpha"]
        if penalty is not None:
            total = total + bc_weight * loss_td["loss_actor"].detach().abs() * penalty
            loss_td.set("loss_prior", penalty)
    else:
        total = loss_td["loss_qvalue"]
    total.backward()
    optimizer.step()
    optimizer.zero_grad(set_to_none=True)
    updater.step()
    return loss_td.detach()


def _cpu_has_bf16() -> bool:
    """Whether this CPU runs bfloat16 matmuls natively (oneDNN's check: AVX-512-BF16 or AMX)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):  # a build without oneDNN: assume not
        return False


def make_sac_update(
    loss: SACLoss,
    optimizer: torch.optim.Optimizer,
    updater: SoftUpdate,
    compile: bool = False,
    compile_mode: str | None = None,
    amp_dtype: torch.dtype | str | None = None,
    bc_weight: float = 0.0,
    action_spec: Bounded | None = None,
) -> Callable[..., TensorDictBase]:
    """``update(batch, train_actor=True)``: ``sac_update`` bound to its parts, eager or ``torch.compile``-d.

    ``compile=True`` compiles the whole update (loss, backward, Adam steps, target update) with TorchRL's
    ``compile_with_warmup`` (the first call runs eager), as TorchRL's sota SAC does. Dynamo cannot trace
    ``backward()``, so the update is four graphs: the loss with its backward (AOTAutograd), the optimiser step
    and the target update; ``train_actor`` True and False are two specialisations. The first compiled call
    takes tens of seconds on a CPU; ``compile_mode`` goes to ``torch.compile`` (None: its default; the
    cudagraph modes do nothing on a CPU). ``amp_dtype``: see ``sac_update``; also its name ("bfloat16",
    "float16") as a config gives it. ``bc_weight`` (>= 0) and the ``action_spec`` it needs: see ``sac_update``.
    """
    bc_weight = V.check_float("optim.bc_weight", bc_weight, 0.0)
    bounds = None
    if bc_weight > 0:
        if action_spec is None:
            raise ValueError("bc_weight > 0 needs the action_spec (the box the penalty maps actions over)")
        bounds = (action_spec.space.low.clone().float(), action_spec.space.high.clone().float())
    if isinstance(amp_dtype, str):
        if amp_dtype not in AMP_DTYPES:
            raise ValueError(f"amp_dtype must be None or one of {AMP_DTYPES}, got {amp_dtype!r}")
        amp_dtype = getattr(torch, amp_dtype)
    if amp_dtype is torch.bfloat16 and loss.log_alpha.device.type == "cpu" and not _cpu_has_bf16():
        # measured: 188 ms per update against 24 ms in float32 on an AVX2-only AMD EPYC (one thread)
        warnings.warn("amp_dtype=bfloat16 on a CPU without native bfloat16 (AVX-512-BF16 / AMX): oneDNN emulates "
                      "it and an update runs about 8x slower than in float32; leave optim.amp_dtype null here",
                      RuntimeWarning, stacklevel=2)
    update = functools.partial(sac_update, loss, optimizer, updater, amp_dtype=amp_dtype, bc_weight=bc_weight,
                               action_bounds=bounds)
    if not compile:
        return update
    from torchrl._utils import compile_with_warmup

    return compile_with_warmup(update, mode=compile_mode, warmup=1)
