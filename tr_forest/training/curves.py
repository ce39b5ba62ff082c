"""Training curves: moving average of episode rewards and the paper's convergence criterion.

The paper calls the policy converged at step t_c when, over a window of K moving-average values, the mean
first difference is below epsilon in magnitude and the variance is below sigma^2. Its epsilon, sigma^2 and K
are "empirically selected"; ours are config values (defaults: window 20 episodes for the moving average,
K = 20, epsilon = 0.05 reward per episode, sigma^2 = 4.0 reward^2) and are stored with every curve.
"""

from __future__ import annotations

import numpy as np

from tr_forest import validation as V


def moving_average(values, window: int) -> np.ndarray:
    """Trailing mean over up to ``window`` values (shorter at the start), same length as ``values``."""
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    v = np.asarray(values, dtype=np.float64)
    c = np.cumsum(np.r_[0.0, v])
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(0, idx - window)
    return (c[idx] - c[lo]) / (idx - lo)


_VALIDATION_COLOURS = ("tab:purple", "tab:red", "tab:brown", "tab:olive", "tab:cyan", "tab:pink")


def frames_to_success_rate(frames, success, map_index=None, *, target: float = 0.9, window: int = 20,
                           map_names: list[str] | None = None) -> dict[str, int | None]:
    """Per map family: the training frame count at the end of the first episode whose trailing success rate over
    that map's last ``window`` episodes reaches ``target`` (None: never). ``frames``, ``success`` and
    ``map_index`` are per finished episode, as ``history.json`` records them; ``map_index`` None means one map.
    The first ``window - 1`` episodes of a map never count: a rate over fewer episodes is too noisy to call."""
    V.check_float("target", target, 0.0, 1.0, low_open=True)
    window = V.check_int("window", window, low=1)
    frames, success = np.asarray(frames), np.asarray(success, dtype=np.float64)
    index = np.zeros(len(frames), dtype=int) if map_index is None else np.asarray(map_index, dtype=int)
    if not (len(frames) == len(success) == len(index)):
        raise ValueError(f"frames, success and map_index must be per episode and of one length, got "
                         f"{len(frames)}, {len(success)}, {len(index)}")
    names = map_names or [str(i) for i in range(int(index.max()) + 1 if len(index) else 1)]
    out = {}
    for i, name in enumerate(names):
        mine = np.flatnonzero(index == i)
        rate = moving_average(success[mine], window) if len(mine) else np.array([])
        hit = np.flatnonzero((np.arange(len(mine)) >= window - 1) & (rate >= target - 1e-12))
        out[name] = int(frames[mine[hit[0]]]) if len(hit) else None
    return out


def convergence_index(avg, k: int, epsilon: float, sigma2: float) -> int | None:
    """First index t with |mean(diff(avg[t-k..t]))| < epsilon and var(avg[t-k..t]) < sigma2, else None."""
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    avg = np.asarray(avg, dtype=np.float64)
    for t in range(k + 1, len(avg)):
        window = avg[t - k: t + 1]
        if abs(np.mean(np.diff(window))) < epsilon and np.var(window) < sigma2:
            return t
    return None


def reward_axis_floor(rewards, quantile: float = 0.05, spread: float = 3.0) -> float | None:
    """The lower end of a training curve's reward axis when a few episodes lie far below the rest, else None.

    A flip or a long stall can score -13,000 where a finished episode scores +900; drawn to scale, such outliers
    squash the curve that matters into a line. The floor is the ``quantile`` of the rewards less a tenth of their
    range above it; it is used only when the lowest reward lies more than ``spread`` times that range below the
    quantile, so an ordinary curve keeps matplotlib's own axis."""
    rewards = np.asarray(rewards, dtype=np.float64)
    if rewards.size < 10:
        return None
    low, high = float(np.quantile(rewards, quantile)), float(rewards.max())
    span = max(high - low, 1e-9)
    if low - float(rewards.min()) <= spread * span:
        return None
    return low - 0.1 * span


def plot_training_curve(frames, rewards, path: str, ma_window: int = 20, k: int = 20, epsilon: float = 0.05,
                        sigma2: float = 4.0, title: str = "", eval_frames=None, eval_success=None,
                        paper_convergence_frames: int | None = 120_000, validation=None) -> int | None:
    """Episode rewards against env frames, their moving average, and t_c marked; with ``eval_frames`` and
    ``eval_success`` (rates in [0, 1]) the evaluation success rate on a second axis; ``validation`` (a mapping of
    a label such as "map B" to ``(frames, success rates)``, e.g. each snapshot's validation success per map from
    ``recipes/select_snapshot.py``) one line each on that axis; ``paper_convergence_frames`` (the paper's reward
    plateau "after approximately 120,000 steps"; None: not drawn) a dotted line. Returns the frame of t_c."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frames, rewards = np.asarray(frames), np.asarray(rewards)
    avg = moving_average(rewards, ma_window)
    tc = convergence_index(avg, k, epsilon, sigma2)
    fig, ax = plt.subplots(figsize=(8, 4.5))
    floor = reward_axis_floor(rewards)
    below = int((rewards < floor).sum()) if floor is not None else 0
    ax.plot(frames, rewards, ".", alpha=0.35, ms=3,
            label="episode reward" + (f" ({below} below the axis, down to {rewards.min():.0f})" if below else ""))
    if floor is not None:  # the top too: autoscaling kept a margin sized by the outliers
        ax.set_ylim(floor, rewards.max() + 0.05 * (rewards.max() - floor))
    ax.plot(frames, avg, "-", lw=2, label=f"moving average ({ma_window} episodes)")
    tc_frame = None
    if tc is not None:
        tc_frame = int(frames[tc])
        ax.axvline(tc_frame, color="k", ls="--", lw=1,
                   label=f"converged at {tc_frame} frames (K={k}, eps={epsilon}, sigma2={sigma2})")
    if paper_convergence_frames is not None:
        ax.axvline(paper_convergence_frames, color="tab:gray", ls=":", lw=1.5,
                   label=f"the paper's plateau (~{paper_convergence_frames:,} steps)")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("episode reward")
    ax.set_title(title)
    handles, labels = ax.get_legend_handles_labels()
    has_evals = eval_frames is not None and len(eval_frames)
    if has_evals or validation:
        ax2 = ax.twinx()
        if has_evals:
            ax2.plot(eval_frames, eval_success, "s-", color="tab:green", ms=5, lw=1.5, label="eval success rate")
        # colours of their own: the second axis would restart the cycle at the reward's blue and orange
        for colour, (label, (v_frames, v_success)) in zip(_VALIDATION_COLOURS * 4, (validation or {}).items()):
            ax2.plot(v_frames, v_success, "o--", color=colour, ms=4, lw=1, label=f"validation success, {label}")
        ax2.set_ylim(-0.05, 1.05)
        ax2.set_ylabel("success rate")
        h2, l2 = ax2.get_legend_handles_labels()
        handles, labels = handles + h2, labels + l2
    ax.legend(handles, labels, fontsize=8)
    fig.tight_layout()
    from tr_forest.io import save_figure

    save_figure(fig, path, dpi=100)
    plt.close(fig)
    return tc_frame
