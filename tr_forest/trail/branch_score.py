"""How well a trail branch (robot frame) leads towards the goal: the one place branches are scored.

Pure numpy. :func:`goal_cosine` is the cosine between the robot → branch-end direction and the goal direction:
the extractor orders its branch slots by it, and it is the first goal term of :func:`branch_scores`, the score the
fork rule (:class:`~tr_forest.trail.fork_decider.ForkDecider`) chooses, holds and switches by. Both read only
the branch geometry and the odometry goal direction ``goal_rel``.
"""

from __future__ import annotations

import numpy as np

__all__ = ["branch_scores", "goal_cosine", "goal_direction"]

NO_GOAL_NORM_M = 1e-6  # a goal nearer than this gives no direction


def goal_direction(goal_rel: np.ndarray) -> np.ndarray | None:
    """The unit vector towards the goal, None when the goal is (almost) under the robot."""
    gn = np.linalg.norm(goal_rel)
    return None if gn < NO_GOAL_NORM_M else goal_rel / gn


def goal_cosine(end: np.ndarray, goal_dir: np.ndarray) -> float:
    """Cosine between the robot → ``end`` direction and the unit goal direction."""
    return float(end @ goal_dir / max(np.linalg.norm(end), 1e-9))


def branch_scores(branches: np.ndarray, valid: np.ndarray, goal_rel: np.ndarray,
                  continuity_weight: float) -> np.ndarray:
    """Score in [-1, 1] of each valid branch (N, K, 2), -2 for the others.

    The goal terms are the mean of the cosines between the goal direction and (a) the robot → branch-end
    direction, (b) the direction the branch leaves its far end in (the goal seen from there); they are averaged,
    with weight ``continuity_weight``, with how straight on the branch goes (the cosine of the robot → end
    bearing): a trail continues smoothly, a side trail leaves it at an angle. With no goal direction only the
    straight-on term counts."""
    out = np.full(len(branches), -2.0)
    g = goal_direction(goal_rel)
    w = continuity_weight
    for b in np.nonzero(valid)[0]:
        line = branches[b]
        end = line[-1]
        straight = float(end[0] / max(np.linalg.norm(end), 1e-9))  # cos of the robot -> end bearing
        if g is None:
            out[b] = w * straight / (1.0 + w)
            continue
        c1 = goal_cosine(end, g)
        tail = line[-1] - line[max(len(line) - 5, 0)]
        to_goal = goal_rel - end
        c2 = float(tail @ to_goal / max(np.linalg.norm(tail) * np.linalg.norm(to_goal), 1e-9))
        out[b] = (0.5 * (c1 + c2) + w * straight) / (1.0 + w)
    return out
