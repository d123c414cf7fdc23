"""geoloss.navigation: the floor map, the planners against networkx, the robot's kinematics."""

import math

import networkx as nx
import numpy as np
import pytest

from geoloss.errors import DataError
from geoloss.navigation import (
    FREE,
    KOBUKI,
    OCCUPIED,
    UNKNOWN,
    FloorMap,
    NoPath,
    OdometryNoise,
    PathFollower,
    Robot,
    path_length,
    plan,
    read_map_server,
    smooth,
    wrap,
)


def room(shape=(40, 60), resolution=0.05, wall_col=30, gap=(25, 35)):
    """A walled room split by an inner wall with a door between rows ``gap``."""
    cells = np.full(shape, FREE, np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = OCCUPIED
    cells[:, wall_col] = OCCUPIED
    cells[gap[0]:gap[1], wall_col] = FREE
    return FloorMap(cells, resolution, (-1.0, 2.0))


def test_cells_and_world_points_round_trip():
    floor = room()
    rc = np.array([[3, 4], [39, 59]])
    assert (floor.to_cell(floor.to_world(rc)) == rc).all()
    assert floor.is_free(floor.to_world([5, 5])) and not floor.is_free(floor.to_world([0, 5]))
    assert not floor.is_free([100.0, 100.0])  # off the map


def test_map_server_round_trip(tmp_path):
    floor = room()
    cells = floor.cells.copy()
    cells[10:12, 10:12] = UNKNOWN
    floor = FloorMap(cells, 0.05, (-1.0, 2.0))
    written = floor.write_map_server(tmp_path / "lab.yaml")
    assert written.with_suffix(".pgm").read_bytes()[:2] == b"P5"
    back = read_map_server(written)
    assert (back.cells == floor.cells).all()
    assert back.resolution == pytest.approx(0.05) and back.origin == pytest.approx((-1.0, 2.0))


def test_a_bad_map_yaml_is_named(tmp_path):
    bad = tmp_path / "map.yaml"
    bad.write_text("image: missing.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(DataError, match="missing.pgm"):
        read_map_server(bad)
    bad.write_text("image: missing.pgm\n")
    with pytest.raises(DataError, match="lacks resolution, origin") as err:
        read_map_server(bad)
    assert str(bad) in str(err.value)


def test_a_map_from_points_marks_walls_free_floor_and_unknown():
    rng = np.random.default_rng(0)
    wall = np.c_[rng.uniform(0, 2, 400), rng.uniform(0.2, 1.0, 400), np.full(400, 1.0)]  # z = 1
    ceiling = np.c_[rng.uniform(0, 2, 100), np.full(100, 2.5), rng.uniform(0, 1, 100)]  # above the band
    cameras = np.c_[np.linspace(0.2, 1.8, 50), np.full(50, 1.2), np.full(50, 0.5)]
    floor = FloorMap.from_points(np.r_[wall, ceiling], free=cameras, resolution=0.05, free_radius=0.2)
    assert not floor.is_free([1.0, 1.0]) and floor.cells[tuple(floor.to_cell([1.0, 1.0]))] == OCCUPIED
    assert floor.is_free([1.0, 0.5]) and floor.is_free([1.0, 0.65])  # within free_radius of the cameras
    assert floor.cells[tuple(floor.to_cell([1.0, 0.1]))] == UNKNOWN  # seen by nothing
    inflated = floor.inflate(0.15)  # (1, 0.65): its cell's centre is 2 cells from unknown ones
    assert not inflated.is_free([1.0, 0.65]) and inflated.is_free([1.0, 0.5])


@pytest.mark.parametrize("seed", range(4))
def test_both_planners_find_the_shortest_path_networkx_finds(seed):
    rng = np.random.default_rng(seed)
    cells = np.where(rng.random((14, 18)) < 0.25, OCCUPIED, FREE).astype(np.uint8)
    cells[0, 0] = cells[-1, -1] = FREE
    floor = FloorMap(cells, 1.0, (0.0, 0.0))
    graph = nx.Graph()
    for r, c in zip(*np.nonzero(cells == FREE), strict=True):
        for dr, dc in ((0, 1), (1, 0), (1, 1), (1, -1)):
            n = (r + dr, c + dc)
            if 0 <= n[0] < 14 and 0 <= n[1] < 18 and cells[n] == FREE:
                graph.add_edge((r, c), n, weight=math.hypot(dr, dc))
    start, goal = floor.to_world([0, 0]), floor.to_world([13, 17])
    try:
        best = nx.shortest_path_length(graph, (0, 0), (13, 17), weight="weight")
    except nx.NetworkXNoPath:
        for method in ("dijkstra", "astar"):
            with pytest.raises(NoPath):
                plan(floor, start, goal, method)
        return
    for method in ("dijkstra", "astar"):
        path = plan(floor, start, goal, method)
        assert path[0] == pytest.approx(start) and path[-1] == pytest.approx(goal)
        assert floor.is_free(path).all()
        assert path_length(path) == pytest.approx(best, rel=1e-9), method


def test_a_path_goes_through_the_door_and_smoothing_keeps_it_free():
    floor = room()
    start, goal = floor.to_world([5, 5]), floor.to_world([5, 55])
    path = plan(floor, start, goal)
    door = floor.to_cell(path)
    assert ((door[:, 1] == 30) & (door[:, 0] >= 25) & (door[:, 0] < 35)).any()
    short = smooth(floor, path)
    assert len(short) < len(path) and path_length(short) <= path_length(path) + 1e-9
    samples = np.concatenate([a + np.linspace(0, 1, 50)[:, None] * (b - a) for a, b in zip(short[:-1], short[1:], strict=True)])
    assert floor.is_free(samples).all()
    away = plan(floor, start, goal, clearance_weight=0.2)
    assert floor.clearance()[tuple(floor.to_cell(away).T)].min() >= floor.clearance()[tuple(floor.to_cell(path).T)].min()
    with pytest.raises(NoPath, match="not on a free cell"):
        plan(floor, floor.to_world([0, 0]), goal)


def test_the_unicycle_respects_kobukis_limits_and_walls():
    robot = Robot(None, (0.0, 0.0, 0.0), noise=OdometryNoise(0, 0, 0, 0))
    robot.step(5.0, 0.0, 1.0)  # asks for 5 m/s: gets 0.7
    assert robot.pose == pytest.approx([0.0, KOBUKI.v_max, 0.0])
    robot.step(0.0, 10.0, 0.25)  # asks for 10 rad/s: gets π
    assert robot.pose[2] == pytest.approx(math.pi / 4)
    circle = Robot(None, (0.0, 0.0, 0.0), noise=OdometryNoise(0, 0, 0, 0))
    for _ in range(100):  # a full circle of radius v/w = 0.5 m returns to the start
        circle.step(0.5 * math.pi / 2, math.pi / 2, 0.04)
    assert circle.pose == pytest.approx([0.0, 0.0, 0.0], abs=1e-9)
    assert circle.odometry == pytest.approx(circle.pose, abs=1e-9)  # noise-free odometry is exact
    floor = room()
    walled = Robot(floor, tuple(floor.to_world([5, 25])) + (math.pi / 2,))
    for _ in range(50):
        walled.step(0.7, 0.0, 0.1)
    assert walled.collisions > 0 and floor.is_free(walled.pose[:2])


def test_odometry_drifts_with_the_noise_and_is_seeded():
    def drive(seed):
        robot = Robot(None, (0.0, 0.0, 0.0), seed=seed)
        for _ in range(200):
            robot.step(0.5, 0.2, 0.05)
        return robot

    a, b, c = drive(0), drive(0), drive(1)
    assert a.odometry == pytest.approx(b.odometry) and not np.allclose(a.odometry, c.odometry)
    assert np.linalg.norm(a.odometry[:2] - a.pose[:2]) > 1e-3
    assert a.travelled == pytest.approx(0.5 * 200 * 0.05, rel=1e-5)  # chords of the arcs


def test_pure_pursuit_drives_the_robot_to_the_goal_through_the_door():
    floor = room()
    start, goal = floor.to_world([5, 5]), floor.to_world([5, 55])
    # planned on the map inflated by 0.1 m: pure pursuit cuts corners by less than that
    inflated = floor.inflate(0.1)
    path = smooth(inflated, plan(inflated, start, goal, clearance_weight=0.05))
    robot = Robot(floor, (*start, 0.0), noise=OdometryNoise(0, 0, 0, 0))
    follower = PathFollower(path)
    for _ in range(600):
        robot.step(*follower.command(robot.pose), 0.1)
        if np.linalg.norm(robot.pose[:2] - goal) < 0.1:
            break
    assert np.linalg.norm(robot.pose[:2] - goal) < 0.1
    assert robot.collisions == 0


def test_wrap():
    assert wrap(3 * math.pi) == pytest.approx(math.pi)
    assert wrap(-math.pi) == pytest.approx(math.pi)
    assert np.allclose(wrap(np.array([0.1, 2 * math.pi + 0.1])), [0.1, 0.1])


def test_the_odometry_of_a_backward_step_is_noisy_not_an_error():
    import numpy as np

    from geoloss.navigation.robot import OdometryNoise, Robot

    robot = Robot(None, (0.0, 0.0, 0.0), noise=OdometryNoise(), seed=0)
    for _ in range(10):
        robot.step(-0.3, 0.0, 0.1)  # reversing: the translation is negative
    assert robot.pose[1] == pytest.approx(-0.3)
    assert 0 < np.linalg.norm(robot.odometry[:2] - robot.pose[:2]) < 0.1
