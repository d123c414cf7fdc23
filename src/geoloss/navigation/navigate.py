"""Closed-loop point-to-point navigation, measured as embodied-navigation benchmarks measure it.

The robot plans a path on the floor map from where its localiser believes it is to the goal
(Dijkstra on the map inflated by its radius and a margin, shortened by line of sight), follows
it with pure pursuit on the believed pose, re-plans when the belief leaves the path, and stops
when it believes it is within ``stop_radius`` of the goal. An episode succeeds when the robot
*truly* stops within ``success_radius`` (0.3 m) of the goal; SPL (success weighted by path
length, Anderson et al. 2018, as Habitat reports it) is ``S · ℓ / max(p, ℓ)`` with ℓ the
shortest path's length from the true start and p the length the robot drove.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from geoloss.navigation.floormap import FREE, FloorMap
from geoloss.navigation.localisers import relative_motion
from geoloss.navigation.planning import NoPath, path_length, plan, smooth
from geoloss.navigation.robot import (
    KOBUKI,
    ODOMETRY_NOISE,
    OdometryNoise,
    PathFollower,
    Robot,
    _compose,
    wrap,
)

__all__ = ["Episode", "episodes_table", "heading_error_deg", "navigate", "nearest_free", "random_tasks", "shortest_length"]


@dataclass
class Episode:
    """One drive: the task, the outcome and its trace (``t`` s; ``truth``, ``estimate`` N×3)."""

    localiser: str
    start: np.ndarray
    goal: np.ndarray
    success: bool
    spl: float
    shortest_m: float
    driven_m: float
    final_error_m: float
    time_s: float
    collisions: int
    estimate_error_m: float
    replans: int
    estimate_heading_deg: float = float("nan")
    t: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    truth: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))
    estimate: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))

    def row(self) -> dict:
        return {"localiser": self.localiser, "success": self.success, "spl": self.spl,
                "shortest_m": self.shortest_m, "driven_m": self.driven_m,
                "final_error_m": self.final_error_m, "time_s": self.time_s,
                "collisions": self.collisions, "estimate_error_m": self.estimate_error_m,
                "estimate_heading_deg": self.estimate_heading_deg, "replans": self.replans}


def nearest_free(floor: FloorMap, xz: np.ndarray) -> np.ndarray:
    """The centre of the free cell nearest to a floor point (the point's own cell if free)."""
    from scipy import ndimage

    rc = floor.to_cell(xz)
    if floor.inside(rc) and floor.cells[rc[0], rc[1]] == FREE:
        return floor.to_world(rc)
    _, (rows, cols) = ndimage.distance_transform_edt(floor.cells != FREE, return_indices=True)
    rc = np.clip(rc, 0, np.array(floor.shape) - 1)
    return floor.to_world(np.array([rows[rc[0], rc[1]], cols[rc[0], rc[1]]]))


def shortest_length(floor: FloorMap, start: np.ndarray, goal: np.ndarray) -> float:
    """The geodesic distance (m) on the map: Dijkstra's path shortened by line of sight (an
    8-connected grid path alone is up to 8 % longer than the straight line)."""
    return path_length(smooth(floor, plan(floor, start, goal)))


def random_tasks(floor: FloorMap, n: int, min_distance: float = 1.5, seed: int = 0,
                 max_tries: int = 10000) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` (start pose (x, z, h), goal (x, z)) pairs on free cells, at least ``min_distance``
    (m, geodesic) apart and joined by a free path; seeded."""
    rng = np.random.default_rng(seed)
    free = np.argwhere(floor.cells == FREE)
    tasks: list[tuple[np.ndarray, np.ndarray]] = []
    for _ in range(max_tries):
        if len(tasks) == n:
            break
        a, b = floor.to_world(free[rng.integers(len(free), size=2)])
        try:
            if shortest_length(floor, a, b) < min_distance:
                continue
        except NoPath:
            continue
        tasks.append((np.array([a[0], a[1], rng.uniform(-math.pi, math.pi)]), b))
    if len(tasks) < n:
        raise NoPath(f"found {len(tasks)} of {n} start-goal pairs {min_distance} m apart")
    return tasks


def navigate(localiser, kinect, robot_map: FloorMap, plan_map: FloorMap, start: np.ndarray,
             goal: np.ndarray, *, dt: float = 0.1, camera_every: int = 2, stop_radius: float = 0.15,
             success_radius: float = 0.3, replan_distance: float = 0.5, max_time: float | None = None,
             max_collisions: int = 30, noise: OdometryNoise = ODOMETRY_NOISE, seed: int = 0,
             localise_first: float = 0.0, search_turn: float = 0.4) -> Episode:
    """Drive from ``start`` (true pose) to ``goal`` with ``localiser``. ``robot_map``: the map
    inflated by the robot's radius (the robot is a point on it; leaving the free cells is a
    collision); ``plan_map``: inflated further (a margin the planner keeps). The camera renders
    every ``camera_every`` control steps of ``dt`` s (5 Hz by default); between frames the
    belief moves with the odometry. The episode ends at ``max_time`` (default 20 s plus 3× the
    shortest path at top speed, plus ``localise_first``) or after ``max_collisions`` blocked steps (stuck against a wall:
    a failure, as a benchmark's step limit would make it). ``localise_first`` (s): before
    driving, the robot turns on the spot at ``search_turn`` rad/s until the localiser says it
    is localised (its ``localised`` attribute; one without is always) or that long has passed
    — a camera localiser's first fixes are its least reliable, and a robot that drives on them
    leaves the path before the first good one (the time counts towards the episode's)."""
    start, goal = np.asarray(start, float), np.asarray(goal, float)
    shortest = shortest_length(robot_map, start[:2], goal)
    # the time allowed to localise first is on top of the drive's own
    max_time = max_time if max_time is not None else 20.0 + 3.0 * shortest / KOBUKI.v_max + localise_first
    robot = Robot(robot_map, tuple(start), noise=noise, seed=seed)
    localiser.reset(start)
    frame = kinect.view(robot.pose)
    belief = localiser.update(robot.odometry.copy(), frame, robot.pose.copy())
    last_odometry = robot.odometry.copy()
    follower, replans = None, 0
    t, steps = 0.0, 0
    trace_t, trace_truth, trace_belief = [0.0], [robot.pose.copy()], [belief.copy()]
    # a camera localiser has no belief (NaN) until its first fix: not arrived, and nothing to plan from
    while t < max_time and robot.collisions < max_collisions and not math.dist(belief[:2], goal) <= stop_radius:
        lost = not np.isfinite(belief[:2]).all()
        if t < localise_first and (lost or not getattr(localiser, "localised", True)):
            v, w = 0.0, search_turn  # turn on the spot until the localiser is localised
        elif lost:
            break  # never localised: the robot cannot plan a path and stays where it is
        else:
            if follower is None or follower.distance_ahead(belief) > replan_distance:
                try:
                    path = smooth(plan_map, plan(plan_map, nearest_free(plan_map, belief[:2]),
                                                 nearest_free(plan_map, goal)))
                except NoPath:
                    break
                follower = PathFollower(np.vstack([belief[:2], path[1:]]) if len(path) > 1 else path)
                replans += 1
            v, w = follower.command(belief)
        previous = robot.pose.copy()
        robot.step(v, w, dt)
        t += dt
        steps += 1
        if steps % camera_every == 0:
            frame = kinect.view(robot.pose, previous)
            belief = localiser.update(robot.odometry.copy(), frame, robot.pose.copy())
        else:
            belief = _compose(belief, *relative_motion(last_odometry, robot.odometry))
        last_odometry = robot.odometry.copy()
        trace_t.append(t)
        trace_truth.append(robot.pose.copy())
        trace_belief.append(belief.copy())
    truth, belief_a = np.array(trace_truth), np.array(trace_belief)
    final_error = math.dist(robot.pose[:2], goal)
    success = final_error <= success_radius
    driven = path_length(truth[:, :2])
    return Episode(localiser.name, start, goal, bool(success),
                   float(success) * shortest / max(driven, shortest, 1e-9), shortest, driven,
                   final_error, t, robot.collisions,
                   _mean_finite(np.linalg.norm(truth[:, :2] - belief_a[:, :2], axis=1)),
                   max(replans - 1, 0), estimate_heading_deg=_mean_finite(heading_error_deg(truth, belief_a)),
                   t=np.array(trace_t), truth=truth, estimate=belief_a)


def heading_error_deg(truth: np.ndarray, estimate: np.ndarray) -> np.ndarray:
    """Per step, the believed heading's error |wrap(h − ĥ)| (degrees, 0–180) of N×3 (x, z, h)
    traces; NaN where there is no belief."""
    return np.degrees(np.abs(wrap(np.asarray(truth, float)[:, 2] - np.asarray(estimate, float)[:, 2])))


def _mean_finite(x: np.ndarray) -> float:
    """Mean over the steps with a belief (NaN before a camera localiser's first fix); NaN if none."""
    x = x[np.isfinite(x)]
    return float(x.mean()) if len(x) else float("nan")


def episodes_table(episodes: list[Episode]) -> pd.DataFrame:
    """Per localiser: episodes, success rate, SPL (means), final error (median, m), the error
    while driving — each drive's mean over its steps, the median over the drives — in position
    (m) and heading (degrees), time (mean, s), collisions (sum), replans (mean)."""
    df = pd.DataFrame([e.row() for e in episodes])
    return (df.groupby("localiser", sort=False)
              .agg(episodes=("success", "size"), success_rate=("success", "mean"), spl=("spl", "mean"),
                   final_error_m=("final_error_m", "median"), estimate_error_m=("estimate_error_m", "median"),
                   estimate_heading_deg=("estimate_heading_deg", "median"),
                   time_s=("time_s", "mean"), collisions=("collisions", "sum"), replans=("replans", "mean")))
