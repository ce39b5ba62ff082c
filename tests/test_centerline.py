"""TrailCenterline and CenterlineCarryOver on synthetic masks of known ground trails (straight, arcs, a fork).

Each mask is rendered by back-projecting pixel centres onto the flat ground through CameraModel and testing them
against the known trail polygon (``render_trail_mask``), so the true centerline is known in metres.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from tensordict import TensorDict

from tr_forest.testing import render_trail_mask
from tr_forest.trail.camera import CameraModel, GroundGrid
from tr_forest.trail.centerline_extractor import CenterlineExtractor
from tr_forest.trail.geometry import move_points, resample_polyline
from tr_forest.transforms import CenterlineCarryOver, TrailCenterline
from tr_forest.transforms.features import trail_geometry

torch.set_num_threads(1)
CAM = CameraModel()


def trail(radius_m: float = np.inf, heading_rad: float = 0.0, offset_m: float = 0.0, start_m: float = -2.0,
          length_m: float = 14.0) -> np.ndarray:
    """Dense centerline (1 cm steps) through (0, offset) with the given heading there, straight or an arc of
    signed radius (left turn positive), starting ``start_m`` before the robot."""
    s = np.arange(start_m, start_m + length_m, 0.01)
    if np.isinf(radius_m):
        local = np.column_stack([s, np.zeros_like(s)])
    else:
        local = np.column_stack([radius_m * np.sin(s / radius_m), radius_m * (1 - np.cos(s / radius_m))])
    c, sn = np.cos(heading_rad), np.sin(heading_rad)
    return local @ np.array([[c, sn], [-sn, c]]) + np.array([-sn * offset_m, c * offset_m])


def errors_m(points: np.ndarray, truth: np.ndarray) -> np.ndarray:
    return cKDTree(truth).query(points)[0]


@pytest.fixture(scope="module")
def extractor():
    return CenterlineExtractor(CAM)


# ------------------------------------------------------------------------------------------------- projection
def test_pixel_ground_pixel_roundtrip_within_1px():
    h, w = CAM.height_px, CAM.width_px
    v, u = np.mgrid[int(np.ceil(CAM.horizon_row())) + 2 : h, 0:w]
    uv = np.column_stack([u.ravel() + 0.5, v.ravel() + 0.5])
    ground, valid = CAM.pixels_to_ground(uv)
    assert valid.mean() > 0.95
    back, in_front = CAM.project(np.column_stack([ground[valid], np.zeros(valid.sum())]))
    assert in_front.all()
    assert np.abs(back - uv[valid]).max() < 1.0
    assert np.abs(back - uv[valid]).max() < 1e-6  # in fact exact: the same pinhole model both ways


def test_ground_grid_homography_matches_camera_projection():
    grid = GroundGrid(CAM, max_range_m=5.0, lateral_range_m=4.0, resolution_m=0.04)
    ii, jj = np.nonzero(grid.visible)
    pick = np.random.default_rng(0).choice(len(ii), 200, replace=False)
    ii, jj = ii[pick], jj[pick]
    xy = grid.cells_to_xy(ii, jj)
    uv, _ = CAM.project(np.column_stack([xy, np.zeros(len(xy))]))
    hom = grid.grid_to_image @ np.stack([jj, ii, np.ones_like(ii)]).astype(float)
    uv_cv = (hom[:2] / hom[2]).T + 0.5  # cv2 pixel centres are integers, CameraModel's are at +0.5
    assert np.abs(uv_cv - uv).max() < 1e-6


# ------------------------------------------------------------------------------------------------- geometry
@pytest.mark.parametrize("offset_m", [0.0, 0.3, -0.5])
def test_straight_trail_lateral_error_below_5cm(extractor, offset_m):
    truth = trail(offset_m=offset_m)
    r = extractor(render_trail_mask(CAM, [truth], 0.4))
    assert r.valid and r.branches_valid.sum() == 1
    assert errors_m(r.centerline, truth).max() < 0.05
    assert abs(r.centerline[0, 0]) < 0.05  # point 0 is the robot's foot on the centerline
    assert abs(r.half_width_m - 0.4) < 0.03
    heading, lateral, _, curvature = trail_geometry(r.centerline, (1.0, 2.0, 3.0), 1.0)
    assert abs(lateral + offset_m) < 0.05  # robot left of the trail = positive
    assert abs(heading) < 0.05  # rad, about 3 degrees
    assert np.abs(curvature).max() < 0.03


def test_oblique_trail_heading_and_offset(extractor):
    truth = trail(heading_rad=0.3, offset_m=0.2)
    r = extractor(render_trail_mask(CAM, [truth], 0.35))
    assert errors_m(r.centerline, truth).max() < 0.05
    heading, lateral, _, _ = trail_geometry(r.centerline, (1.0,), 1.0)
    assert heading == pytest.approx(-0.3, abs=0.03)  # robot heading 0 minus trail tangent 0.3
    assert lateral == pytest.approx(-0.2, abs=0.05)


@pytest.mark.parametrize("radius_m", [5.0, -5.0])
def test_arc_lateral_error_and_curvature_within_10pct(extractor, radius_m):
    truth = trail(radius_m=radius_m)
    r = extractor(render_trail_mask(CAM, [truth], 0.4))
    assert r.valid
    assert errors_m(r.centerline, truth).max() < 0.05
    _, _, _, curvature = trail_geometry(r.centerline, (1.0, 2.0, 3.0), 1.0)
    np.testing.assert_allclose(curvature, 1.0 / radius_m, rtol=0.10)


def test_fork_gives_two_branches_and_follows_the_goal(extractor):
    stem = trail(length_m=3.5)  # x from -2 to 1.5
    stem = stem[stem[:, 0] <= 1.5]
    left = np.vstack([stem, trail(radius_m=5.0, start_m=0.0, length_m=8.0) + [1.5, 0.0]])
    right = np.vstack([stem, trail(radius_m=-5.0, start_m=0.0, length_m=8.0) + [1.5, 0.0]])
    mask = render_trail_mask(CAM, [left, right], 0.35)
    for goal, arm in (((10.0, 5.0), left), ((10.0, -5.0), right)):
        r = extractor(mask, np.array(goal))
        assert r.branches_valid.tolist() == [True, True, False]
        assert np.sign(r.centerline[-1, 1]) == np.sign(goal[1])
        np.testing.assert_allclose(r.branches[0], r.centerline)
        # The stem lies on the stem; the chosen branch lies on its arm once the arms have separated (within ~2 m of
        # the fork they overlap, and an arm's own centre inside the union of the two is not observable).
        from_fork = np.linalg.norm(r.centerline - [1.5, 0.0], axis=1)
        on_stem = r.centerline[:, 0] < 1.0
        far = from_fork > 2.0
        assert far.sum() >= 4 and on_stem.sum() >= 4
        assert errors_m(r.centerline[on_stem], stem).max() < 0.05
        assert errors_m(r.centerline[far], arm).max() < 0.05


def test_empty_mask_is_invalid_and_zero(extractor):
    r = extractor(np.zeros((CAM.height_px, CAM.width_px), bool))
    assert not r.valid and not r.branches_valid.any()
    assert np.all(r.centerline == 0) and np.all(r.branches == 0) and r.half_width_m == 0.0


@pytest.mark.parametrize("kind", ["full", "salt_pepper", "noise_on_trail"])
def test_degenerate_masks_give_finite_output(extractor, kind):
    rng = np.random.default_rng(1)
    shape = (CAM.height_px, CAM.width_px)
    if kind == "full":
        mask = np.ones(shape, bool)
    elif kind == "salt_pepper":
        mask = rng.random(shape) < 0.05
    else:
        mask = render_trail_mask(CAM, [trail()], 0.4) ^ (rng.random(shape) < 0.03)
    r = extractor(mask)
    assert np.isfinite(r.centerline).all() and np.isfinite(r.branches).all() and np.isfinite(r.half_width_m)
    if kind == "salt_pepper":
        assert not r.valid  # specks are removed by the opening, nothing trail-like is left
    if kind == "noise_on_trail":
        assert r.valid and errors_m(r.centerline, trail()).max() < 0.05


def test_bad_config_names_the_parameter():
    with pytest.raises(ValueError, match="num_points"):
        TrailCenterline(CAM, num_points=1)
    with pytest.raises(ValueError, match="resolution_m"):
        TrailCenterline(CAM, resolution_m=-0.1)
    with pytest.raises(ValueError, match="camera"):
        TrailCenterline("not a camera")
    with pytest.raises(ValueError, match="max_age_steps"):
        CenterlineCarryOver(max_age_steps=-1)


# ------------------------------------------------------------------------------------------------- transform state
def _frame(masks, fresh, odom, goal=None):
    b = masks.shape[:-2]
    return TensorDict(
        {
            "trail_mask": torch.as_tensor(masks),
            "camera_fresh": torch.as_tensor(fresh, dtype=torch.bool).reshape(*b, 1),
            "odom": torch.as_tensor(odom, dtype=torch.float32).reshape(*b, 3),
            "goal_rel": torch.as_tensor(goal if goal is not None else np.zeros((*b, 2)), dtype=torch.float32),
        },
        batch_size=b,
    )


def test_transform_batched_shapes_and_stale_frames():
    straight = render_trail_mask(CAM, [trail(offset_m=0.2)], 0.4)
    empty = np.zeros_like(straight)
    masks = np.stack([np.stack([straight, empty, straight]), np.stack([empty, straight, empty])])  # [2, 3, H, W]
    t = TrailCenterline(CAM, num_points=12, max_branches=2)
    td = t._reset(TensorDict({}, batch_size=[2, 3]), _frame(masks, np.ones((2, 3)), np.zeros((2, 3, 3))))
    assert td["centerline"].shape == (2, 3, 12, 2) and td["centerline_branches"].shape == (2, 3, 2, 12, 2)
    assert td["centerline_valid"].squeeze(-1).tolist() == [[True, False, True], [False, True, False]]
    assert (td["centerline_age"] == 0).all()
    first = td["centerline"].clone()
    # a stale frame: the result is reused (even though the mask now differs) and ages by one step
    td = t._call(_frame(np.zeros_like(masks), np.zeros((2, 3)), np.zeros((2, 3, 3))))
    torch.testing.assert_close(td["centerline"], first)
    assert (td["centerline_age"] == 1).all()
    # a fresh frame recomputes
    td = t._call(_frame(np.zeros_like(masks), np.ones((2, 3)), np.zeros((2, 3, 3))))
    assert not td["centerline_valid"].any() and (td["centerline_age"] == 0).all()


def test_partial_reset_only_touches_the_reset_envs():
    straight = render_trail_mask(CAM, [trail()], 0.4)
    masks = np.stack([straight, straight])
    t = TrailCenterline(CAM)
    t._reset(TensorDict({}, batch_size=[2]), _frame(masks, [True, True], np.zeros((2, 3))))
    t._call(_frame(masks, [False, False], np.zeros((2, 3))))
    reset = TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2])
    td = t._reset(reset, _frame(masks, [True, True], np.zeros((2, 3))))
    assert td["centerline_age"][0].item() == 0.0  # env 0 restarted
    assert t._age[1] == 1.0  # env 1's state is untouched (TorchRL keeps its current values)


def test_carry_over_moves_the_centerline_with_odometry_then_expires():
    straight = render_trail_mask(CAM, [trail(offset_m=0.3)], 0.4)
    empty = np.zeros_like(straight)
    centerline = TrailCenterline(CAM)
    carry = CenterlineCarryOver(max_age_steps=3)

    def run(mask, odom, reset=False):
        td = _frame(mask[None], [True], np.asarray(odom, float)[None])
        if reset:
            return carry._reset(TensorDict({}, [1]), centerline._reset(TensorDict({}, [1]), td))
        return carry._call(centerline._call(td))

    measured = run(straight, (0.0, 0.0, 0.0), reset=True)["centerline"][0].numpy()
    # trail lost; the robot drove 0.5 m forward and turned by 0.1 rad
    pose = np.array([0.5, 0.0, 0.1])
    td = run(empty, pose)
    assert td["centerline_valid"].item() and td["centerline_age"].item() == 1.0
    expected = resample_polyline(move_points(measured.astype(float), np.zeros(3), pose), 2000)  # dense
    got = td["centerline"][0].numpy()
    assert errors_m(got, expected).max() < 0.01
    # re-cut at the robot's foot: point 0 is the centerline point nearest the robot
    assert np.linalg.norm(got[0]) == pytest.approx(np.linalg.norm(expected, axis=1).min(), abs=0.01)
    for age in (2, 3):
        td = run(empty, pose)
        assert td["centerline_valid"].item() and td["centerline_age"].item() == age
    td = run(empty, pose)  # older than max_age_steps
    assert not td["centerline_valid"].item() and td["centerline_age"].item() == 4.0
    assert (td["centerline"] == 0).all()
    td = run(straight, (0.0, 0.0, 0.0), reset=True)  # reset clears the memory
    assert td["centerline_valid"].item() and td["centerline_age"].item() == 0.0


def test_carry_over_off_switch_passes_through():
    empty = np.zeros((1, CAM.height_px, CAM.width_px), bool)
    straight = render_trail_mask(CAM, [trail()], 0.4)[None]
    centerline, carry = TrailCenterline(CAM), CenterlineCarryOver(enabled=False)
    carry._reset(TensorDict({}, [1]), centerline._reset(TensorDict({}, [1]), _frame(straight, [True], np.zeros((1, 3)))))
    td = carry._call(centerline._call(_frame(empty, [True], np.zeros((1, 3)))))
    assert not td["centerline_valid"].item()


def test_move_points_is_the_inverse_odometry_delta():
    pts = np.array([[1.0, 0.0], [2.0, 1.0]])
    moved = move_points(pts, np.array([0.0, 0.0, 0.0]), np.array([1.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(moved, [[0.0, 0.0], [1.0, -1.0]], atol=1e-12)


# ------------------------------------------------------------------------------------------------- rugged trails
def _ground_of_pixels():
    h, w = CAM.height_px, CAM.width_px
    v, u = np.mgrid[0:h, 0:w]
    ground, valid = CAM.pixels_to_ground(np.column_stack([u.ravel() + 0.5, v.ravel() + 0.5]))
    return ground.reshape(h, w, 2), valid.reshape(h, w)


def _within(points: np.ndarray, truth: np.ndarray, max_range_m: float = 4.0) -> float:
    near = np.linalg.norm(points, axis=1) <= max_range_m
    return float(errors_m(points[near], truth).max())


def test_bite_out_of_one_edge_stays_within_10cm(extractor):
    """A notch (a rock or a log end) eats 40 % of the trail width out of its left edge, 2.5 m ahead."""
    truth = trail(radius_m=6.0)
    half = 0.6
    mask = render_trail_mask(CAM, [truth], half)
    ground, valid = _ground_of_pixels()
    at = truth[np.argmin(np.abs(truth[:, 0] - 2.5))]
    centre = at + np.array([0.0, half])  # on the left edge
    mask &= ~(valid & (np.linalg.norm(ground - centre, axis=-1) < 0.5 * half / 0.6 * 0.8))
    r = extractor(mask)
    assert r.valid
    assert _within(r.centerline, truth) < 0.10
    _, lateral, _, _ = trail_geometry(r.centerline, (1.0,), 1.0)
    assert abs(lateral) < 0.10


def test_one_edge_out_of_view_stays_within_10cm():
    """A wide trail (2.2 m) offset to the left: its left edge stays out of view near the robot; the centerline is
    the seen right edge plus the half width measured where both edges are in view (and in earlier frames)."""
    truth = trail(offset_m=0.7)
    half = 1.1
    mask = render_trail_mask(CAM, [truth], half)
    t = TrailCenterline(CAM)
    zeros = np.zeros(3)
    td = t._reset(TensorDict({}, batch_size=[]), _frame(mask, True, zeros))
    for _ in range(3):
        td = t._call(_frame(mask, True, zeros))
    line = td["centerline"].numpy()
    assert td["centerline_valid"].item()
    assert _within(line, truth) < 0.10
    _, lateral, _, _ = trail_geometry(line, (1.0,), 1.0)
    assert abs(lateral + 0.7) < 0.10


def test_trunk_across_the_trail_stays_within_10cm():
    """A fallen trunk lies across the trail 2 m ahead and hides 0.6 m of it (a band across the image); the frame
    before it (no trunk) gives the trail's width."""
    truth = trail(radius_m=-8.0)
    half = 0.6
    clean = render_trail_mask(CAM, [truth], half)
    ground, valid = _ground_of_pixels()
    occluded = clean & ~(valid & (ground[..., 0] > 2.0) & (ground[..., 0] < 2.6))
    t = TrailCenterline(CAM)
    zeros = np.zeros(3)
    td = t._reset(TensorDict({}, batch_size=[]), _frame(clean, True, zeros))
    td = t._call(_frame(occluded, True, zeros))
    line = td["centerline"].numpy()
    assert td["centerline_valid"].item()
    assert np.linalg.norm(line[-1]) > 1.8  # it reaches the trunk
    assert _within(line, truth) < 0.10
    _, lateral, _, _ = trail_geometry(line, (1.0,), 1.0)
    assert abs(lateral) < 0.10


def test_extractor_params_dataclass_and_overrides():
    import dataclasses

    from tr_forest.trail.centerline_extractor import CenterlineExtractorParams

    assert CenterlineExtractor(CAM).params == CenterlineExtractorParams()
    ex = CenterlineExtractor(CAM, CenterlineExtractorParams(num_points=12), max_branches=2)
    assert (ex.params.num_points, ex.params.max_branches) == (12, 2)
    r = ex(render_trail_mask(CAM, [trail()], 0.4))
    assert r.centerline.shape == (12, 2) and r.branches.shape == (2, 12, 2)
    with pytest.raises(ValueError, match=r"^num_point is not a parameter of CenterlineExtractor \(allowed: num_points, "):
        CenterlineExtractor(CAM, num_point=12)
    with pytest.raises(ValueError, match=r"resolution_m=0\.5 is too coarse"):
        dataclasses.replace(ex.params, resolution_m=0.5)
    ex.half_width_range_m = [0.2, 0.4]  # settable (TrailCenterline's "map"), checked
    assert ex.params.half_width_range_m == (0.2, 0.4)
    with pytest.raises(ValueError, match="half_width_range_m"):
        ex.half_width_range_m = [0.4, 0.2]


def test_half_width_range_is_checked_and_map_reads_the_map_family():
    from torchrl.envs import TransformedEnv

    from tr_forest.envs import ForestTrailEnv
    from tr_forest.segmenters.ground_truth import GroundTruthSegmenter
    from tr_forest.transforms import TrailSegmentation

    for bad in ([0.5], [0.9, 0.5], [0, 1], "B", [True, 1.0]):
        with pytest.raises(ValueError, match=r"half_width_range_m must be a pair \[low, high\] .* in \(0, 5\] \(or null\)"):
            CenterlineExtractor(CAM, half_width_range_m=bad)
    assert CenterlineExtractor(CAM, half_width_range_m=[0.3, 0.6]).half_width_range_m == (0.3, 0.6)
    env = TransformedEnv(ForestTrailEnv(map="B", map_seeds=1), TrailSegmentation(GroundTruthSegmenter()))
    env.append_transform(TrailCenterline(half_width_range_m="map"))
    td = env.reset()
    # Map B trails are 1.4-2.2 m wide: half widths 0.7-1.1 m, +-5 cm
    assert env.transform[-1].extractor.half_width_range_m == pytest.approx((0.65, 1.15))
    assert 0.65 <= td["centerline_half_width"].item() <= 1.15
    env.close()


def test_carry_over_memory_beats_extrapolation_on_a_curve():
    """Driving along a left arc (R = 3 m) 0.2 m inside it, at 0.1 m per frame, with the perception config's straight
    near-end extension: the lateral offset at the robot's foot is extrapolated from the visible trail ahead, which
    the curve bends away from (~3 cm off). The near part smoothed with the earlier frames moved by odometry (the
    same ground seen from farther back: a trail memory) is within a few millimetres with gain 0.05 (the option
    `+perception.carry_over.smoothing_gain=0.05`), and better than with the default (0.4, ~2 cm)."""
    radius, inside, step = 3.0, 0.2, 0.1
    phi_trail = np.arange(-0.8, 2.5, 0.003)
    centre = np.array([0.0, radius])
    world = centre + radius * np.column_stack([np.sin(phi_trail), -np.cos(phi_trail)])

    def lateral_errors(**carry_kwargs):
        centerline = TrailCenterline(CAM, max_range_m=3.5, max_abs_curvature=0.0, near_curvature_window_m=0.8,
                                     half_width_range_m=[0.3, 0.5])
        carry = CenterlineCarryOver(**carry_kwargs)
        errors = []
        for k in range(18):
            phi = k * step / (radius - inside)
            xy = centre + (radius - inside) * np.array([np.sin(phi), -np.cos(phi)])
            c, s = np.cos(phi), np.sin(phi)
            rel = world - xy
            local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
            td = _frame(render_trail_mask(CAM, [local], 0.4), True, np.array([*xy, phi]))
            if k == 0:
                td = carry._reset(TensorDict({}, []), centerline._reset(TensorDict({}, []), td))
            else:
                td = carry._call(centerline._call(td))
            assert td["centerline_valid"].item()
            _, lateral, _, _ = trail_geometry(td["centerline"].numpy().astype(np.float64), (1.0,), 1.0)
            if k >= 10:  # once the near trail has been seen from farther back
                errors.append(abs(lateral - inside))
        return float(np.mean(errors))

    extrapolated = lateral_errors(smoothing_m=0.0)
    no_memory = lateral_errors(smoothing_gain=0.4)
    memory = lateral_errors(smoothing_gain=0.05)
    assert extrapolated > 0.025
    assert memory < 0.01 < no_memory
    assert memory < 0.25 * extrapolated
