"""Navigation metrics on hand-made episodes, and the Wilson interval against known values."""

import numpy as np
import pytest

from tr_forest.evaluation.nav_metrics import barn_time_score, path_length, spl, wilson_interval


@pytest.mark.parametrize(("k", "n", "low", "high"), [
    # reference values: the closed form by hand (z = 1.959964), as statsmodels proportion_confint(method="wilson")
    (30, 30, 0.8865, 1.0),
    (0, 30, 0.0, 0.1135),
    (26, 30, 0.7032, 0.9469),
    (1, 2, 0.0945, 0.9055),
])
def test_wilson_interval_matches_known_values(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-4)
    assert hi == pytest.approx(high, abs=1e-4)


def test_wilson_interval_narrows_with_more_episodes_and_is_refused_for_bad_counts():
    assert np.diff(wilson_interval(27, 30))[0] > np.diff(wilson_interval(90, 100))[0]
    for args, match in [((5, 0), "n must be >= 1"), ((6, 5), "successes must be <= n"),
                        ((-1, 5), "successes must be an integer >= 0"), ((1.5, 5), "successes must be an integer"),
                        ((True, 5), "successes must be an integer")]:
        with pytest.raises(ValueError, match=match):
            wilson_interval(*args)
    with pytest.raises(ValueError, match="confidence must be a float in"):
        wilson_interval(1, 2, confidence=95)


def test_spl_of_hand_made_episodes():
    # straight 20 m route driven with a 5 m detour into a dead end and back: 20 / 25
    assert spl(True, 20.0, 25.0) == pytest.approx(0.8)
    assert spl(True, 20.0, 19.5) == 1.0  # a path shorter than the route (cut corners) is not rewarded beyond 1
    assert spl(False, 20.0, 12.0) == 0.0
    with pytest.raises(ValueError, match="route_length_m must be > 0"):
        spl(True, 0.0, 3.0)
    with pytest.raises(ValueError, match="success must be a bool"):
        spl(1, 20.0, 3.0)


def test_path_length_of_a_square():
    xy = [[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]]
    assert path_length(xy) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="xy must have shape"):
        path_length([1.0, 2.0])
    with pytest.raises(ValueError, match="xy must be finite"):
        path_length([[0, 0], [np.nan, 1]])


def test_barn_time_score_is_clipped_between_2_and_8_reference_times():
    # 20 m at v_ref 1 m/s: reference time 20 s
    assert barn_time_score(True, 20.0, 40.0, 1.0) == pytest.approx(0.5)  # at 2 l / v_ref
    assert barn_time_score(True, 20.0, 25.0, 1.0) == pytest.approx(0.5)  # faster than that: still 0.5
    assert barn_time_score(True, 20.0, 80.0, 1.0) == pytest.approx(0.25)
    assert barn_time_score(True, 20.0, 500.0, 1.0) == pytest.approx(0.125)  # slower than 8 l / v_ref
    assert barn_time_score(False, 20.0, None, 1.0) == 0.0
    with pytest.raises(ValueError, match="time_s must be a finite number"):
        barn_time_score(True, 20.0, None, 1.0)
    with pytest.raises(ValueError, match="v_ref_mps must be > 0"):
        barn_time_score(True, 20.0, 30.0, 0.0)
