"""The deterministic policy chain exported to ONNX (``export_policy``) and run on a TensorDict
(``OnnxPolicy``); ``policy_parity`` compares it with the eager chain. See ``tr_forest.export``."""

from __future__ import annotations

import copy
import os
from collections.abc import Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.segmenters.onnx import onnx_session

POLICY_OUTPUTS = ("action", "sac_action", "pp_action", "blend_lambda")


def input_name(key) -> str:
    """The ONNX input name of a TensorDict key: nested keys joined by "_" (as TorchRL's export tutorial)."""
    return "_".join(key) if isinstance(key, tuple) else key


# ------------------------------------------------------------------------------------------------- policy
def export_policy(policy: nn.Module, example: TensorDictBase, path: str | os.PathLike,
                  outputs: Sequence[str] = POLICY_OUTPUTS) -> list[str]:
    """Write the deterministic ``policy`` (a TensorDictModule chain, e.g. ``make_policy_parts(...)[1]``) to
    ``path`` as ONNX; ``example`` is one (unbatched) TensorDict holding its ``in_keys``. Returns the input names.

    The chain runs under ``ExplorationType.DETERMINISTIC`` (the actor's ``tanh(loc)``), as in evaluation. The
    policy itself is left as it was (a copy is exported). A recurrent actor (``network.recurrent``) is refused: its
    LSTM state is an input and an output of every step, which this export and ``OnnxPolicy`` do not carry."""
    from tr_forest.modules import actor_is_recurrent

    if actor_is_recurrent(policy):
        raise ValueError("export_policy does not support the recurrent actor (network.recurrent.hidden_size > 0): "
                         "its LSTM state would have to be an input and an output of every step")
    module = copy.deepcopy(policy).select_out_keys(*outputs)
    kwargs = {input_name(k): example.get(k) for k in policy.in_keys}
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        program = torch.export.export(module, args=(), kwargs=kwargs, strict=False)
        onnx_program = torch.onnx.export(program, kwargs=kwargs, dynamo=True, output_names=list(outputs))
    onnx_program.save(str(path))
    return list(kwargs)


class OnnxPolicy(TensorDictModuleBase):
    """An exported policy chain as a TorchRL policy (so ``env.rollout`` and collectors take it): reads the ONNX
    file's inputs from an unbatched TensorDict (``in_keys``: the top-level observation keys) and writes
    ``POLICY_OUTPUTS`` back as tensors."""

    def __init__(self, path: str | os.PathLike, threads: int = 1):
        super().__init__()
        self.session = onnx_session(path, threads)
        self.input_names = [i.name for i in self.session.get_inputs()]
        self.output_names = [o.name for o in self.session.get_outputs()]
        self.in_keys, self.out_keys = list(self.input_names), list(self.output_names)

    def forward(self, td: TensorDictBase) -> TensorDictBase:
        feed = {name: td.get(name).numpy() for name in self.input_names}
        for name, value in zip(self.output_names, self.session.run(None, feed), strict=True):
            td.set(name, torch.from_numpy(value))
        return td


def policy_parity(policy: nn.Module, exported: OnnxPolicy, tds: Sequence[TensorDictBase]) -> dict:
    """Largest |exported - eager| of each of ``POLICY_OUTPUTS`` over the TensorDicts ``tds`` (deterministic)."""
    gaps = dict.fromkeys(exported.output_names, 0.0)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        for td in tds:
            eager, onnx = policy(td.clone()), exported(td.clone())
            for key in gaps:
                gaps[key] = max(gaps[key], float((onnx.get(key) - eager.get(key)).abs().max()))
    return {"states": len(tds), "max_abs_diff": gaps}
