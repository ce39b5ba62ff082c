"""Navigation metrics of the paper (success rate, time to goal, lateral deviation, collisions, reward), measured
on a (transformed) ``ForestTrailEnv`` over N episodes with any policy.

Definitions (the paper's, made exact):

* **success**: the episode ends at the goal (within ``goal_radius_m``) with zero collisions;
* **time to goal**: episode duration in seconds, averaged over successful episodes only;
* **lateral deviation**: mean over *all* steps of all episodes of ``|privileged/lateral_offset|``, the distance to
  the true route centerline (the simulator's truth; the paper's "predicted trail centerline" would score a
  segmenter against itself);
* **collisions per episode**: new contacts with obstacles (each onset counts once), averaged over episodes;
* **reward per episode**: the undiscounted sum of ``reward`` (whatever reward transform the env carries).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.envs.forest_env import STATUS_GOAL, STATUS_NAMES, base_env


def is_success(status, collision_count):
    """The paper's success: the episode ended at the goal with zero collisions. Works on ints and on tensors
    (elementwise) of ``privileged/status`` and ``privileged/collision_count``."""
    return (status == STATUS_GOAL) & (collision_count == 0)


@dataclass
class EpisodeRecord:
    map_seed: int
    status: str
    steps: int
    duration_s: float
    collisions: int
    reward: float
    mean_abs_lateral_m: float
    success: bool
    trajectory: np.ndarray = field(repr=False)  # (T, 2) true x, y
    abs_lateral_m: np.ndarray = field(repr=False)  # (T,) |lateral offset| per step, for the pooled mean


def run_episode(env, policy, max_steps: int | None = None) -> tuple[EpisodeRecord, TensorDictBase]:
    base = base_env(env)
    max_steps = max_steps or base.max_steps
    td = env.rollout(max_steps, policy=policy, break_when_any_done=True, auto_cast_to_device=False)
    nxt = td["next"]
    priv = nxt["privileged"]
    status = int(priv["status"][-1].item())
    collisions = int(priv["collision_count"][-1].item())
    steps = td.shape[-1]
    lateral = priv["lateral_offset"].abs().squeeze(-1)
    record = EpisodeRecord(
        map_seed=int(priv["map_seed"][-1].item()),
        status=STATUS_NAMES[status],
        steps=steps,
        duration_s=steps * base.control_dt_s,
        collisions=collisions,
        reward=float(nxt["reward"].sum().item()),
        mean_abs_lateral_m=float(lateral.mean().item()),
        success=bool(is_success(status, collisions)),
        trajectory=priv["pose"][:, :2].numpy().copy(),
        abs_lateral_m=lateral.numpy().copy(),
    )
    return record, td


def summarize(records: list[EpisodeRecord]) -> dict:
    n = len(records)
    if n == 0:
        raise ValueError("summarize needs at least one episode record")
    succ = [r for r in records if r.success]
    all_lat = np.concatenate([r.abs_lateral_m for r in records])
    statuses = {name: sum(r.status == name for r in records) for name in STATUS_NAMES.values()}
    return {
        "episodes": n,
        "success_rate": len(succ) / n,
        "time_to_goal_s": float(np.mean([r.duration_s for r in succ])) if succ else float("nan"),
        "lateral_deviation_m": float(all_lat.mean()),
        "collisions_per_episode": float(np.mean([r.collisions for r in records])),
        "reward_per_episode": float(np.mean([r.reward for r in records])),
        "status_counts": {k: v for k, v in statuses.items() if v},
    }


@torch.no_grad()
def evaluate(env, policy, episodes: int, deterministic: bool = True, *, progress: bool = False,
             on_episode=None, desc: str = "eval episodes") -> tuple[dict, list[EpisodeRecord]]:
    """Run ``episodes`` episodes (the env's ``map_seeds``/``seed_mode`` decide the worlds) and summarise them.

    ``time_to_goal_s`` is NaN when no episode succeeded (there is no time to average), never 0; JSON writers
    (``tr_forest.io.save_json``) write it as null.
    ``progress``: a tqdm bar over episodes (success so far in its postfix). ``on_episode(i, record, td)``: called
    after each episode with its rollout tensordict while the episode's world is still loaded (videos, plots);
    the tensordict is dropped afterwards, so a long evaluation never holds all frames."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    records = []
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=desc, unit="ep", leave=False)
    with set_exploration_type(mode):
        for i in range(episodes):
            record, td = run_episode(env, policy)
            records.append(record)
            if on_episode is not None:
                on_episode(i, record, td)
            del td
            if bar is not None:
                bar.update(1)
                bar.set_postfix(success=f"{sum(r.success for r in records)}/{len(records)}", last=record.status)
    if bar is not None:
        bar.close()
    return summarize(records), records


def records_to_json(records: list[EpisodeRecord]) -> list[dict]:
    out = []
    for r in records:
        d = asdict(r)
        d.pop("trajectory")
        d.pop("abs_lateral_m")
        out.append(d)
    return out
