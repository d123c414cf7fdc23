"""The simulated TurtleBot's pieces: path statistics (hand-computed), the floor map of a scene,
the depth scan, the localisers and closed-loop navigation."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from geoloss.experiments.navigation import PLAN_MARGIN
from geoloss.navigation import FREE, KOBUKI, OCCUPIED, FloorMap, OdometryNoise, pathstats
from geoloss.navigation.localisers import GroundTruth, NetworkEKF, Odometry
from geoloss.navigation.navigate import episodes_table, navigate, random_tasks
from geoloss.navigation.simulate import drive_from_poses, scan_from_depth


def test_aggstd_and_std_by_hand():
    # a 3-4-5 triangle's corners about their centroid, checked against the formulas by hand
    xz = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]])
    c = np.array([1.0, 4 / 3])
    d = np.linalg.norm(xz - c, axis=1)
    assert pathstats.aggstd(xz) == pytest.approx(d.sum() / 2)
    assert pathstats.xz_std(xz) == pytest.approx(math.sqrt((d ** 2).sum() / 2))
    assert pathstats.aggstd(np.ones((5, 2))) == 0.0


def test_line_residuals_by_hand():
    # points on z = x with ±0.1 m orthogonal offsets: SSR = 4 × 0.01
    t = np.array([0.0, 1.0, 2.0, 3.0])
    n = np.array([1.0, -1.0]) / math.sqrt(2)
    xz = np.column_stack([t, t]) + np.array([1, -1, -1, 1])[:, None] * 0.1 * n
    stats = pathstats.line_stats(xz, np.full(4, 10.0))
    assert stats["residuals_squared"] == pytest.approx(0.04)
    assert stats["per_sample"] == pytest.approx(0.01)
    assert stats["line_heading_deg"] == pytest.approx(45.0)
    # a line along z fits as well as one along x (orthogonal residuals)
    assert pathstats.line_stats(np.column_stack([np.zeros(5), np.arange(5.0)]), np.zeros(5))["residuals_squared"] < 1e-20


def test_yaw_statistics():
    # a perfect spin: every bin holds N/36; the circular mean of 350° and 10° is 0°, not 180°
    yaw = (np.arange(360) + 0.5) % 360
    stats = pathstats.yaw_bin_stats(yaw)
    assert stats["per_bin_mean"] == 10 and stats["per_bin_std"] == 0 and stats["empty_bins"] == 0
    mean, std = pathstats.circular_mean_std_deg(np.array([350.0, 10.0]))
    assert min(mean, 360 - mean) < 1e-9 and std == pytest.approx(math.sqrt(200))
    # one crowded bin is an outlier: filtering drops it
    crowded = np.concatenate([yaw, np.full(200, 5.0)])
    s = pathstats.yaw_bin_stats(crowded)
    assert s["per_bin_std"] > 30 and s["filtered_std"] == 0 and s["filtered_mean"] == 10


def _box_map(size=(3.0, 4.0), res=0.05) -> FloorMap:
    h, w = int(size[1] / res), int(size[0] / res)
    cells = np.full((h, w), FREE, np.uint8)
    cells[[0, -1], :] = OCCUPIED
    cells[:, [0, -1]] = OCCUPIED
    cells[30:40, 10:20] = OCCUPIED  # a box
    return FloorMap(cells, res, (0.0, 0.0))


def test_floor_map_of_the_lab_walls_and_floor():
    from geoloss.navigation.simulate import floor_map_from_scene
    from geoloss.scenes import build_scene

    scene = build_scene("uwa_lab_rich")
    floor = floor_map_from_scene(scene)
    # the lab is 3.3 × 4.6 m: its middle is free, its walls occupied, outside unknown
    assert floor.is_free(np.array([[1.65, 2.3]])).all()
    for wall in ([1.65, 0.0], [0.0, 2.3], [3.3, 2.3], [1.65, 4.6]):
        rc = floor.to_cell(np.array(wall))
        assert floor.cells[rc[0], rc[1]] == OCCUPIED, wall
    rc = floor.to_cell(np.array([-0.15, 2.3]))
    assert floor.cells[rc[0], rc[1]] != FREE
    # the furniture footprints the scene declares are not free
    for x0, z0, x1, z1 in scene.obstacles:
        assert not floor.is_free(np.array([[(x0 + x1) / 2, (z0 + z1) / 2]])).any()


def test_scan_from_depth_geometry():
    from geoloss.scenes.cameras import get_camera

    cam = get_camera("kinect_turtlebot").scaled(0.25)
    # a wall 2 m ahead, parallel to the image plane: depth 2 everywhere, range 2 / cos(angle)
    ranges, angles = scan_from_depth(np.full((cam.height, cam.width), 2.0, np.float32), cam)
    assert np.allclose(ranges, 2.0 / np.cos(angles))
    # the leftmost column is a positive angle (left = counter-clockwise = increasing heading)
    assert angles[0] > 0 > angles[-1]
    assert abs(angles[0]) == pytest.approx(math.radians(cam.hfov_deg) / 2, rel=0.02)
    ranges, _ = scan_from_depth(np.zeros((cam.height, cam.width), np.float32), cam)
    assert np.isinf(ranges).all()


def test_navigation_with_perfect_and_dead_reckoning_localisers():
    floor = _box_map()
    robot_map, plan_map = floor.inflate(KOBUKI.radius), floor.inflate(KOBUKI.radius + PLAN_MARGIN)

    class Blind:  # the camera is not needed by these localisers
        def view(self, pose, previous=None):
            return None

    tasks = random_tasks(plan_map, 3, min_distance=1.5, seed=1)
    episodes = [navigate(loc, Blind(), robot_map, plan_map, s, g, seed=k)
                for loc in (GroundTruth(), Odometry()) for k, (s, g) in enumerate(tasks)]
    table = episodes_table(episodes)
    assert table.loc["ground truth", "success_rate"] == 1.0
    assert table.loc["ground truth", "collisions"] == 0
    # the driven path is at most 15 % longer than the shortest (smoothing, the follower's arcs)
    assert table.loc["ground truth", "spl"] > 0.85
    for e in episodes:
        assert e.final_error_m <= 0.3 or e.localiser == "odometry"
        assert robot_map.is_free(e.truth[:, :2]).all()


class _FakePredictor:
    """A network that returns the truth plus noise and, every 5th call, a far outlier."""

    def __init__(self, robot, sigma, seed=0):
        self.robot, self.sigma, self.rng, self.k = robot, sigma, np.random.default_rng(seed), 0

    def floor_poses(self, frames):
        self.k += 1
        pose = self.robot.pose.copy()
        if self.k % 5 == 0:
            return (pose + np.array([3.0, -2.0, 2.0]))[None]
        return (pose + self.rng.normal(0, self.sigma, 3))[None]


def test_ekf_gates_the_networks_outliers():
    from geoloss.navigation.robot import Robot

    robot = Robot(None, (0.0, 0.0, 0.0), seed=0)
    ekf = NetworkEKF(_FakePredictor(robot, 0.1), sigma_p=0.1, sigma_h=0.1)
    ekf.reset(robot.pose)
    errors = []
    for step in range(200):
        robot.step(0.3, 0.4 * math.sin(step / 20), 0.1)
        est = ekf.update(robot.odometry.copy(), type("F", (), {"rgb": None})(), robot.pose)
        errors.append(math.dist(est[:2], robot.pose[:2]))
    # every outlier (1 in 5) is rejected and the fused error stays below the network's σ·√2
    assert ekf.rejected >= 35 and ekf.accepted >= 150
    assert np.median(errors[20:]) < 0.1


def test_drive_odometry_drifts_but_tracks():
    t = np.arange(101) * 0.1
    truth = np.column_stack([0.05 * np.arange(101), np.zeros(101), np.full(101, math.pi / 2)])
    noiseless = drive_from_poses(truth, t, noise=OdometryNoise(0, 0, 0, 0))
    assert np.allclose(noiseless.odometry, truth, atol=1e-9)
    noisy = drive_from_poses(truth, t, seed=3)
    end = np.linalg.norm(noisy.odometry[-1, :2] - truth[-1, :2])
    assert 0 < end < 0.5  # 5 m driven, a few per cent of drift
    assert np.array_equal(noisy.odometry, drive_from_poses(truth, t, seed=3).odometry)


def test_path_tables_put_the_thesis_beside_ours():
    from geoloss.experiments import navigation as nav

    rng = np.random.default_rng(0)
    n = 72
    spin = pd.DataFrame({"t": np.arange(n) / 30, "x_hat": 1 + rng.normal(0, 0.05, n), "z_hat": 2 + rng.normal(0, 0.05, n),
                         "yaw_hat_deg": np.arange(n) * 5.0, "x": np.ones(n), "z": np.full(n, 2.0),
                         "yaw_deg": np.arange(n) * 5.0})
    spin["position_error_m"] = np.hypot(spin.x_hat - spin.x, spin.z_hat - spin.z)
    spin["yaw_error_deg"] = 0.0
    tabs = nav.path_tables({"a": spin}, mean_pose=(1.5, 1.5, 90.0))
    t = tabs["spin"]
    assert set(t.index.get_level_values("source")) == {"ours", "mean pose", "thesis"}
    assert t.loc[("a", "thesis"), "samples"] == 277
    assert t.loc[("a", "ours"), "per_bin_std"] == 0  # 72 samples, 2 per bin
    assert t.loc[("a", "mean pose"), "sigma_xz_aggstd"] == 0  # a constant is "perfect"
    assert t.loc[("a", "ours"), "uniform_p"] > 0.99
    assert "σ_xz" in nav.spin_verdict(t) and "mean training pose" in nav.spin_verdict(t)


def test_uniform_scan_resamples_columns_to_even_angles():
    from geoloss.experiments.navigation import uniform_scan

    x = np.linspace(-0.6, 0.6, 101)  # columns evenly spaced in tan(angle)
    angles = -np.arctan(x)
    ranges = 1.0 + np.abs(angles)  # a range that tells each beam's angle
    r, angle_min, inc = uniform_scan(ranges, angles)
    grid = angle_min + inc * np.arange(len(r))
    assert angle_min == pytest.approx(angles.min()) and grid[-1] == pytest.approx(angles.max())
    # each beam holds its nearest column's range: within half a column's angle of its own
    assert np.abs(r - (1.0 + np.abs(grid))).max() <= np.abs(np.diff(angles)).max() / 2 + 1e-6


def test_kidnapped_drive_hides_the_carrying_from_the_odometry():
    from geoloss.experiments.navigation import kidnapped
    from geoloss.scenes import trajectories

    first = trajectories.turtlebot_line((0.0, 0.0), (0.0, 2.0), 40)
    second = trajectories.turtlebot_line((3.0, 0.0), (3.0, 1.0), 20)
    drive = kidnapped(first, second)
    assert len(drive) == 60 and np.all(np.diff(drive.t) > 0)
    step = np.linalg.norm(np.diff(drive.odometry[:, :2], axis=0), axis=1)
    assert step.max() < 0.1  # the odometry never jumps ...
    assert np.linalg.norm(drive.truth[40, :2] - drive.truth[39, :2]) > 3  # ... the truth does


def test_hallway_centre_of_a_corridor():
    from geoloss.experiments.navigation import hallway_centre

    cells = np.full((60, 200), OCCUPIED, np.uint8)
    cells[20:40, :] = FREE  # a corridor from z = 1.0 to 2.0 m at 5 cm cells
    cells[5:10, 50:60] = FREE  # a closet that is not the corridor
    floor = FloorMap(cells, 0.05, (0.0, 0.0))
    assert hallway_centre(floor, 1.0, 9.0) == pytest.approx(1.5, abs=0.05)


def test_find_recordings_takes_ros1_bags_and_ros2_folders_and_names_what_is_missing(tmp_path):
    from geoloss.errors import DataError
    from geoloss.experiments.navigation import find_recordings

    (tmp_path / "a.bag").write_bytes(b"")
    (tmp_path / "b").mkdir()
    assert find_recordings(tmp_path, ["a", "b"]) == {"a": tmp_path / "a.bag", "b": tmp_path / "b"}
    with pytest.raises(DataError, match=r"c\.bag") as err:
        find_recordings(tmp_path, ["a", "c"])
    assert str(tmp_path) in str(err.value)


def test_every_localiser_meets_the_same_sensor_noise_on_a_pair():
    """A Kinect frame's sensor noise is drawn from its number: the closed-loop drives of chapters
    3.2 and 3.3 number each pair's frames from the pair's own block (``Kinect.start_at``), so
    the second localiser on a pair sees the frames the first saw — a paired comparison — instead
    of continuing the count (its noise then depended on every drive before it)."""
    from geoloss.experiments import chain
    from geoloss.experiments.navigation import closed_loop
    from geoloss.navigation.simulate import DRIVE_FRAMES, Kinect
    from geoloss.scenes.cameras import get_camera

    class Renderer:  # what the Kinect asks to render: the frame numbers
        def __init__(self):
            self.numbers = []

        def render(self, p, q, index, p_open=None, q_open=None):
            self.numbers.append(index)

    kinect = Kinect.__new__(Kinect)  # the real view / start_at, a stub renderer
    kinect.camera, kinect.height, kinect.renderer, kinect._index = get_camera("kinect_turtlebot"), 0.45, Renderer(), 0
    floor = _box_map()
    maps = {"map": floor, "robot": floor.inflate(KOBUKI.radius), "plan": floor.inflate(KOBUKI.radius + PLAN_MARGIN)}
    pairs = random_tasks(maps["plan"], 2, min_distance=1.5, seed=1)

    def numbers_per_drive(run):
        kinect.renderer.numbers.clear()
        episodes = run()
        seen, out = kinect.renderer.numbers, []
        for e in episodes:  # a drive renders its first frame, then one every camera_every steps
            n = 1 + (len(e.t) - 1) // 2
            out.append(seen[:n])
            seen = seen[n:]
        return out

    a, b = GroundTruth(), GroundTruth()
    b.name = "ground truth, again"
    for run in (lambda: chain.drive({"a": a, "b": b}, kinect, maps, pairs, camera_every=2, progress=False),
                lambda: closed_loop([a, b], kinect, maps, 2, seed=1, progress=False, camera_every=2)[1]):
        drives = numbers_per_drive(run)
        assert [d[0] for d in drives] == [1, DRIVE_FRAMES + 1, 1, DRIVE_FRAMES + 1]
        assert drives[0] == drives[2] and drives[1] == drives[3]  # a's and b's drives: the same frames
