"""A trained policy as it was trained: the policy blocks of its run's ``config.yaml`` under the caller's config,
and the actor weights of its checkpoint. ``recipes/rollout.py`` and ``recipes/evaluate.py`` both build their
policies here, so a checkpoint drives the same way in both.

| function | what |
|---|---|
| :func:`with_training_config` | ``cfg`` with the policy blocks of a run's ``config.yaml``, ``overrides`` on top |
| :func:`build_policy` | ``(actor, policy, notes)`` of ``cfg`` on ``env``, the actor loaded from a checkpoint |
| :func:`sac_has_no_say` | whether the config's policy drives without any SAC output (no checkpoint needed) |
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from tr_forest.io import load_json_or_none
from tr_forest.training import factories as F
from tr_forest.training.config_versions import migrate

# The blocks that shape the policy a checkpoint was trained with, and what it saw (segmenter, centerline,
# carry-over, fork choice, features); they come from the run's config.yaml, the rate it decided at too
# (policy.decision_period, policy.camera_at_decisions: factories.env_blocks). The env block does not: where it
# drives is the caller's choice (held-out worlds, one map).
POLICY_BLOCKS = ("policy", "network", "controller", "blend", "perception")


def sac_has_no_say(cfg) -> bool:
    """True when no SAC output reaches the action: a policy that is not trained (rule-based, oracle, the
    baselines) or a static blend at lambda 0 (Pure Pursuit alone). Such a policy also drives every control tick
    (``factories.decision_period``)."""
    return F.sac_has_no_say(cfg)


def with_training_config(cfg: DictConfig, config_file: str | Path, overrides: Sequence[str] = (),
                         blocks: Sequence[str] = POLICY_BLOCKS) -> DictConfig:
    """``cfg`` with ``blocks`` of the training run's ``config_file`` (the ``config.yaml`` train_sac.py writes
    beside its checkpoints), then the dotlist ``overrides`` on top: a checkpoint drives as it was trained (same
    network, controller prior, blend) unless the caller says otherwise, e.g. ``blend.lambda_static=0.3``.

    A missing ``config_file`` raises FileNotFoundError naming it; ``cfg`` itself is not changed."""
    config_file = Path(config_file)
    if not config_file.is_file():
        raise FileNotFoundError(f"training config {config_file} does not exist (train_sac.py writes config.yaml "
                                "beside actor.pt)")
    trained = OmegaConf.load(config_file)
    migrate(trained)  # a run from before a key changed reads as it was trained
    merged = OmegaConf.merge(cfg, {k: trained[k] for k in blocks if k in trained})
    return OmegaConf.merge(merged, OmegaConf.from_dotlist(list(overrides)))


def build_policy(cfg, env, checkpoint: str | Path | None = None, what: str = "checkpoint") -> tuple:
    """``(actor, policy, notes)`` of ``cfg``'s policy blocks on ``env`` (``factories.make_policy_parts``), the
    actor's weights loaded from ``checkpoint`` (actor.pt or last.pt of train_sac.py) when given.

    Without a checkpoint the config must leave SAC no say (:func:`sac_has_no_say`), else a ValueError naming
    ``what`` (the checkpoint's config key): an untrained actor would drive. ``notes`` collects what a reader of
    the results must know (an actor saved untrained, by its run's ``history.json``); each note is also a
    warning."""
    actor, policy = F.make_policy_parts(cfg, env)
    policy(env.fake_tensordict())  # materialise lazy layers before loading weights
    notes = []
    if checkpoint is not None:
        checkpoint = Path(checkpoint)
        state = F.load_checkpoint(checkpoint)
        actor.load_state_dict(state.get("actor", state) if isinstance(state, dict) else state)
        history = load_json_or_none(checkpoint.parent / "history.json")
        if history is not None and history.get("actor_trained") is False:
            notes.append(f"{checkpoint} holds an untrained actor (its run's history.json: actor_trained=false)")
            warnings.warn(notes[-1], stacklevel=2)
    elif not sac_has_no_say(cfg):
        raise ValueError(f"{what} is required when SAC drives (policy.name=sac and blend lambda > 0); "
                         "for Pure Pursuit alone pass blend.mode=static blend.lambda_static=0.0")
    return actor, policy, notes
