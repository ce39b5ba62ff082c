"""The held-out episodes of an evaluation (rows × maps × episodes), each seeded on its own, run in this process or
over spawned worker processes with the same results.

An episode is a :class:`EpisodeTask`: its world (``world_seed``) and its seed (start noise, lighting, sensor
noise, any sampling of the policy) depend only on the map, the episode's index and the evaluation's seed
(:func:`episode_seed`), never on the worker that runs it or on the episodes that worker ran before: the env and
torch / numpy / Python RNGs are reseeded before every episode. So one worker and ten give the same records, and
every row drives the same worlds from the same starts.

A worker builds the env and policy of a (row, map) once and keeps only the last one (tasks come ordered by row
and map, so a worker rebuilds when it moves on, and never holds every row's segmenter at once).
"""

from __future__ import annotations

import multiprocessing as mp
import random
import time
from dataclasses import dataclass

import numpy as np
import torch
from omegaconf import OmegaConf
from torchrl.envs.utils import ExplorationType, set_exploration_type

from tr_forest.evaluation.episodes import EpisodeRecord, run_episode
from tr_forest.training import factories as F
from tr_forest.validation import ConfigError


@dataclass(frozen=True)
class EpisodeTask:
    row: str  # the evaluation row (a name of the row configs)
    map: str  # map family "A", "B" or "C"
    episode: int  # index of the episode on this map, from 0
    world_seed: int  # map seed of the episode's world
    seed: int  # env, torch, numpy and Python seed of the episode


@dataclass
class EpisodeResult:
    task: EpisodeTask
    record: EpisodeRecord
    wall_s: float  # seconds the episode took (building the row's env and policy not included)
    cpu_s: float  # CPU seconds of the process that ran it, over the same span (wall_s without the other loads)
    notes: tuple[str, ...]  # what building the row's policy reported (an untrained actor)


def episode_seed(seed: int, map_name: str, episode: int) -> int:
    """The seed of episode ``episode`` on ``map_name``: a function of the three only."""
    return int(np.random.SeedSequence([seed, episode, *map_name.encode()]).generate_state(1)[0])


def make_tasks(rows, maps, episodes: int, world_seed_first: int, seed: int) -> list[EpisodeTask]:
    """Every row on every map for ``episodes`` episodes; episode i of a map drives world ``world_seed_first + i``
    (the same worlds for every row), ordered by row, then map, then episode."""
    return [EpisodeTask(row, m, i, world_seed_first + i, episode_seed(seed, m, i))
            for row in rows for m in maps for i in range(episodes)]


class EpisodeRunner:
    """Runs tasks for ``row_configs``: row name → ``{"config": plain dict of the row's full train_sac config,
    "checkpoint": actor weights file or None}``. With ``keep_rollout`` the last episode's rollout (every
    observation, action and reward) stays in ``last_rollout``; otherwise it is dropped after its record."""

    def __init__(self, row_configs: dict, deterministic: bool = True, keep_rollout: bool = False):
        self.row_configs = row_configs
        self.keep_rollout = bool(keep_rollout)
        self.last_rollout = None
        self.mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
        self._key = None
        self._env = self._policy = None
        self._notes: tuple[str, ...] = ()

    def _build(self, row: str, map_name: str, world_seed: int) -> None:
        from tr_forest.training.trained_policy import build_policy

        self.close()
        spec = self.row_configs[row]
        cfg = OmegaConf.create(spec["config"])
        env_cfg = {**OmegaConf.to_container(cfg.env, resolve=True), "map": map_name, "map_seeds": [world_seed],
                   "seed_mode": "cycle"}
        self._env = F.make_env(*F.env_blocks(cfg, env_cfg))  # at the rate of the row's policy block
        _, self._policy, notes = build_policy(cfg, self._env, spec["checkpoint"], what=f"row {row}'s checkpoint")
        self._notes = tuple(notes)
        self._key = (row, map_name)

    @torch.no_grad()
    def __call__(self, task: EpisodeTask) -> EpisodeResult:
        if self._key != (task.row, task.map):
            self._build(task.row, task.map, task.world_seed)
        start, start_cpu = time.perf_counter(), time.process_time()
        env = self._env
        env.base_env.set_map_seeds([task.world_seed], "cycle")
        env.set_seed(task.seed)
        torch.manual_seed(task.seed)
        np.random.seed(task.seed)
        random.seed(task.seed)
        with set_exploration_type(self.mode):
            record, td = run_episode(env, self._policy)
        self.last_rollout = td if self.keep_rollout else None
        wall_s, cpu_s = time.perf_counter() - start, time.process_time() - start_cpu
        return EpisodeResult(task, record, wall_s, cpu_s, self._notes)

    def close(self) -> None:
        if self._env is not None:
            self._env.close()
        self._env = self._policy = self._key = None


_WORKER_RUNNER: EpisodeRunner | None = None


def _init_worker(row_configs: dict, deterministic: bool) -> None:
    global _WORKER_RUNNER
    torch.set_num_threads(1)  # the workers share the cores: more threads each only slows them all
    _WORKER_RUNNER = EpisodeRunner(row_configs, deterministic)


def _run_in_worker(task: EpisodeTask) -> EpisodeResult:
    return _WORKER_RUNNER(task)


def check_rows(row_configs: dict, map_name: str) -> None:
    """Build every row's env and policy once (on ``map_name``) and drop them: a row that cannot be built (an
    unknown policy, weights that do not fit its network) fails before any episode runs, not hours in."""
    runner = EpisodeRunner(row_configs)
    try:
        for row in row_configs:
            try:
                runner._build(row, map_name, world_seed=0)
            except ConfigError as err:  # a refused config value: the recipe prints it as one line
                raise ConfigError(f"row {row} cannot be built: {err}") from err
            except Exception as err:
                raise RuntimeError(f"row {row} cannot be built: {err}") from err
    finally:
        runner.close()


def iter_results(tasks: list[EpisodeTask], row_configs: dict, workers: int = 1, deterministic: bool = True,
                 progress: bool = False):
    """The results of ``tasks``, in their order, as they come: in this process with ``workers=1``, else over
    ``workers`` spawned processes (each with one torch thread) taking one task at a time."""
    if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
        raise ValueError(f"workers must be an int >= 1, got {workers!r}")
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), desc="evaluation episodes", unit="ep")
    try:
        if workers == 1:
            runner = EpisodeRunner(row_configs, deterministic)
            try:
                for task in tasks:
                    result = runner(task)
                    if bar is not None:
                        bar.update(1)
                    yield result
            finally:
                runner.close()
        else:
            with mp.get_context("spawn").Pool(workers, initializer=_init_worker,
                                              initargs=(row_configs, deterministic)) as pool:
                for result in pool.imap(_run_in_worker, tasks, chunksize=1):
                    if bar is not None:
                        bar.update(1)
                    yield result
                pool.close()
                pool.join()  # the workers exit normally (their envs' temporary files go with them)
    finally:
        if bar is not None:
            bar.close()
