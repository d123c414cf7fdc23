"""The simulated TurtleBot's world: a floor map from a scene, drives, the Kinect and its scan.

* :func:`floor_map_from_scene` — the occupancy grid of a suite scene from points sampled on its
  mesh (the reconstruction a LiDAR or dense photogrammetry gives; :meth:`FloorMap.from_points`
  takes an SfM point cloud the same way);
* :func:`drive_from_trajectory` / :func:`drive_from_poses` — a :class:`Drive`: the true floor
  poses at simulated times and the wheel odometry a :class:`~geoloss.navigation.Robot` reports;
* :class:`Kinect` — the robot's camera rendered by the scene renderer at a fixed height (the
  darker, noisier, blurred ``kinect_turtlebot`` sensor, motion blur from the previous pose), and
  :func:`scan_from_depth`, the horizontal slice of its depth image that AMCL uses (as ROS'
  ``depthimage_to_laserscan`` makes it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geoloss.geometry import yaw, yaw_pitch_quat
from geoloss.navigation.floormap import THESIS_PX_PER_M, FloorMap
from geoloss.navigation.robot import (
    ODOMETRY_NOISE,
    OdometryNoise,
    _compose,
    _decompose,
    noisy_motion,
    wrap,
)

__all__ = ["CAMERA_HEIGHT", "Drive", "Kinect", "drive_from_poses", "drive_from_trajectory",
           "floor_map_from_scene", "sample_surface", "scan_from_depth"]

#: the Kinect's optical centre above the floor on a TurtleBot 2 (m): the base, the plates, the mount
CAMERA_HEIGHT = 0.45


def sample_surface(scene, spacing: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Points on the scene's triangles, about one per ``spacing``² m² (area-weighted, at least
    one a triangle), and each point's triangle normal: ``(points N×3, normals N×3)``."""
    rng = np.random.default_rng(seed)
    v = scene.vertices.astype(np.float64)[scene.triangles]
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    counts = np.maximum(1, np.ceil(area / spacing ** 2)).astype(int)
    tri = np.repeat(np.arange(len(v)), counts)
    r1, r2 = rng.random(len(tri)), rng.random(len(tri))
    flip = r1 + r2 > 1  # fold the square onto the triangle: uniform barycentric samples
    r1, r2 = np.where(flip, 1 - r1, r1), np.where(flip, 1 - r2, r2)
    a, b, c = v[tri, 0], v[tri, 1], v[tri, 2]
    points = a + r1[:, None] * (b - a) + r2[:, None] * (c - a)
    return points, scene.normal.astype(np.float64)[tri]


def floor_map_from_scene(scene, resolution: float = 1.0 / THESIS_PX_PER_M,
                         band: tuple[float, float] = (0.05, 1.0), seed: int = 0) -> FloorMap:
    """The floor map of a scene (y up, floor at 0): cells under surface points ``band`` (m)
    above the floor are occupied — walls, furniture, anything a robot of that height would hit
    (tables too: the Kinect's mount would) —, cells under the floor's own upward-facing points
    are free, the rest (outside the walls) unknown. ``fig:floormap``'s 62.197 px/m by default."""
    points, normals = sample_surface(scene, resolution / 2, seed)
    floor = points[(np.abs(points[:, 1]) < 0.02) & (normals[:, 1] > 0.9)]
    return FloorMap.from_points(points, free=floor, band=band, resolution=resolution, margin=0.2,
                                free_radius=resolution)


@dataclass
class Drive:
    """A simulated (or recorded) drive: times ``t`` (s), true floor poses ``truth`` and wheel
    odometry ``odometry`` (N×3: x, z m; heading rad), and what path it was (``kind``)."""

    t: np.ndarray
    truth: np.ndarray
    odometry: np.ndarray
    kind: str = "drive"

    def __len__(self) -> int:
        return len(self.t)


def _odometry(truth: np.ndarray, noise: OdometryNoise, seed: int) -> np.ndarray:
    """Wheel odometry along true poses: each step's rotate–translate–rotate with the noise of
    the odometry motion model (the same draws :class:`Robot` makes)."""
    rng = np.random.default_rng(seed)
    out = [truth[0].copy()]
    for a, b in zip(truth[:-1], truth[1:], strict=True):
        out.append(_compose(out[-1], *noisy_motion(rng, noise, *_decompose(a, b))))
    return np.array(out)


def drive_from_poses(truth: np.ndarray, t: np.ndarray, kind: str = "drive",
                     noise: OdometryNoise = ODOMETRY_NOISE, seed: int = 0) -> Drive:
    """A :class:`Drive` along given true floor poses (N×3) at times ``t`` (s), with odometry."""
    truth = np.asarray(truth, dtype=float).reshape(-1, 3)
    return Drive(np.asarray(t, dtype=float), truth, _odometry(truth, noise, seed), kind)


def drive_from_trajectory(trajectory, noise: OdometryNoise = ODOMETRY_NOISE, seed: int = 0) -> Drive:
    """A :class:`Drive` from a :mod:`geoloss.scenes.trajectories` robot path
    (``turtlebot_line``, ``turtlebot_spin``, ``turtlebot_compound``)."""
    truth = np.column_stack([trajectory.p[:, 0], trajectory.p[:, 2], yaw(trajectory.q)])
    return drive_from_poses(truth, trajectory.t, trajectory.kind, noise, seed)


def floor_pose_to_camera(pose: np.ndarray, height: float = CAMERA_HEIGHT) -> tuple[np.ndarray, np.ndarray]:
    """A floor pose ``(x, z, h)`` as the camera's ``(p, q)`` (level, looking along the heading)."""
    return np.array([pose[0], height, pose[1]]), yaw_pitch_quat(np.asarray(pose[2]))


#: frame numbers reserved for one drive (:meth:`Kinect.start_at`): far more than a drive renders
DRIVE_FRAMES = 1_000_000


class Kinect:
    """The robot's camera: renders the scene from floor poses at ``height`` (m). ``camera``:
    a :class:`~geoloss.scenes.cameras.Camera` (default the ``kinect_turtlebot`` preset at
    ``scale``). :meth:`view` renders one frame with motion blur from ``previous`` (the pose a
    frame earlier, the shutter open ``camera.shutter`` of the way back)."""

    def __init__(self, scene, camera=None, scale: float = 1.0, height: float = CAMERA_HEIGHT, seed: int = 0):
        from geoloss.scenes.cameras import get_camera
        from geoloss.scenes.render import Renderer, RenderOptions

        self.camera = camera if camera is not None else get_camera("kinect_turtlebot").scaled(scale)
        self.height = float(height)
        self.renderer = Renderer(scene, self.camera, RenderOptions(), seed=seed, threads=1)
        self._index = 0

    def start_at(self, index: int) -> None:
        """Number the next frames from ``index`` + 1: a frame's sensor noise is drawn from the
        renderer's seed and its number, so drives that start at the same number see the same
        noise, whatever was rendered before them (:data:`DRIVE_FRAMES` apart per drive)."""
        self._index = int(index)

    def view(self, pose: np.ndarray, previous: np.ndarray | None = None):
        """The :class:`~geoloss.scenes.render.Frame` (rgb, depth, exact p, q) at a floor pose."""
        p, q = floor_pose_to_camera(pose, self.height)
        p_open = q_open = None
        if previous is not None and self.camera.shutter > 0:
            s = self.camera.shutter
            before = np.array([pose[0] + s * (previous[0] - pose[0]), pose[1] + s * (previous[1] - pose[1]),
                               pose[2] + s * float(wrap(previous[2] - pose[2]))])
            p_open, q_open = floor_pose_to_camera(before, self.height)
        self._index += 1
        return self.renderer.render(p, q, self._index, p_open, q_open)

    def scan(self, frame, rows: int = 5) -> tuple[np.ndarray, np.ndarray]:
        """The frame's depth scan (:func:`scan_from_depth` of its middle rows)."""
        return scan_from_depth(frame.depth, self.camera, rows)


def scan_from_depth(depth: np.ndarray, camera, rows: int = 5, max_range: float = 8.0) -> tuple[np.ndarray, np.ndarray]:
    """A laser scan from a depth image (m along the optical axis, 0 = no return): per column the
    nearest depth of the ``rows`` rows about the optical centre, as a range along the column's
    ray ``d·√(1 + ((u − cx)/fx)²)``; returns ``(ranges, angles)`` with the angles (rad)
    relative to the heading in the yaw convention (a column right of centre is a negative
    angle); no return, or beyond ``max_range``, is ``inf`` (ignored by the likelihood field)."""
    h = depth.shape[0]
    centre = int(round(camera.cy))
    band = depth[max(centre - rows // 2, 0):min(centre + rows // 2 + 1, h)].astype(float)
    band = np.where(band > 0, band, np.inf)
    d = band.min(axis=0)
    x = (np.arange(depth.shape[1]) - camera.cx) / camera.fx
    ranges = d * np.sqrt(1 + x ** 2)
    ranges[~(ranges <= max_range)] = np.inf
    return ranges, -np.arctan(x)
