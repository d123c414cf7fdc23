"""A TurtleBot-like robot on the floor: unicycle kinematics with Kobuki's limits, wheel
odometry with drift, collisions against the floor map, and a controller that follows a path.

State ``(x, z, heading)``: floor position (m) and the heading of :func:`geoloss.geometry.yaw`
(0 along +z, +π/2 along +x), so a robot at heading h moves along ``(sin h, cos h)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geoloss.navigation.floormap import FloorMap

__all__ = ["KOBUKI", "ODOMETRY_NOISE", "Limits", "OdometryNoise", "PathFollower", "Robot", "wrap"]


def wrap(angle: np.ndarray | float) -> np.ndarray | float:
    """An angle (rad) in ``(−π, π]``."""
    out = -((-np.asarray(angle, dtype=float) + np.pi) % (2 * np.pi) - np.pi)
    return float(out) if np.ndim(out) == 0 else out


@dataclass(frozen=True)
class Limits:
    """Speed limits: ``v_max`` (m/s), ``w_max`` (rad/s), and the robot's ``radius`` (m)."""

    v_max: float = 0.7
    w_max: float = math.pi
    radius: float = 0.177


#: the Kobuki base of the TurtleBot 2: 0.7 m/s, 180 °/s, 354 mm across
KOBUKI = Limits()


@dataclass(frozen=True)
class OdometryNoise:
    """The odometry motion model's noise (Thrun et al., *Probabilistic Robotics* 5.4): each
    step's rotation picks up a standard deviation of ``alpha1``·|rotation| + ``alpha2``·
    translation, its translation ``alpha3``·translation + ``alpha4``·|rotation| (units of
    rad per rad, rad per m, m per m, m per rad)."""

    alpha1: float = 0.05
    alpha2: float = 0.05
    alpha3: float = 0.05
    alpha4: float = 0.02


#: the default wheel-odometry noise (a Kobuki on a hard floor: a few per cent)
ODOMETRY_NOISE = OdometryNoise()


class Robot:
    """The simulated robot: the true state, the odometry's estimate of it, collisions.

    :meth:`step` applies a command ``(v, w)`` clipped to the limits for ``dt`` seconds (exact
    unicycle arcs); a step that would enter an occupied, unknown or off-map cell stops short
    (the robot stays where it was and ``collisions`` counts it). The odometry integrates the
    same motion with the noise of :class:`OdometryNoise` drawn from ``seed``.
    """

    def __init__(self, floor: FloorMap | None, pose: tuple[float, float, float],
                 limits: Limits = KOBUKI, noise: OdometryNoise = OdometryNoise(), seed: int = 0):
        self.floor, self.limits, self.noise = floor, limits, noise
        self.pose = np.array(pose, dtype=float)
        self.odometry = self.pose.copy()
        self.collisions = 0
        self.travelled = 0.0
        self.rng = np.random.default_rng(seed)

    @staticmethod
    def move(pose: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
        """The unicycle's pose after ``dt`` s at ``(v, w)``: an arc (a line when ``w = 0``)."""
        x, z, h = pose
        if abs(w) < 1e-9:
            return np.array([x + v * dt * math.sin(h), z + v * dt * math.cos(h), h])
        h2 = h + w * dt
        r = v / w
        return np.array([x + r * (math.cos(h) - math.cos(h2)), z - r * (math.sin(h) - math.sin(h2)),
                         float(wrap(h2))])

    def step(self, v: float, w: float, dt: float) -> np.ndarray:
        """Drive for ``dt`` s; returns the true pose."""
        v = float(np.clip(v, -self.limits.v_max, self.limits.v_max))
        w = float(np.clip(w, -self.limits.w_max, self.limits.w_max))
        new = self.move(self.pose, v, w, dt)
        if self.floor is not None and not self.floor.is_free(new[:2]):
            self.collisions += 1
            new = self.pose.copy()
            new[2] = float(wrap(self.pose[2] + w * dt))  # it can still turn on the spot
        rot1, trans, rot2 = _decompose(self.pose, new)
        self.travelled += trans
        self.pose = new
        self.odometry = _compose(self.odometry, *noisy_motion(self.rng, self.noise, rot1, trans, rot2))
        return self.pose.copy()


def noisy_motion(rng: np.random.Generator, noise: OdometryNoise, rot1: float, trans: float,
                 rot2: float) -> tuple[float, float, float]:
    """What wheel odometry reports for a true rotate–translate–rotate step: each part perturbed
    with the noise of :class:`OdometryNoise` (a backward step's |translation| sets its spread)."""
    rot1 += rng.normal(0, noise.alpha1 * abs(rot1) + noise.alpha2 * abs(trans))
    trans += rng.normal(0, noise.alpha3 * abs(trans) + noise.alpha4 * (abs(rot1) + abs(rot2)))
    rot2 += rng.normal(0, noise.alpha1 * abs(rot2) + noise.alpha2 * abs(trans))
    return rot1, trans, rot2


def _decompose(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """A motion as rotate – translate – rotate (the odometry motion model's parameters)."""
    dx, dz = b[0] - a[0], b[1] - a[1]
    trans = math.hypot(dx, dz)
    rot1 = float(wrap(math.atan2(dx, dz) - a[2])) if trans > 1e-9 else 0.0
    if abs(rot1) > math.pi / 2:  # driving backwards: the translation is negative
        rot1, trans = float(wrap(rot1 + math.pi)), -trans
    rot2 = float(wrap(b[2] - a[2] - rot1))
    return rot1, trans, rot2


def _compose(pose: np.ndarray, rot1: float, trans: float, rot2: float) -> np.ndarray:
    h = pose[2] + rot1
    return np.array([pose[0] + trans * math.sin(h), pose[1] + trans * math.cos(h),
                     float(wrap(h + rot2))])


@dataclass
class PathFollower:
    """Pure pursuit along a path of floor points: steer towards the point ``lookahead`` (m)
    ahead on the path, turn on the spot when it lies more than ``turn_in_place`` (rad) off
    the heading, slow down within ``slow_radius`` (m) of the goal. The path is resampled every
    ``spacing`` (m) and followed forwards only (the nearest point is searched ahead of the last)."""

    path: np.ndarray
    lookahead: float = 0.3
    turn_in_place: float = math.radians(45)
    slow_radius: float = 0.4
    limits: Limits = KOBUKI
    spacing: float = 0.02

    def __post_init__(self) -> None:
        path = np.asarray(self.path, dtype=float).reshape(-1, 2)
        points = [path[0]]
        for a, b in zip(path[:-1], path[1:], strict=True):
            n = max(int(math.ceil(np.linalg.norm(b - a) / self.spacing)), 1)
            points.extend(a + (b - a) * k / n for k in range(1, n + 1))
        self._dense = np.array(points)
        self._index = 0

    @property
    def goal(self) -> np.ndarray:
        return self._dense[-1]

    def distance_ahead(self, point: np.ndarray) -> float:
        """Distance (m) from a floor point to the part of the path not yet passed."""
        return float(np.linalg.norm(self._dense[self._index:] - np.asarray(point)[:2], axis=1).min())

    def command(self, pose: np.ndarray) -> tuple[float, float]:
        """``(v, w)`` for a robot that believes it is at ``pose``."""
        rest = self._dense[self._index:]
        d = np.linalg.norm(rest - pose[:2], axis=1)
        window = max(int(2 * self.lookahead / self.spacing), 1)
        self._index += int(np.argmin(d[:window]))
        d = d[self._index - (len(self._dense) - len(rest)):]
        ahead = np.nonzero(d >= self.lookahead)[0]
        target = self._dense[self._index + ahead[0]] if len(ahead) else self.goal
        off = float(wrap(math.atan2(target[0] - pose[0], target[1] - pose[1]) - pose[2]))
        to_goal = float(np.linalg.norm(self.goal - pose[:2]))
        w = float(np.clip(2.0 * off, -self.limits.w_max, self.limits.w_max))
        if abs(off) > self.turn_in_place:
            return 0.0, w
        return self.limits.v_max * min(1.0, to_goal / self.slow_radius) * math.cos(off), w
