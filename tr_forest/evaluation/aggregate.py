"""Results across training seeds, as RL papers report them (Henderson et al. 2018, "Deep reinforcement learning
that matters"; Agarwal et al. 2021, "Deep reinforcement learning at the edge of the statistical precipice").

The score matrix is (n_runs, n_tasks): a run is one training seed, a task one map, an entry that seed's success
rate on that map. Our own numpy code, matching the definitions of the ``rliable`` package (not a dependency):

| name | what |
|---|---|
| :func:`interquartile_mean` | ``rliable.metrics.aggregate_iqm``: the 25 % trimmed mean of every run and task |
| :func:`stratified_bootstrap_ci` | ``rliable.library.get_interval_estimates``: runs resampled within each task, percentile interval |
| :func:`seed_summary` | per seed and map success, mean and sample std across seeds, the IQM with its interval, the worst seed |
| :func:`outcomes_from_rows` | the per-seed, per-map outcomes of :func:`seed_summary` from loaded row files |
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np

from tr_forest import validation as V

ONE_SEED_NOTE = "one seed: no spread across seeds (std not reported)"


def _matrix(name: str, scores) -> np.ndarray:
    x = np.asarray(scores, dtype=float)
    if x.size == 0:
        raise ValueError(f"{name} must hold at least one score, got an empty array of shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} must hold finite numbers only, got {x.ravel().tolist()}")
    return x


def interquartile_mean(scores) -> float:
    """The interquartile mean (IQM) of Agarwal et al. 2021 over every run and task: the mean of the middle half
    of the flattened scores, the same as ``rliable.metrics.aggregate_iqm`` (``scipy.stats.trim_mean(scores,
    proportiontocut=0.25, axis=None)``): of n sorted values, ``int(0.25 * n)`` are cut from each end and the rest
    averaged (all n when n < 4). A ValueError for no scores or a non-finite one."""
    x = np.sort(_matrix("scores", scores).ravel())
    cut = int(0.25 * x.size)
    return float(np.mean(x[cut:x.size - cut]))


def stratified_bootstrap_ci(scores, statistic: Callable[[np.ndarray], float] = interquartile_mean, reps: int = 2000,
                            confidence: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """The percentile bootstrap interval of ``statistic`` over an (n_runs, n_tasks) score matrix, stratified as in
    ``rliable.library.StratifiedBootstrap`` (``task_bootstrap=False``): each resample draws, for every task
    independently, n_runs runs with replacement from that task's column; ``statistic`` is applied to each of the
    ``reps`` resampled matrices and the interval is their ``(1 - confidence) / 2`` and ``(1 + confidence) / 2``
    percentiles (linear interpolation; rliable's default ``method="percentile"``). Deterministic from ``seed``
    (a numpy ``Generator``; rliable draws from numpy's global state, so its numbers differ by sampling noise).
    rliable's ``get_interval_estimates`` defaults to 50,000 resamples, its performance profiles to 2,000.

    A ValueError for a matrix that is not 2-D with at least one run and task, a non-finite score, ``reps`` < 1
    or ``confidence`` outside (0, 1)."""
    x = _matrix("scores", scores)
    if x.ndim != 2:
        raise ValueError(f"scores must be a 2-D (n_runs, n_tasks) array, got shape {x.shape}")
    reps = V.check_int("reps", reps, low=1)
    confidence = V.check_float("confidence", confidence, 0.0, 1.0, low_open=True, high_open=True)
    seed = V.check_int("seed", seed, low=0)
    n_runs, n_tasks = x.shape
    rng = np.random.default_rng(seed)
    runs = rng.integers(0, n_runs, size=(reps, n_runs, n_tasks))  # a run index per cell: within its task
    resampled = x[runs, np.arange(n_tasks)]  # (reps, n_runs, n_tasks)
    stats = np.array([statistic(r) for r in resampled], dtype=float)
    alpha = 1.0 - confidence
    lo, hi = np.percentile(stats, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def _sample_std(values: Sequence[float]) -> float | None:
    """The sample standard deviation (n - 1); None for one value, where it is undefined."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else None


def seed_summary(outcomes: Mapping[str, Mapping[str, Mapping]], reps: int = 2000, confidence: float = 0.95,
                 seed: int = 0) -> dict:
    """Success across training seeds from per-seed, per-map episode outcomes.

    ``outcomes[seed_name][map] = {"successes": k, "episodes": n}`` (optionally ``"collisions"``: the total over
    those episodes); every seed must have the same maps. Returns:

    * ``seeds`` (how many), ``seed_names`` and ``maps``, in the order given;
    * ``per_seed[name]``: ``per_map`` success rates, ``pooled`` (successes over every episode of every map),
      ``successes``, ``episodes`` and ``collisions_per_episode`` (pooled; None without collision counts);
    * ``mean_per_map`` / ``std_per_map`` and ``mean_pooled`` / ``std_pooled``: mean and sample standard deviation
      (n - 1) across seeds, and the same of the pooled collisions per episode (``mean_collisions_per_episode``,
      ``std_collisions_per_episode``; None when a seed has no collision counts); with one seed every std is None
      (not NaN) and ``note`` says why (else ``note`` is None);
    * ``iqm``: :func:`interquartile_mean` of the (seeds, maps) matrix of per-map rates, and ``iqm_ci`` its
      :func:`stratified_bootstrap_ci` (``reps``, ``confidence``, ``seed``, also returned);
    * ``worst_seed`` and ``worst_pooled``: the seed of lowest pooled success and that rate (the first such seed on
      a tie).

    A ValueError naming the parameter and what is allowed for no seeds, a seed without maps, maps that differ
    between seeds, counts that are not ints (episodes >= 1, successes and collisions >= 0), a success rate outside
    [0, 1] (more successes than episodes), ``reps`` < 1 or ``confidence`` outside (0, 1)."""
    if not isinstance(outcomes, Mapping) or not outcomes:
        raise ValueError(f"outcomes must map at least one seed to its maps' outcomes, got {outcomes!r}")
    reps = V.check_int("reps", reps, low=1)
    confidence = V.check_float("confidence", confidence, 0.0, 1.0, low_open=True, high_open=True)
    names = list(outcomes)
    maps = list(outcomes[names[0]])
    if not maps:
        raise ValueError(f"outcomes[{names[0]!r}] must hold at least one map, got none")
    per_seed = {}
    for name in names:
        if set(outcomes[name]) != set(maps):
            raise ValueError(f"outcomes: every seed must have the same maps; {names[0]!r} has {sorted(maps)}, "
                             f"{name!r} has {sorted(outcomes[name])}")
        rates, k_all, n_all, c_all = {}, 0, 0, 0
        for m in maps:
            o, where = outcomes[name][m], f"outcomes[{name!r}][{m!r}]"
            if not isinstance(o, Mapping):
                raise ValueError(f"{where} must be a mapping with 'successes' and 'episodes', got {o!r}")  # noqa: TRY004
            n = V.check_int(f"{where}['episodes']", o.get("episodes"), low=1)
            k = V.check_int(f"{where}['successes']", o.get("successes"), low=0)
            if k > n:
                raise ValueError(f"{where}: a success rate must lie in [0, 1], got {k}/{n} = {k / n:.3f}")
            if c_all is not None and o.get("collisions") is not None:
                c_all += V.check_int(f"{where}['collisions']", o["collisions"], low=0)
            else:
                c_all = None
            rates[m], k_all, n_all = k / n, k_all + k, n_all + n
        per_seed[name] = {"per_map": rates, "pooled": k_all / n_all, "successes": k_all, "episodes": n_all,
                          "collisions_per_episode": None if c_all is None else c_all / n_all}
    matrix = np.array([[per_seed[s]["per_map"][m] for m in maps] for s in names])
    pooled = [per_seed[s]["pooled"] for s in names]
    worst = min(names, key=lambda s: per_seed[s]["pooled"])
    collisions = [per_seed[s]["collisions_per_episode"] for s in names]
    collisions = None if None in collisions else collisions
    return {"seeds": len(names), "seed_names": names, "maps": maps, "per_seed": per_seed,
            "mean_per_map": {m: float(np.mean(matrix[:, j])) for j, m in enumerate(maps)},
            "std_per_map": {m: _sample_std(matrix[:, j]) for j, m in enumerate(maps)},
            "mean_pooled": float(np.mean(pooled)), "std_pooled": _sample_std(pooled),
            "mean_collisions_per_episode": None if collisions is None else float(np.mean(collisions)),
            "std_collisions_per_episode": None if collisions is None else _sample_std(collisions),
            "iqm": interquartile_mean(matrix),
            "iqm_ci": stratified_bootstrap_ci(matrix, interquartile_mean, reps, confidence, seed),
            "reps": reps, "confidence": confidence, "bootstrap_seed": seed,
            "worst_seed": worst, "worst_pooled": per_seed[worst]["pooled"],
            "note": ONE_SEED_NOTE if len(names) == 1 else None}


def outcomes_from_rows(results: Mapping[tuple[str, str], Mapping], seed_rows: Sequence[str],
                       maps: Sequence[str]) -> tuple[dict, list[str]]:
    """(outcomes of :func:`seed_summary` for every seed row that has a row file on every map of ``maps``, the
    ``<row>_<map>.json`` names of the row files missing). ``results``: ``evaluation.files.load_results``; the
    successes and episodes are the row file's ``summary``, the collisions the sum over its ``episodes``."""
    outcomes, missing = {}, []
    for row in seed_rows:
        absent = [f"{row}_{m}.json" for m in maps if (row, m) not in results]
        missing += absent
        if absent:
            continue
        outcomes[row] = {}
        for m in maps:
            doc = results[(row, m)]
            collisions = [e.get("collisions") for e in doc.get("episodes", [])]
            outcomes[row][m] = {"successes": doc["summary"]["successes"], "episodes": doc["summary"]["episodes"],
                                "collisions": (int(sum(collisions)) if collisions and None not in collisions
                                               else None)}
    return outcomes, missing
