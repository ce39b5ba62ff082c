"""SAC updates per second on one CPU thread, eager and with ``torch.compile``; prints ONE JSON line.

One update is ``tr_forest.modules.sac_update``: SACLoss forward + backward + three Adam steps + SoftUpdate, on
a batch of 128 sampled from an in-memory replay buffer (sampling is outside the timed region, as in the
recipe's "update" timing block). Networks are the paper's (3 x 256 ReLU), observation dim 40 by default.

    .venv/bin/python benchmarks/sac_speed.py [--obs-dim 40] [--iters 200] [--no-compile] [--controller-prior]

``--controller-prior`` times the residual actor (``make_sac_actor(controller=PurePursuit())``, critics reading
``pp_action``): SACLoss then runs Pure Pursuit on the batch and on its ``next`` states inside every update.

If ``torch.compile`` fails on this machine (no C compiler, unsupported op...), the error goes into the JSON
under ``compiled.error`` instead of crashing the benchmark.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import traceback
from collections.abc import Callable

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from tr_forest.modules import (
    PurePursuit,
    make_qvalue,
    make_replay_buffer,
    make_sac_actor,
    make_sac_loss,
    make_sac_optimizer,
    sac_update,
)


def trail_state(n: int, obs_dim: int) -> dict:
    """Observation plus a 20-point centerline (straight, random lateral offset and slope) for Pure Pursuit."""
    x = torch.linspace(0.2, 5.0, 20).expand(n, 20)
    y = 0.5 * torch.randn(n, 1) + 0.2 * torch.randn(n, 1) * x
    return {"observation": torch.randn(n, obs_dim), "centerline": torch.stack([x, y], -1),
            "centerline_valid": torch.ones(n, 1, dtype=torch.bool), "goal_rel": 10 * torch.randn(n, 2)}


def build(obs_dim: int, batch_size: int, seed: int, controller_prior: bool = False):
    torch.manual_seed(seed)
    spec = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))
    actor = make_sac_actor(obs_dim, spec, controller=PurePursuit() if controller_prior else None)
    loss, updater = make_sac_loss(actor, make_qvalue(obs_dim, spec, observe_controller=controller_prior), spec)
    optimizer = make_sac_optimizer(loss)
    rb = make_replay_buffer(size=10_000, batch_size=batch_size)
    n = 10_000
    data = TensorDict(
        {
            **trail_state(n, obs_dim),
            "sac_action": spec.rand((n,)),
            "pp_action": spec.rand((n,)),
            "next": {
                **trail_state(n, obs_dim),
                "reward": torch.randn(n, 1),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )
    rb.extend(data.select(*loss.in_keys))
    return loss, optimizer, updater, rb


def time_updates(update: Callable, rb, warmup: int, iters: int) -> dict:
    for _ in range(warmup):
        update(rb.sample())
    times = []
    for _ in range(iters):
        batch = rb.sample()
        start = time.perf_counter()
        update(batch)
        times.append(time.perf_counter() - start)
    times.sort()
    median = statistics.median(times)
    return {
        "median_ms": round(1e3 * median, 3),
        "p90_ms": round(1e3 * times[int(0.9 * (len(times) - 1))], 3),
        "updates_per_s": round(1.0 / median, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs-dim", type=int, default=40, help="observation size of the MLPs (default: %(default)s)")
    parser.add_argument("--batch-size", type=int, default=128, help="SAC batch size (default: %(default)s)")
    parser.add_argument("--iters", type=int, default=200, help="timed updates (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed warm-up updates (default: %(default)s)")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile timing")
    parser.add_argument("--controller-prior", action="store_true",
                        help="time the residual actor centred on Pure Pursuit instead of the plain MLP actor")
    args = parser.parse_args()
    torch.set_num_threads(1)

    result: dict = {
        "benchmark": "sac_speed",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "obs_dim": args.obs_dim,
        "batch_size": args.batch_size,
        "hidden": [256, 256, 256],
        "iters": args.iters,
        "controller_prior": args.controller_prior,
        "load_avg_1min_before": round(os.getloadavg()[0], 2),
    }
    loss, optimizer, updater, rb = build(args.obs_dim, args.batch_size, seed=0, controller_prior=args.controller_prior)
    result["eager"] = time_updates(
        lambda b: sac_update(loss, optimizer, updater, b), rb, args.warmup, args.iters
    )

    if args.no_compile:
        result["compiled"] = {"skipped": True}
    else:
        # Fresh modules so the compiled run does not inherit the eager run's optimiser state.
        loss, optimizer, updater, rb = build(args.obs_dim, args.batch_size, seed=0, controller_prior=args.controller_prior)
        compiled = torch.compile(sac_update)
        try:
            start = time.perf_counter()
            compiled(loss, optimizer, updater, rb.sample())
            compile_s = time.perf_counter() - start
            timing = time_updates(
                lambda b: compiled(loss, optimizer, updater, b), rb, args.warmup, args.iters
            )
            result["compiled"] = {"first_call_s": round(compile_s, 1), **timing}
            result["compile_speedup"] = round(result["eager"]["median_ms"] / timing["median_ms"], 2)
        except Exception as exc:  # noqa: BLE001 - any compiler failure is a result to report, not a crash
            last = traceback.format_exception_only(exc)[-1].strip()
            result["compiled"] = {"error": f"{type(exc).__name__}: {last[:500]}"}
    result["load_avg_1min_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
