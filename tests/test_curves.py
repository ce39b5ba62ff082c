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


def test_the_curve_marks_the_papers_plateau_and_each_maps_validation(tmp_path, monkeypatch):
    import json

    from tr_forest import io
    from tr_forest.evaluation.snapshots import plot_validation_curve

    drawn = {}
    real_save = io.save_figure

    def keep(fig, path, **kw):  # the figure's legend entries, then the real save
        drawn["labels"] = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().get_texts()]
        drawn["lines"] = {line.get_label(): (list(line.get_xdata()), list(line.get_ydata()))
                          for ax in fig.axes for line in ax.get_lines()}
        real_save(fig, path, **kw)

    monkeypatch.setattr(io, "save_figure", keep)
    (tmp_path / "history.json").write_text(json.dumps({
        "frames": list(range(100, 20100, 100)), "episode_reward": [float(i % 7) for i in range(200)],
        "eval": [{"frames": 10000, "success_rate": 0.5}, {"frames": 20000, "success_rate": 1.0}]}))
    table = [{"frames": 20000, "success_A": 1.0, "success_B": 0.8}, {"frames": 10000, "success_A": 0.9, "success_B": 0.4}]
    path = plot_validation_curve(tmp_path, table, ["A", "B"], {"ma_window": 5, "paper_convergence_frames": 15000})
    assert path == tmp_path / "training_curve.png" and path.stat().st_size > 10_000
    assert "the paper's plateau (~15,000 steps)" in drawn["labels"]
    assert drawn["lines"]["validation success, map B"] == ([10000, 20000], [0.4, 0.8])  # by frames
    assert drawn["lines"]["validation success, map A"] == ([10000, 20000], [0.9, 1.0])
    assert drawn["lines"]["eval success rate"] == ([10000, 20000], [0.5, 1.0])
    plot_training_curve([0, 1], [0.0, 1.0], str(tmp_path / "none.png"), paper_convergence_frames=None)
    assert not any("plateau" in label for label in drawn["labels"])


def test_a_few_outlying_episodes_do_not_squash_the_reward_axis(tmp_path, monkeypatch):
    from tr_forest import io
    from tr_forest.training.curves import reward_axis_floor

    rewards = np.r_[np.full(98, 900.0) + np.arange(98), -13_000.0, -9_000.0]  # 2 of 100 far below
    floor = reward_axis_floor(rewards)
    assert floor is not None and 850 < floor < 905  # just under the 5 % quantile (about 903)
    assert reward_axis_floor(np.linspace(-5, 15, 100)) is None  # an ordinary curve keeps its own axis
    assert reward_axis_floor([1.0, -1e6]) is None  # too few episodes to tell outliers from the curve
    drawn = {}

    def keep(fig, path, **kw):
        ax = fig.axes[0]
        drawn["ylim"], drawn["label"] = ax.get_ylim(), ax.get_lines()[0].get_label()

    monkeypatch.setattr(io, "save_figure", keep)
    plot_training_curve(np.arange(100) * 100, rewards, str(tmp_path / "c.png"), paper_convergence_frames=None)
    assert drawn["ylim"][0] == pytest.approx(floor) and 997 < drawn["ylim"][1] < 1010
    assert drawn["label"] == "episode reward (2 below the axis, down to -13000)"
