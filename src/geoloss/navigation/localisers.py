"""Localisers behind one interface: what the robot believes its floor pose is.

Every localiser has ``name``, :meth:`reset` (a drive starts; ``start`` is the true start pose,
which only the ground-truth, odometry and tracking-AMCL localisers may use) and :meth:`update`
``(odometry, frame, truth) -> (x, z, h)`` called at each camera frame with the wheel odometry
(:class:`~geoloss.navigation.robot.Robot`'s), the rendered :class:`~geoloss.scenes.render.Frame`
and the true pose (for the ground-truth localiser only).

* :class:`GroundTruth` — the simulator's pose (the upper bound);
* :class:`Odometry` — dead reckoning from the known start (drifts);
* :class:`Network` — the trained PoseNet on the single frame (the thesis' localiser): the
  regressed position's (x, z) and :func:`~geoloss.geometry.yaw` of its rotation;
* :class:`NetworkEKF` — the network fused with the odometry by an extended Kalman filter whose
  measurement is the network's pose, with a χ² gate that drops the network's outliers;
* :class:`AMCLLocaliser` — AMCL (:mod:`geoloss.navigation.amcl`) on the depth scan and the map.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from geoloss.geometry import yaw
from geoloss.navigation.robot import ODOMETRY_NOISE, OdometryNoise, _compose, _decompose, wrap

__all__ = ["AMCLLocaliser", "GroundTruth", "Network", "NetworkEKF", "Odometry", "PosePredictor",
           "relative_motion"]


class PosePredictor:
    """A trained PoseNet applied to RGB frames as its test split is: the frame resized so that
    its shorter side is ``config.short_side`` (bilinear), the centre ``config.crop`` square,
    the backbone's normalisation; returns ``(p_hat N×3, q_hat N×4)`` of the final regressor."""

    def __init__(self, model, config):
        from geoloss.config import preprocessing

        self.model, self.config = model.eval(), config
        norm = preprocessing(config.backbone)
        self.mean = np.asarray(norm["mean"], dtype=np.float32).reshape(3, 1, 1)
        self.scale = np.float32(norm["scale"])
        self.calls = 0

    @classmethod
    def from_checkpoint(cls, checkpoint) -> PosePredictor:
        from geoloss.regimes import load_run, run_config

        model, info = load_run(checkpoint)
        return cls(model, run_config(info))

    def _input(self, rgb: np.ndarray) -> np.ndarray:
        from PIL import Image

        h, w = rgb.shape[:2]
        s = self.config.short_side
        size = (s, max(1, round(h * s / w))) if w <= h else (max(1, round(w * s / h)), s)
        img = np.asarray(Image.fromarray(rgb).resize(size, Image.Resampling.BILINEAR), dtype=np.float32)
        c = self.config.crop
        y0, x0 = (img.shape[0] - c) // 2, (img.shape[1] - c) // 2
        chw = img[y0:y0 + c, x0:x0 + c].transpose(2, 0, 1)
        return (chw - self.mean) * self.scale

    def __call__(self, frames: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        import torch

        from geoloss.evaluate import _final_pose
        from geoloss.models.heads import normalize_quat

        x = torch.from_numpy(np.stack([self._input(f) for f in frames]))
        with torch.no_grad():
            p_hat, q_hat = _final_pose(self.model, x)
        self.calls += len(frames)
        return p_hat.numpy().astype(float), normalize_quat(q_hat).numpy().astype(float)

    def floor_poses(self, frames: list[np.ndarray]) -> np.ndarray:
        """The frames' regressed floor poses ``(x, z, yaw)`` (N×3)."""
        p_hat, q_hat = self(frames)
        return np.column_stack([p_hat[:, 0], p_hat[:, 2], yaw(q_hat)])


def relative_motion(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    """Odometry's rotate–translate–rotate from pose ``a`` to ``b``."""
    return _decompose(np.asarray(a, float), np.asarray(b, float))


class GroundTruth:
    name = "ground truth"

    def reset(self, start: np.ndarray) -> None:
        pass

    def update(self, odometry: np.ndarray, frame: Any, truth: np.ndarray) -> np.ndarray:
        return np.asarray(truth, float).copy()


class Odometry:
    """Dead reckoning: the known start composed with the odometry's motion since."""

    name = "odometry"

    def reset(self, start: np.ndarray) -> None:
        self.pose, self.last = np.asarray(start, float).copy(), None

    def update(self, odometry: np.ndarray, frame: Any, truth: np.ndarray) -> np.ndarray:
        if self.last is not None:
            self.pose = _compose(self.pose, *relative_motion(self.last, odometry))
        self.last = np.asarray(odometry, float).copy()
        return self.pose.copy()


class Network:
    """The network alone, frame by frame (no memory: each estimate is one regression)."""

    name = "network"

    def __init__(self, predictor: PosePredictor):
        self.predictor = predictor

    def reset(self, start: np.ndarray) -> None:
        pass

    def update(self, odometry: np.ndarray, frame: Any, truth: np.ndarray) -> np.ndarray:
        return self.predictor.floor_poses([frame.rgb])[0]


class NetworkEKF:
    """An EKF on ``(x, z, h)``: predicted with the odometry's motion (covariance from the
    motion model's α1–α4), corrected by the network's pose with covariance
    ``diag(σ_p², σ_p², σ_h²)`` (the network's error on its test split, m and rad). A
    measurement whose squared Mahalanobis distance exceeds ``gate`` (χ²₃ at 99 %: 11.34) is
    dropped, unless ``max_rejects`` in a row were (then the filter re-initialises on the
    network: it is more likely lost than the network wrong that often)."""

    name = "network + odometry (EKF)"

    def __init__(self, predictor: PosePredictor, sigma_p: float, sigma_h: float,
                 noise: OdometryNoise = ODOMETRY_NOISE, gate: float = 11.34, max_rejects: int = 5):
        self.predictor, self.noise, self.gate, self.max_rejects = predictor, noise, gate, max_rejects
        self.R = np.diag([sigma_p ** 2, sigma_p ** 2, sigma_h ** 2])
        self.rejected = self.accepted = 0

    def reset(self, start: np.ndarray) -> None:
        self.x: np.ndarray | None = None
        self.P = np.eye(3)
        self.last: np.ndarray | None = None
        self._streak = 0

    def _predict(self, odometry: np.ndarray) -> None:
        rot1, trans, rot2 = relative_motion(self.last, odometry)
        n = self.noise
        h = self.x[2] + rot1
        # Jacobians of _compose in the state and in (rot1, trans, rot2)
        G = np.array([[1, 0, trans * math.cos(h)], [0, 1, -trans * math.sin(h)], [0, 0, 1]])
        V = np.array([[trans * math.cos(h), math.sin(h), 0], [-trans * math.sin(h), math.cos(h), 0], [1, 0, 1]])
        M = np.diag([(n.alpha1 * abs(rot1) + n.alpha2 * abs(trans)) ** 2 + 1e-8,
                     (n.alpha3 * abs(trans) + n.alpha4 * (abs(rot1) + abs(rot2))) ** 2 + 1e-8,
                     (n.alpha1 * abs(rot2) + n.alpha2 * abs(trans)) ** 2 + 1e-8])
        self.x = _compose(self.x, rot1, trans, rot2)
        self.P = G @ self.P @ G.T + V @ M @ V.T

    def update(self, odometry: np.ndarray, frame: Any, truth: np.ndarray) -> np.ndarray:
        z = self.predictor.floor_poses([frame.rgb])[0]
        odometry = np.asarray(odometry, float)
        if self.x is None:  # the first fix: the network's pose with its own uncertainty
            self.x, self.P = z.copy(), self.R.copy()
        else:
            self._predict(odometry)
            y = z - self.x
            y[2] = float(wrap(y[2]))
            S = self.P + self.R
            if float(y @ np.linalg.solve(S, y)) <= self.gate:
                K = self.P @ np.linalg.inv(S)
                self.x = self.x + K @ y
                self.x[2] = float(wrap(self.x[2]))
                self.P = (np.eye(3) - K) @ self.P
                self.accepted += 1
                self._streak = 0
            else:
                self.rejected += 1
                self._streak += 1
                if self._streak >= self.max_rejects:
                    self.x, self.P, self._streak = z.copy(), self.R.copy(), 0
        self.last = odometry.copy()
        return self.x.copy()


class AMCLLocaliser:
    """AMCL on the Kinect's depth scan: ``kinect.scan(frame)`` → ranges and angles.
    ``initial="start"`` starts it around the true start (ROS' "2D pose estimate", σ 0.25 m /
    0.2 rad: tracking), ``"uniform"`` over the whole map (global localisation)."""

    def __init__(self, floor, kinect, initial: str = "start", seed: int = 0, **amcl_options: Any):
        self.floor, self.kinect, self.initial, self.seed = floor, kinect, initial, seed
        self.options = amcl_options
        self.name = "AMCL" + (" (global)" if initial == "uniform" else "")

    def reset(self, start: np.ndarray) -> None:
        from geoloss.navigation.amcl import AMCL

        self.filter = AMCL(self.floor, seed=self.seed, **self.options)
        if self.initial == "uniform":
            self.filter.initialise_uniform()
        else:
            self.filter.initialise_gaussian(np.asarray(start, float), 0.25, 0.2)
        self.last: np.ndarray | None = None

    def update(self, odometry: np.ndarray, frame: Any, truth: np.ndarray) -> np.ndarray:
        ranges, angles = self.kinect.scan(frame)
        odometry = np.asarray(odometry, float)
        if self.filter.update(odometry, ranges, angles) or self.last is None:
            self.last = odometry.copy()
        # between filter updates (it waits for 0.25 m or 0.2 rad of motion) the estimate moves
        # with the odometry, as ROS' map → odom transform makes it
        return _compose(self.filter.estimate(), *relative_motion(self.last, odometry))
