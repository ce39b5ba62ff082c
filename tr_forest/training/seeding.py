"""The process's random streams (torch, numpy's global generator, Python's ``random``): seeded at the start of a
run, and as plain data saved in every checkpoint and restored on resume, so that a resumed run draws exactly what
the uninterrupted one draws."""

from __future__ import annotations

import random

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    """Seed torch, numpy's global generator and Python's ``random`` with ``seed``: the start of a run."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def rng_states() -> dict:
    """torch, numpy (global) and Python RNG states as plain tensors/ints/lists (loadable with weights_only)."""
    np_state = np.random.get_state(legacy=False)
    np_state["state"]["key"] = np_state["state"]["key"].tolist()
    return {"torch": torch.get_rng_state(), "numpy": np_state, "python": random.getstate()}


def set_rng_states(state: dict) -> None:
    """Restore what :func:`rng_states` saved."""
    torch.set_rng_state(state["torch"])
    np_state = dict(state["numpy"])
    np_state["state"] = {**np_state["state"], "key": np.asarray(np_state["state"]["key"], dtype=np.uint32)}
    np.random.set_state(np_state)
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
