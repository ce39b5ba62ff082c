"""Navigation metrics of the paper (success rate, time to goal, lateral deviation, collisions, reward), measured
on a (transformed) ``ForestTrailEnv`` over N episodes with any policy.

Definitions (the paper's, made exact):

* **success**: the episode ends at the goal (within ``goal_radius_m``) with zero collisions;
* **time to goal**: episode duration in seconds, averaged over successful episodes only;
* **lateral deviation**: mean over *all* steps of all episodes of ``|privileged/lateral_offset|``, the distance to
  the true route centerline (the simulator's truth; the paper's "predicted trail centerline" would score a
  segmenter against itself);
* **collisions per episode**: new contacts with obstacles (each onset counts once), averaged over episodes;
* **reward per episode**: the undiscounted sum of ``reward`` (whatever reward transform the env carries);
* **SPL** (beyond the paper): S · ℓ / max(ℓ, p) per episode, ℓ the true route's arc length from the start to the
  goal (``World.goal_s - World.start_s``), p the path driven (from the start pose, ``nav_metrics.path_length``);
* **time score** (beyond the paper, BARN style): S · (ℓ / v_ref) / clip(t, 2 ℓ / v_ref, 8 ℓ / v_ref) per episode,
  t the episode's duration, with the reference speed ``v_ref_mps`` the caller states.

:func:`summarize` gives each rate with its Wilson interval and each per-episode metric as mean and (population)
standard deviation over the episodes; the lateral deviation's mean is pooled over steps, its std is that of the
per-episode means.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.envs.forest_env import STATUS_NAMES, base_env, is_success
from tr_forest.evaluation.nav_metrics import barn_time_score, path_length, spl, wilson_interval


@dataclass
class EpisodeRecord:
    map_seed: int
    status: str
    steps: int  # control ticks
    duration_s: float
    collisions: int
    reward: float
    mean_abs_lateral_m: float
    success: bool
    route_length_m: float  # ℓ: the true route from the start to the goal
    path_length_m: float  # p: the path driven, from the start pose
    trajectory: np.ndarray = field(repr=False)  # (T, 2) true x, y after each env step (a decision of 1+ ticks)
    contacts: list = field(default_factory=list)  # ContactEvent dicts (tr_forest.envs.audit), with path checks
    failure: str = ""  # failure class (``failure_class``): "" for a success
    backoffs: int = 0  # back-offs from wheel slip (``stuck_recovery`` rising edges; 0 without StuckRecovery)

    @property
    def first_contact(self) -> dict | None:
        return self.contacts[0] if self.contacts else None

    @property
    def spl(self) -> float:
        return spl(self.success, self.route_length_m, self.path_length_m)

    def time_score(self, v_ref_mps: float) -> float:
        return barn_time_score(self.success, self.route_length_m, self.duration_s, v_ref_mps)

    @classmethod
    def from_json(cls, d: dict) -> EpisodeRecord:
        """The record of one of :func:`records_to_json`'s dicts (its trajectory, if it kept one)."""
        optional = {"contacts": [], "failure": "", "backoffs": 0}  # absent from files written before them
        names = [f for f in cls.__dataclass_fields__ if f not in ("trajectory", *optional)]
        xy = np.asarray(d.get("trajectory_xy", np.zeros((0, 2))), dtype=np.float64).reshape(-1, 2)
        return cls(**{f: d[f] for f in names}, **{k: d.get(k, v) for k, v in optional.items()}, trajectory=xy)


ROBOT_HALF_WIDTH_M = 0.28  # over the wheels (tr_forest.envs.robot: wheel offset 0.24 m + half the 0.08 m wheel)
PATH_CHECK_RANGE_M = 2.0  # how much of the planned path the check looks at


def planned_path_world(td: TensorDictBase, k: int) -> np.ndarray | None:
    """The path the controller followed at rollout row ``k``, in the world frame [P, 2]: the centerline, moved
    sideways by Pure Pursuit's ``pp_avoid_shift`` where the rollout has it. None without a valid centerline."""
    if k < 0 or k >= td.shape[-1] or "centerline" not in td.keys():
        return None
    if "centerline_valid" in td.keys() and not bool(td["centerline_valid"][k].all()):
        return None
    path = td["centerline"][k].detach().double().numpy()
    path = path[np.isfinite(path).all(-1)]
    if len(path) < 2:
        return None
    if "pp_avoid_shift" in td.keys():
        d = np.diff(path, axis=0)
        normals = np.stack([-d[:, 1], d[:, 0]], -1) / np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-9)
        path = path + float(td["pp_avoid_shift"][k].reshape(-1)[0]) * np.concatenate([normals, normals[-1:]])
    x, y, yaw = td["privileged", "pose"][k].double().tolist()
    c, s_ = np.cos(yaw), np.sin(yaw)
    return np.stack([x + c * path[:, 0] - s_ * path[:, 1], y + s_ * path[:, 0] + c * path[:, 1]], -1)


def row_of_tick(td: TensorDictBase, tick: int) -> int:
    """The rollout row whose observation the action of control tick ``tick`` (counted from 1, as the contact
    onsets are) came from. Row k holds the observation after ``step_count[k]`` ticks, so with one SAC decision
    every n ticks (``tr_forest.modules.ControlLoop``) ticks k n + 1 .. k n + n are row k's; without
    ``step_count``, one row per tick."""
    if "step_count" not in td:
        return tick - 1
    counts = td["step_count"].reshape(-1).numpy()
    return int(np.searchsorted(counts, tick - 1, side="right")) - 1


def contact_path_gap(td: TensorDictBase, step: int, obstacle) -> float | None:
    """Distance (m) between ``obstacle``'s footprint and the path the controller followed one step before the
    contact onset ``step`` (``planned_path_world``) over its first ``PATH_CHECK_RANGE_M`` of arc. Below
    ``ROBOT_HALF_WIDTH_M`` the plan itself went through the obstacle; above it the robot touched it while off
    its plan (cutting a corner, the rear swinging round in a turn). None when that step had no valid centerline."""
    world = planned_path_world(td, row_of_tick(td, step))  # with a row per tick: row step - 1
    if world is None:
        return None
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(world, axis=0), axis=-1))])
    world = world[arc <= PATH_CHECK_RANGE_M]
    if len(world) < 2:
        return None
    dense = np.concatenate([np.linspace(a, b, 8, endpoint=False) for a, b in zip(world[:-1], world[1:])] + [world[-1:]])
    return float(max(0.0, obstacle.distance(dense).min()))


def failure_class(status: str, success: bool, contacts: list[dict], steps: int, control_dt_s: float) -> str:
    """A name for how an episode failed: the status, and the kind of the last thing touched when the contact
    came within 10 s of the end ("stuck after log", "off_trail after trail_rock", "goal after trunk"); a status
    alone when nothing was touched that late. "" for a success."""
    if success:
        return ""
    recent = [c for c in contacts if (steps - c["step"]) * control_dt_s <= 10.0]
    if recent:
        return f"{status} after {recent[-1]['kind']}"
    if contacts and status == "goal":
        return f"goal after {contacts[-1]['kind']}"
    return status


def run_episode(env, policy, max_steps: int | None = None) -> tuple[EpisodeRecord, TensorDictBase]:
    base = base_env(env)
    max_steps = max_steps or base.max_steps
    td = env.rollout(max_steps, policy=policy, break_when_any_done=True, auto_cast_to_device=False)
    nxt = td["next"]
    priv = nxt["privileged"]
    status = int(priv["status"][-1].item())
    collisions = int(priv["collision_count"][-1].item())
    # control ticks: a row per tick, or per SAC decision of several (ControlLoop); StepCounter counts ticks
    steps = int(nxt["step_count"][-1].item()) if "step_count" in nxt else td.shape[-1]
    lateral = priv["lateral_offset"].abs().squeeze(-1)
    xy = priv["pose"][:, :2].numpy().copy()
    start_xy = td["privileged", "pose"][:1, :2].numpy()
    contacts = []
    for event in base.audit.events:
        c = event.to_json()
        obstacle = base.sim.scene.obstacles.get(event.body)
        gap = contact_path_gap(td, event.step, obstacle) if obstacle is not None else None
        c["path_gap_m"] = None if gap is None else round(gap, 3)
        shown = event.shown_m()
        c["shown_m"] = None if shown is None else round(shown, 3)
        contacts.append(c)
    success = bool(is_success(status, collisions))
    backing = td["stuck_recovery"].reshape(-1).numpy() if "stuck_recovery" in td.keys() else np.zeros(0, bool)
    record = EpisodeRecord(
        map_seed=int(priv["map_seed"][-1].item()),
        status=STATUS_NAMES[status],
        steps=steps,
        duration_s=steps * base.control_dt_s,
        collisions=collisions,
        reward=float(nxt["reward"].sum().item()),
        mean_abs_lateral_m=float(lateral.mean().item()),
        success=success,
        route_length_m=float(base.world.goal_s - base.world.start_s),
        path_length_m=path_length(np.concatenate([start_xy, xy])),
        trajectory=xy,
        contacts=contacts,
        failure=failure_class(STATUS_NAMES[status], success, contacts, steps, base.control_dt_s),
        backoffs=int(np.count_nonzero(backing[1:] & ~backing[:-1]) + (len(backing) > 0 and backing[0])),
    )
    return record, td


SHOWN_BEFORE_M = 1.5  # "shown in time": some sensor saw the obstacle at least this far (driven) before the contact


def contact_summary(records: list[EpisodeRecord]) -> dict:
    """Contacts over ``records``: their number, by kind, and the share some sensor showed ``SHOWN_BEFORE_M``
    before the robot reached them (NaN for no contact)."""
    contacts = [c for r in records for c in r.contacts]
    shown = [c for c in contacts if c.get("shown_m") is not None and c["shown_m"] >= SHOWN_BEFORE_M]
    return {
        "contacts": len(contacts),
        "contact_kinds": dict(sorted(Counter(c["kind"] for c in contacts).items())),
        "contacts_shown_rate": len(shown) / len(contacts) if contacts else float("nan"),
    }


def failure_line(doc: dict, default_row: str = "?", name: str = "the file") -> dict:
    """How the episodes of a rollout ``metrics.json`` or an evaluation row file ended: episodes, successes,
    collisions per episode, the count of each failure class (``failure_class``) and the contacts
    (``contact_summary``). A ValueError for a file without episodes or whose episodes have no contact records."""
    if "episodes" not in doc:
        raise ValueError(f"{name}: not a rollout metrics.json or evaluation row file (no 'episodes')")
    if doc["episodes"] and not any("contacts" in e for e in doc["episodes"]):
        raise ValueError(f"{name}: its episodes have no contact records (written by older code): run it again")
    records = [EpisodeRecord.from_json(e) for e in doc["episodes"]]
    failures = Counter(r.failure for r in records if r.failure)
    return {
        "row": doc.get("row", default_row),
        "map": doc.get("map", "?"),
        "episodes": len(records),
        "successes": sum(r.success for r in records),
        "collisions_per_episode": sum(r.collisions for r in records) / max(len(records), 1),
        "failures": dict(sorted(failures.items(), key=lambda kv: (-kv[1], kv[0]))),
        **contact_summary(records),
    }


def _mean_std(values) -> tuple[float, float]:
    """Mean and population std; NaN, NaN for no values (JSON writes null: there is nothing to average)."""
    if len(values) == 0:
        return float("nan"), float("nan")
    return float(np.mean(values)), float(np.std(values))


def summarize(records: list[EpisodeRecord], v_ref_mps: float | None = None, confidence: float = 0.95) -> dict:
    """The metrics of the module docstring over ``records``. ``success_interval`` is the Wilson interval at
    ``confidence``; ``time_score`` is there only with a reference speed ``v_ref_mps``."""
    n = len(records)
    if n == 0:
        raise ValueError("summarize needs at least one episode record")
    succ = [r for r in records if r.success]
    steps = np.array([r.steps for r in records], dtype=np.float64)
    lateral = np.array([r.mean_abs_lateral_m for r in records])
    statuses = {name: sum(r.status == name for r in records) for name in STATUS_NAMES.values()}
    time_mean, time_std = _mean_std([r.duration_s for r in succ])
    col_mean, col_std = _mean_std([r.collisions for r in records])
    rew_mean, rew_std = _mean_std([r.reward for r in records])
    spl_mean, spl_std = _mean_std([r.spl for r in records])
    out = {
        "episodes": n,
        "successes": len(succ),
        "success_rate": len(succ) / n,
        "success_interval": list(wilson_interval(len(succ), n, confidence)),
        "confidence": confidence,
        "time_to_goal_s": time_mean,
        "time_to_goal_std_s": time_std,
        "lateral_deviation_m": float((lateral * steps).sum() / steps.sum()),  # the mean over all steps
        "lateral_deviation_std_m": float(np.std(lateral)),
        "collisions_per_episode": col_mean,
        "collisions_std": col_std,
        "reward_per_episode": rew_mean,
        "reward_std": rew_std,
        "spl": spl_mean,
        "spl_std": spl_std,
        "status_counts": {k: v for k, v in statuses.items() if v},
        "failure_counts": dict(sorted(Counter(r.failure for r in records if r.failure).items())),
        **contact_summary(records),
    }
    if v_ref_mps is not None:
        out["time_score"], out["time_score_std"] = _mean_std([r.time_score(v_ref_mps) for r in records])
        out["v_ref_mps"] = float(v_ref_mps)
    return out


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


def records_to_json(records: list[EpisodeRecord], v_ref_mps: float | None = None,
                    trajectories: bool = False) -> list[dict]:
    """Plain dicts of ``records`` with their SPL (and time score with ``v_ref_mps``); the per-step arrays are
    left out, except the trajectory as ``trajectory_xy`` (mm rounded) with ``trajectories``."""
    out = []
    for r in records:
        d = asdict(r)
        xy = d.pop("trajectory")
        d["spl"] = r.spl
        if v_ref_mps is not None:
            d["time_score"] = r.time_score(v_ref_mps)
        if trajectories:
            d["trajectory_xy"] = np.round(xy.astype(np.float64), 3).tolist()
        out.append(d)
    return out
