"""tr_forest.evaluation.aggregate: the interquartile mean and stratified bootstrap of Agarwal et al. 2021 (as the
rliable package defines them) and the summary across training seeds, checked against numbers worked out by hand."""

import math

import numpy as np
import pytest

from tr_forest.evaluation.aggregate import (
    ONE_SEED_NOTE,
    interquartile_mean,
    outcomes_from_rows,
    seed_summary,
    stratified_bootstrap_ci,
)

# three hand-made seeds: successes of 30 episodes per map, and the collisions over those 30
SEEDS = {"seed0": {"A": (29, 1), "B": (28, 2), "C": (30, 0)},  # 87/90
         "seed1": {"A": (27, 3), "B": (26, 4), "C": (28, 2)},  # 81/90 = 0.9: the worst
         "seed2": {"A": (30, 0), "B": (29, 1), "C": (27, 3)}}  # 86/90


def outcomes(seeds=SEEDS, n=30):
    return {s: {m: {"successes": k, "episodes": n, "collisions": c} for m, (k, c) in maps.items()}
            for s, maps in seeds.items()}


def test_iqm_is_the_25_percent_trimmed_mean_of_every_score():
    assert interquartile_mean(np.arange(100)) == 49.5  # the mean of 25..74
    # 3 x 3, sorted 0.5 0.6 | 0.7 0.8 0.85 0.9 0.95 | 1.0 1.0: int(0.25 * 9) = 2 cut from each end
    m = [[0.9, 1.0, 0.8], [0.7, 0.95, 0.6], [1.0, 0.85, 0.5]]
    assert interquartile_mean(m) == pytest.approx((0.7 + 0.8 + 0.85 + 0.9 + 0.95) / 5)  # 0.84
    assert interquartile_mean([[0.3]]) == 0.3 and interquartile_mean([1.0, 2.0, 6.0]) == 3.0  # n < 4: no cut
    assert interquartile_mean([1, 2, 3, 100]) == 2.5  # one cut each end: the outlier goes


def test_iqm_matches_scipy_trim_mean_as_rliable_calls_it():
    stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(7)
    for shape in [(1, 1), (2, 3), (3, 3), (5, 3), (10, 7), (4, 1)]:
        x = rng.random(shape)
        assert interquartile_mean(x) == pytest.approx(stats.trim_mean(x, proportiontocut=0.25, axis=None))
    assert stats.trim_mean(range(100), 0.25) == interquartile_mean(range(100)) == 49.5


def test_bootstrap_interval_holds_the_estimate_and_is_reproducible():
    m = np.array([[29, 28, 30], [27, 26, 28], [30, 29, 27]]) / 30
    lo, hi = stratified_bootstrap_ci(m, interquartile_mean, reps=2000, confidence=0.95, seed=0)
    assert lo <= interquartile_mean(m) <= hi and lo < hi
    assert 26 / 30 <= lo and hi <= 1.0  # within the scores
    assert stratified_bootstrap_ci(m, seed=0) == (lo, hi)  # the same seed: the same interval
    x = np.random.default_rng(5).random((6, 3))  # scores with many distinct resampled means
    assert stratified_bootstrap_ci(x, reps=200, seed=1) != stratified_bootstrap_ci(x, reps=200, seed=2)
    narrow = stratified_bootstrap_ci(m, confidence=0.5, seed=0)
    assert lo <= narrow[0] <= narrow[1] <= hi  # a lower confidence: a nested interval


def test_bootstrap_of_identical_runs_has_zero_width():
    m = np.tile([0.9, 0.8, 1.0], (3, 1))  # every seed the same on each map
    lo, hi = stratified_bootstrap_ci(m, interquartile_mean, reps=500)
    assert lo == hi == pytest.approx(0.9)
    assert stratified_bootstrap_ci([[0.7, 0.9]], reps=50) == (0.8, 0.8)  # one run: nothing to resample


def test_bootstrap_resamples_runs_within_each_task():
    # map 0 is 0 and map 1 is 1 in every run: a resample that mixed tasks would move the mean of column 0
    m = np.array([[0.0, 1.0]] * 4)
    assert stratified_bootstrap_ci(m, lambda x: float(x[:, 0].mean()), reps=300) == (0.0, 0.0)
    # one task, runs 0 and 1: a resampled mean is 0, 0.5 or 1 with probabilities 1/4, 1/2, 1/4, so the 2.5 and
    # 97.5 percentiles of 2000 resamples are 0 and 1
    assert stratified_bootstrap_ci([[0.0], [1.0]], lambda x: float(x.mean()), reps=2000) == (0.0, 1.0)


def test_bootstrap_interval_narrows_with_more_runs():
    base = np.array([[0.8, 0.9], [0.9, 1.0], [1.0, 0.7]])
    widths = []
    for copies in (1, 4, 16):  # the same spread of scores, 3, 12 and 48 runs
        lo, hi = stratified_bootstrap_ci(np.tile(base, (copies, 1)), reps=2000, seed=3)
        widths.append(hi - lo)
    assert widths[0] > widths[1] > widths[2] > 0


def test_summary_of_three_seeds():
    s = seed_summary(outcomes())
    assert s["seeds"] == 3 and s["seed_names"] == ["seed0", "seed1", "seed2"] and s["maps"] == ["A", "B", "C"]
    assert s["per_seed"]["seed0"]["per_map"] == {"A": 29 / 30, "B": 28 / 30, "C": 1.0}
    assert s["per_seed"]["seed0"]["pooled"] == 87 / 90
    assert (s["per_seed"]["seed0"]["successes"], s["per_seed"]["seed0"]["episodes"]) == (87, 90)
    assert s["per_seed"]["seed1"]["collisions_per_episode"] == 9 / 90
    assert s["mean_per_map"]["A"] == pytest.approx(86 / 90)  # (29 + 27 + 30) / 90
    # sample std of 29, 27, 30 (of 30): squared deviations 1/9 + 25/9 + 16/9 = 14/3, over n - 1 = 2
    assert s["std_per_map"]["A"] == pytest.approx(math.sqrt(7 / 3) / 30)
    assert s["std_per_map"]["C"] == pytest.approx(math.sqrt(7 / 3) / 30)  # 30, 28, 27: the same spread
    assert s["mean_pooled"] == pytest.approx(254 / 270)  # (87 + 81 + 86) / 270
    assert s["std_pooled"] == pytest.approx(math.sqrt(31 / 3) / 90)  # 87, 81, 86: 62/3 over 2
    assert s["mean_collisions_per_episode"] == pytest.approx(16 / 270)  # 3, 9, 4 of 90
    assert s["std_collisions_per_episode"] == pytest.approx(math.sqrt(31 / 3) / 90)
    # 26 27 | 27 28 28 29 29 | 30 30 (of 30)
    assert s["iqm"] == pytest.approx(141 / 150)
    lo, hi = s["iqm_ci"]
    assert lo <= s["iqm"] <= hi
    assert s["iqm_ci"] == stratified_bootstrap_ci(np.array([[29, 28, 30], [27, 26, 28], [30, 29, 27]]) / 30,
                                                  interquartile_mean, 2000, 0.95, 0)
    assert (s["reps"], s["confidence"], s["bootstrap_seed"]) == (2000, 0.95, 0)
    assert s["worst_seed"] == "seed1" and s["worst_pooled"] == 81 / 90 == 0.9  # exactly at the 90 % target
    assert s["note"] is None


def test_summary_pools_episodes_not_map_rates():
    # 10/10 on A and 0/30 on B: pooled 10/40 = 0.25, where the mean of the map rates is 0.5
    s = seed_summary({"s": {"A": {"successes": 10, "episodes": 10}, "B": {"successes": 0, "episodes": 30}}})
    assert s["per_seed"]["s"]["pooled"] == 0.25 and s["mean_pooled"] == 0.25
    assert s["per_seed"]["s"]["collisions_per_episode"] is None and s["mean_collisions_per_episode"] is None


def test_one_seed_reports_no_std():
    s = seed_summary(outcomes({"only": SEEDS["seed0"]}))
    assert s["seeds"] == 1 and s["std_pooled"] is None and s["std_per_map"] == {"A": None, "B": None, "C": None}
    assert s["std_collisions_per_episode"] is None
    assert s["note"] == ONE_SEED_NOTE and "one seed" in s["note"]
    assert s["mean_pooled"] == s["worst_pooled"] == 87 / 90
    assert s["iqm_ci"] == (s["iqm"], s["iqm"])


@pytest.mark.parametrize(("change", "match"), [
    (lambda o: {}, r"outcomes must map at least one seed"),
    (lambda o: {"s": {}}, r"outcomes\['s'\] must hold at least one map"),
    (lambda o: {**o, "seed2": {"A": o["seed2"]["A"], "B": o["seed2"]["B"]}},
     r"every seed must have the same maps; 'seed0' has \['A', 'B', 'C'\], 'seed2' has \['A', 'B'\]"),
    (lambda o: {**o, "seed1": {**o["seed1"], "B": {"successes": 31, "episodes": 30}}},
     r"outcomes\['seed1'\]\['B'\]: a success rate must lie in \[0, 1\], got 31/30 = 1.033"),
    (lambda o: {**o, "seed1": {**o["seed1"], "B": {"successes": -1, "episodes": 30}}},
     r"outcomes\['seed1'\]\['B'\]\['successes'\] must be an int >= 0, got -1"),
    (lambda o: {**o, "seed1": {**o["seed1"], "B": {"successes": 0, "episodes": 0}}},
     r"outcomes\['seed1'\]\['B'\]\['episodes'\] must be an int >= 1, got 0"),
    (lambda o: {**o, "seed1": {**o["seed1"], "B": {"successes": 0.5, "episodes": 1}}},
     r"\['successes'\] must be an int >= 0, got 0.5"),
    (lambda o: {**o, "seed1": {**o["seed1"], "B": {"successes": 1, "episodes": 2, "collisions": -2}}},
     r"\['collisions'\] must be an int >= 0, got -2"),
    (lambda o: {**o, "seed1": {**o["seed1"], "B": 0.9}}, r"outcomes\['seed1'\]\['B'\] must be a mapping"),
])
def test_summary_refuses_bad_outcomes(change, match):
    with pytest.raises(ValueError, match=match):
        seed_summary(change(outcomes()))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"reps": 0}, r"reps must be an int >= 1, got 0"),
    ({"reps": 10.0}, r"reps must be an int >= 1, got 10.0"),
    ({"confidence": 0.0}, r"confidence must be a finite number in \(0.0, 1.0\), got 0.0"),
    ({"confidence": 1.0}, r"confidence must be a finite number in \(0.0, 1.0\), got 1.0"),
    ({"confidence": 95}, r"confidence must be a finite number in \(0.0, 1.0\), got 95"),
])
def test_bad_reps_and_confidence_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        seed_summary(outcomes(), **kwargs)
    with pytest.raises(ValueError, match=match):
        stratified_bootstrap_ci([[0.5, 0.6]], **kwargs)


def test_bad_scores_are_refused():
    with pytest.raises(ValueError, match=r"scores must hold at least one score"):
        interquartile_mean([])
    with pytest.raises(ValueError, match=r"scores must hold finite numbers only"):
        interquartile_mean([0.5, float("nan")])
    with pytest.raises(ValueError, match=r"scores must be a 2-D \(n_runs, n_tasks\) array, got shape \(3,\)"):
        stratified_bootstrap_ci([0.1, 0.2, 0.3])
    with pytest.raises(ValueError, match=r"seed must be an int >= 0, got -1"):
        stratified_bootstrap_ci([[0.1]], seed=-1)


def test_outcomes_from_row_files():
    def doc(k, n, collisions):
        return {"summary": {"successes": k, "episodes": n},
                "episodes": [{"collisions": c} for c in collisions] + [{"collisions": 0}] * (n - len(collisions))}

    results = {("r0", "A"): doc(9, 10, [1]), ("r0", "B"): doc(10, 10, []), ("r1", "A"): doc(8, 10, [2, 1])}
    got, missing = outcomes_from_rows(results, ["r0", "r1", "r2"], ["A", "B"])
    assert got == {"r0": {"A": {"successes": 9, "episodes": 10, "collisions": 1},
                          "B": {"successes": 10, "episodes": 10, "collisions": 0}}}
    assert missing == ["r1_B.json", "r2_A.json", "r2_B.json"]
    assert seed_summary(got)["per_seed"]["r0"]["collisions_per_episode"] == 1 / 20
