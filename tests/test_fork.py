"""ForkChoice: branch choice at synthetic forks, hysteresis, dead-end turn-back, in a closed kinematic loop.

No simulator: each step the trails (world frame) are moved into the robot frame, rendered to a mask through the
camera model (``render_trail_mask``), and go through TrailCenterline → CenterlineCarryOver → ForkChoice →
PurePursuit; the command drives a unicycle with exact odometry.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from tensordict import TensorDict

from tr_forest.modules import PurePursuit
from tr_forest.testing import render_trail_mask
from tr_forest.trail.camera import CameraModel
from tr_forest.trail.geometry import move_points, resample_polyline
from tr_forest.transforms import CenterlineCarryOver, ForkChoice, TrailCenterline

torch.set_num_threads(1)
CAM = CameraModel()
HALF_WIDTH = 0.5
DT = 0.1


def arc(start, heading, length_m, radius_m=np.inf, step=0.05):
    s = np.arange(0.0, length_m, step)
    if np.isinf(radius_m):
        local = np.column_stack([s, np.zeros_like(s)])
    else:
        local = np.column_stack([radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m))])
    c, sn = np.cos(heading), np.sin(heading)
    return local @ np.array([[c, sn], [-sn, c]]) + np.asarray(start)


def fork_world(left_len=12.0, right_len=12.0):
    """A stem along +x to (4, 0), then a left and a right arm leaving at +-40 degrees."""
    stem = arc((-2.0, 0.0), 0.0, 6.0)
    left = arc((4.0, 0.0), np.deg2rad(40), left_len)
    right = arc((4.0, 0.0), np.deg2rad(-40), right_len)
    return stem, left, right


def drive(trails, goal_xy, steps, hide=None, hide_trail=None, unresolved=None, **fork_kwargs):
    """Closed loop; ``hide(t)`` True hides ``hide_trail`` from the mask at step t. ``unresolved``: a trail whose
    pixels are in the ``trail_mask`` ForkChoice reads but not in the one the centerline extractor reads, until a
    dead end is flagged (an arm seen but never resolved as a branch). Returns the poses and outputs."""
    # smoothing_gain 0.4: the carry-over follows each frame closely, so these drives test the decider alone (the
    # trail memory of the recipes, 0.1, lags a turn-back by design: it is measured on the simulator's maps)
    chain = [TrailCenterline(CAM), CenterlineCarryOver(smoothing_gain=0.4)]
    fork = ForkChoice(CAM, **fork_kwargs)
    pp = PurePursuit()
    pose = np.zeros(3)
    poses, outs = [], []
    flagged = False
    for t in range(steps):
        visible = [tr for tr in trails if not (hide is not None and hide(t) and tr is hide_trail)]
        mask = render_trail_mask(CAM, [move_points(tr, np.zeros(3), pose) for tr in visible], HALF_WIDTH)
        mask_resolved = mask
        if unresolved is not None and not flagged:
            resolved = [tr for tr in visible if tr is not unresolved]
            mask_resolved = render_trail_mask(CAM, [move_points(tr, np.zeros(3), pose) for tr in resolved],
                                              HALF_WIDTH)
        goal_rel = move_points(np.asarray(goal_xy, float), np.zeros(3), pose)
        td = TensorDict({"trail_mask": torch.as_tensor(mask_resolved), "camera_fresh": torch.tensor([True]),
                         "odom": torch.as_tensor(pose, dtype=torch.float32),
                         "goal_rel": torch.as_tensor(goal_rel, dtype=torch.float32)}, batch_size=[])
        for tr in chain:
            td = tr._reset(TensorDict({}, batch_size=[]), td) if t == 0 else tr._call(td)
        td["trail_mask"] = torch.as_tensor(mask)
        td = fork._reset(TensorDict({}, batch_size=[]), td) if t == 0 else fork._call(td)
        flagged = flagged or bool(td["fork_dead_end"].item())
        td = pp(td)
        v, w = td["pp_action"].tolist()
        pose = pose + np.array([v * np.cos(pose[2]) * DT, v * np.sin(pose[2]) * DT, w * DT])
        poses.append(pose.copy())
        outs.append({k: td[k].clone() for k in ("fork_choice", "fork_dead_end", "fork_turn_back", "centerline",
                                                "fork_num_candidates")})
    return np.array(poses), outs


def dist_to(points, line):
    return cKDTree(line).query(points)[0]


@pytest.mark.parametrize("side", ["left", "right"])
def test_fork_taken_toward_the_goal_and_held_while_the_other_arm_flickers(side):
    stem, left, right = fork_world()
    arm, other = (left, right) if side == "left" else (right, left)
    goal = arm[-1] + (arm[-1] - arm[-40]) * 0.5  # beyond the end of the goal's arm
    # the other arm disappears from the mask on 2 of every 4 frames (occluders, a poor view)
    poses, outs = drive([stem, left, right], goal, 110, hide=lambda t: t % 4 >= 2, hide_trail=other)
    past_fork = poses[:, 0] > 6.0
    assert past_fork.sum() > 10
    assert dist_to(poses[past_fork, :2], arm).max() < 0.3
    assert dist_to(poses[past_fork, :2], other).min() > 1.0
    # held: every chosen centerline ends on the goal's side of the stem once the arms are apart in view
    sign = 1.0 if side == "left" else -1.0
    for p, o in zip(poses, outs):
        end = move_points(o["centerline"][-1].double().numpy(), p, np.zeros(3))  # approx: pose after the step
        if o["fork_num_candidates"].item() >= 1 and end[0] > 6.0:
            assert sign * end[1] > 0.5


def test_fork_choice_holds_against_a_small_score_change():
    """Hysteresis on the rule itself: a better-scoring arm must win by the margin on several frames to switch."""
    from tr_forest.trail.fork_decider import ForkDecider

    dec = ForkDecider(None, switch_margin=0.3, switch_frames=3)
    k = 20
    left = np.linspace([0.0, 0.0], [4.0, 2.0], k)
    right = np.linspace([0.0, 0.0], [4.0, -2.0], k)
    branches, valid = np.stack([left, right]), np.array([True, True])
    out = dec.step(branches, valid, True, True, np.array([10.0, 3.0]), np.zeros(3))
    assert out["choice"] == 0
    # the goal swings slightly right: not enough to switch
    for _ in range(5):
        assert dec.step(branches, valid, True, True, np.array([10.0, -0.5]), np.zeros(3))["choice"] == 0
    # clearly right, but for two frames only, then back: held
    for _ in range(2):
        assert dec.step(branches, valid, True, True, np.array([10.0, -8.0]), np.zeros(3))["choice"] == 0
    assert dec.step(branches, valid, True, True, np.array([10.0, 3.0]), np.zeros(3))["choice"] == 0
    # clearly right on three consecutive fresh frames: switch
    choices = [dec.step(branches, valid, True, True, np.array([10.0, -8.0]), np.zeros(3))["choice"]
               for _ in range(3)]
    assert choices == [0, 0, 1]


def test_dead_end_recognised_and_turn_back_reaches_the_other_branch():
    stem, left, right = fork_world(left_len=5.0, right_len=14.0)
    # the goal lies ahead-left, so the short left arm (a dead end 5 m after the fork) is taken first
    goal = np.array([12.0, 4.0])
    poses, outs = drive([stem, left, right], goal, 190)
    dead = [t for t, o in enumerate(outs) if o["fork_dead_end"].item()]
    back = [t for t, o in enumerate(outs) if o["fork_turn_back"].item()]
    assert dead, "the dead end was never recognised"
    assert back and back[0] >= dead[0]
    # it went up the left arm first
    assert dist_to(poses[: dead[0], :2], left).min() < 0.2
    # and ends on the right arm, well past the fork
    end = poses[-1, :2]
    assert dist_to(end[None], right)[0] < 0.3
    assert np.linalg.norm(end - np.array([4.0, 0.0])) > 2.0
    # the turn-back is over: following the right arm again
    assert not outs[-1]["fork_turn_back"].item()


def test_continuity_weight_prefers_the_arm_that_goes_straight_on():
    """A side trail leaving at 45 degrees points nearer the goal (the route bends that way later): by the goal alone
    it wins, with continuity_weight=1 the straight continuation does (on Map C's true geometry, goal alone picks
    the route at 228 of 234 forks, goal + straightness at all of them)."""
    from tr_forest.trail.fork_decider import ForkDecider

    k = 20
    straight = np.linspace([0.0, 0.0], [5.0, 0.0], k)
    side = np.vstack([np.linspace([0.0, 0.0], [1.5, 0.0], 6), np.linspace([1.5, 0.0], [3.97, 2.47], k - 6)])
    branches, valid, goal = np.stack([straight, side]), np.array([True, True]), np.array([20.0, 8.0])
    by_goal = ForkDecider(None, continuity_weight=0.0)
    assert by_goal.step(branches, valid, True, True, goal, np.zeros(3))["choice"] == 1
    scores = by_goal.scores(branches, valid, goal)
    assert 0.02 < scores[1] - scores[0] < 0.06  # 0.94 against 0.905
    with_continuity = ForkDecider(None, continuity_weight=1.0)
    assert with_continuity.step(branches, valid, True, True, goal, np.zeros(3))["choice"] == 0
    scores = with_continuity.scores(branches, valid, goal)
    assert 0.03 < scores[0] - scores[1] < 0.09  # (0.905 + 1) / 2 against (0.94 + 0.85) / 2
    with pytest.raises(ValueError, match="continuity_weight must be a finite number in \\[0, 10\\], got -1"):
        ForkDecider(None, continuity_weight=-1)


def test_held_branch_is_matched_only_where_it_was_seen():
    """The held branch is compared with a candidate only alongside it: a stem seen up to the junction matches both
    arms (the score decides between them); an arm seen 1.5 m past the junction does not match the other arm,
    whose far end is 1.3 m away from it, even though their near halves coincide."""
    from tr_forest.trail.fork_decider import ForkDecider, _overlap_distance

    k = 20
    stem = np.linspace([0.0, 0.0], [2.0, 0.0], k)
    left = np.vstack([np.linspace([0.0, 0.0], [2.0, 0.0], 10), np.linspace([2.0, 0.0], [3.15, 0.96], k - 10)])
    right = np.vstack([np.linspace([0.0, 0.0], [2.0, 0.0], 10), np.linspace([2.0, 0.0], [3.15, -0.96], k - 10)])
    assert _overlap_distance(left, stem) < 0.05 and _overlap_distance(right, stem) < 0.05
    assert _overlap_distance(right, left) > 1.0
    dec = ForkDecider(None)
    goal_left = np.array([8.0, 6.0])
    scores = dec.scores(np.stack([right, left]), np.array([True, True]), goal_left)
    assert dec._match([right, left], stem, list(scores))[0] == 1  # both match the stem: the goal's arm
    i, d = dec._match([right], left, [scores[0]])
    assert i == 0 and d > dec.params.match_max_m  # the other arm is not the held one


def test_an_arm_leaving_at_a_sharp_angle_is_held_while_it_is_out_of_view():
    """The route leaves the stem at 45 degrees and bends on (radius 6 m); a side trail goes straight on to a dead end.
    Near the junction the route's arm leaves the image: the held arm, moved by odometry and extended, is followed
    into the turn, not the trail straight ahead (before the held branch was matched against a straight extension
    of itself, the robot drove into the dead end and did not get back within 30 s)."""
    stem = arc((-2.0, 0.0), 0.0, 6.0)
    route = arc((4.0, 0.0), np.deg2rad(45), 10.0, radius_m=6.0)
    side = arc((4.0, 0.0), 0.0, 7.0)
    goal = route[int(len(route) * 0.9)]
    poses, outs = drive([stem, route, side], goal, 220)
    assert np.linalg.norm(poses[:, :2] - goal, axis=1).min() < 0.3
    past_junction = (poses[:, 0] > 4.0) & (np.linalg.norm(poses[:, :2] - np.array([4.0, 0.0]), axis=1) > 1.0)
    assert past_junction.sum() > 30
    assert dist_to(poses[past_junction, :2], route).max() < HALF_WIDTH + 0.3  # cuts the bend, stays by the trail
    assert not any(o["fork_dead_end"].item() for o in outs)


def unresolved_arm_world(angle_deg):
    """A stem, a straight-on dead end 6 m long, and the route's arm leaving the junction at ``angle_deg``, with the
    goal 12 m along it (the trail goes on past the goal)."""
    stem = arc((-2.0, 0.0), 0.0, 6.0)
    dead = arc((4.0, 0.0), 0.0, 6.0)
    route = arc((4.0, 0.0), np.deg2rad(angle_deg), 14.0)
    return stem, dead, route, route[240]


def off_trail_m(poses, trails):
    return np.minimum.reduce([dist_to(poses[:, :2], tr) for tr in trails]).max()


@pytest.mark.parametrize("angle_deg", [40, 60])
def test_dead_end_without_a_remembered_fork_turns_back_to_the_arm_seen_in_the_trail_map(angle_deg):
    """The route's arm leaves the junction at 40 or 60 degrees; the centerline extractor never resolves it as a
    branch beside the straight-on arm (it reaches the trail mask only), so no fork is remembered and the robot
    takes the straight-on arm, a dead end. With the trail map the robot turns back along its own path to where the
    seen arm leaves it, takes that arm, and gets to the goal on the trails."""
    stem, dead, route, goal = unresolved_arm_world(angle_deg)
    poses, outs = drive([stem, dead, route], goal, 300, unresolved=route)
    dead_at = [t for t, o in enumerate(outs) if o["fork_dead_end"].item()]
    assert dead_at and dist_to(poses[: dead_at[0], :2], dead).min() < 0.1  # it did go up the dead end first
    assert outs[dead_at[0]]["fork_turn_back"].item()
    at_goal = np.nonzero(np.linalg.norm(poses[:, :2] - goal, axis=1) < 0.5)[0]
    assert len(at_goal), "the goal was not reached"
    # the trails are 0.5 m half-wide: on the way it cuts the hairpin's inside corner by < 0.3 m
    assert off_trail_m(poses[: at_goal[0]], (stem, dead, route)) < 0.8
    assert not outs[at_goal[0]]["fork_turn_back"].item()


def test_without_the_trail_map_that_dead_end_is_only_flagged():
    """The ablation of the test above (``trail_map=False``): nothing to turn back to, the robot drives off the dead
    end's end, more than 1.5 m from every trail centreline."""
    stem, dead, route, goal = unresolved_arm_world(40)
    poses, outs = drive([stem, dead, route], goal, 200, unresolved=route, trail_map=False)
    assert any(o["fork_dead_end"].item() for o in outs)
    assert not any(o["fork_turn_back"].item() for o in outs)
    assert off_trail_m(poses, (stem, dead, route)) > 1.5


def test_trail_map_puts_seen_trail_where_it_is_in_the_odometry_frame():
    from tr_forest.trail.trail_map import TrailMap

    pose = np.array([2.0, 1.0, np.pi / 2])  # 2 m along x, 1 m along y, facing +y
    trail = arc((2.0, 0.0), np.pi / 2, 10.0)  # world (odometry) frame: the line x = 2 from y = 0 to 10
    mask = render_trail_mask(CAM, [move_points(trail, np.zeros(3), pose)], HALF_WIDTH)
    tmap = TrailMap(CAM)
    tmap.add(mask, pose)
    assert len(tmap.trail_cells()) == 0  # one frame is not enough
    tmap.add(mask, pose)
    cells = tmap.trail_cells()
    assert len(cells) > 100
    # every cell lies on the trail (half width + one cell), in front of the robot, within the mapped reach
    assert np.abs(cells[:, 0] - 2.0).max() < HALF_WIDTH + 0.1
    assert cells[:, 1].min() > 1.0 and cells[:, 1].max() < 1.0 + 5.0 + 0.1
    # and the trail is covered from the first metre in view to 4 m ahead
    ys = np.sort(cells[np.abs(cells[:, 0] - 2.0) < 0.1, 1])
    assert ys[0] < 2.5 and ys[-1] > 5.0 and np.diff(ys).max() < 0.25
    tmap.reset()
    assert len(tmap.trail_cells(min_frames=1)) == 0


def straight(end_x: float, k: int = 20, y: float = 0.0) -> np.ndarray:
    return np.linspace([0.0, y], [end_x, y], k)


def test_a_side_trail_that_ends_beside_the_goal_is_a_dead_end():
    """The goal 2.5 m off to the right of a trail ending 2 m ahead: not on the trail in view, so a dead end (the
    robot would otherwise follow the trail off its end, towards the goal through the trees). A goal on the trail
    in view, or just beyond its end, is not."""
    from tr_forest.trail.fork_decider import ForkDecider

    def flagged(goal, frames=6):
        dec = ForkDecider(None, dead_end_frames=4)
        line = straight(2.0)[None]
        return any(dec.step(line, np.array([True]), True, True, np.asarray(goal, float), np.zeros(3))["dead_end"]
                   for _ in range(frames))

    assert flagged([1.5, -2.5])  # beside the end, 2.5 m through the trees (the old rule: 2.9 < 2 + 1.5, missed)
    assert flagged([6.0, 0.0])  # far beyond the end
    assert not flagged([1.2, 0.3])  # on the trail in view: about to be reached
    assert not flagged([3.0, 0.0])  # 1 m beyond the end: within dead_end_goal_margin_m


def test_a_dead_end_check_that_flickers_is_recognised_by_the_vote():
    """Approaching a real trail end the dead-end check passes and fails from frame to frame. Here the trail in view
    ends 2 m ahead on two frames of every three and reaches past ``dead_end_range_m`` on the third: 4 of the last
    6 fresh frames flag it on the 5th frame, where 4 in a row (``dead_end_window=4``) never does; a check passing
    on one frame in three is never a dead end."""
    from tr_forest.trail.fork_decider import ForkDecider

    def first_flag(dec, short, frames=18):
        for t in range(frames):
            line = straight(2.0 if short(t) else 4.2)[None]
            if dec.step(line, np.array([True]), True, True, np.array([8.0, 0.0]), np.zeros(3))["dead_end"]:
                return t
        return None

    assert first_flag(ForkDecider(None), lambda t: t % 3 != 2) == 4
    assert first_flag(ForkDecider(None, dead_end_window=4), lambda t: t % 3 != 2) is None
    assert first_flag(ForkDecider(None), lambda t: t % 3 == 0) is None
    assert first_flag(ForkDecider(None), lambda t: True) == 3  # a steady check: the fourth frame, as before
    with pytest.raises(ValueError, match="dead_end_window"):
        ForkDecider(None, dead_end_frames=4, dead_end_window=3)


def test_following_the_trail_away_from_the_goal_turns_around():
    """The goal 8 m behind the robot on the trail it stands on (as after a turn-back that took the stem): the robot
    first follows the trail ahead, away from the goal; after 3 m of that it turns around, drives back and on to
    the goal (and, past it, turns around again), on the trail. Without the check (``wrong_way_m=0``) it drives on,
    away from the goal."""
    trail = arc((-14.0, 0.0), 0.0, 26.0)  # along x, from -14 to 12
    goal = np.array([-8.0, 0.0])
    poses, outs = drive([trail], goal, 300)
    flagged = [t for t, o in enumerate(outs) if o["fork_dead_end"].item()]
    assert flagged and poses[flagged[0], 0] < 3.5  # turned after about wrong_way_m
    assert poses[:, 0].max() < 4.5
    assert np.linalg.norm(poses[:, :2] - goal, axis=1).min() < 0.2  # reached (the loop has no goal stop)
    assert np.abs(poses[:, 1]).max() < 0.4  # on the trail (half width 0.5 m) all the way
    poses_off, _ = drive([trail], goal, 150, wrong_way_m=0.0)
    assert poses_off[:, 0].max() > 9.0


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_driving_a_correct_route_never_looks_like_the_wrong_way(map_name):
    """The wrong-way check on the route itself, start to goal, exact odometry, held-out worlds 200000-200009:
    never triggered (the goal gets farther along a correct route by at most 0.3 of any 3 m, against 0.6)."""
    from tr_forest.envs.generator import generate_world
    from tr_forest.envs.maps import get_map_spec
    from tr_forest.trail.fork_decider import ForkDecider

    for seed in range(200000, 200010):
        world = generate_world(get_map_spec(map_name), seed)
        s = world.route.arc_length
        on = (s >= world.start_s) & (s <= world.goal_s)
        points, headings = world.route.points[on], world.route.tangents[on]
        dec = ForkDecider(None)
        for p, heading in zip(points, headings):
            odom = np.array([p[0], p[1], heading])
            dec._record_track(odom)
            goal_rel = move_points(world.goal_xy, np.zeros(3), odom)
            assert dec._wrong_way_start(goal_rel, odom) is None, (map_name, seed)


def test_back_at_the_fork_the_stem_is_not_taken_back():
    """After a turn-back the robot's own path before the fork (the stem it came along) is rejected like the dead
    end: back at a fork whose arm leaves at a sharp angle the stem is often the only trail in view, and following
    it drives the robot back towards the start (two Map C failures). Here the stem even scores far better than the
    arm, and is still never chosen. Exact odometry; the decider alone."""
    from tr_forest.trail.fork_decider import ForkDecider

    dec = ForkDecider(None, dead_end_frames=1, align_rad=1.0)  # the robot below stands 45 degrees off the arm
    k, yes, both = 20, np.array([True]), np.array([True, True])

    def rel(points_world, pose):
        return move_points(np.asarray(points_world, float), np.zeros(3), pose)

    def line(a, b):
        return np.linspace(a, b, k)

    goal = np.array([12.0, 0.5])  # far ahead: the straight arm (a dead end at x = 8) is taken at the fork
    for x in np.arange(0.0, 3.0, 0.1):
        pose = np.array([x, 0.0, 0.0])
        dec.step(rel(line([x, 0.0], [x + 3.0, 0.0]), pose)[None], yes, True, True, rel(goal, pose), pose)
    pose = np.array([3.0, 0.0, 0.0])
    arms = np.stack([rel(np.vstack([line([3.0, 0.0], [4.0, 0.0]), line([4.0, 0.0], [6.0, 0.0])]), pose),
                     rel(np.vstack([line([3.0, 0.0], [4.0, 0.0]), line([4.0, 0.0], [4.0, -2.0])]), pose)])
    arms = np.stack([resample_polyline(a, k) for a in arms])
    assert dec.step(arms, both, True, True, rel(goal, pose), pose)["choice"] == 0
    out = {}
    for x in np.arange(3.1, 7.5, 0.1):  # up the straight arm to its end at x = 8
        pose = np.array([x, 0.0, 0.0])
        out = dec.step(rel(line([x, 0.0], [8.0, 0.0]), pose)[None], yes, True, True, rel(goal, pose), pose)
        if out["dead_end"]:
            break
    assert out["dead_end"] and out["turn_back"]
    x = pose[0]
    while out["turn_back"] and x > 3.0:  # back along the robot's path, facing the way back
        x -= 0.1
        pose = np.array([x, 0.0, np.pi])
        out = dec.step(np.zeros((1, k, 2)), np.array([False]), True, True, rel(goal, pose), pose)
    assert dec.state.turn_back is None and dec.state.rejected  # at the fork: the arm is held now
    goal_behind = np.array([-20.0, 0.0])  # contrived: the stem now scores far better than the arm
    for _ in range(10):
        pose = np.array([4.0, 0.0, -3 * np.pi / 4])  # at the fork, turned halfway onto the right arm
        stem_and_arm = np.stack([rel(line([4.0, 0.0], [1.0, 0.0]), pose), rel(line([4.0, 0.0], [4.0, -3.0]), pose)])
        out = dec.step(stem_and_arm, both, True, True, rel(goal_behind, pose), pose)
        assert out["scores"][0] > out["scores"][1] + 0.5
        assert out["choice"] == 1  # never the stem, not even after switch_frames frames


@pytest.mark.parametrize("angle_deg", [50, 60])
def test_the_wrong_way_turn_around_takes_the_arm_seen_but_not_driven(angle_deg):
    """A straight trail that goes on, and the route's arm leaving its junction at 50 or 60 degrees to the right, the
    goal 3 m along that arm (as in Map C world 200041). The arm reaches only the trail mask, so the robot drives straight on
    past the junction, and the goal falls behind: the wrong-way check turns it around. Straight on from the way back
    leads down the way it came (and, turned around there, back up the wrong trail): the turn-around instead goes
    back along the robot's own path to where the arm seen in the trail map leaves it, onto the arm, to the goal."""
    stem = arc((-2.0, 0.0), 0.0, 6.0)
    straight_on = arc((4.0, 0.0), 0.0, 14.0)
    arm = arc((4.0, 0.0), np.deg2rad(-angle_deg), 8.0)
    goal = arm[60]
    poses, outs = drive([stem, straight_on, arm], goal, 300, unresolved=arm)
    flagged = [t for t, o in enumerate(outs) if o["fork_dead_end"].item()]
    assert flagged and poses[flagged[0], 0] > 5.0  # it drove straight on past the junction first
    at_goal = np.nonzero(np.linalg.norm(poses[:, :2] - goal, axis=1) < 0.5)[0]
    assert len(at_goal), "the goal was not reached"
    assert len([t for t in flagged if t < at_goal[0]]) == 1  # one turn-around, not a back and forth
    assert off_trail_m(poses[: at_goal[0]], (stem, straight_on, arm)) < 0.8


def test_no_dead_end_vote_while_the_robot_is_tilted():
    """Climbing to a crest the trail in view ends at the crest, with no trail where the flat-ground probe looks:
    a frame with roll or pitch over ``dead_end_max_tilt_rad`` (0.05 rad) casts no vote. The same trail end seen
    level is a dead end on the fourth frame; tilted 0.08 rad (4.6°, a Map B climb) never; 0.04 rad still is."""
    from tr_forest.trail.fork_decider import ForkDecider

    def first_flag(tilt, frames=12, **kw):
        dec = ForkDecider(None, **kw)
        for t in range(frames):
            o = dec.step(straight(2.0)[None], np.array([True]), True, True, np.array([8.0, 0.0]), np.zeros(3),
                         tilt_rad=tilt(t))
            if o["dead_end"]:
                return t
        return None

    assert first_flag(lambda t: 0.0) == 3
    assert first_flag(lambda t: 0.04) == 3
    assert first_flag(lambda t: 0.08) is None
    assert first_flag(lambda t: 0.08, dead_end_max_tilt_rad=0.1) == 3
    assert first_flag(lambda t: 0.08 if t < 5 else 0.0) == 8  # level again: four level frames make the vote
    with pytest.raises(ValueError, match="dead_end_max_tilt_rad"):
        ForkDecider(None, dead_end_max_tilt_rad=0.0)


def test_fork_choice_reads_the_imu_tilt():
    """Through the transform: the IMU's roll (index 0) or pitch (index 1) gates the vote; its yaw rate does not."""
    import torch
    from tensordict import TensorDict

    from tr_forest.transforms import ForkChoice

    def flagged(imu):
        t = ForkChoice(None)
        line = torch.as_tensor(straight(2.0), dtype=torch.float32)
        branches = torch.zeros(3, 20, 2)
        branches[0] = line
        hit = False
        for _ in range(8):
            td = TensorDict({"centerline_branches": branches, "centerline_branches_valid": torch.tensor([True, False, False]),
                             "centerline_valid": torch.tensor([True]), "centerline": line.clone(),
                             "odom": torch.zeros(3), "goal_rel": torch.tensor([8.0, 0.0]),
                             "imu": torch.tensor(imu, dtype=torch.float32)}, [])
            hit = hit or bool(t._call(td)["fork_dead_end"].item())
        return hit

    assert flagged([0.0, 0.0, 0.5])
    assert not flagged([0.0, -0.1, 0.0])
    assert not flagged([0.1, 0.0, 0.0])


def test_a_turn_back_is_not_at_the_fork_where_the_other_arm_only_passes_the_robot():
    """The other arm of a turn-back (a missed branch is a chord from the junction to its farthest cell, and an
    arm is extended straight) may pass right beside where the robot turns back, 8 m from the fork: that is no
    arrival. Near the fork point the arm counts (the way back may cut the corner onto it)."""
    from tr_forest.trail import turn_back

    robot = np.array([8.0, 4.0, np.pi / 4])
    back = np.linspace(robot[:2], [0.0, 0.0], 40)
    other = np.linspace([0.0, 0.0], [12.0, 6.2], 30)  # passes 0.07 m from the robot
    plan = turn_back.plan(back, other, robot, 20)
    assert plan.advance(robot, max_steps=300, reached_m=0.6) is turn_back.Progress.DRIVING
    beside_the_arm_near_the_fork = np.array([1.5, 1.0, 0.0])  # 0.3 m off the arm, 1.8 m from the fork point
    assert plan.advance(beside_the_arm_near_the_fork, 300, 0.6) is turn_back.Progress.AT_FORK


def test_a_dead_end_whose_missed_branch_starts_on_a_rejected_stretch_is_only_flagged(monkeypatch):
    """The trail map's arm seen but not driven may start beside a dead end driven and rejected before: turning
    back to it leads into that dead end again (a robot shuttling between two dead ends until the time limit).
    The world of the trail-map turn-back test above, with its junction taken as lying on a rejected stretch."""
    from tr_forest.trail.fork_decider import ForkDecider

    decider = ForkDecider()
    decider.state.rejected.append(np.array([[0.0, 0.0], [4.0, 0.0]]))
    assert decider._on_rejected(np.array([2.0, 0.3])) and not decider._on_rejected(np.array([2.0, 0.8]))
    monkeypatch.setattr(ForkDecider, "_on_rejected", lambda self, point: True)
    stem, dead, route, goal = unresolved_arm_world(40)
    _, outs = drive([stem, dead, route], goal, 200, unresolved=route)
    assert any(o["fork_dead_end"].item() for o in outs)
    assert not any(o["fork_turn_back"].item() for o in outs)
