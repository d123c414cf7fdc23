"""Camera paths: hand-held video, full-coverage surveys, TurtleBot drives.

Every path is a :class:`Trajectory` of poses in the project convention (camera centre ``p``,
camera-to-world ``q``, OpenCV camera axes, world y up) plus, for motion blur, the pose at the
moment the shutter opened (``shutter`` of a frame interval earlier).

* :func:`handheld` — a person filming at ``fps = 50`` while walking slowly: a smooth spline
  through random points of the camera region, looking at a smoothly changing point of interest,
  with a hand tremor (a few mm, a fraction of a degree at 3-8 Hz); every ``stride``-th frame is
  kept, like the thesis' "every 5th frame of 50 fps video".
* :func:`survey` — the thesis' rule for photogrammetry capture: every wall is seen, including the
  one behind. The camera circles the room's middle while turning more than once all the way
  round, tilting up and down, so every direction is covered from several positions.
* :func:`photos` — photos taken one by one: independent random positions, each looking at a
  random point of interest (Experiment 0.3).
* :func:`arc_walk` — how 7Scenes was filmed: a person walks back and forth in front of one side
  of a scene, always facing it; every sequence samples the same space, so test sequences lie
  among the training ones (the 7Scenes-like split of the suite).
* :func:`orbit` — the capture SfM likes best: a walk along an arc round the room's middle,
  always looking at it, so consecutive frames share most of the view and see it at several
  depths (strong parallax, no close-up of a single plane).
* :func:`turtlebot_line`, :func:`turtlebot_spin`, :func:`turtlebot_compound` — a robot's camera
  at a fixed height, level, turning about the vertical only (yaw), as in Experiments 3.1-3.2.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from geoloss.geometry import look_at, matrix_to_quat, quat_to_matrix, yaw_pitch_quat

__all__ = [
    "Trajectory",
    "arc_walk",
    "handheld",
    "orbit",
    "photos",
    "survey",
    "turtlebot_compound",
    "turtlebot_line",
    "turtlebot_spin",
]


@dataclass
class Trajectory:
    """Poses ``p`` (N, 3), ``q`` (N, 4); ``p_open``/``q_open`` at shutter open (or None);
    ``t`` (N,) seconds since the start; ``kind`` names the generator."""

    p: np.ndarray
    q: np.ndarray
    t: np.ndarray
    kind: str
    p_open: np.ndarray | None = None
    q_open: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.p)

    def jobs(self, start_index: int = 0) -> list[tuple]:
        """``(index, p, q, p_open, q_open)`` tuples for :func:`geoloss.scenes.render.render_frames`."""
        out = []
        for i in range(len(self)):
            po = None if self.p_open is None else self.p_open[i]
            qo = None if self.q_open is None else self.q_open[i]
            out.append((start_index + i, self.p[i], self.q[i], po, qo))
        return out


def _smooth_noise(rng: np.random.Generator, t: np.ndarray, freq_hz: float, dims: int) -> np.ndarray:
    """Band-limited noise (unit std, about ``freq_hz``) at times ``t``: a spline through
    random knots every ``1 / freq_hz`` seconds."""
    knots_t = np.arange(t[0] - 1.0 / freq_hz, t[-1] + 2.0 / freq_hz, 1.0 / freq_hz)
    vals = rng.standard_normal((len(knots_t), dims))
    return CubicSpline(knots_t, vals)(t)


def _region_points(rng: np.random.Generator, region, n: int) -> np.ndarray:
    lo, hi = (np.asarray(a, float) for a in region)
    return lo + rng.random((n, 3)) * (hi - lo)


def handheld(region, n_frames: int, rng: np.random.Generator, targets: np.ndarray | None = None,
             fps: float = 50.0, stride: int = 5, speed: float = 0.3, shutter: float = 0.5,
             tremor_m: float = 0.004, tremor_deg: float = 0.4) -> Trajectory:
    """A hand-held video path: ``n_frames`` kept frames, every ``stride``-th of ``fps`` video.

    ``speed`` (m/s) sets how far apart the spline's control points lie; the camera looks at a
    point gliding between ``targets`` (default: random points of an enlarged region).
    """
    n_frames = int(n_frames)
    dt = stride / fps
    duration = max(n_frames * dt, dt)
    lo, hi = (np.asarray(a, float) for a in region)
    # control points: a random walk with 0.6 m steps inside the region, one every 0.6/speed s,
    # so the camera moves at a walking pace however many frames are kept
    step = 0.6
    knot_dt = step / max(speed, 1e-3)
    ctrl_t = np.arange(-knot_dt, duration + 2 * knot_dt, knot_dt)
    ctrl = [lo + rng.random(3) * (hi - lo)]
    for _ in range(len(ctrl_t) - 1):
        d = rng.standard_normal(3) * np.array([1.0, 0.3, 1.0])
        ctrl.append(np.clip(ctrl[-1] + step * d / max(np.linalg.norm(d), 1e-9), lo, hi))
    path = CubicSpline(ctrl_t, np.array(ctrl))
    if targets is None or len(targets) == 0:
        centre, half = (lo + hi) / 2, (hi - lo) / 2 + 2.0
        targets = centre + (rng.random((16, 3)) * 2 - 1) * half
    # the point of interest changes every 3 s (a person pans slowly)
    look_t = np.arange(-3.0, duration + 6.0, 3.0)
    look = CubicSpline(look_t, targets[rng.integers(0, len(targets), len(look_t))])

    def pose_at(t: np.ndarray, noise_p: np.ndarray, noise_r: np.ndarray):
        p = path(t) + tremor_m * noise_p
        tgt = look(t)
        # keep the target at least 0.6 m ahead so the view direction never degenerates
        v = tgt - p
        dist = np.linalg.norm(v, axis=1, keepdims=True)
        tgt = p + v / np.maximum(dist, 1e-6) * np.maximum(dist, 0.6)
        R = quat_to_matrix(look_at(p, tgt))
        jitter = Rotation.from_rotvec(np.radians(tremor_deg) * noise_r).as_matrix()
        return p, matrix_to_quat(R @ jitter)

    t = np.arange(n_frames) * dt
    t_open = t - shutter / fps
    both = np.concatenate([t, t_open])
    noise_p = _smooth_noise(rng, both, 5.0, 3)
    noise_r = _smooth_noise(rng, both, 4.0, 3)
    p_all, q_all = pose_at(both, noise_p, noise_r)
    n = n_frames
    return Trajectory(p_all[:n], q_all[:n], t, "handheld", p_all[n:], q_all[n:])


def survey(region, n_frames: int, rng: np.random.Generator, turns: float = 2.0,
           pitch_deg: float = 20.0, fps: float = 50.0, stride: int = 5, shutter: float = 0.5) -> Trajectory:
    """Full-coverage survey: the camera circles the region's middle (an ellipse at 70 % of the
    region) while its heading turns ``turns`` times all the way round and it tilts by
    ``±pitch_deg``; every wall, including the one behind the start, is seen from several places."""
    lo, hi = (np.asarray(a, float) for a in region)
    c, half = (lo + hi) / 2, (hi - lo) / 2
    n = int(n_frames)
    # a person turns at most ~25 deg/s: with few frames they are spread over the whole
    # (physical) duration, and the motion blur still sees the physical speed
    duration = max(n * stride / fps, turns * 360.0 / 25.0)
    phase0 = rng.uniform(0, 2 * np.pi)

    def pose_at(s: np.ndarray):
        ang = phase0 + 2 * np.pi * s * 1.0
        x = c[0] + 0.7 * half[0] * np.cos(ang)
        z = c[2] + 0.7 * half[2] * np.sin(ang)
        y = c[1] + 0.8 * half[1] * np.sin(2 * np.pi * s * 3.0 + phase0)
        heading = phase0 + 2 * np.pi * turns * s
        pitch = np.radians(pitch_deg) * np.sin(2 * np.pi * s * 5.0)
        return np.stack([x, y, z], -1), yaw_pitch_quat(heading, pitch)

    s = np.arange(n) / max(n, 1)
    s_open = s - (shutter / fps) / duration
    p, q = pose_at(s)
    po, qo = pose_at(s_open)
    return Trajectory(p, q, s * duration, "survey", po, qo)


def arc_walk(region, n_frames: int, rng: np.random.Generator, arc_deg: float = 180.0,
             radius: tuple[float, float] = (0.45, 0.95), speed: float = 0.3, fps: float = 50.0,
             stride: int = 5, shutter: float = 0.5, target_height: float = 1.0,
             tremor_m: float = 0.004, tremor_deg: float = 0.4) -> Trajectory:
    """Back and forth along an arc of ``arc_deg`` on the −z side of the region's middle, facing
    +z: the camera at ``radius`` (a fraction of the half extents, wandering smoothly between the
    two) and a height wandering within the region, looking at a point that wanders ±0.6 m round
    the middle (at ``target_height``), walking at ``speed`` m/s, with hand tremor. ``rng`` sets
    the phase, the wandering and the tremor, so every sequence covers the same space differently.
    """
    lo, hi = (np.asarray(a, float) for a in region)
    c, half = (lo + hi) / 2, (hi - lo) / 2
    n = int(n_frames)
    dt = stride / fps
    t = np.arange(n) * dt
    t_all = np.concatenate([t, t - shutter / fps])
    radial = _smooth_noise(rng, t_all, 0.1, 1)[:, 0]
    lift = _smooth_noise(rng, t_all, 0.15, 1)[:, 0]
    gaze = _smooth_noise(rng, t_all, 0.2, 3)
    noise_p = _smooth_noise(rng, t_all, 5.0, 3)
    noise_r = _smooth_noise(rng, t_all, 4.0, 3)
    arc = np.radians(arc_deg)
    length = arc * 0.7 * (half[0] + half[2]) / 2  # about the arc's length, m
    period = 2 * length / max(speed, 1e-3)  # there and back
    phase = rng.uniform(0, 2 * np.pi)
    angle = -np.pi / 2 + arc / 2 * np.sin(2 * np.pi * t_all / period + phase)
    r = radius[0] + (radius[1] - radius[0]) * (0.5 + 0.5 * np.tanh(radial))
    p = np.c_[c[0] + r * half[0] * np.cos(angle), c[1] + 0.8 * half[1] * np.tanh(lift),
              c[2] + r * half[2] * np.sin(angle)] + tremor_m * noise_p
    target = np.array([c[0], target_height, c[2]]) + 0.6 * np.tanh(gaze) * [1.0, 0.5, 1.0]
    R = quat_to_matrix(look_at(p, target))
    jitter = Rotation.from_rotvec(np.radians(tremor_deg) * noise_r).as_matrix()
    q = matrix_to_quat(R @ jitter)
    return Trajectory(p[:n], q[:n], t, "arc", p[n:], q[n:])


def photos(region, n_frames: int, rng: np.random.Generator,
           targets: np.ndarray | None = None) -> Trajectory:
    """Individually taken photos: independent random positions in ``region``, each looking at a
    random one of ``targets`` (default: random points of an enlarged region) ± 0.3 m; no blur."""
    lo, hi = (np.asarray(a, float) for a in region)
    n = int(n_frames)
    p = lo + rng.random((n, 3)) * (hi - lo)
    if targets is None or len(targets) == 0:
        targets = (lo + hi) / 2 + (rng.random((16, 3)) * 2 - 1) * ((hi - lo) / 2 + 2.0)
    tgt = targets[rng.integers(0, len(targets), n)] + rng.normal(0, 0.3, (n, 3))
    near = np.linalg.norm(tgt - p, axis=1) < 0.6
    tgt[near] = p[near] + [0.0, 0.0, 1.0]
    return Trajectory(p, look_at(p, tgt), np.arange(n, dtype=float), "photos", None, None)


def orbit(region, n_frames: int, arc_deg: float = 150.0, start_deg: float = 0.0,
          radius: float = 0.6, height: float = 1.5, target_height: float = 1.0,
          fps: float = 50.0, stride: int = 5, shutter: float = 0.5) -> Trajectory:
    """An arc of ``arc_deg`` degrees round the middle of ``region`` (an ellipse at ``radius`` of
    its half extents, from ``start_deg``), the camera at ``height`` m (a 5 cm bob) looking at the
    middle at ``target_height`` m; frames ``stride / fps`` s apart. Every frame sees the far half
    of the room over the middle, from 2 to 4 m away in a lab-sized room."""
    lo, hi = (np.asarray(a, float) for a in region)
    c, half = (lo + hi) / 2, (hi - lo) / 2
    n = int(n_frames)
    step = np.radians(arc_deg) / max(n - 1, 1)

    def pose_at(angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.stack([c[0] + radius * half[0] * np.cos(angle), height + 0.05 * np.sin(3 * angle),
                      c[2] + radius * half[2] * np.sin(angle)], -1)
        return p, look_at(p, np.broadcast_to([c[0], target_height, c[2]], p.shape))

    angle = np.radians(start_deg) + step * np.arange(n)
    p, q = pose_at(angle)
    # the shutter opens shutter/fps s before each kept frame, which are stride/fps s apart
    po, qo = pose_at(angle - step * shutter / stride)
    return Trajectory(p, q, np.arange(n) * stride / fps, "orbit", po, qo)


def turtlebot_line(start, end, n_frames: int, height: float = 0.45, fps: float = 30.0,
                   shutter: float = 0.6) -> Trajectory:
    """A straight drive from ``start`` to ``end`` (x, z floor points) facing the direction of travel."""
    a, b = np.asarray(start, float), np.asarray(end, float)
    s = np.linspace(0.0, 1.0, int(n_frames))
    xz = a + s[:, None] * (b - a)
    heading = np.full(len(s), np.arctan2(b[0] - a[0], b[1] - a[1]))
    step = (b - a) / max(len(s) - 1, 1)
    return _robot(xz, heading, xz - shutter * step, heading, height, fps, "turtlebot_line")


def turtlebot_spin(centre, n_frames: int, turns: float = 1.0, height: float = 0.45,
                   start_yaw: float = 0.0, fps: float = 30.0, shutter: float = 0.6) -> Trajectory:
    """An in-place rotation about the vertical through ``centre`` (x, z)."""
    n = int(n_frames)
    heading = start_yaw + 2 * np.pi * turns * np.arange(n) / max(n, 1)
    xz = np.broadcast_to(np.asarray(centre, float), (n, 2))
    dh = 2 * np.pi * turns / max(n, 1)
    return _robot(xz, heading, xz, heading - shutter * dh, height, fps, "turtlebot_spin")


def turtlebot_compound(waypoints, n_frames: int, height: float = 0.45, fps: float = 30.0,
                       turn_fraction: float = 0.25, shutter: float = 0.6) -> Trajectory:
    """Drive through ``waypoints`` (x, z): straight legs, turning on the spot at each corner.

    ``turn_fraction`` of the frames are spent turning (split by the size of each turn).
    """
    w = np.asarray(waypoints, float)
    legs = np.diff(w, axis=0)
    lengths = np.linalg.norm(legs, axis=1)
    headings = np.arctan2(legs[:, 0], legs[:, 1])
    turns = np.abs(np.angle(np.exp(1j * np.diff(headings))))
    n = int(n_frames)
    n_turn = int(round(n * turn_fraction)) if len(turns) and turns.sum() > 0 else 0
    n_move = n - n_turn
    xz, hd = [], []
    move_counts = np.maximum(1, np.round(n_move * lengths / lengths.sum()).astype(int))
    turn_counts = (np.round(n_turn * turns / turns.sum()).astype(int) if n_turn else np.zeros(len(turns), int))
    for k, leg in enumerate(legs):
        s = np.arange(move_counts[k]) / move_counts[k]
        xz.append(w[k] + s[:, None] * leg)
        hd.append(np.full(move_counts[k], headings[k]))
        if k < len(turns) and turn_counts[k] > 0:
            delta = np.angle(np.exp(1j * (headings[k + 1] - headings[k])))
            s = (np.arange(turn_counts[k]) + 1) / (turn_counts[k] + 1)
            xz.append(np.repeat(w[k + 1][None], turn_counts[k], 0))
            hd.append(headings[k] + s * delta)
    xz_a, hd_a = np.concatenate(xz)[:n], np.concatenate(hd)[:n]
    xz_o = np.vstack([xz_a[:1], xz_a[:-1]])
    hd_o = np.concatenate([hd_a[:1], hd_a[:-1]])
    xz_o = xz_a + shutter * (xz_o - xz_a)
    hd_o = hd_a + shutter * np.angle(np.exp(1j * (hd_o - hd_a)))
    return _robot(xz_a, hd_a, xz_o, hd_o, height, fps, "turtlebot_compound")


def _robot(xz, heading, xz_open, heading_open, height, fps, kind) -> Trajectory:
    xz, xz_open = np.asarray(xz, float), np.asarray(xz_open, float)
    n = len(xz)
    p = np.column_stack([xz[:, 0], np.full(n, height), xz[:, 1]])
    po = np.column_stack([xz_open[:, 0], np.full(n, height), xz_open[:, 1]])
    return Trajectory(p, yaw_pitch_quat(np.asarray(heading)), np.arange(n) / fps, kind,
                      po, yaw_pitch_quat(np.asarray(heading_open)))
