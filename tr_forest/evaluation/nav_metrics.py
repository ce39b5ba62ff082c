"""Navigation metrics of an evaluation, beyond the paper's: interval of a success rate, SPL and a BARN-style time
score. Pure numpy and the standard library; no TorchRL.

| function | what | unit / range |
|---|---|---|
| :func:`wilson_interval` | Wilson score interval of a success rate (``successes`` of ``n``) at ``confidence`` | [0, 1] |
| :func:`spl` | success weighted by path length, S · ℓ / max(ℓ, p) (Anderson et al. 2018), per episode | [0, 1] |
| :func:`barn_time_score` | S · (ℓ / v_ref) / clip(t, 2 ℓ / v_ref, 8 ℓ / v_ref) (the BARN challenge's score), per episode | [0, 0.5] |
| :func:`path_length` | length of a driven path (sum of its steps) | m |

``ℓ`` is the route length from start to goal, ``p`` the length of the path driven, ``t`` the time to the goal and
``v_ref`` a reference speed: a robot reaching the goal in ``2 ℓ / v_ref`` or less scores 0.5, one taking
``8 ℓ / v_ref`` or more scores 0.125, a failed episode 0.
"""

from __future__ import annotations

import math
from statistics import NormalDist

import numpy as np

__all__ = ["barn_time_score", "path_length", "spl", "wilson_interval"]


def _check_count(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise ValueError(f"{name} must be an integer >= 0, got {value!r}")
    return int(value)


def _check_length(name: str, value, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if value < 0 or (positive and value == 0):
        raise ValueError(f"{name} must be {'> 0' if positive else '>= 0'}, got {value!r}")
    return float(value)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval (low, high) for ``successes`` out of ``n`` trials.

    Unlike the normal approximation it stays inside [0, 1] and is not degenerate at 0 or n successes (30 of 30
    gives (0.886, 1.0) at 95 %)."""
    successes, n = _check_count("successes", successes), _check_count("n", n)
    if n == 0:
        raise ValueError("n must be >= 1: no interval for zero episodes")
    if successes > n:
        raise ValueError(f"successes must be <= n, got {successes} of {n}")
    if not (isinstance(confidence, float) and 0.0 < confidence < 1.0):
        raise ValueError(f"confidence must be a float in (0, 1), got {confidence!r}")
    z = NormalDist().inv_cdf(0.5 + confidence / 2)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def path_length(xy) -> float:
    """Length (m) of the path through the points ``xy`` (T, 2), in order."""
    xy = np.asarray(xy, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must have shape (T, 2), got {xy.shape}")
    if not np.isfinite(xy).all():
        raise ValueError("xy must be finite")
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def spl(success: bool, route_length_m: float, path_length_m: float) -> float:
    """Success weighted by path length of one episode: S · ℓ / max(ℓ, p)."""
    if not isinstance(success, (bool, np.bool_)):
        raise ValueError(f"success must be a bool, got {success!r}")
    ell = _check_length("route_length_m", route_length_m, positive=True)
    p = _check_length("path_length_m", path_length_m, positive=False)
    return float(success) * ell / max(ell, p)


def barn_time_score(success: bool, route_length_m: float, time_s: float | None, v_ref_mps: float) -> float:
    """BARN-style time score of one episode: S · (ℓ / v_ref) / clip(t, 2 ℓ / v_ref, 8 ℓ / v_ref).

    ``time_s`` is the time to the goal (ignored, and may be None, for a failed episode)."""
    if not isinstance(success, (bool, np.bool_)):
        raise ValueError(f"success must be a bool, got {success!r}")
    ell = _check_length("route_length_m", route_length_m, positive=True)
    v = _check_length("v_ref_mps", v_ref_mps, positive=True)
    if not success:
        return 0.0
    t = _check_length("time_s", time_s, positive=True)
    t_ref = ell / v
    return t_ref / min(max(t, 2 * t_ref), 8 * t_ref)
