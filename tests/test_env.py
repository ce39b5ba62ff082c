"""ForestTrailEnv / ForestSim behaviour, with numbers."""

import numpy as np
import psutil
import pybullet
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from tr_forest.envs import ForestTrailEnv, generate_world, get_map_spec

torch.set_num_threads(1)

EMPTY = dict(tree_density_per_m2=0.0, bush_density_per_m2=0.0, rocks_per_10m=0.0, low_branches_per_10m=0.0,
             logs_per_10m=0.0, roots_per_10m=0.0)


def empty_env(**kw):
    """A flat Map-A world with no obstacles: a small, controlled world for sensor tests."""
    return ForestTrailEnv(map="A", map_seeds=1, map_overrides=EMPTY, start_noise=False, **kw)


def robot_frame(env, world_xy):
    ground, rot, _, _ = env.sim.base_state()
    yaw = np.arctan2(rot[1, 0], rot[0, 0])
    d = np.asarray(world_xy) - ground[:2]
    return np.array([np.cos(yaw) * d[0] + np.sin(yaw) * d[1], -np.sin(yaw) * d[0] + np.cos(yaw) * d[1]])


@pytest.mark.parametrize("map_name", ["A", "B", "C"])
def test_specs_pass_on_every_map(map_name):
    env = ForestTrailEnv(map=map_name, map_seeds=5)
    check_env_specs(env, seed=0)
    td = env.reset()
    assert td["pixels"].shape == (120, 160, 3) and td["pixels"].dtype == torch.uint8
    assert td["trail_mask_gt"].dtype == torch.bool
    assert 0.05 < td["trail_mask_gt"].float().mean() < 0.9  # the robot starts on the trail and sees it
    env.close()


def rollout_actions(seed, actions):
    env = ForestTrailEnv(map="B", map_seeds=[11, 12], seed_mode="random")
    env.set_seed(seed)
    td = env.reset()
    frames, poses = [td["pixels"].clone()], []
    for a in actions:
        td["action"] = a
        td = env.step(td)["next"]
        frames.append(td["pixels"].clone())
        poses.append(td["privileged", "pose"].clone())
    env.close()
    return torch.stack(frames), torch.stack(poses), td["lidar"], td["odom"]


def test_same_seed_same_actions_same_episode():
    g = torch.Generator().manual_seed(0)
    actions = [torch.tensor([0.8, 0.0]) + torch.rand(2, generator=g) * torch.tensor([0.3, 1.0]) - 0.5 * torch.tensor([0.3, 1.0])
               for _ in range(25)]
    a = rollout_actions(3, actions)
    b = rollout_actions(3, actions)
    for x, y in zip(a, b):
        assert torch.equal(x, y)
    c = rollout_actions(4, actions)  # another seed: other lighting/odometry noise at least
    assert not torch.equal(a[0], c[0])


def test_different_map_seeds_give_different_maps():
    spec = get_map_spec("C")
    w1, w2 = generate_world(spec, 1), generate_world(spec, 2)
    assert np.abs(w1.goal_xy - w2.goal_xy).max() > 0.5
    assert len(w1.trees) != len(w2.trees) or np.abs(w1.trees[:5] - w2.trees[:5]).max() > 0.1
    again = generate_world(spec, 1)
    assert np.array_equal(w1.route.points, again.route.points) and np.array_equal(w1.trees, again.trees)


def test_map_families_have_their_features():
    a, b, c = (generate_world(get_map_spec(m), 7) for m in "ABC")
    assert 0.6 <= a.route.widths.min() and a.route.widths.max() <= 1.2
    assert a.terrain.amplitude == 0 and len(a.trees) > len(b.trees)
    assert b.terrain.amplitude > 0 and len(b.roots) > 0
    assert len(c.branches) >= 2 and len(a.branches) == 0
    hb = b.terrain.height(b.route.points)
    assert hb.max() - hb.min() > 0.3  # map B climbs and descends


def test_ground_truth_mask_matches_trail_geometry():
    env = empty_env()
    td = env.reset()
    world = env.world
    # A route point 1.5 m ahead projects onto a trail pixel.
    i = int(np.searchsorted(world.route.arc_length, world.start_s + 1.5))
    p_robot = robot_frame(env, world.route.points[i])
    uv, ok = env.camera.project(np.array([p_robot[0], p_robot[1], 0.0]))
    assert ok
    u, v = int(uv[0]), int(uv[1])
    assert td["trail_mask_gt"][v, u]
    # A trunk placed on the trail 3 m ahead: its pixels are not trail, the trail just in front still is.
    j = int(np.searchsorted(world.route.arc_length, world.start_s + 3.0))
    env.sim.add_test_obstacle(world.route.points[j], radius=0.2, height=2.0)
    mask = env.sim.render()[1]
    q = robot_frame(env, world.route.points[j])
    uv_tree, ok = env.camera.project(np.array([q[0] - 0.2, q[1], 0.5]))  # front face of the trunk, 0.5 m up
    assert ok and not mask[int(uv_tree[1]), int(uv_tree[0])]
    assert mask[v, u]
    env.close()


def test_lidar_range_to_placed_obstacle_within_2cm():
    env = empty_env()
    env.reset()
    ground, rot, _, _ = env.sim.base_state()
    target = ground[:2] + rot[:2, 0] * 3.0  # 3 m straight ahead
    env.sim.add_test_obstacle(target, radius=0.2, height=1.0)
    ranges = env.sim.lidar(np.random.default_rng(0))
    i_fwd = int(np.argmin(np.abs(env.lidar_angles_rad)))
    assert env.lidar_angles_rad[i_fwd] == 0.0
    assert abs(ranges[i_fwd] - 2.8) < 0.02
    assert ranges[(i_fwd + 36) % 72] == pytest.approx(12.0)  # nothing behind in the empty world
    env.close()


def test_odometry_drift_within_bound():
    env = ForestTrailEnv(map="A", map_seeds=2, map_overrides=EMPTY)
    for seed in range(3):
        env.set_seed(seed)
        td = env.reset()
        start_xy, start_yaw = env._start_xy, env._start_yaw
        travelled, prev = 0.0, start_xy.copy()
        for _ in range(200):
            td["action"] = env.route_follow_action(speed_mps=0.9)
            td = env.step(td)["next"]
            xy = td["privileged", "pose"][:2].numpy().astype(float)
            travelled += float(np.linalg.norm(xy - prev))
            prev = xy
            if td["done"].item():
                break
        c, s = np.cos(start_yaw), np.sin(start_yaw)
        d = prev - start_xy
        true_in_start = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
        err = float(np.linalg.norm(td["odom"][:2].numpy() - true_in_start))
        assert travelled > 10.0
        assert err < 0.08 * travelled + 0.2, (seed, err, travelled)
    env.close()


def test_driving_into_a_tree_counts_one_collision():
    env = empty_env()
    td = env.reset()
    ground, rot, _, _ = env.sim.base_state()
    env.sim.add_test_obstacle(ground[:2] + rot[:2, 0] * 1.5, radius=0.25, height=2.0)
    counts = []
    for _ in range(40):  # 4 s at 0.6 m/s: reaches the trunk after ~2 s, then keeps pushing
        td["action"] = torch.tensor([0.6, 0.0])
        td = env.step(td)["next"]
        counts.append(int(td["privileged", "collision_count"].item()))
    assert counts[-1] == 1
    assert counts[5] == 0
    assert sum(1 for a, b in zip(counts, counts[1:]) if b > a) == 1
    env.close()


def test_bad_actions_get_clear_errors_or_documented_clipping():
    env = empty_env()
    td = env.reset()
    td["action"] = torch.tensor([float("nan"), 0.0])
    with pytest.raises(ValueError, match="finite"):
        env.step(td)
    td["action"] = torch.tensor([5.0, 0.0])
    with pytest.raises(ValueError, match="outside action_spec"):
        env.step(td)
    env.close()
    clip_env = empty_env(action_out_of_range="clip")
    td = clip_env.reset()
    td["action"] = torch.tensor([5.0, 0.0])
    for _ in range(15):
        td = clip_env.step(td)["next"]
        td["action"] = torch.tensor([5.0, 0.0])
    assert td["velocity"][0].item() == pytest.approx(1.2, abs=0.15)  # clipped to v_max = 1.2 m/s
    clip_env.close()
    with pytest.raises(ValueError, match="map must be one of"):
        ForestTrailEnv(map="D")
    with pytest.raises(ValueError, match="camera_period"):
        ForestTrailEnv(camera_period=0)


def test_camera_at_half_rate_repeats_frames():
    env = ForestTrailEnv(map="A", map_seeds=3, camera_period=2)
    td = env.reset()
    fresh = []
    for _ in range(4):
        td["action"] = env.route_follow_action()
        td = env.step(td)["next"]
        fresh.append(bool(td["camera_fresh"].item()))
    assert fresh == [False, True, False, True]
    env.close()


def test_goal_is_reached_by_following_the_trail():
    env = ForestTrailEnv(map="A", map_seeds=3)
    td = env.reset()
    for _ in range(400):
        td["action"] = env.route_follow_action()
        td = env.step(td)["next"]
        if td["done"].item():
            break
    assert td["privileged", "goal_reached"].item() and td["terminated"].item()
    assert td["privileged", "goal_distance"].item() < env.goal_radius_m
    assert np.linalg.norm(td["goal_rel"].numpy()) < 1.5  # odometry's view of the goal agrees within drift
    env.close()


def test_resets_keep_memory_flat():
    proc = psutil.Process()
    env = ForestTrailEnv(map="A", map_seeds=[1, 2], seed_mode="cycle")
    for _ in range(10):
        env.reset()
    rss0 = proc.memory_info().rss
    for _ in range(50):  # alternating seeds: 50 world rebuilds, each in a new client (1000: tests/test_leaks.py, slow)
        env.reset()
    growth_mb = (proc.memory_info().rss - rss0) / 2**20
    env.close()
    assert growth_mb < 20.0, growth_mb


def test_gymnasium_make_gives_a_working_env():
    import gymnasium

    import tr_forest  # noqa: F401  (registers tr_forest/MapA-v0 ... MapC-v0; the checkers: tests/test_gym_envs.py)

    env = gymnasium.make("tr_forest/MapC-v0", map_seeds=4)
    obs, info = env.reset(seed=0)
    assert obs["pixels"].shape == (120, 160, 3) and obs["lidar"].shape == (72,)
    assert "privileged" in info and "privileged" not in obs  # truth stays out of the observation
    total = 0.0
    for _ in range(5):
        obs, reward, terminated, truncated, info = env.step(np.array([0.6, 0.0], dtype=np.float32))
        total += reward
    assert np.isfinite(total) and total > 0  # on the trail, moving forward: positive paper reward
    env.close()


def test_two_envs_in_one_process_stay_independent():
    """One pybullet client per env: interleaving two envs gives what each gives alone."""
    actions = [torch.tensor([0.7, 0.3 * np.sin(k / 3)]) for k in range(12)]

    def alone(map_name, seed):
        env = ForestTrailEnv(map=map_name, map_seeds=seed)
        env.set_seed(0)
        td = env.reset()
        out = []
        for a in actions:
            td["action"] = a
            td = env.step(td)["next"]
            out.append(td["privileged", "pose"].clone())
        env.close()
        return torch.stack(out)

    ref_a, ref_c = alone("A", 5), alone("C", 6)
    env_a, env_c = ForestTrailEnv(map="A", map_seeds=5), ForestTrailEnv(map="C", map_seeds=6)
    env_a.set_seed(0)
    env_c.set_seed(0)
    ta, tc = env_a.reset(), env_c.reset()
    got_a, got_c = [], []
    for a in actions:
        ta["action"], tc["action"] = a, a
        ta, tc = env_a.step(ta)["next"], env_c.step(tc)["next"]
        got_a.append(ta["privileged", "pose"].clone())
        got_c.append(tc["privileged", "pose"].clone())
    assert torch.equal(torch.stack(got_a), ref_a) and torch.equal(torch.stack(got_c), ref_c)
    env_a.close()
    env_c.close()


def test_set_map_seeds_restarts_the_cycle_and_checks_its_input():
    env = ForestTrailEnv(map="A", map_seeds=[7, 8, 9], seed_mode="cycle")
    assert [env._next_map()[1] for _ in range(4)] == [7, 8, 9, 7]
    env.set_map_seeds([5, 6], "cycle")
    assert [env._next_map()[1] for _ in range(3)] == [5, 6, 5]
    with pytest.raises(ValueError, match="map_seeds"):
        env.set_map_seeds([-1], "cycle")
    with pytest.raises(ValueError, match="seed_mode"):
        env.set_map_seeds([1], "shuffle")
    env.close()


def test_nan_depth_pixels_are_left_unlit_not_blackened():
    """TinyRenderer sometimes returns NaN depth for some pixels of a surface; the lighting layer must not turn them
    into NaN (black after the uint8 cast) but leave them as the sky: only the exposure gain."""
    import warnings

    env = ForestTrailEnv(map="C", map_seeds=200000, seed_mode="cycle")
    env.set_seed(0)
    env.reset()
    sim, cam = env.sim, env.sim.camera_sensor
    ground, rot, _, _ = sim.base_state()
    eye, target, up = cam.camera.view_target_up(ground, rot)
    h, w = cam.camera.height_px, cam.camera.width_px
    view = pybullet.computeViewMatrix(eye.tolist(), target.tolist(), up.tolist())
    _, _, _, depth, seg = pybullet.getCameraImage(w, h, view, cam._proj, renderer=pybullet.ER_TINY_RENDERER,
                                                  physicsClientId=sim.client)
    depth, seg = np.array(depth, dtype=np.float64).reshape(h, w), np.asarray(seg).reshape(h, w)
    mask = np.isin(seg, sim.scene.trail_ids)
    assert mask[90:].mean() > 0.3  # the trail ahead is in view, so the lighting's trail layers run
    depth[90:, 40:80] = np.nan  # a patch of trail near the robot
    rgb = np.full((h, w, 3), 120, np.uint8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # "invalid value encountered in cast" was the symptom
        out = cam._light_frame(sim.scene, rgb, mask, depth, seg, eye, rot, ground)
    lighting = sim.scene.lighting
    gain_min = lighting.exposure * (1.0 - lighting._exp_amp)
    assert out[90:, 40:80].min() >= min(255, int(120 * gain_min)) - 1  # gain only, never black
    env.close()


def cycle_episode(seeds: list[int], world: int, env_seed: int = 3, steps: int = 15, visit: int = 0) -> np.ndarray:
    """Odometry and yaw-rate readings of ``world``'s episode in a cycle over ``seeds`` (route-following actions)."""
    env = ForestTrailEnv(map="C", map_seeds=seeds, seed_mode="cycle", camera_period=1000)
    env.set_seed(env_seed)
    seen = 0
    while True:
        td = env.reset()
        readings = []
        for _ in range(steps):
            td["action"] = torch.as_tensor(env.route_follow_action())
            td = env.step(td)["next"]
            readings.append(np.concatenate([td["odom"].numpy(), td["goal_rel"].numpy()]))
        if env.world.seed == world:
            if seen == visit:
                env.close()
                return np.array(readings)
            seen += 1


def test_a_cycle_episode_is_the_same_alone_and_anywhere_in_a_list():
    alone = cycle_episode([200018], 200018)
    assert np.array_equal(alone, cycle_episode([200005, 200018], 200018))  # second in a list: the same noise
    assert not np.array_equal(alone, cycle_episode([200018], 200018, env_seed=4))  # another env seed
    assert not np.array_equal(alone, cycle_episode([200018], 200018, visit=1))  # the cycle's next round
    assert np.abs(alone - cycle_episode([200018], 200018, visit=1)).max() > 1e-3


def camera_frames(seeds: list[int], steps: int = 40) -> np.ndarray:
    """Camera frames of the last world of ``seeds`` in a cycle over them (fixed steering, lighting on)."""
    env = ForestTrailEnv(map="C", map_seeds=seeds, seed_mode="cycle")
    env.set_seed(0)
    for _ in seeds:
        td = env.reset()
    frames = [td["pixels"].numpy()]
    for i in range(steps):
        td["action"] = torch.tensor([0.5, 0.1 * np.sin(i / 5)])
        td = env.step(td)["next"]
        frames.append(td["pixels"].numpy())
    env.close()
    return np.stack(frames)


def test_a_world_renders_the_same_pixels_alone_and_after_another():
    """Bodies are pooled across worlds, so their ids (TinyRenderer's draw order on a depth tie) depend on the
    worlds built before. World 200014's route and branch pieces once tied at 3-4 m and 32 pixels in 17 of these
    41 frames came out differently after world 200013: enough to change a Mask R-CNN drive."""
    alone = camera_frames([200014])
    assert np.array_equal(alone, camera_frames([200013, 200014]))
    assert alone.std() > 10.0  # real frames, not blank ones


def test_stuck_means_not_moving_not_driving_away_from_the_goal():
    """Pushing against a trunk ends the episode as stuck after stuck_time_s; driving backwards (no route progress,
    as in a Map C dead end and back) does not."""
    env = empty_env(stuck_time_s=3.0, off_trail_limit_m=5.0)
    td = env.reset()
    for _ in range(60):  # 6 s backwards at 0.3 m/s: 1.8 m away from the goal, never stuck
        td["action"] = torch.tensor([-0.3, 0.0])
        td = env.step(td)["next"]
        assert td["privileged", "status"].item() == 0
    td = env.reset()
    ground, rot, _, _ = env.sim.base_state()
    env.sim.add_test_obstacle(ground[:2] + rot[:2, 0] * 0.6, radius=0.25, height=2.0)
    statuses = []
    for _ in range(60):  # into the trunk and pushing: at most 0.3 m moved, so stuck after 3 s of that
        td["action"] = torch.tensor([0.6, 0.0])
        td = env.step(td)["next"]
        statuses.append(int(td["privileged", "status"].item()))
        if td["done"].item():
            break
    assert statuses[-1] == 2, statuses
    assert 30 <= len(statuses) <= 33, len(statuses)  # it touches the trunk within 0.1 m: 3 s after the start
    env.close()


def test_several_maps_draw_a_family_per_episode_and_cycle_every_family_per_seed():
    env = ForestTrailEnv(map="ABC", map_seeds=[11, 12], seed_mode="cycle", camera_period=1000)
    seen = []
    for _ in range(4):
        td = env.reset()
        seen.append((int(td["privileged", "map_index"]), int(td["privileged", "map_seed"]), env.world.spec.name))
    assert seen == [(0, 11, "A"), (1, 11, "B"), (2, 11, "C"), (0, 12, "A")]
    # random mode: every family turns up, each episode's world is built from its own family's spec
    env.set_map_seeds(None)
    env.set_seed(5)
    names = []
    for _ in range(12):
        td = env.reset()
        assert env.world.spec is env.map_specs[int(td["privileged", "map_index"])]
        names.append(env.world.spec.name)
    assert set(names) == {"A", "B", "C"}
    env.close()
    # one map draws nothing extra: the same seed gives the same worlds as before several maps existed
    single = ForestTrailEnv(map="B", camera_period=1000)
    single.set_seed(5)
    td = single.reset()
    assert int(td["privileged", "map_index"]) == 0
    assert int(td["privileged", "map_seed"]) == int(np.random.default_rng(5).integers(10_000))  # the first draw
    single.close()
    with pytest.raises(ValueError, match="map"):
        ForestTrailEnv(map="AD")
    with pytest.raises(ValueError, match="map"):
        ForestTrailEnv(map=[])


def test_map_weights_set_how_often_each_map_family_is_drawn():
    from tr_forest.envs.forest_env import _map_weights

    def draws(weights, n=600, seed=3):
        env = ForestTrailEnv.__new__(ForestTrailEnv)  # only the draw: no simulator
        env.map_specs = [None, None, None]
        env.map_weights = _map_weights(weights, 3)
        env.map_seeds, env.seed_mode = None, "random"
        env._rng = np.random.default_rng(seed)
        return np.array([env._next_map()[0] for _ in range(n)])

    assert set(draws([0, 1, 0])) == {1}
    counts = np.bincount(draws([1, 3, 0]), minlength=3) / 600
    assert counts[2] == 0 and abs(counts[1] - 0.75) < 0.06
    # None keeps the uniform draw exactly as before (rng.integers), so existing runs are unchanged
    rng = np.random.default_rng(3)
    expected = []
    for _ in range(600):
        expected.append(int(rng.integers(3)))
        rng.integers(10000)
    assert draws(None).tolist() == expected
    for bad in ([1, 1], [1, -1, 1], [0, 0, 0], [1, float("nan"), 1], "ABC", [True, 1, 1]):
        with pytest.raises(ValueError, match="map_weights must be None or 3 finite weights"):
            ForestTrailEnv(map="ABC", map_weights=bad)
