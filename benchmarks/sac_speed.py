"""SAC updates per second on one CPU thread, for several ways of running the same update; prints ONE JSON line.

One update is ``tr_forest.modules.sac_update``: SACLoss forward + backward + three Adam steps + SoftUpdate, on
a batch of 128 sampled from an in-memory replay buffer (sampling is outside the timed region, as in the
recipe's "update" timing block). Networks are the paper's (3 x 256 ReLU). The default setup is the one of
``configs/train_sac.yaml``: observation 33, the residual actor centred on Pure Pursuit (SACLoss then runs Pure
Pursuit on the batch and on its ``next`` states inside every update) and critics that also read ``pp_action``.

    .venv/bin/python benchmarks/sac_speed.py [--obs-dim 33] [--iters 200] [--rounds 5] [--no-compile]
        [--no-controller-prior] [--variants eager,eager_fused,...] [--profile]

The variants (``VARIANTS``) run interleaved: ``--rounds`` rounds, each timing ``--iters / --rounds`` updates of
every variant in turn, so a change of load on the shared box hits all of them alike. Each variant reports the
median wall-clock time and the median CPU time of this thread (``time.thread_time``: what the update costs
when it has a core to itself; the wall time also holds the time other processes took the core). The target of
100 updates/s is ``cpu_median_ms <= 10``.

``--profile`` adds the torch profiler's top ops of the ``eager`` variant (self CPU ms per update).

If ``torch.compile`` fails on this machine (no C compiler, unsupported op...), the error goes into the
variant's entry instead of crashing the benchmark.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
import traceback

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
    make_sac_update,
    store_next_commands,
)

# name -> how it differs from the recipe's default update (eager, for-loop Adam, the config's networks).
# "plain_sacloss" is the reference the issue quotes: obs 48, the plain MLP actor, critics of (obs, action).
VARIANTS = {
    "eager": {},
    "eager_foreach": {"adam_impl": "foreach"},
    "eager_fused": {"adam_impl": "fused"},
    "eager_loop_critics": {"vmap_critics": False},
    "eager_fused_loop_critics": {"adam_impl": "fused", "vmap_critics": False},
    "compiled": {"compile": True},
    "compiled_fused": {"compile": True, "adam_impl": "fused"},
    "eager_fused_bf16": {"adam_impl": "fused", "bf16": True},
    "compiled_fused_bf16": {"compile": True, "adam_impl": "fused", "bf16": True},
    "eager_fused_no_prior": {"adam_impl": "fused", "controller_prior": False},
    "plain_sacloss": {"obs_dim": 48, "controller_prior": False},
    "plain_sacloss_compiled_fused": {"obs_dim": 48, "controller_prior": False, "compile": True,
                                     "adam_impl": "fused"},
    # the recipes' Pure Pursuit (obstacle avoidance and the arc check on a 72-ray LiDAR) inside the actor:
    # recomputed on the batch and its next states in every update, or reused from the stored transitions
    # (tr_forest.modules.store_next_commands, what train_sac.py does)
    "eager_recipe_pp": {"recipe_pp": True},
    "eager_recipe_pp_stored": {"recipe_pp": True, "stored_commands": True},
}


def recipe_pure_pursuit() -> PurePursuit:
    from omegaconf import OmegaConf

    from tr_forest.training.factories import config_dir

    block = OmegaConf.to_container(OmegaConf.load(config_dir() / "train_sac.yaml").controller.pure_pursuit)
    return PurePursuit(**block, lidar_angles_rad=torch.linspace(-torch.pi, torch.pi, 73)[:-1])


def trail_state(n: int, obs_dim: int) -> dict:
    """Observation plus a 20-point centerline (straight, random lateral offset and slope) for Pure Pursuit."""
    x = torch.linspace(0.2, 5.0, 20).expand(n, 20)
    y = 0.5 * torch.randn(n, 1) + 0.2 * torch.randn(n, 1) * x
    lidar = torch.full((n, 72), 12.0)
    lidar[:, 30:42] = 0.5 + 2.5 * torch.rand(n, 12)  # something ahead on every state: avoidance has work to do
    return {"observation": torch.randn(n, obs_dim), "centerline": torch.stack([x, y], -1),
            "centerline_valid": torch.ones(n, 1, dtype=torch.bool), "goal_rel": 10 * torch.randn(n, 2),
            "lidar": lidar}


def build(obs_dim: int, batch_size: int, seed: int, controller_prior: bool = True, adam_impl: str = "for_loop",
          vmap_critics: bool = True, recipe_pp: bool = False, stored_commands: bool = False):
    torch.manual_seed(seed)
    spec = Bounded(low=torch.tensor([-0.3, -2.0]), high=torch.tensor([1.2, 2.0]), shape=(2,))
    controller = (recipe_pure_pursuit() if recipe_pp else PurePursuit()) if controller_prior else None
    actor = make_sac_actor(obs_dim, spec, controller=controller)
    loss, updater = make_sac_loss(actor, make_qvalue(obs_dim, spec, observe_controller=controller_prior), spec,
                                   vmap_critics=vmap_critics)
    optimizer = make_sac_optimizer(loss, adam_impl=adam_impl)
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
    stored = store_next_commands(actor, data) if stored_commands else []
    rb.extend(data.select(*loss.in_keys, *stored))
    return loss, optimizer, updater, rb


def summary(wall: list[float], cpu: list[float]) -> dict:
    wall, cpu = sorted(wall), sorted(cpu)
    return {
        "wall_median_ms": round(1e3 * statistics.median(wall), 3),
        "wall_p90_ms": round(1e3 * wall[int(0.9 * (len(wall) - 1))], 3),
        "cpu_median_ms": round(1e3 * statistics.median(cpu), 3),
        "updates_per_s_wall": round(1.0 / statistics.median(wall), 1),
        "updates_per_s_cpu": round(1.0 / statistics.median(cpu), 1),
    }


def profile_top_ops(update, rb, n: int = 30, top: int = 12) -> list[dict]:
    from torch.profiler import ProfilerActivity, profile

    batches = [rb.sample() for _ in range(n)]
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for b in batches:
            update(b)
    ops = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)[:top]
    return [{"op": e.key, "self_ms_per_update": round(e.self_cpu_time_total / 1e3 / n, 3),
             "calls_per_update": round(e.count / n, 1)} for e in ops]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--obs-dim", type=int, default=33, help="observation size (default: %(default)s, the config's)")
    parser.add_argument("--batch-size", type=int, default=128, help="SAC batch size (default: %(default)s)")
    parser.add_argument("--iters", type=int, default=200, help="timed updates per variant (default: %(default)s)")
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (default: %(default)s)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed warm-up updates (default: %(default)s)")
    parser.add_argument("--no-compile", action="store_true", help="skip the torch.compile variants")
    parser.add_argument("--no-controller-prior", action="store_true",
                        help="the plain MLP actor instead of the residual actor centred on Pure Pursuit")
    parser.add_argument("--variants", default=",".join(VARIANTS), help="comma-separated subset of VARIANTS")
    parser.add_argument("--profile", action="store_true", help="add the eager variant's top ops (torch profiler)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    # every compiled variant compiles the same functions (sac_update, SACLoss.forward, ...) for its own modules:
    # without room for all of them, dynamo would silently run the later variants eager
    torch._dynamo.config.cache_size_limit = 64
    names = [n for n in args.variants.split(",") if n]
    unknown = sorted(set(names) - set(VARIANTS))
    if unknown:
        parser.error(f"unknown variants {unknown}; choose from {list(VARIANTS)}")
    if args.no_compile:
        names = [n for n in names if not VARIANTS[n].get("compile")]

    result: dict = {
        "benchmark": "sac_speed",
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "obs_dim": args.obs_dim,
        "batch_size": args.batch_size,
        "hidden": [256, 256, 256],
        "iters": args.iters,
        "controller_prior": not args.no_controller_prior,
        "load_avg_1min_before": round(os.getloadavg()[0], 2),
        "variants": {},
    }
    runs = {}
    for name in names:
        v = VARIANTS[name]
        loss, optimizer, updater, rb = build(
            v.get("obs_dim", args.obs_dim), args.batch_size, seed=0,
            controller_prior=v.get("controller_prior", not args.no_controller_prior),
            adam_impl=v.get("adam_impl", "for_loop"), vmap_critics=v.get("vmap_critics", True),
            recipe_pp=v.get("recipe_pp", False), stored_commands=v.get("stored_commands", False))
        update = make_sac_update(loss, optimizer, updater, compile=v.get("compile", False),
                                 amp_dtype=torch.bfloat16 if v.get("bf16") else None)
        entry = {"setup": v}
        try:
            start = time.perf_counter()
            for _ in range(args.warmup):  # the first compiled call (2nd call, after 1 eager warm-up) compiles
                update(rb.sample())
            entry["warmup_s"] = round(time.perf_counter() - start, 1)
            runs[name] = (update, rb, [], [])
        except Exception as exc:  # noqa: BLE001 - any compiler failure is a result to report, not a crash
            last = traceback.format_exception_only(exc)[-1].strip()
            entry["error"] = f"{type(exc).__name__}: {last[:500]}"
        result["variants"][name] = entry

    per_round = max(1, args.iters // args.rounds)
    for _ in range(args.rounds):
        for update, rb, wall, cpu in runs.values():
            for _ in range(per_round):
                batch = rb.sample()
                t_wall, t_cpu = time.perf_counter(), time.thread_time()
                update(batch)
                cpu.append(time.thread_time() - t_cpu)
                wall.append(time.perf_counter() - t_wall)
    for name, (update, rb, wall, cpu) in runs.items():
        result["variants"][name].update(summary(wall, cpu))
    if "eager" in runs and runs["eager"][2]:
        base = result["variants"]["eager"]["cpu_median_ms"]
        for name in runs:
            result["variants"][name]["cpu_speedup_vs_eager"] = round(base / result["variants"][name]["cpu_median_ms"], 2)
        if args.profile:
            result["eager_profile"] = profile_top_ops(runs["eager"][0], runs["eager"][1])
    result["load_avg_1min_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
