"""The multi-beam LiDAR with ground removal (`tr_forest.envs.robot.Lidar`), on hand-built scenes in a bare
pybullet client: a rock below the 2D scan plane, a log reaching 40 % into a 1 m trail, an uphill slope."""

import numpy as np
import pybullet as p
import pytest

from tr_forest.envs.robot import Lidar

SLOPE_DEG = 8.0  # Map B's largest ground gradient (MapSpec.terrain_max_slope_deg)
# the recipes' LiDAR: returns under 0.10 m are ground (a root on a hollow stands up to ~8 cm; the robot climbs an
# 11 cm step), Map B's smallest rock stands 0.13 m
MULTI = dict(beams_deg=(0.0, -4.0, -8.0, -15.0), ground_clearance_m=0.10)
THREE = dict(beams_deg=(0.0, -4.0, -8.0), ground_clearance_m=0.10)  # the recipes' LiDAR before the -15 deg beam
PLANE = dict(beams_deg=(0.0,), ground_clearance_m=None)


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(c)


def ground_plane(client, slope_deg: float = 0.0):
    """A 40 x 40 m ground rising along +x at ``slope_deg``; returns its height function."""
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[20, 20, 0.05], physicsClientId=client)
    tilt = np.deg2rad(slope_deg)
    # the box's top face passes through the origin
    centre = [0.05 * np.sin(tilt), 0.0, -0.05 * np.cos(tilt)]
    p.createMultiBody(0, col, -1, centre, p.getQuaternionFromEuler([0, -tilt, 0]), physicsClientId=client)
    return lambda xy: np.tan(tilt) * xy[:, 0]


def sphere(client, xyz, radius):
    col = p.createCollisionShape(p.GEOM_SPHERE, radius=radius, physicsClientId=client)
    return p.createMultiBody(0, col, -1, xyz, physicsClientId=client)


def scan(client, height_fn, pitch_deg=0.0, **kw):
    lidar = Lidar(client, rays=72, max_range_m=12.0, height_m=0.22, noise_std_m=0.0, **kw)
    pitch = np.deg2rad(pitch_deg)
    rot = np.array(p.getMatrixFromQuaternion(p.getQuaternionFromEuler([0, -pitch, 0]))).reshape(3, 3)
    ranges = lidar.scan(np.zeros(3), rot, ground_height=height_fn)
    forward = int(np.argmin(np.abs(lidar.angles_rad)))
    return ranges, forward, lidar


def test_rock_below_the_scan_plane_is_seen_only_by_the_downward_beams(client):
    height = ground_plane(client)
    # Map B's smallest rock: radius 0.1 m, centre 3 cm over the ground, top 0.13 m (the plane is at 0.22 m)
    rock = sphere(client, [1.5, 0.0, 0.03], 0.1)
    plane, fwd, _ = scan(client, height, **PLANE)
    assert plane[fwd] == pytest.approx(12.0)  # the 2D scanner sees nothing ahead
    multi, fwd, lidar = scan(client, height, **MULTI)
    assert 1.3 < multi[fwd] < 1.5  # the near face of the rock, 1.4 m, within 10 cm
    assert lidar.last_hit_ids[fwd] == rock
    assert np.all(np.delete(multi, fwd) >= 1.3)  # and no ground return anywhere


def test_log_reaching_40_percent_into_the_trail_is_seen_across_its_reach(client):
    height = ground_plane(client)
    # a 1 m wide trail along +x (y in [-0.5, 0.5]); a log of radius 0.12 lying across it from the left edge,
    # its end 0.4 m into the trail (y = 0.1), 2 m ahead
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.12, height=3.0, physicsClientId=client)
    log = p.createMultiBody(0, col, -1, [2.0, 0.1 + 1.5, 0.12], p.getQuaternionFromEuler([np.pi / 2, 0, 0]),
                            physicsClientId=client)
    ranges, fwd, lidar = scan(client, height, **MULTI)
    angles = lidar.angles_rad
    hit = lidar.last_hit_ids == log
    # every azimuth from straight ahead (the log's end is 0.1 m left of the robot's axis) to the left edge
    ahead_left = (angles >= np.arctan2(0.15, 2.0)) & (angles <= np.arctan2(0.5, 1.9))
    assert ahead_left.sum() >= 2 and hit[ahead_left].all()
    assert np.allclose(ranges[ahead_left] * np.cos(angles[ahead_left]), 1.88, atol=0.06)  # the log's near side


@pytest.mark.parametrize("pitch_deg", [0.0, SLOPE_DEG])
def test_uphill_slope_is_ground_not_an_obstacle(client, pitch_deg):
    height = ground_plane(client, SLOPE_DEG)
    plane, fwd, _ = scan(client, height, pitch_deg=0.0, **PLANE)
    # a level 2D scan plane 0.22 m up meets an 8 degree slope 0.22 / tan(8 deg) = 1.57 m ahead: a phantom wall
    assert plane[fwd] == pytest.approx(0.22 / np.tan(np.deg2rad(SLOPE_DEG)), abs=0.05)
    multi, _, lidar = scan(client, height, pitch_deg=pitch_deg, **MULTI)
    assert np.all(multi == 12.0) and np.all(lidar.last_hit_ids == -1)


def test_single_beam_without_ground_removal_is_the_2d_scanner(client):
    height = ground_plane(client)
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.2, height=1.0, physicsClientId=client)
    p.createMultiBody(0, col, -1, [3.0, 0.0, 0.5], physicsClientId=client)
    ranges, fwd, _ = scan(client, height, **PLANE)
    assert ranges[fwd] == pytest.approx(2.8, abs=1e-3)
    assert ranges[(fwd + 36) % 72] == 12.0


def test_ground_removal_needs_the_ground_height(client):
    lidar = Lidar(client, rays=8, max_range_m=5.0, height_m=0.22, noise_std_m=0.0, **MULTI)
    with pytest.raises(ValueError, match="ground_height"):
        lidar.scan(np.zeros(3), np.eye(3))


def test_root_lying_across_the_trail_is_ground(client):
    height = ground_plane(client)
    # a root of radius 3 cm lying across the trail 1.2 m ahead, floating 4 cm over a hollow: top 10 cm... less 1 mm
    col = p.createCollisionShape(p.GEOM_CYLINDER, radius=0.03, height=2.0, physicsClientId=client)
    p.createMultiBody(0, col, -1, [1.2, 0.0, 0.069], p.getQuaternionFromEuler([np.pi / 2, 0, 0]), physicsClientId=client)
    multi, _, lidar = scan(client, height, **MULTI)
    assert np.all(multi == 12.0) and np.all(lidar.last_hit_ids == -1)


def test_the_lowest_beam_reads_a_rock_beside_the_robot_at_its_widest(client):
    """A rock as Map B lays it (radius 0.2 m, centre 0.06 m over the ground: 0.6 of its 0.1 m visual half
    height) beside the robot, its widest face 0.40 m from the LiDAR: the arc check tests the footprint against
    that face. The 2D plane reads its section at 0.22 m, 8 cm too far; three beams 2-3 cm; with -15 deg, which
    reaches 0.11 m over the ground at 0.4 m, within 1 cm."""
    height = ground_plane(client)
    sphere(client, [0.0, 0.6, 0.06], 0.2)
    readings = {}
    for name, kw in (("plane", PLANE), ("three", THREE), ("four", MULTI)):
        ranges, _, lidar = scan(client, height, **kw)
        readings[name] = float(ranges[int(np.argmin(np.abs(lidar.angles_rad - np.pi / 2)))])
    assert readings["plane"] - 0.40 == pytest.approx(0.079, abs=0.005)
    assert readings["three"] - 0.40 == pytest.approx(0.024, abs=0.005)
    assert abs(readings["four"] - 0.40) < 0.01
