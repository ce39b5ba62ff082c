"""The fork rule on numpy arrays, one env at a time: :class:`ForkDecider`, configured by :class:`ForkDeciderParams`.

No TorchRL: the transform :class:`~tr_forest.transforms.ForkChoice` keeps one decider per env, feeds it each step
and writes what it decides. Inputs, and only these: the branch candidates of ``TrailCenterline`` (robot frame),
the odometry goal direction ``goal_rel``, the odometry pose ``odom``, the IMU tilt and, for the dead-end check, the
camera and ``trail_mask``. Nothing privileged.

What it decides, per step: which candidate branch to follow (scored by
:func:`~tr_forest.trail.branch_score.branch_scores`, held through forks with hysteresis), and when the trail
followed ends short of the goal (a dead end) or leads away from it (the wrong way), the path back to the fork and
onto the branch not taken (planned in :mod:`tr_forest.trail.turn_back`).

Why memory over many frames, in the odometry frame: one image cannot tell a fork apart from a poor view of one
trail, the arms of a fork leave the image before the junction is reached, and a dead end is recognised only
metres after the fork that led into it. So the decider is a state machine (:class:`ForkState`: follow a
candidate, hold the branch out of view, turn back, align onto the other branch) over one per-env state: the held
branch, the last fork and the branches not taken there, the rejected stretches, the robot's own path and the
trail seen so far (:class:`~tr_forest.trail.trail_map.TrailMap`). Each state's rule is documented on its method.
One module because the states share that state and the candidate geometry (matching a candidate to the held
branch, stitching, the dead-end probe), and a reader follows one fork through them top to bottom.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from typing import ClassVar

import numpy as np

from tr_forest import validation as V
from tr_forest.trail import turn_back
from tr_forest.trail.branch_score import branch_scores
from tr_forest.trail.camera import CameraModel
from tr_forest.trail.geometry import (
    arc_length,
    extend_straight,
    odom_to_robot,
    polyline_distance,
    polyline_length,
    resample_polyline,
    robot_to_odom,
    segment_distances,
    trim_to_foot,
)
from tr_forest.trail.trail_map import TrailMap
from tr_forest.trail.turn_back import TRACK_STEP_M, Progress, TurnBack

__all__ = ["ForkDecider", "ForkDeciderParams", "ForkState"]

PARTED_M = 0.5  # about a trail width: where the arms of a fork are farther apart than this, they have parted
AHEAD_M = 1.0  # the held branch is followed without a view of it only while more than this of it lies ahead


@dataclass(frozen=True)
class ForkDeciderParams:
    """Every parameter of :class:`ForkDecider` (and, as keywords, of :class:`~tr_forest.transforms.ForkChoice`).
    Checked on construction; :func:`dataclasses.replace` makes a changed copy, checked again.

    | parameter | default | unit | effect |
    |---|---|---|---|
    | ``switch_margin`` | 0.3 | - | how much better (goal score) another candidate must be to replace the held one. |
    | ``switch_frames`` | 3 | fresh frames | on how many consecutive frames it must be, for the switch to happen. |
    | ``hold_frames`` | 40 | fresh frames | while no candidate matches the held branch (a merged, cut or occluded view, or an arm that has left the image at a junction), the held branch, moved by odometry (and, with less than 2 m of it ahead, extended straight by ``extension_m``), is followed for up to this many frames before the best candidate is taken instead; and only while no candidate in view scores ``switch_margin`` better than it. |
    | ``continuity_weight`` | 1.0 | - | weight of the straight-on term (cosine of the robot → branch-end bearing) beside the goal terms in the score: a trail continues smoothly, a side trail leaves it at an angle (how 1.0 was chosen: `artifacts/fork_targets/README.md`). |
    | ``match_max_m`` | 0.5 | m | a candidate farther than this from the held branch, measured only where the held branch was seen (not past its far end), is not the held branch; several within it (the held branch ends before they part) are all the held branch, and the best-scoring one is taken. |
    | ``extension_m`` | 1.5 | m | how far a remembered arm is continued straight (along the chord of its last metre) when it is followed without a view of it: the held branch once less than 2 m of it is ahead, and the other branch of a turn-back. |
    | ``dead_end_range_m`` | 4.0 | m | a centerline whose far end is nearer than this may be a dead end ... |
    | ``dead_end_goal_margin_m`` | 1.5 | m | ... when the goal is farther than this from all of that centerline (beyond its end, or off to a side: a side trail may end 2-3 m from the goal, through the trees) ... |
    | ``dead_end_border_px`` | 12 | px | ... and the end lies this far inside the image border ... |
    | ``dead_end_probe_m`` | 0.8 | m | ... and the ground this far (and 0.3, 0.6 m farther) beyond the end, along the chord of the centerline's last metre, is in view and not trail (more than Map C's largest half width, 0.75 m: the skeleton of a blunt end stops about a half width short of it) ... |
    | ``dead_end_frames`` | 4 | fresh frames | ... on this many ... |
    | ``dead_end_window`` | 6 | fresh frames | ... of the last this many (a vote: approaching a real trail end the check passes and fails from frame to frame, and four in a row came too late; >= ``dead_end_frames``; equal to it asks for consecutive frames). |
    | ``dead_end_max_tilt_rad`` | 0.05 | rad | a frame votes for a dead end only while the IMU's roll and pitch are both within this (about 3°): the probe beyond the end assumes the robot's ground plane, which on a slope is not the ground ahead, and climbing to a crest the trail in view ends at the crest (Map B: five of six false turn-backs replayed voted at 4-13° nose up). Without ``imu`` in the tensordict the robot counts as level. |
    | ``fork_reached_m`` | 0.6 | m | the turn-back ends when the robot is this near the fork point or the branch it turns back to, or this far past the fork point along the path. |
    | ``align_rad`` / ``align_ahead_m`` / ``max_align_steps`` | 0.5 / 1.5 / 40 | rad / m / control steps | after a turn-back the other branch usually leaves the way back at a sharp angle: ``fork_turn_back`` stays True (Pure Pursuit rotates in place) while the bearing of the point ``align_ahead_m`` along the held branch exceeds ``align_rad``, for at most ``max_align_steps``. Measured along the branch, not at a fixed share of its points: an arm that bends away just past the junction is turned onto until it is in view, or the stem (then the only trail in view) is taken back instead. |
    | ``stitch_m`` | 0.4 | m | a candidate starting farther than this from the robot (at a fork, the stem before the junction is often not measured and an arm's near end is extrapolated the wrong way) is joined to the held branch's near part where it meets it. |
    | ``max_turn_back_steps`` | 300 | control steps | a turn-back that has not reached the fork by then, or that has moved more than 1 m away from it again, is abandoned. Driving back out of Map C's longest side trail (14 m) at Pure Pursuit's 0.8 m/s, with the rotations at both ends, takes about 200 steps. |
    | ``wrong_way_m`` / ``wrong_way_ratio`` | 3.0 / 0.6 | m / - | outside a turn-back, when over the last ``wrong_way_m`` of the robot's path the odometry goal got farther by more than ``wrong_way_ratio`` of that distance, that stretch is rejected and the robot turns around (``fork_dead_end`` True on that step): back along its path to an arm seen but not driven (the trail map), or else the stretch back and straight on (:func:`~tr_forest.trail.turn_back.turn_around`). A correct route never leads away from the goal like this (on the held-out worlds of every map at most 0.3 of any 3 m); the robot taking the trail back towards the start after a turn-back does. ``wrong_way_m`` 0 turns it off. |
    | ``trail_map`` | True | - | count every fresh ``trail_mask`` in an odometry-frame :class:`~tr_forest.trail.trail_map.TrailMap`: at a dead end with no fork remembered, the trail seen but not driven is the arm not taken, and the robot turns back to it along its own path. False: such a dead end is only flagged (the ablation). |
    | ``track_m`` | 25 | m | how much of its own path (odometry) the robot remembers: every turn-back drives back along it to the junction, remembered or found in the trail map (a Map C side trail is 5-14 m long; a straight line back cuts through the trees beside a bending one). |
    | ``missed_branch_m`` | 1.5 | m | trail cells farther than this from the remembered path and from the dead end (and within twice it of the path) are trail not driven: trail edges lie within a half width (0.5-0.75 m on Map C) plus the robot's offset of its path. |
    | ``missed_branch_area_m2`` | 0.3 | m² | the least area of such cells, seen on two frames or more, that counts as an arm not taken. |
    | ``max_range_m`` | 5.0 | m | ``TrailCenterline``'s ``max_range_m`` (an end there is the grid's cut, not a dead end). |
    """

    switch_margin: float = 0.3
    switch_frames: int = 3
    hold_frames: int = 40
    match_max_m: float = 0.5
    dead_end_range_m: float = 4.0
    dead_end_goal_margin_m: float = 1.5
    dead_end_frames: int = 4
    dead_end_window: int = 6
    dead_end_border_px: float = 12.0
    dead_end_probe_m: float = 0.8
    dead_end_max_tilt_rad: float = 0.05
    fork_reached_m: float = 0.6
    stitch_m: float = 0.4
    max_turn_back_steps: int = 300
    max_range_m: float = 5.0
    continuity_weight: float = 1.0
    align_rad: float = 0.5
    align_ahead_m: float = 1.5
    max_align_steps: int = 40
    extension_m: float = 1.5
    track_m: float = 25.0
    missed_branch_m: float = 1.5
    missed_branch_area_m2: float = 0.3
    trail_map: bool = True
    wrong_way_m: float = 3.0
    wrong_way_ratio: float = 0.6

    def __post_init__(self):
        for name, check, kwargs in _CHECKS_BEFORE_WINDOW:
            self._set(name, check(name, getattr(self, name), **kwargs))
        if self.dead_end_window < self.dead_end_frames:
            raise ValueError(f"dead_end_window must be >= dead_end_frames ({self.dead_end_frames}), "
                             f"got {self.dead_end_window}")
        for name, check, kwargs in _CHECKS_AFTER_WINDOW:
            self._set(name, check(name, getattr(self, name), **kwargs))
        if not isinstance(self.trail_map, bool):
            raise ValueError(f"trail_map must be a bool, got {self.trail_map!r}")  # noqa: TRY004
        V.canonical_fields(self)  # every field to its declared type, those not range-checked above included

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)  # frozen: only __post_init__ normalises a field


_POSITIVE = {"low": 0, "low_open": True}
# (field, check, its range), in the order the errors are reported
_CHECKS_BEFORE_WINDOW = (
    ("switch_margin", V.check_float, {"low": 0, "high": 2}),
    ("switch_frames", V.check_int, {"low": 1}),
    ("hold_frames", V.check_int, {"low": 1}),
    ("dead_end_frames", V.check_int, {"low": 1}),
    ("match_max_m", V.check_float, _POSITIVE),
    ("dead_end_range_m", V.check_float, _POSITIVE),
    ("fork_reached_m", V.check_float, _POSITIVE),
    ("max_range_m", V.check_float, _POSITIVE),
    ("continuity_weight", V.check_float, {"low": 0, "high": 10}),
    ("align_rad", V.check_float, {"low": 0, "high": np.pi, "low_open": True}),
    ("align_ahead_m", V.check_float, _POSITIVE),
    ("max_align_steps", V.check_int, {"low": 0}),
    ("extension_m", V.check_float, {"low": 0}),
    ("dead_end_probe_m", V.check_float, {"low": 0}),
    ("dead_end_max_tilt_rad", V.check_float, {"low": 0, "high": np.pi / 2, "low_open": True}),
    ("dead_end_window", V.check_int, {"low": 1}),
)
_CHECKS_AFTER_WINDOW = (
    ("track_m", V.check_float, _POSITIVE),
    ("missed_branch_m", V.check_float, _POSITIVE),
    ("missed_branch_area_m2", V.check_float, _POSITIVE),
    ("wrong_way_m", V.check_float, {"low": 0}),
    ("wrong_way_ratio", V.check_float, {"low": 0, "high": 1, "low_open": True}),
)


class ForkState(Enum):
    """What the decider is doing (see :class:`ForkDecider` for what moves it from one to another)."""

    FOLLOW = "follow"  # following a candidate in view: the held branch, replaced only by hysteresis
    HOLD = "hold"  # no candidate is the held branch: it is followed, moved by odometry
    TURN_BACK = "turn_back"  # driving back to a fork, then onto the branch not taken there
    ALIGN = "align"  # at the fork after a turn-back: rotating onto that branch


@dataclass
class _State:
    mode: ForkState = ForkState.FOLLOW
    held: np.ndarray | None = None  # chosen branch, odometry frame (K, 2)
    pending: int = -1  # slot proposed for a switch
    pending_count: int = 0
    lost_count: int = 0  # fresh frames on which the held branch was not among the candidates
    dead_votes: list = field(default_factory=list)  # dead-end check of the last dead_end_window fresh frames
    fork_point: np.ndarray | None = None  # odometry frame (2,): the last fork, or the one a turn-back drives to
    others: list = field(default_factory=list)  # branches not taken at the last fork, odometry frame
    rejected: list = field(default_factory=list)  # dead-end branches and stretches, odometry frame
    turn_back: TurnBack | None = None  # the turn-back being driven
    align_steps: int = -1  # >= 0 in ALIGN: steps so far
    track: list = field(default_factory=list)  # the robot's own path, odometry frame, a point every TRACK_STEP_M


@dataclass
class _Frame:
    """One step's inputs and what every state reads of them."""

    branches: np.ndarray  # (N, K, 2) robot frame, stitched to the held branch
    scores: np.ndarray  # (N,) branch_scores, -2 for empty slots
    slots: list  # the valid candidates, less those that lead into a rejected stretch
    odom_lines: dict  # slot -> that candidate in the odometry frame
    goal_rel: np.ndarray
    odom: np.ndarray
    mask: np.ndarray | None
    tilt_rad: float
    fresh: bool
    out: dict
    hold: np.ndarray | None = None  # the held branch to follow, robot frame: set when FOLLOW hands over to HOLD

    @property
    def k(self) -> int:
        return self.branches.shape[1]


def _overlap_distance(line: np.ndarray, reference: np.ndarray) -> float:
    """Mean distance to ``reference`` of the farthest three points of ``line`` that lie alongside it (their nearest
    place on ``reference`` is neither before its start nor past its end); the distance of ``line``'s first point
    to ``reference``'s far end when none does."""
    d, t_raw = segment_distances(line, reference)
    seg = d.argmin(axis=1)
    rows = np.arange(len(line))
    last = d.shape[1] - 1
    beside = ~(((seg == last) & (t_raw[rows, seg] > 1.0)) | ((seg == 0) & (t_raw[rows, seg] < 0.0)))
    idx = np.nonzero(beside)[0]
    if len(idx) == 0:
        return float(np.linalg.norm(line[0] - reference[-1]))
    return float(d[rows, seg][idx[-3:]].mean())


class ForkDecider:
    """The per-env fork rule of :class:`~tr_forest.transforms.ForkChoice` (one env; parameters:
    :class:`ForkDeciderParams`, given whole as ``params`` and/or field by field as keywords that replace its
    fields).

    Each :meth:`step` first does what every state needs: it extends the robot's own path (the last ``track_m``),
    counts a fresh ``trail_mask`` into the trail map, joins each candidate to the held branch where its near end
    was not measured (:meth:`_stitch`), scores the candidates and drops those that run along a rejected stretch
    (a dead end is never chosen again). Then the state acts; a state may hand the same step on to the next one:

    | from | when | to |
    |---|---|---|
    | FOLLOW, HOLD | over the last ``wrong_way_m`` of the path the goal got farther (the wrong way) | TURN_BACK |
    | FOLLOW, HOLD | no candidate is the held branch, which still lies ahead and is not clearly outscored | HOLD, same step |
    | FOLLOW, HOLD | a candidate is chosen | FOLLOW |
    | FOLLOW | a dead end, with a remembered fork or an arm seen but not driven to turn back to | TURN_BACK |
    | TURN_BACK | at the fork | ALIGN, same step |
    | TURN_BACK | after ``max_turn_back_steps``, or farther from the fork again | FOLLOW, same step |
    | ALIGN | facing the branch, after ``max_align_steps``, or the branch runs into a rejected stretch | FOLLOW, same step |

    FOLLOW and HOLD start a step alike (:meth:`_step_follow`): the candidates are looked at afresh, so the held
    branch back in view, or a clearly better candidate, ends a hold. HOLD itself only writes the held branch.
    """

    def __init__(self, camera: CameraModel | None = None, params: ForkDeciderParams | None = None, **overrides):
        self.params = V.with_overrides(ForkDeciderParams, params, overrides, "ForkDecider")
        self.camera = camera
        self.trail_map = TrailMap(camera) if self.params.trail_map and camera is not None else None
        self.state = _State()

    def reset(self) -> None:
        self.state = _State()
        if self.trail_map is not None:
            self.trail_map.reset()

    @property
    def mode(self) -> ForkState:
        """The state the last step ended in."""
        return self.state.mode

    # -------------------------------------------------------------- step
    def step(self, branches: np.ndarray, valid: np.ndarray, centerline_valid: bool, fresh: bool,
             goal_rel: np.ndarray, odom: np.ndarray, mask: np.ndarray | None = None, tilt_rad: float = 0.0) -> dict:
        """One control step. ``branches`` (N, K, 2) robot frame, ``valid`` (N,); ``tilt_rad`` the larger of the
        IMU's absolute roll and pitch (0: level, or no IMU). Returns the outputs as a dict: ``choice`` (slot, -1:
        none or a path that is not a slot), ``scores``, ``num`` (candidates), ``dead_end``, ``turn_back``, and
        ``centerline`` / ``valid`` to write (``centerline`` None: leave the extractor's)."""
        self._record_track(odom)
        if self.trail_map is not None and mask is not None and fresh:
            self.trail_map.add(mask, odom)
        frame = self._frame(branches, valid & bool(centerline_valid), fresh, goal_rel, odom, mask, tilt_rad)
        state = ForkState.FOLLOW if self.state.mode is ForkState.HOLD else self.state.mode
        done = False
        while not done:
            state, done = self._HANDLERS[state](self, frame)
        self.state.mode = state
        return frame.out

    def _frame(self, branches: np.ndarray, valid: np.ndarray, fresh: bool, goal_rel: np.ndarray, odom: np.ndarray,
               mask: np.ndarray | None, tilt_rad: float) -> _Frame:
        st = self.state
        if st.held is not None and st.mode is not ForkState.TURN_BACK:
            branches = branches.copy()
            held_robot = odom_to_robot(st.held, odom)
            for b in np.nonzero(valid)[0]:
                branches[b] = self._stitch(branches[b].astype(np.float64), held_robot)
        scores = self.scores(branches, valid, goal_rel)
        slots = [int(b) for b in np.nonzero(valid)[0]]
        odom_lines = {b: robot_to_odom(branches[b].astype(np.float64), odom) for b in slots}
        slots = [b for b in slots if not self._leads_into_rejected(odom_lines[b])]
        out = {"choice": -1, "scores": scores, "num": len(slots), "dead_end": False, "turn_back": False,
               "centerline": None, "valid": False}
        return _Frame(branches, scores, slots, odom_lines, goal_rel, odom, mask, tilt_rad, fresh, out)

    # -------------------------------------------------------------- FOLLOW
    def _step_follow(self, frame: _Frame) -> tuple[ForkState, bool]:
        """Follow a candidate in view. The held branch is kept in the odometry frame and moved with the robot; each
        frame the candidate that matches it (:meth:`_match`) is the held candidate, and another replaces it only by
        hysteresis (:meth:`_choose`). With two or more candidates the fork is remembered (:meth:`_remember_fork`);
        with one, it may be a dead end (:meth:`_dead_end`). A poor view (no candidate matches the held branch:
        arms merged, cut or occluded, or an arm that left the image at a junction) hands over to HOLD, and the
        wrong way starts a turn-back (:func:`~tr_forest.trail.turn_back.turn_around`)."""
        st = self.state
        self._drop_held_into_rejected(frame)
        start = self._wrong_way_start(frame.goal_rel, frame.odom)
        if start is not None:
            self._turn_around(start, frame)
            return ForkState.TURN_BACK, True
        if not frame.slots:
            st.pending_count = 0
            frame.hold = self._hold_line(frame, None)
            return (ForkState.HOLD, False) if frame.hold is not None else (ForkState.FOLLOW, True)
        held_slot, best = self._find_held(frame)
        if held_slot < 0:
            frame.hold = self._hold_line(frame, best)
            if frame.hold is not None:
                return ForkState.HOLD, False
        st.lost_count = 0
        chosen = self._choose(frame, held_slot, best)
        st.held = frame.odom_lines[chosen]
        frame.out.update(choice=chosen, centerline=frame.branches[chosen].astype(np.float32), valid=True)
        if len(frame.slots) >= 2:
            self._remember_fork(frame, chosen)
            return ForkState.FOLLOW, True
        return self._dead_end(frame, chosen), True

    def _find_held(self, frame: _Frame) -> tuple[int, int]:
        """The slot of the held branch among the candidates (-1: none is, or none is held) and the best-scoring
        slot."""
        slot_scores = [frame.scores[b] for b in frame.slots]
        best = frame.slots[int(np.argmax(slot_scores))]
        if self.state.held is None:
            return -1, best
        i, d = self._match([frame.odom_lines[b] for b in frame.slots], self.state.held, slot_scores)
        return (frame.slots[i] if d <= self.params.match_max_m else -1), best

    def _choose(self, frame: _Frame, held_slot: int, best: int) -> int:
        """Hysteresis: the held candidate stays chosen until another scores ``switch_margin`` better on
        ``switch_frames`` consecutive fresh frames; with none held, the best one is."""
        st, p = self.state, self.params
        if held_slot >= 0 and best != held_slot and frame.scores[best] > frame.scores[held_slot] + p.switch_margin:
            if frame.fresh:
                st.pending_count = st.pending_count + 1 if st.pending == best else 1
                st.pending = best
            if st.pending_count < p.switch_frames:
                return held_slot
            st.pending, st.pending_count = -1, 0
            return best
        st.pending, st.pending_count = -1, 0
        return best if held_slot < 0 else held_slot

    def _remember_fork(self, frame: _Frame, chosen: int) -> None:
        """Two or more candidates in view: store the point where the chosen branch and the others part (the last
        point of the chosen one still within a trail width of every other one) and the branches not chosen, from
        there on, in the odometry frame: the last fork."""
        st = self.state
        chosen_line = frame.odom_lines[chosen]
        others = [frame.odom_lines[b] for b in frame.slots if b != chosen]
        near = np.min([polyline_distance(chosen_line, o) for o in others], axis=0)
        parted = np.nonzero(near > PARTED_M)[0]
        j = max(int(parted[0]) - 1, 0) if len(parted) else len(chosen_line) - 1
        st.fork_point = chosen_line[j].copy()
        st.others = [o[np.argmin(np.linalg.norm(o - chosen_line[j], axis=1)) :] for o in others]
        st.dead_votes = []

    def _dead_end(self, frame: _Frame, chosen: int) -> ForkState:
        """The one candidate, chosen, may end short of the goal: on a dead end (:meth:`_dead_end_vote`) it is
        flagged, rejected and turned back from (:meth:`_turn_back_from_dead_end`)."""
        if not self._dead_end_vote(frame, chosen):
            return ForkState.FOLLOW
        frame.out["dead_end"] = True
        self.state.dead_votes = []
        return self._turn_back_from_dead_end(frame, frame.odom_lines[chosen])

    def _dead_end_vote(self, frame: _Frame, chosen: int) -> bool:
        """The chosen centerline ends short of the goal with no branch in view: its far end is nearer than
        ``dead_end_range_m`` (and not at the grid's reach), the goal is farther than ``dead_end_goal_margin_m``
        from all of it (beyond its end, or off to a side: a side trail that ends beside the goal, 2-3 m through
        the trees, is still a dead end), the end lies well inside the image (not at its border, where a trail
        merely leaves the view in a bend) and nothing beyond it is trail (:meth:`_nothing_beyond`); on
        ``dead_end_frames`` of the last ``dead_end_window`` fresh frames, each taken with the robot level (tilt
        within ``dead_end_max_tilt_rad``).

        Level, because the probe projects the image onto the robot's own ground plane, which on a slope is not
        the ground ahead, and climbing towards a crest the trail in view ends at the crest. A vote, not a run of
        consecutive frames: approaching a real trail end the check passes and fails from frame to frame, and a
        run of them came only after the robot had driven off the end into the trees."""
        st, p = self.state, self.params
        line = frame.branches[chosen].astype(np.float64)
        end = line[-1]
        end_range = float(np.linalg.norm(end))
        goal_far_from_end = float(polyline_distance(frame.goal_rel[None].astype(np.float64), line)[0]) > \
            p.dead_end_goal_margin_m
        ends_short = (end_range < min(p.dead_end_range_m, p.max_range_m - 0.5)
                      and goal_far_from_end and frame.tilt_rad <= p.dead_end_max_tilt_rad
                      and self._end_inside_image(end) and self._nothing_beyond(line, frame.mask))
        if frame.fresh:
            st.dead_votes = [*st.dead_votes, ends_short][-p.dead_end_window :]
        return ends_short and sum(st.dead_votes) >= p.dead_end_frames

    def _turn_back_from_dead_end(self, frame: _Frame, dead_line: np.ndarray) -> ForkState:
        """With a remembered fork whose branches not taken include one other than the dead end itself (the held
        branch may have moved onto an arm remembered as not taken), drive back to the fork and onto the best-scoring
        of them. Without one, the arm not taken may still have been seen, as trail, in the map
        (:func:`~tr_forest.trail.turn_back.missed_branch`): back along the robot's path to where it leaves it and
        onto it, unless that junction lies on a stretch rejected before. With neither the dead end is only
        flagged. The dead end is rejected whenever the robot turns back."""
        st, p = self.state, self.params
        others = [o for o in st.others if len(o) >= 2 and _overlap_distance(o, dead_line) > p.match_max_m]
        if st.fork_point is None or not others:
            st.fork_point, st.others = None, []
            missed = turn_back.missed_branch(self.trail_map, st.track, dead_line, reach_m=p.missed_branch_m,
                                             area_m2=p.missed_branch_area_m2)
            if missed is None or self._on_rejected(np.asarray(st.track[missed[0]])):
                # a junction on a stretch already rejected (beside a dead end driven before) leads back into it
                return ForkState.FOLLOW
            st.rejected.append(dead_line)
            plan = turn_back.along_track(st.track, *missed, frame.odom, frame.k, extension_m=p.extension_m)
            return self._start_turn_back(plan, frame)
        st.rejected.append(dead_line)
        other = others[int(np.argmax([self.scores(odom_to_robot(o, frame.odom)[None], np.ones(1, bool),
                                                  frame.goal_rel)[0] for o in others]))]
        plan = turn_back.to_fork(st.track, st.fork_point, other, frame.odom, frame.k, extension_m=p.extension_m,
                                 near_m=p.missed_branch_m)
        return self._start_turn_back(plan, frame)

    def _turn_around(self, start: int, frame: _Frame) -> None:
        """The wrong way: reject the path driven since track index ``start`` (it leads away from the goal) and turn
        back (:func:`~tr_forest.trail.turn_back.turn_around`); ``dead_end`` is flagged on this step."""
        p = self.params
        stretch, plan = turn_back.turn_around(self.state.track, start, self.trail_map, frame.odom, frame.k,
                                              extension_m=p.extension_m, max_range_m=p.max_range_m,
                                              reach_m=p.missed_branch_m, area_m2=p.missed_branch_area_m2)
        self.state.rejected.append(stretch)
        self._start_turn_back(plan, frame)
        frame.out["dead_end"] = True

    def _start_turn_back(self, plan: TurnBack, frame: _Frame) -> ForkState:
        """Start driving ``plan``: its first step's outputs; nothing is held until the fork."""
        st = self.state
        st.turn_back, st.fork_point, st.held = plan, plan.fork_point, None
        frame.out.update(centerline=plan.ahead(frame.odom, frame.k, self.params.max_range_m), valid=True,
                         turn_back=True, choice=-1)
        return ForkState.TURN_BACK

    # -------------------------------------------------------------- HOLD
    def _hold_line(self, frame: _Frame, best: int | None) -> np.ndarray | None:
        """The held branch to follow while no candidate matches it (robot frame, :meth:`_held_ahead`), or None:
        none is held, it has been followed so for ``hold_frames`` fresh frames, less than ``AHEAD_M`` of it lies
        ahead, or the ``best`` candidate in view scores ``switch_margin`` better (a stale held line must not lead
        the robot off the trail it can see; at a fork seen poorly the held arm is the better-scoring one)."""
        st, p = self.state, self.params
        if st.held is None or st.lost_count >= p.hold_frames:
            return None
        line = self._held_ahead(frame.odom, frame.k)
        if polyline_length(line[line[:, 0] > 0.0]) <= AHEAD_M:
            return None
        if best is not None:
            held_score = self.scores(line[None], np.ones(1, bool), frame.goal_rel)[0]
            if frame.scores[best] > held_score + p.switch_margin:
                return None
        return line

    def _step_hold(self, frame: _Frame) -> tuple[ForkState, bool]:
        """Follow the held branch, moved by odometry, rather than jump to whatever is in view: the choice does not
        flip back and forth, and Pure Pursuit turns into an arm it can no longer see."""
        if frame.fresh:
            self.state.lost_count += 1
        frame.out.update(centerline=frame.hold.astype(np.float32), valid=True)
        return ForkState.HOLD, True

    # -------------------------------------------------------------- TURN_BACK
    def _step_turn_back(self, frame: _Frame) -> tuple[ForkState, bool]:
        """Drive the turn-back path (``fork_turn_back`` True: Pure Pursuit first rotates in place towards it, its
        ``turn_back_rotate_rad``), the next ``max_range_m`` of it written like a centerline. At the fork
        (:meth:`~tr_forest.trail.turn_back.TurnBack.advance`) the other branch becomes the held one and the robot's
        path before the junction (the stem it came along) is rejected like a dead end: back at the fork the stem is
        often the only trail in view. A turn-back that is not getting there (blocked, or the "fork" was not one) is
        abandoned: what is in view decides."""
        st, p = self.state, self.params
        plan = st.turn_back
        progress = plan.advance(frame.odom, p.max_turn_back_steps, p.fork_reached_m)
        if progress is Progress.DRIVING:
            frame.out.update(centerline=plan.ahead(frame.odom, frame.k, p.max_range_m), valid=True, turn_back=True)
            return ForkState.TURN_BACK, True
        st.turn_back, st.fork_point, st.others = None, None, []
        if progress is Progress.ABANDONED:
            st.held = None
            return ForkState.FOLLOW, False
        st.held = resample_polyline(plan.branch, frame.k)
        if plan.stem is not None:
            st.rejected.append(plan.stem)
        st.align_steps = 0
        return ForkState.ALIGN, False

    # -------------------------------------------------------------- ALIGN
    def _step_align(self, frame: _Frame) -> tuple[ForkState, bool]:
        """Rotate onto the branch taken after a turn-back (``fork_turn_back`` stays True): it usually leaves the
        way back at a sharp angle, and a short remembered arm gives Pure Pursuit no steady goal point. Until the
        bearing of the point ``align_ahead_m`` along it is within ``align_rad``, for at most ``max_align_steps``:
        measured along the arm, so an arm that bends away right after the junction is still turned onto when its
        first half metre already lies ahead."""
        st, p = self.state, self.params
        self._drop_held_into_rejected(frame)
        if st.held is None:
            st.align_steps = -1
            return ForkState.FOLLOW, False
        held_robot = trim_to_foot(odom_to_robot(st.held, frame.odom))
        s_held = arc_length(held_robot)
        ahead = held_robot[min(len(held_robot) - 1, max(1, int(np.searchsorted(s_held, p.align_ahead_m))))]
        bearing = float(np.arctan2(ahead[1], ahead[0]))
        st.align_steps += 1
        if abs(bearing) > p.align_rad and st.align_steps <= p.max_align_steps and len(held_robot) >= 2:
            frame.out.update(centerline=resample_polyline(held_robot, frame.k).astype(np.float32), valid=True,
                             turn_back=True)
            return ForkState.ALIGN, True
        st.align_steps = -1
        return ForkState.FOLLOW, False

    _HANDLERS: ClassVar[dict] = {ForkState.FOLLOW: _step_follow, ForkState.HOLD: _step_hold,
                                 ForkState.TURN_BACK: _step_turn_back, ForkState.ALIGN: _step_align}

    # -------------------------------------------------------------- pieces
    def scores(self, branches: np.ndarray, valid: np.ndarray, goal_rel: np.ndarray) -> np.ndarray:
        """:func:`~tr_forest.trail.branch_score.branch_scores` with this decider's ``continuity_weight``."""
        return branch_scores(branches, valid, goal_rel, self.params.continuity_weight)

    def _drop_held_into_rejected(self, frame: _Frame) -> None:
        """Drop the held line when it runs into a stretch already rejected (after a turn-around, straight on from
        the way back can lead back into the dead end): the candidates in view decide instead."""
        st = self.state
        if st.held is not None and st.rejected and \
                self._leads_into_rejected(robot_to_odom(self._held_ahead(frame.odom, frame.k), frame.odom)):
            st.held, st.align_steps = None, -1

    def _match(self, branches_odom: list[np.ndarray], reference: np.ndarray,
               scores: list[float] | None = None) -> tuple[int, float]:
        """The candidate that is ``reference`` (the held branch, odometry frame) and its distance to it.

        A candidate is compared with the reference only where the reference was measured: the points whose
        nearest place on it is not past its far end (beyond that the trail may bend either way, and a stem seen up
        to a junction says nothing about which arm follows). Its distance is the mean over the farthest three of
        those points. Several candidates within ``match_max_m`` of it (the reference ends before they part) are
        all the held branch: the best-scoring one is taken, so the fork is decided by the score where the arms
        first differ, and held from then on."""
        dists = np.array([_overlap_distance(line, reference) for line in branches_odom])
        within = np.nonzero(dists <= self.params.match_max_m)[0]
        if len(within) > 1 and scores is not None:
            i = int(within[np.argmax([scores[j] for j in within])])
            return i, float(dists[i])
        i = int(np.argmin(dists))
        return i, float(dists[i])

    def _stitch(self, line: np.ndarray, held_robot: np.ndarray) -> np.ndarray:
        """A candidate whose near end starts away from the robot (at a fork the stem between the robot and the
        junction is often not measured, and the arm's near end is extrapolated the wrong way) gets the held
        branch's near part up to where the candidate joins it."""
        k, stitch_m = len(line), self.params.stitch_m
        if np.linalg.norm(line[0]) < stitch_m:
            return line
        held = trim_to_foot(held_robot)
        if len(held) < 2 or np.linalg.norm(held[0]) > stitch_m:
            return line
        d = polyline_distance(line, held)
        joins = np.nonzero(d < 0.5 * stitch_m)[0]
        if len(joins) == 0:
            return line
        # the start of the last run of points on the held branch: where the candidate joins it (and, for the
        # held branch itself, stays on it)
        j = int(joins[-1])
        while j > 0 and d[j - 1] < 0.5 * stitch_m:
            j -= 1
        j = min(j, k - 2)
        stem = held[: int(np.argmin(np.linalg.norm(held - line[j], axis=1))) + 1]
        return resample_polyline(np.vstack([stem, line[j:]]), k)

    def _nothing_beyond(self, line: np.ndarray, mask: np.ndarray | None) -> bool:
        """The ground ``dead_end_probe_m`` to that + 0.6 m beyond the end of ``line`` (robot frame), straight on along
        the chord of its last metre, is in view and not trail: the trail really ends (at a junction seen poorly the
        region goes on). The skeleton of a blunt trail end stops about a half width short of the region's end, and
        the last few points of a centerline fitted to a trail filling the view zig-zag: nearer probes, or the last
        segment's direction, find trail beyond most real dead ends."""
        if mask is None or self.camera is None:
            return True
        extended = extend_straight(line, 1.0, chord_m=1.0)
        tail = extended[-1] - line[-1]
        n = np.linalg.norm(tail)
        if n < 1e-6:
            return True
        beyond = line[-1] + np.outer(self.params.dead_end_probe_m + np.array([0.0, 0.3, 0.6]), tail / n)
        uv, in_front = self.camera.project(np.column_stack([beyond, np.zeros(3)]))
        h, w = mask.shape
        if not in_front.all():
            return False
        u, v = uv[:, 0].astype(int), uv[:, 1].astype(int)
        if (u < 1).any() or (u >= w - 1).any() or (v < 1).any() or (v >= h - 1).any():
            return False
        return not any(mask[vi - 1 : vi + 2, ui - 1 : ui + 2].any() for ui, vi in zip(u, v))

    def _end_inside_image(self, end: np.ndarray) -> bool:
        if self.camera is None:
            return True
        uv, in_front = self.camera.project(np.array([[end[0], end[1], 0.0]]))
        if not in_front[0]:
            return False
        u, v = uv[0]
        m = self.params.dead_end_border_px
        return m <= u <= self.camera.width_px - m and m <= v <= self.camera.height_px - m

    def _held_ahead(self, odom: np.ndarray, k: int) -> np.ndarray:
        """The held branch in the robot frame (K points), followed while no candidate matches it; with less than
        2 m of it ahead, extended straight by ``extension_m``: an arm seen only a metre past a junction would
        otherwise end under the robot before Pure Pursuit has turned into it."""
        held = odom_to_robot(self.state.held, odom)
        if polyline_length(held[held[:, 0] > 0.0]) >= 2.0:  # enough of it ahead: no need to guess its continuation
            return held
        return resample_polyline(extend_straight(held, self.params.extension_m, chord_m=1.0), k)

    def _leads_into_rejected(self, line: np.ndarray) -> bool:
        """``line`` (odometry frame) runs along a rejected stretch: the far half of it within 0.5 m, on average, of
        one (extended by 1 m: a dead end's trail goes on a little past where the robot turned)."""
        far = line[len(line) // 2 :]
        return any(float(polyline_distance(far, extend_straight(rej, 1.0)).mean()) < 0.5
                   for rej in self.state.rejected)

    def _on_rejected(self, point: np.ndarray) -> bool:
        """``point`` (odometry frame) lies within ``match_max_m`` of a rejected stretch."""
        return any(float(polyline_distance(point[None], rej)[0]) < self.params.match_max_m
                   for rej in self.state.rejected if len(rej) >= 2)

    def _record_track(self, odom: np.ndarray) -> None:
        """Append the robot's position to its remembered path (every ``TRACK_STEP_M``, the last ``track_m``)."""
        track, xy = self.state.track, odom[:2].copy()
        if not track or np.linalg.norm(xy - track[-1]) >= TRACK_STEP_M:
            track.append(xy)
            del track[: max(len(track) - int(self.params.track_m / TRACK_STEP_M) - 1, 0)]

    def _wrong_way_start(self, goal_rel: np.ndarray, odom: np.ndarray) -> int | None:
        """:func:`~tr_forest.trail.turn_back.wrong_way_start` on the robot's path with ``wrong_way_m`` and
        ``wrong_way_ratio``."""
        return turn_back.wrong_way_start(self.state.track, goal_rel, odom, length_m=self.params.wrong_way_m,
                                         ratio=self.params.wrong_way_ratio)
