"""Moving average and the paper's convergence criterion."""

import numpy as np
import pytest

from tr_forest.curves import convergence_index, moving_average, plot_training_curve


def test_moving_average_matches_hand_computed_values():
    np.testing.assert_allclose(moving_average([1, 2, 3, 4], 2), [1.0, 1.5, 2.5, 3.5])
    with pytest.raises(ValueError, match="window"):
        moving_average([1.0], 0)


def test_convergence_found_where_the_curve_flattens():
    rising = np.linspace(0, 20, 100)  # slope 0.2 per episode: not converged
    flat = np.full(60, 20.0) + np.random.default_rng(0).normal(0, 0.01, 60)
    avg = np.r_[rising, flat]
    t = convergence_index(avg, k=10, epsilon=0.05, sigma2=1.0)
    assert t is not None and 100 <= t <= 112
    assert convergence_index(rising, k=10, epsilon=0.05, sigma2=1.0) is None


def test_plot_marks_convergence(tmp_path):
    frames = np.arange(200) * 100
    rewards = np.r_[np.linspace(-5, 15, 120), np.full(80, 15.0)]
    tc = plot_training_curve(frames, rewards, str(tmp_path / "c.png"), ma_window=5, k=10, epsilon=0.05, sigma2=1.0)
    assert (tmp_path / "c.png").stat().st_size > 10_000
    assert tc is not None and 12_000 <= tc <= 14_000
