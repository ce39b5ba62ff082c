"""Moving average and the paper's convergence criterion."""

import numpy as np
import pytest

from tr_forest.training.curves import convergence_index, moving_average, plot_training_curve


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


def test_frames_to_success_rate_per_map_on_a_known_history():
    from tr_forest.training.curves import frames_to_success_rate

    # map 0 (A): fails 5, then succeeds; map 1 (B): never better than 50 %; interleaved episodes
    success_a = [False] * 5 + [True] * 40
    success_b = [True, False] * 20
    frames, success, index = [], [], []
    for i in range(45):
        frames.append(100 * (2 * i + 1)), success.append(success_a[i]), index.append(0)
        if i < 40:
            frames.append(100 * (2 * i + 2)), success.append(success_b[i]), index.append(1)
    got = frames_to_success_rate(frames, success, index, target=0.9, window=20, map_names=["A", "B"])
    # A's trailing rate over 20 episodes reaches 18/20 at its 23rd episode (index 22: 5 failures, then 2 out)
    assert got == {"A": frames[[k for k, m in enumerate(index) if m == 0][22]], "B": None}
    assert frames_to_success_rate([10, 20], [True, True], window=2) == {"0": 20}
    with pytest.raises(ValueError, match="target"):
        frames_to_success_rate([1], [True], target=1.5)
    with pytest.raises(ValueError, match="one length"):
        frames_to_success_rate([1, 2], [True])
