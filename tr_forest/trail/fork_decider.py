"""The fork rule on numpy arrays, one env at a time: :class:`ForkDecider`. No TorchRL: the transform
:class:`~tr_forest.transforms.ForkChoice` keeps one per env, feeds it each step and writes what it decides.

One module because the six steps below share one per-env state (the held branch, the last fork, the rejected
dead ends, the turn-back) and its geometry helpers, and a reader follows one fork through them top to bottom.

Inputs, and only these: the branch candidates of ``TrailCenterline`` (robot frame), the odometry goal direction
``goal_rel``, the odometry pose ``odom`` and, for the dead-end check, the camera and ``trail_mask``. Nothing
privileged.

Per env, each step:

1. **Candidates** are the valid slots of ``centerline_branches``; each gets a score in [-1, 1]: the mean of the
   cosines between the goal direction and (a) the robot → branch-end direction, (b) the direction the branch
   leaves its far end in (the goal seen from there), averaged with weight ``continuity_weight`` with how straight
   on the branch goes (the cosine of the robot → branch-end bearing).
2. **Hysteresis.** The chosen branch is kept in the odometry frame and moved with the robot. Each frame the
   candidate nearest to it is the held candidate, compared only where the held branch was seen (the mean
   distance of its farthest three points alongside the held polyline, none past its far end: a stem seen up to a
   junction matches both arms, and the score decides between them; an arm seen past the junction matches only
   itself). Another candidate replaces it only when its score beats the held one's by ``switch_margin`` on
   ``switch_frames`` consecutive fresh frames. While the view is poor (no candidate matches the held branch: arms
   merged, cut or occluded in this frame, or an arm that left the image at a junction) the held branch itself,
   moved by odometry and, with less than 2 m of it ahead, extended straight by ``extension_m``, is followed for up
   to ``hold_frames`` frames: the choice does not flip back and forth, and Pure Pursuit turns into an arm it can
   no longer see.
3. **Fork memory.** Whenever two or more candidates are in view, the point where the chosen branch and the others
   part and the branches not chosen are stored in the odometry frame (the last fork).
4. **Dead end.** The chosen centerline ends short of the goal with no branch in view: its far end is nearer than
   ``dead_end_range_m``, the goal is farther than ``dead_end_goal_margin_m`` from all of it (beyond its end or off
   to a side), and the end lies well inside the camera image (not at its border, where a trail merely leaves the
   view in a bend), and the ground ``dead_end_probe_m`` to that + 0.6 m beyond the end is in view and not trail
   in ``trail_mask`` (at a junction seen poorly the region goes on): on ``dead_end_frames`` of the last
   ``dead_end_window`` fresh frames, each taken with the robot level (IMU roll and pitch within
   ``dead_end_max_tilt_rad``). The probe projects the image onto the robot's own ground plane; tilted on a slope,
   that plane is not the ground ahead, and a climb towards a crest hides the trail beyond it: the trail in view ends
   at the crest with no trail where the probe looks. On Map B (no forks, no dead ends), of the six false
   turn-backs of held-out worlds 500000-500099 that were replayed, five voted so at 4-13° nose up (the sixth at
   2.6°, as a climb eased before its crest). A vote, not a run of consecutive frames: approaching a real trail end the check
   passes and fails from frame to frame (a Map C episode with Mask R-CNN masks, world 200024: on 12 of the 21
   fresh frames before the end, never more than 3 in a row until the robot was 0.8 m from it), and the robot
   drove off the end of the side trail into the trees before four in a row came.
5. **Turn back.** With a remembered fork whose branches not taken include one other than the dead end itself,
   the written ``centerline`` becomes the path back along the robot's own path (the last ``track_m``; straight
   where it never passed the fork point) to the fork point, then along that other branch (extended by
   ``extension_m``; odometry frame, moved into the robot frame each step, the next ``max_range_m`` of it written
   as K points like a centerline), ``fork_turn_back`` is True, and the dead-end branch is marked rejected (a
   candidate matching it is never chosen again). Pure Pursuit rotates in place towards that path (its
   ``turn_back_rotate_rad``), then follows it. At the fork (within ``fork_reached_m`` of the fork point or of the
   other branch, or that far past it along the path: a way back that loops past the arm is not circled) the
   other branch becomes the held one, and ``fork_turn_back`` stays True while the robot rotates onto it (while
   the bearing of the point ``align_ahead_m`` along it exceeds ``align_rad``, at most ``max_align_steps``): it
   usually leaves the way back at a sharp angle. The robot's path over the last ``STEM_M`` before the fork (the
   stem it came along) is then rejected like a dead end: once back at the fork the stem is often the only trail
   in view. A turn-back is abandoned after ``max_turn_back_steps`` or when the robot gets farther from the fork.
6. **Turn back without a remembered fork.** Often the arm not taken was never resolved as a branch beside the
   one taken (it left the junction at a sharp angle, was seen only at the border of the view, or the arms had not
   parted within the centerline's reach), but its pixels were seen: every fresh ``trail_mask`` is also counted in a
   :class:`~tr_forest.trail.trail_map.TrailMap` in the odometry frame, and the robot's own path (the last ``track_m``) is
   kept. At such a dead end, the trail seen but not driven nearest back along that path is the arm not taken
   (``missed_branch_m``, ``missed_branch_area_m2``): the turn-back path runs back along the robot's own path to
   where that arm leaves it, then onto the arm, and goes on as in step 5. With nothing of the kind in the map the
   dead end is only flagged.
7. **Wrong way.** Outside a turn-back, when over the last ``wrong_way_m`` of the robot's own path the (odometry)
   goal got farther by more than ``wrong_way_ratio`` of that distance, the trail being followed leads away from
   the goal: that stretch of path is rejected like a dead end, and the robot turns around (``fork_dead_end`` is
   True on that step). Where the trail map holds an arm seen but not driven near the path (as in step 6; not the
   trail ahead, in view up to ``max_range_m``), the robot drives back along its path to where that arm leaves it
   and onto it: usually the arm it should have taken where it went wrong. Otherwise it drives the stretch back, a
   turn-back whose fork point is where the stretch began and whose other branch is the straight continuation of
   the way back. (Straight on was once the only way: at a junction whose arm leaves at a sharp angle it led down
   the way the robot came, and turned around there, back up the wrong trail: Map C Mask R-CNN worlds 200041 and
   200042 in session 12, 3 turn-arounds each until the time ran out.) A correct route never does this: on the held-out worlds
   200000-200099 of every map the goal gets farther along the route by at most 0.3 of any 3 m of it (A; on B and
   C it always gets nearer). What it catches is the robot taking the trail back towards the start after a
   turn-back, which was 3 of the 11 Mask R-CNN failures on Map C in session 10 (worlds 200017, 200083, 200099:
   7-16 m driven back along the route, the goal behind, until the time ran out or the robot left the trail).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from tr_forest import validation as V
from tr_forest.trail.camera import CameraModel
from tr_forest.trail.geometry import (
    arc_length,
    move_points,
    nearest_on_polyline,
    resample_polyline,
    trim_to_foot,
)
from tr_forest.trail.trail_map import TrailMap

__all__ = ["ForkDecider"]

TRACK_STEP_M = 0.1  # spacing of the remembered robot path
STEM_M = 5.0  # how much of the path before a junction is rejected after a turn-back to it


def _to_odom(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Robot-frame points (..., 2) at odometry pose → odometry (start) frame."""
    return move_points(points, pose, np.zeros(3))


def _to_robot(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    return move_points(points, np.zeros(3), pose)


def _segment_distances(points: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (n, m-1) from each point to each segment of a polyline (m >= 2, 2), and the unclipped position
    (n, m-1) of the point's projection along each segment (0 at its start, 1 at its end)."""
    a, b = line[:-1], line[1:]
    ab = b - a
    l2 = np.maximum((ab * ab).sum(-1), 1e-12)
    ap = points[:, None, :] - a[None]
    t_raw = (ap * ab[None]).sum(-1) / l2[None]
    d = ap - np.clip(t_raw, 0.0, 1.0)[..., None] * ab[None]
    return np.sqrt((d * d).sum(-1)), t_raw


def _polyline_distance(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance (n,) from each point to a polyline (m >= 2, 2)."""
    return _segment_distances(points, line)[0].min(axis=1)


def _overlap_distance(line: np.ndarray, reference: np.ndarray) -> float:
    """Mean distance to ``reference`` of the farthest three points of ``line`` that lie alongside it (their nearest
    place on ``reference`` is neither before its start nor past its end); the distance of ``line``'s first point
    to ``reference``'s far end when none does."""
    d, t_raw = _segment_distances(line, reference)
    seg = d.argmin(axis=1)
    rows = np.arange(len(line))
    last = d.shape[1] - 1
    beside = ~(((seg == last) & (t_raw[rows, seg] > 1.0)) | ((seg == 0) & (t_raw[rows, seg] < 0.0)))
    idx = np.nonzero(beside)[0]
    if len(idx) == 0:
        return float(np.linalg.norm(line[0] - reference[-1]))
    return float(d[rows, seg][idx[-3:]].mean())


def _extend(line: np.ndarray, length_m: float, chord_m: float = 0.0) -> np.ndarray:
    """The polyline continued straight by ``length_m`` along the chord of its last ``chord_m`` of arc (0: its last
    segment; the last segment of an arm cut by the image border often hooks back, so arms use 1 m)."""
    if len(line) < 2 or length_m <= 0:
        return line
    s = arc_length(line)
    j = int(np.searchsorted(s, s[-1] - chord_m, side="right")) - 1
    tail = line[-1] - line[max(min(j, len(line) - 2), 0)]
    n = np.linalg.norm(tail)
    if n < 1e-9:
        return line
    return np.vstack([line, line[-1] + tail / n * length_m])


def _length(line: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum())


@dataclass
class _State:
    held: np.ndarray | None = None  # chosen branch, odometry frame (K, 2)
    pending: int = -1  # slot proposed for a switch
    pending_count: int = 0
    lost_count: int = 0  # fresh frames on which the held branch was not among the candidates
    dead_votes: list = field(default_factory=list)  # dead-end check of the last dead_end_window fresh frames
    fork_point: np.ndarray | None = None  # odometry frame (2,)
    others: list = field(default_factory=list)  # branches not taken at the last fork, odometry frame
    rejected: list = field(default_factory=list)  # dead-end branches, odometry frame
    turn_back: np.ndarray | None = None  # path being driven back, odometry frame
    turn_back_branch: np.ndarray | None = None  # the branch taken after the turn-back, odometry frame
    turn_back_stem: np.ndarray | None = None  # the robot's path before the junction, junction first, odometry frame
    turn_back_steps: int = 0
    turn_back_fork_s: float = 0.0  # arc length of the fork point along the turn-back path
    turn_back_best: float = np.inf  # nearest the robot came to the fork point during the turn-back
    align_steps: int = -1  # >= 0: at the fork after a turn-back, rotating onto the other branch (steps so far)
    track: list = field(default_factory=list)  # the robot's own path, odometry frame, a point every TRACK_STEP_M


class ForkDecider:
    """The per-env rule of :class:`~tr_forest.transforms.ForkChoice` on numpy arrays (one env; its parameters
    are documented there)."""

    def __init__(
        self,
        camera: CameraModel | None = None,
        *,
        switch_margin: float = 0.3,
        switch_frames: int = 3,
        hold_frames: int = 40,
        match_max_m: float = 0.5,
        dead_end_range_m: float = 4.0,
        dead_end_goal_margin_m: float = 1.5,
        dead_end_frames: int = 4,
        dead_end_window: int = 6,
        dead_end_border_px: float = 12.0,
        dead_end_probe_m: float = 0.8,
        dead_end_max_tilt_rad: float = 0.05,
        fork_reached_m: float = 0.6,
        stitch_m: float = 0.4,
        max_turn_back_steps: int = 300,
        max_range_m: float = 5.0,
        continuity_weight: float = 1.0,
        align_rad: float = 0.5,
        align_ahead_m: float = 1.5,
        max_align_steps: int = 40,
        extension_m: float = 1.5,
        track_m: float = 25.0,
        missed_branch_m: float = 1.5,
        missed_branch_area_m2: float = 0.3,
        trail_map: bool = True,
        wrong_way_m: float = 3.0,
        wrong_way_ratio: float = 0.6,
    ):
        switch_margin = V.check_float("switch_margin", switch_margin, 0, 2)
        switch_frames, hold_frames, dead_end_frames = (V.check_int(name, value, low=1) for name, value in (
            ("switch_frames", switch_frames), ("hold_frames", hold_frames), ("dead_end_frames", dead_end_frames)))
        for name, value in (("match_max_m", match_max_m), ("dead_end_range_m", dead_end_range_m),
                            ("fork_reached_m", fork_reached_m), ("max_range_m", max_range_m)):
            V.check_float(name, value, 0, low_open=True)
        continuity_weight = V.check_float("continuity_weight", continuity_weight, 0, 10)
        self.align_rad = float(V.check_float("align_rad", align_rad, 0, np.pi, low_open=True))
        self.align_ahead_m = float(V.check_float("align_ahead_m", align_ahead_m, 0, low_open=True))
        self.max_align_steps = int(V.check_int("max_align_steps", max_align_steps, low=0))
        self.extension_m = float(V.check_float("extension_m", extension_m, 0))
        self.dead_end_probe_m = float(V.check_float("dead_end_probe_m", dead_end_probe_m, 0))
        self.dead_end_max_tilt_rad = float(V.check_float("dead_end_max_tilt_rad", dead_end_max_tilt_rad, 0,
                                                         np.pi / 2, low_open=True))
        dead_end_window = V.check_int("dead_end_window", dead_end_window, low=1)
        if dead_end_window < dead_end_frames:
            raise ValueError(f"dead_end_window must be >= dead_end_frames ({dead_end_frames}), got {dead_end_window}")
        self.dead_end_window = int(dead_end_window)
        self.track_m = float(V.check_float("track_m", track_m, 0, low_open=True))
        self.missed_branch_m = float(V.check_float("missed_branch_m", missed_branch_m, 0, low_open=True))
        self.missed_branch_area_m2 = float(V.check_float("missed_branch_area_m2", missed_branch_area_m2, 0,
                                                         low_open=True))
        self.wrong_way_m = float(V.check_float("wrong_way_m", wrong_way_m, 0))
        self.wrong_way_ratio = float(V.check_float("wrong_way_ratio", wrong_way_ratio, 0, 1, low_open=True))
        if not isinstance(trail_map, bool):
            raise ValueError(f"trail_map must be a bool, got {trail_map!r}")  # noqa: TRY004
        self.trail_map = TrailMap(camera) if trail_map and camera is not None else None
        self.continuity_weight = float(continuity_weight)
        self.camera = camera
        self.switch_margin, self.switch_frames = float(switch_margin), int(switch_frames)
        self.hold_frames = int(hold_frames)
        self.match_max_m = float(match_max_m)
        self.dead_end_range_m, self.dead_end_goal_margin_m = float(dead_end_range_m), float(dead_end_goal_margin_m)
        self.dead_end_frames, self.dead_end_border_px = int(dead_end_frames), float(dead_end_border_px)
        self.fork_reached_m, self.max_range_m = float(fork_reached_m), float(max_range_m)
        self.stitch_m = float(stitch_m)
        self.max_turn_back_steps = int(max_turn_back_steps)
        self.state = _State()

    def reset(self) -> None:
        self.state = _State()
        if self.trail_map is not None:
            self.trail_map.reset()

    # -------------------------------------------------------------- pieces
    def scores(self, branches: np.ndarray, valid: np.ndarray, goal_rel: np.ndarray) -> np.ndarray:
        """Score in [-1, 1] of each valid candidate (robot frame), -2 for the others: the goal terms and, with
        weight ``continuity_weight``, how straight on the branch goes (a trail continues smoothly, a side trail
        leaves it at an angle)."""
        out = np.full(len(branches), -2.0)
        gn = np.linalg.norm(goal_rel)
        w = self.continuity_weight
        for b in np.nonzero(valid)[0]:
            line = branches[b]
            end = line[-1]
            straight = float(end[0] / max(np.linalg.norm(end), 1e-9))  # cos of the robot -> end bearing
            if gn < 1e-6:
                out[b] = w * straight / (1.0 + w)
                continue
            g = goal_rel / gn
            c1 = float(end @ g / max(np.linalg.norm(end), 1e-9))
            tail = line[-1] - line[max(len(line) - 5, 0)]
            to_goal = goal_rel - end
            c2 = float(tail @ to_goal / max(np.linalg.norm(tail) * np.linalg.norm(to_goal), 1e-9))
            out[b] = (0.5 * (c1 + c2) + w * straight) / (1.0 + w)
        return out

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
        within = np.nonzero(dists <= self.match_max_m)[0]
        if len(within) > 1 and scores is not None:
            i = int(within[np.argmax([scores[j] for j in within])])
            return i, float(dists[i])
        i = int(np.argmin(dists))
        return i, float(dists[i])

    def _stitch(self, line: np.ndarray, held_robot: np.ndarray) -> np.ndarray:
        """A candidate whose near end starts away from the robot (at a fork the stem between the robot and the
        junction is often not measured, and the arm's near end is extrapolated the wrong way) gets the held
        branch's near part up to where the candidate joins it."""
        k = len(line)
        if np.linalg.norm(line[0]) < self.stitch_m:
            return line
        held = trim_to_foot(held_robot)
        if len(held) < 2 or np.linalg.norm(held[0]) > self.stitch_m:
            return line
        d = _polyline_distance(line, held)
        joins = np.nonzero(d < 0.5 * self.stitch_m)[0]
        if len(joins) == 0:
            return line
        # the start of the last run of points on the held branch: where the candidate joins it (and, for the
        # held branch itself, stays on it)
        j = int(joins[-1])
        while j > 0 and d[j - 1] < 0.5 * self.stitch_m:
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
        extended = _extend(line, 1.0, chord_m=1.0)
        tail = extended[-1] - line[-1]
        n = np.linalg.norm(tail)
        if n < 1e-6:
            return True
        beyond = line[-1] + np.outer(self.dead_end_probe_m + np.array([0.0, 0.3, 0.6]), tail / n)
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
        m = self.dead_end_border_px
        return m <= u <= self.camera.width_px - m and m <= v <= self.camera.height_px - m

    def _held_ahead(self, odom: np.ndarray, k: int) -> np.ndarray:
        """The held branch in the robot frame (K points), followed while no candidate matches it; with less than
        2 m of it ahead, extended straight by ``extension_m``: an arm seen only a metre past a junction would
        otherwise end under the robot before Pure Pursuit has turned into it."""
        held = _to_robot(self.state.held, odom)
        if _length(held[held[:, 0] > 0.0]) >= 2.0:  # enough of it ahead: no need to guess its continuation
            return held
        return resample_polyline(_extend(held, self.extension_m, chord_m=1.0), k)

    def _leads_into_rejected(self, line: np.ndarray) -> bool:
        """``line`` (odometry frame) runs along a rejected stretch: the far half of it within 0.5 m, on average, of
        one (extended by 1 m: a dead end's trail goes on a little past where the robot turned)."""
        far = line[len(line) // 2 :]
        return any(float(_polyline_distance(far, _extend(rej, 1.0)).mean()) < 0.5 for rej in self.state.rejected)

    def _record_track(self, odom: np.ndarray) -> None:
        """Append the robot's position to its remembered path (every ``TRACK_STEP_M``, the last ``track_m``)."""
        track, xy = self.state.track, odom[:2].copy()
        if not track or np.linalg.norm(xy - track[-1]) >= TRACK_STEP_M:
            track.append(xy)
            del track[: max(len(track) - int(self.track_m / TRACK_STEP_M) - 1, 0)]

    def _missed_branch(self, dead_line: np.ndarray) -> tuple[int, np.ndarray] | None:
        """At a dead end with no fork remembered: the trail seen (``TrailMap``) but not driven, nearest back along
        the robot's path. Returns the index on the track where it leaves it (the junction) and the branch
        (odometry frame, junction → its farthest cell), or None.

        Trail cells farther than ``missed_branch_m`` from everything the robot drove (its track; trail edges lie
        within about a half width plus the robot's offset of it) and from the dead end, but within 2
        ``missed_branch_m`` of the track (connected to it, not a trail glimpsed through the trees), are grouped by
        their nearest track point; the most recent group of at least ``missed_branch_area_m2`` is the branch not
        taken at the junction that led into this dead end (side trails do not fork again)."""
        if self.trail_map is None or len(self.state.track) < 10:
            return None
        cells = self.trail_map.trail_cells()
        if len(cells) == 0:
            return None
        track = np.array(self.state.track)
        d_track, seg = cKDTree(track).query(cells)  # track points are TRACK_STEP_M apart: near enough a polyline
        d_dead = _polyline_distance(cells, _extend(dead_line, 1.0))
        off = (d_track > self.missed_branch_m) & (d_track < 2 * self.missed_branch_m) & (d_dead > self.missed_branch_m)
        if not off.any():
            return None
        at, off_cells = seg[off], cells[off]  # each cell off the driven trail, and its nearest track point
        min_cells = self.missed_branch_area_m2 / self.trail_map.resolution_m**2
        # groups of cells whose nearest track points lie within 2 m of each other, most recent first
        order = np.unique(at)[::-1]
        groups = np.split(order, np.nonzero(-np.diff(order) > int(2.0 / TRACK_STEP_M))[0] + 1)
        for group in groups:
            members = np.isin(at, group)
            if members.sum() < min_cells:
                continue
            junction = int(group.min())  # where the branch starts to leave the driven trail
            branch_cells = off_cells[members]
            far = branch_cells[np.argmax(np.linalg.norm(branch_cells - track[junction], axis=1))]
            return junction, np.linspace(track[junction], far, 10)
        return None

    def _way_back(self, point: np.ndarray, odom: np.ndarray) -> np.ndarray:
        """The robot's position, then its own path back to where it passed nearest ``point`` (odometry frame),
        which is where the turn-back's fork point goes: the first leg of a turn-back. A straight line to a fork
        remembered 10 m back cuts through the trees beside a bending side trail, and a fork point half a metre
        beside the path the robot drove is circled rather than reached; that path is neither. Straight to
        ``point`` when the remembered path never came within ``missed_branch_m`` of it."""
        if len(self.state.track) >= 2:
            d = np.linalg.norm(np.array(self.state.track) - point, axis=1)
            j = int(np.argmin(d))
            if d[j] <= self.missed_branch_m:
                return self._back_to(j, odom)
        return np.vstack([odom[:2][None], point[None]])

    def _back_to(self, junction: int, odom: np.ndarray) -> np.ndarray:
        """The robot's position, then its own path back to track index ``junction``; the stem before it is kept
        (``turn_back_stem``) for rejection once the robot is back there."""
        self.state.turn_back_stem = self._stem(junction)
        return self._track_back(junction, odom)

    def _track_back(self, junction: int, odom: np.ndarray) -> np.ndarray:
        """The robot's position, then its own path back to track index ``junction`` (odometry frame)."""
        return np.vstack([odom[:2][None], np.array(self.state.track[junction:])[::-1]])

    def _stem(self, junction: int) -> np.ndarray | None:
        """The robot's path over the ``STEM_M`` before track index ``junction``, junction first (None: too little
        of it): the way the robot came to the fork, rejected once it is back there."""
        stem = np.array(self.state.track[max(0, junction - int(STEM_M / TRACK_STEP_M)) : junction + 1])[::-1]
        return stem if _length(stem) >= 1.0 else None

    def _turn_back_along_track(self, junction: int, branch: np.ndarray, odom: np.ndarray, k: int,
                               out: dict) -> None:
        """Drive back along the robot's own path to the junction at ``junction`` (a track index), then onto
        ``branch``: the turn-back to a fork found in the trail map."""
        self._begin_turn_back(self._back_to(junction, odom), _extend(branch, self.extension_m), odom, k, out)

    def _begin_turn_back(self, back: np.ndarray, other: np.ndarray, odom: np.ndarray, k: int, out: dict) -> None:
        """Start driving ``back`` (odometry frame; its last point becomes the fork point), then onto ``other`` from
        its point nearest the fork: what the turn-backs (remembered fork, fork found in the trail map, wrong way)
        share. Writes the first step's outputs into ``out``."""
        st = self.state
        st.fork_point = back[-1].copy()
        other = other[min(int(np.argmin(np.linalg.norm(other - st.fork_point, axis=1))), len(other) - 2) :]
        st.turn_back = resample_polyline(np.vstack([back, other]), max(4 * k, 40, 2 * len(back)))
        st.turn_back_fork_s, st.turn_back_branch = float(arc_length(back)[-1]), other
        st.turn_back_steps, st.turn_back_best = 0, float(np.linalg.norm(odom[:2] - st.fork_point))
        st.held = None
        out.update(centerline=self._path_ahead(_to_robot(st.turn_back, odom), k), valid=True, turn_back=True,
                   choice=-1)

    def _wrong_way_start(self, goal_rel: np.ndarray, odom: np.ndarray) -> int | None:
        """Track index where the last ``wrong_way_m`` of the robot's path began, if over it the goal got farther by
        more than ``wrong_way_ratio`` of its length; else None (also with ``wrong_way_m`` 0, or less path)."""
        track = self.state.track
        if self.wrong_way_m <= 0 or len(track) < 2:
            return None
        pts = np.array(track)
        back = np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1)[::-1])  # path length back to each point
        n = int(np.searchsorted(back, self.wrong_way_m))
        if n >= len(back):
            return None
        j = len(pts) - 2 - n
        goal = _to_odom(goal_rel.astype(np.float64), odom)
        gained = float(np.linalg.norm(goal - pts[-1]) - np.linalg.norm(goal - pts[j]))
        return j if gained > self.wrong_way_ratio * float(back[n]) else None

    def _turn_around(self, start: int, odom: np.ndarray, k: int, out: dict) -> None:
        """Reject the path driven since track index ``start`` (it leads away from the goal) and drive it back: a
        turn-back to where it began, then straight on (what is in view decides from there)."""
        stretch = np.array(self.state.track[start:])
        self.state.rejected.append(stretch)
        # the trail ahead, in view up to max_range_m, is the wrong way on, not an arm
        missed = self._missed_branch(_extend(stretch, self.max_range_m))
        if missed is not None:
            # an arm seen but not driven, nearest back along the path: usually the one the robot should have
            # taken where it went wrong. Straight on from the way back instead leads, at a junction whose arm
            # leaves at a sharp angle, down the way the robot came, and back again into the same wrong stretch
            # (session 12, Map C world 200041: 3 turn-arounds, never onto the arm 3 m from the goal)
            self._turn_back_along_track(*missed, odom, k, out)
            out["dead_end"] = True
            return
        # no stem to reject (turn_back_stem stays None): the stretch driven is itself rejected
        back = self._track_back(start, odom)
        tip = _extend(back, self.extension_m, chord_m=1.0)[-1]
        onward = back[-1] + np.outer([0.1, 1.0], tip - back[-1])  # straight on from the end of the way back
        self._begin_turn_back(back, onward, odom, k, out)
        out["dead_end"] = True

    def _end_turn_back(self) -> None:
        st = self.state
        st.turn_back, st.turn_back_branch, st.turn_back_stem, st.fork_point, st.others = None, None, None, None, []

    def _path_ahead(self, path: np.ndarray, k: int) -> np.ndarray:
        """The next ``max_range_m`` of a long path (robot frame, from the robot's foot on it) as K points: the same
        reach and spacing as a centerline, so Pure Pursuit's lookahead sees the same kind of line."""
        path = trim_to_foot(path)
        s = arc_length(path)
        cut = int(np.searchsorted(s, self.max_range_m, side="right"))
        return resample_polyline(path[: max(cut, 2)], k).astype(np.float32)

    # -------------------------------------------------------------- step
    def step(self, branches: np.ndarray, valid: np.ndarray, centerline_valid: bool, fresh: bool,
             goal_rel: np.ndarray, odom: np.ndarray, mask: np.ndarray | None = None, tilt_rad: float = 0.0) -> dict:
        """One control step. ``branches`` (N, K, 2) robot frame, ``valid`` (N,); ``tilt_rad`` the larger of the
        IMU's absolute roll and pitch (0: level, or no IMU). Returns the outputs as a dict."""
        st = self.state
        k = branches.shape[1]
        self._record_track(odom)
        if self.trail_map is not None and mask is not None and fresh:
            self.trail_map.add(mask, odom)
        valid = valid.copy() & bool(centerline_valid)
        if st.held is not None and st.turn_back is None:
            branches = branches.copy()
            held_robot = _to_robot(st.held, odom)
            for b in np.nonzero(valid)[0]:
                branches[b] = self._stitch(branches[b].astype(np.float64), held_robot)
        scores = self.scores(branches, valid, goal_rel)
        slots = [int(b) for b in np.nonzero(valid)[0]]
        odom_lines = {b: _to_odom(branches[b].astype(np.float64), odom) for b in slots}
        # drop candidates that match a rejected (dead-end) branch
        slots = [b for b in slots if not self._leads_into_rejected(odom_lines[b])]
        out = {"choice": -1, "scores": scores, "num": len(slots), "dead_end": False, "turn_back": False,
               "centerline": None, "valid": False}

        # ---- driving back to the last fork
        if st.turn_back is not None:
            st.turn_back_steps += 1
            gap = float(np.linalg.norm(odom[:2] - st.fork_point))
            st.turn_back_best = min(st.turn_back_best, gap)
            if st.turn_back_steps > self.max_turn_back_steps or gap > st.turn_back_best + 1.0:
                # not getting there (blocked, or the "fork" was not one): give up, follow what is in view
                self._end_turn_back()
                st.held = None
            else:
                path = _to_robot(st.turn_back, odom)
                foot = nearest_on_polyline(path)
                s_path = arc_length(path)
                s_foot = s_path[foot[0]] + foot[1] * (s_path[foot[0] + 1] - s_path[foot[0]]) if foot else 0.0
                on_arm = float(_polyline_distance(odom[:2][None], st.turn_back_branch)[0]) < self.fork_reached_m
                if s_foot > st.turn_back_fork_s + self.fork_reached_m or gap < self.fork_reached_m or on_arm:
                    # at the fork (or past it, on the other branch): the other branch becomes the held one; the
                    # robot first rotates onto it (the align phase below), since it leaves the way back at a
                    # sharp angle and a short remembered arm gives Pure Pursuit no steady goal point
                    st.held = resample_polyline(st.turn_back_branch, k)
                    if st.turn_back_stem is not None:
                        # back at the fork, the stem is often the only trail in view (the arm leaves at a sharp
                        # angle): never drive back the way the robot came, as from a dead end
                        st.rejected.append(st.turn_back_stem)
                    self._end_turn_back()
                    st.align_steps = 0
                else:
                    # the next max_range_m from the robot's foot (the first leg runs back to the fork)
                    out.update(centerline=self._path_ahead(path, k), valid=True, turn_back=True)
                    return out

        if st.held is not None and st.rejected and \
                self._leads_into_rejected(_to_odom(self._held_ahead(odom, k), odom)):
            # the held line (after a turn-around: straight on from the way back) runs into a stretch already
            # rejected; the candidates in view decide instead (session 12, Map C world 200041: straight on from a
            # wrong-way turn-around led back into the dead end, then down the way the robot came, and back)
            st.held, st.align_steps = None, -1
        if st.align_steps >= 0 and st.held is not None:
            held_robot = trim_to_foot(_to_robot(st.held, odom))
            # the point align_ahead_m along the arm: an arm that bends away right after the junction still
            # needs turning onto when its first half metre already lies ahead (the stem is then all in view)
            s_held = arc_length(held_robot)
            ahead = held_robot[min(len(held_robot) - 1, max(1, int(np.searchsorted(s_held, self.align_ahead_m))))]
            bearing = float(np.arctan2(ahead[1], ahead[0]))
            st.align_steps += 1
            if abs(bearing) > self.align_rad and st.align_steps <= self.max_align_steps and len(held_robot) >= 2:
                out.update(centerline=resample_polyline(held_robot, k).astype(np.float32), valid=True,
                           turn_back=True)
                return out
            st.align_steps = -1
        wrong_way = self._wrong_way_start(goal_rel, odom)
        if wrong_way is not None:
            self._turn_around(wrong_way, odom, k, out)
            return out
        if not slots:
            st.pending_count = 0
            if st.held is not None and st.lost_count < self.hold_frames:
                held_robot = self._held_ahead(odom, k)
                if _length(held_robot[held_robot[:, 0] > 0.0]) > 1.0:  # still ahead: keep following it
                    if fresh:
                        st.lost_count += 1
                    out.update(centerline=held_robot.astype(np.float32), valid=True)
            return out

        # ---- hysteresis
        lines = [odom_lines[b] for b in slots]
        best = slots[int(np.argmax([scores[b] for b in slots]))]
        held_slot = -1
        if st.held is not None:
            i, d = self._match(lines, st.held, [scores[b] for b in slots])
            if d <= self.match_max_m:
                held_slot = slots[i]
        if held_slot < 0 and st.held is not None and st.lost_count < self.hold_frames:
            held_robot = self._held_ahead(odom, k)
            held_score = self.scores(held_robot[None], np.ones(1, bool), goal_rel)[0]
            # kept only while no candidate in view is clearly better: a stale held line must not lead the robot
            # off the trail it can see (at a fork seen poorly the held arm is the better-scoring one)
            if _length(held_robot[held_robot[:, 0] > 0.0]) > 1.0 and scores[best] <= held_score + self.switch_margin:
                # the held branch is not among the candidates (a poor view: merged, cut, occluded): keep it,
                # moved by odometry, for a few frames rather than jump to whatever is in view
                if fresh:
                    st.lost_count += 1
                out.update(centerline=held_robot.astype(np.float32), valid=True)
                return out
        st.lost_count = 0
        if held_slot < 0:
            chosen = best
            st.pending, st.pending_count = -1, 0
        elif best != held_slot and scores[best] > scores[held_slot] + self.switch_margin:
            if fresh:
                st.pending_count = st.pending_count + 1 if st.pending == best else 1
                st.pending = best
            chosen = best if st.pending_count >= self.switch_frames else held_slot
            if chosen == best:
                st.pending, st.pending_count = -1, 0
        else:
            chosen = held_slot
            st.pending, st.pending_count = -1, 0
        st.held = odom_lines[chosen]
        out.update(choice=chosen, centerline=branches[chosen].astype(np.float32), valid=True)

        # ---- fork memory
        if len(slots) >= 2:
            chosen_line = odom_lines[chosen]
            others = [odom_lines[b] for b in slots if b != chosen]
            # the fork point: the last point of the chosen branch still within a trail width of every other one
            near = np.min([_polyline_distance(chosen_line, o) for o in others], axis=0)
            parted = np.nonzero(near > 0.5)[0]
            j = max(int(parted[0]) - 1, 0) if len(parted) else len(chosen_line) - 1
            st.fork_point = chosen_line[j].copy()
            st.others = [o[np.argmin(np.linalg.norm(o - chosen_line[j], axis=1)) :] for o in others]
            st.dead_votes = []
            return out

        # ---- dead end: one candidate, ending short of the goal, its end well inside the image
        line = branches[chosen].astype(np.float64)
        end = line[-1]
        end_range = float(np.linalg.norm(end))
        # the goal is not on the trail in view: farther than the margin from all of it, beyond the end or off to
        # a side (a side trail that ends beside the goal, 2-3 m through the trees, is still a dead end)
        goal_far_from_end = float(_polyline_distance(goal_rel[None].astype(np.float64), line)[0]) > \
            self.dead_end_goal_margin_m
        ends_short = (end_range < min(self.dead_end_range_m, self.max_range_m - 0.5)
                      and goal_far_from_end and tilt_rad <= self.dead_end_max_tilt_rad
                      and self._end_inside_image(end) and self._nothing_beyond(line, mask))
        if fresh:
            st.dead_votes = [*st.dead_votes, ends_short][-self.dead_end_window :]
        if not ends_short or sum(st.dead_votes) < self.dead_end_frames:
            return out
        out["dead_end"] = True
        st.dead_votes = []
        dead_line = odom_lines[chosen]
        # the branches not taken at the remembered fork, less the one the robot is on (the held branch may have
        # moved onto an arm remembered as "not taken" after the fork was stored)
        others = [o for o in st.others if len(o) >= 2 and _overlap_distance(o, dead_line) > self.match_max_m]
        if st.fork_point is None or not others:
            # no fork remembered: the arm not taken may still have been seen, as trail, in the map
            st.fork_point, st.others = None, []
            missed = self._missed_branch(dead_line)
            if missed is not None:
                st.rejected.append(dead_line)
                self._turn_back_along_track(*missed, odom, k, out)
            return out
        st.rejected.append(dead_line)
        other = others[int(np.argmax([self.scores(_to_robot(o, odom)[None], np.ones(1, bool), goal_rel)[0]
                                      for o in others]))]
        other = _extend(other, self.extension_m, chord_m=1.0)  # a short remembered arm: its trail goes on
        self._begin_turn_back(self._way_back(st.fork_point, odom), other, odom, k, out)
        return out
