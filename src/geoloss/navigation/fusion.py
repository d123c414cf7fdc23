"""A visual fix fused with wheel odometry by a particle filter that rejects the fix's outliers.

A camera localiser (the network, a refined network pose, SIFT + PnP) gives a floor pose
(x, z, h) now and then, and is sometimes wildly wrong; the odometry is smooth and drifts. The
EKF of :mod:`geoloss.navigation.localisers` trusts one fixed σ and, once lost, re-initialises on
whatever fix comes. :class:`VisualFixFilter` instead keeps a cloud of poses:

* **predict** — each particle moves by the odometry's rotate–translate–rotate with the motion
  model's noise (α1–α4, Thrun et al., *Probabilistic Robotics* 5.4);
* **correct** — a fix z weighs each particle x by a robust likelihood, a Gaussian of the fix's
  error (σ_p in metres, σ_h in radians) mixed with a uniform outlier density:
  p(z | x) = (1 − ε)·N(z_p − x_p; σ_p)·N(wrap(z_h − x_h); σ_h) + ε·u, so one wrong fix scales every
  particle by about the same ε·u and moves nothing; the fix is **accepted** when the cloud
  gives its inlier term the larger share, P(inlier | z) = Σ w (1 − ε)N / Σ w p(z | x) > ½;
* **sensor resetting** (Lenser & Veloso 2000) — when ``reset_after`` fixes in a row are rejected
  yet agree with each other (within ``agree_m`` and ``agree_rad`` of the previous one moved by
  the odometry since: a robot driving at 0.5 m/s with a fix a second is half a metre on), the
  cloud is more likely wrong than a run of consistent fixes: ``reset_share`` of the particles are
  redrawn around the last fix. This is how the filter converges from a wrong start, while an
  isolated outlier, which the next fixes contradict, never resets it.

Resampling is systematic, when the effective sample size falls below half the particles.
:class:`CameraParticleFilter` is the localiser of :mod:`~geoloss.navigation.localisers`'
interface built on it, fed by a source of fixes: the network (:class:`NetworkFixes`; the
:class:`NetworkParticleFilter`), render-and-compare refinement against a reconstruction
(:class:`RefinedFixes`) or SIFT + PnP against an SfM model (:class:`StructureFixes`) — each
may give no fix for a frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from geoloss.navigation.robot import ODOMETRY_NOISE, OdometryNoise, _compose, _decompose, wrap

__all__ = ["CameraParticleFilter", "NetworkFixes", "NetworkParticleFilter", "RefinedFixes", "StructureFixes",
           "VisualFixFilter"]


@dataclass
class VisualFixFilter:
    """The particle filter (module docs) over floor poses ``(x, z, h)`` (m, m, rad).

    ``sigma_p``, ``sigma_h``: the fix's error when it is right (m, rad); ``outlier``: ε, the
    prior share of wrong fixes; ``area_m2``: the floor area the uniform outlier density spreads
    over; ``n``: particles; ``noise``: the odometry's α1–α4; ``seed``: the random draws."""

    sigma_p: float = 0.3
    sigma_h: float = 0.3
    outlier: float = 0.2
    area_m2: float = 50.0
    n: int = 500
    noise: OdometryNoise = ODOMETRY_NOISE
    reset_after: int = 3
    reset_share: float = 0.5
    agree_m: float = 0.5
    agree_rad: float = 0.5
    seed: int = 0
    particles: np.ndarray = field(init=False, repr=False)
    weights: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.sigma_p <= 0 or self.sigma_h <= 0:
            raise ValueError("sigma_p and sigma_h must be > 0")
        if not 0 < self.outlier < 1:
            raise ValueError(f"outlier must lie in (0, 1), got {self.outlier}")
        self.rng = np.random.default_rng(self.seed)
        self.particles = np.zeros((0, 3))
        self.weights = np.zeros(0)
        self.accepted = self.rejected = self.resets = 0
        self._streak: list[np.ndarray] = []

    # --- state -----------------------------------------------------------------------------------

    @property
    def initialised(self) -> bool:
        return len(self.particles) > 0

    def initialise(self, pose: np.ndarray, sd_p: float, sd_h: float) -> None:
        """The cloud: ``n`` poses drawn around ``pose`` (σ ``sd_p`` m, ``sd_h`` rad)."""
        pose = np.asarray(pose, float)
        self.particles = np.column_stack([
            self.rng.normal(pose[0], sd_p, self.n), self.rng.normal(pose[1], sd_p, self.n),
            wrap(self.rng.normal(pose[2], sd_h, self.n))])
        self.weights = np.full(self.n, 1.0 / self.n)

    def estimate(self) -> np.ndarray:
        """The weighted mean position and circular mean heading."""
        w = self.weights
        x, z = w @ self.particles[:, 0], w @ self.particles[:, 1]
        h = math.atan2(w @ np.sin(self.particles[:, 2]), w @ np.cos(self.particles[:, 2]))
        return np.array([x, z, h])

    def spread(self) -> float:
        """The cloud's weighted position standard deviation (m): small once localised."""
        mean = self.estimate()[:2]
        d2 = ((self.particles[:, :2] - mean) ** 2).sum(1)
        return float(math.sqrt(self.weights @ d2))

    # --- the filter ------------------------------------------------------------------------------

    def predict(self, rot1: float, trans: float, rot2: float) -> None:
        """Move every particle by one odometry step, with the motion model's noise."""
        a, t, n = self.noise, abs(trans), len(self.particles)
        r1 = rot1 + self.rng.normal(0.0, a.alpha1 * abs(rot1) + a.alpha2 * t + 1e-9, n)
        tr = trans + self.rng.normal(0.0, a.alpha3 * t + a.alpha4 * (abs(rot1) + abs(rot2)) + 1e-9, n)
        r2 = rot2 + self.rng.normal(0.0, a.alpha1 * abs(rot2) + a.alpha2 * t + 1e-9, n)
        h = self.particles[:, 2] + r1
        self.particles[:, 0] += tr * np.sin(h)
        self.particles[:, 1] += tr * np.cos(h)
        self.particles[:, 2] = wrap(h + r2)
        # the rejected fixes of a streak move with the robot, so the next fix is compared with
        # where the last one would be now
        self._streak = [_compose(f, rot1, trans, rot2) for f in self._streak]

    def _inlier_density(self, fix: np.ndarray) -> np.ndarray:
        d2 = ((self.particles[:, :2] - fix[:2]) ** 2).sum(1)
        dh = wrap(fix[2] - self.particles[:, 2])
        return (np.exp(-0.5 * d2 / self.sigma_p ** 2) / (2 * math.pi * self.sigma_p ** 2)
                * np.exp(-0.5 * dh ** 2 / self.sigma_h ** 2) / (math.sqrt(2 * math.pi) * self.sigma_h))

    def correct(self, fix: np.ndarray) -> bool:
        """Weigh the cloud by one fix ``(x, z, h)``; True if the fix was accepted (an inlier
        by the cloud's account). The first fix initialises the cloud around itself."""
        fix = np.asarray(fix, float)
        if not self.initialised:
            self.initialise(fix, 2 * self.sigma_p, 2 * self.sigma_h)
            self.accepted += 1
            return True
        inlier = (1 - self.outlier) * self._inlier_density(fix)
        uniform = self.outlier / (self.area_m2 * 2 * math.pi)
        likelihood = inlier + uniform
        p_inlier = float(self.weights @ inlier / (self.weights @ likelihood))
        self.weights = self.weights * likelihood
        self.weights /= self.weights.sum()
        accepted = p_inlier > 0.5
        if accepted:
            self.accepted += 1
            self._streak = []
        else:
            self.rejected += 1
            self._reset_if_consistent(fix)
        if 1.0 / float(self.weights @ self.weights) < len(self.weights) / 2:
            self._resample()
        return accepted

    def _reset_if_consistent(self, fix: np.ndarray) -> None:
        if self._streak:
            last = self._streak[-1]
            if (np.hypot(*(fix[:2] - last[:2])) > self.agree_m
                    or abs(float(wrap(fix[2] - last[2]))) > self.agree_rad):
                self._streak = []  # the rejected fixes disagree: outliers, not a wrong cloud
        self._streak.append(fix)
        if len(self._streak) < self.reset_after:
            return
        k = int(round(self.reset_share * len(self.particles)))
        worst = np.argsort(self.weights)[:k]
        self.particles[worst] = np.column_stack([
            self.rng.normal(fix[0], self.sigma_p, k), self.rng.normal(fix[1], self.sigma_p, k),
            wrap(self.rng.normal(fix[2], self.sigma_h, k))])
        self.weights = np.full(len(self.particles), 1.0 / len(self.particles))
        self.resets += 1
        self._streak = []

    def _resample(self) -> None:
        n = len(self.weights)
        positions = (self.rng.random() + np.arange(n)) / n
        index = np.minimum(np.searchsorted(np.cumsum(self.weights), positions), n - 1)
        self.particles = self.particles[index].copy()
        self.weights = np.full(n, 1.0 / n)


def _rgb(frame: Any) -> np.ndarray:
    """A frame's colour image: a simulator's frame has ``rgb``; a recording's image is the array."""
    return frame.rgb if hasattr(frame, "rgb") else np.asarray(frame)


def _every(every: int) -> int:
    if int(every) < 1:
        raise ValueError(f"every must be a positive number of frames, got {every!r}")
    return int(every)


class NetworkFixes:
    """Fixes from the network alone: its floor pose of every frame (``predictor``: a
    :class:`~geoloss.navigation.localisers.PosePredictor`)."""

    def __init__(self, predictor: Any) -> None:
        self.predictor = predictor

    def __call__(self, frame: Any, belief: np.ndarray | None) -> np.ndarray | None:
        return self.predictor.floor_poses([_rgb(frame)])[0]


class RefinedFixes:
    """Fixes from render-and-compare refinement (:class:`geoloss.refinement.Refiner`, against a
    reconstruction or any renderable model): the refiner starts from the filter's belief once
    it has one (refinement fails from a heading more than about 45° off, which the network's
    pose often is and a localised belief is not) and otherwise from the network's pose
    (``predictor``; None: no fix until the filter has a belief). Only an accepted refinement is
    a fix (an accepted refinement was never more than 0.3 m off in issue 23's study); the rest
    give none. ``height``: the camera above the floor (m); ``every``: refine only every
    ``every``-th frame (a refinement costs about half a second; the odometry carries the rest);
    ``headings``: without a belief, try the network's position at this many headings (its
    own first, the others evenly spaced). ``from_belief=False``: always start from the
    ``predictor`` (a global localiser), so that every fix is independent of the belief — what a
    :class:`CameraParticleFilter` with several ``hypotheses`` needs: refined from a wrong belief,
    a symmetric place's refinement is accepted where the belief put it, and the wrong hypothesis
    would confirm itself."""

    def __init__(self, refiner: Any, predictor: Any | None = None, height: float | None = None,
                 every: int = 1, headings: int = 1, from_belief: bool = True) -> None:
        from geoloss.navigation.simulate import CAMERA_HEIGHT

        if not from_belief and predictor is None:
            raise ValueError("from_belief=False needs a predictor to start every refinement from")
        self.refiner, self.predictor = refiner, predictor
        self.height = CAMERA_HEIGHT if height is None else float(height)
        self.every, self._frames = _every(every), 0
        self.headings = _every(headings)
        self.from_belief = bool(from_belief)

    def reset(self) -> None:
        """A new drive: its first frame is refined (the count of ``every`` starts again)."""
        self._frames = 0

    def __call__(self, frame: Any, belief: np.ndarray | None) -> np.ndarray | None:
        from geoloss.geometry import yaw
        from geoloss.navigation.simulate import floor_pose_to_camera

        self._frames += 1
        if (self._frames - 1) % self.every:
            return None  # a refinement costs a second or so: only every ``every``-th frame
        belief = belief if self.from_belief else None
        rgb = _rgb(frame)
        starts = [] if belief is None else [np.asarray(belief, float)]
        if self.predictor is not None:
            guess = np.asarray(self.predictor.floor_poses([rgb])[0], float)
            # without a belief, the network's position at several headings: its yaw is often
            # further off than the refiner's reach
            turns = range(self.headings) if belief is None else range(1)
            starts += [guess + np.array([0.0, 0.0, 2 * np.pi * k / self.headings]) for k in turns]
        for start in starts:
            p, q = floor_pose_to_camera(start, self.height)
            out = self.refiner.refine(rgb, p, q)
            if out["accepted"]:
                return np.array([out["p"][0], out["p"][2], float(yaw(np.asarray(out["q"], float)))])
        return None


class StructureFixes:
    """Fixes from SIFT + PnP against an SfM model (:class:`geoloss.photogrammetry.localize.StructureLocalizer`,
    the hloc-style localiser): a frame it localises is a fix, one it cannot gives none.
    ``camera``: the frames' camera (a :class:`~geoloss.scenes.cameras.Camera`, e.g. the
    robot's Kinect; default the model's); ``every``: localise only every ``every``-th frame."""

    def __init__(self, localizer: Any, camera: Any | None = None, every: int = 1) -> None:
        self.localizer, self.every, self._frames = localizer, _every(every), 0
        self.camera = None
        if camera is not None:
            import pycolmap

            model, params = camera.colmap_params()
            self.camera = pycolmap.Camera(model=model, width=camera.width, height=camera.height, params=params)

    def reset(self) -> None:
        """A new drive: its first frame is localised (the count of ``every`` starts again)."""
        self._frames = 0

    def __call__(self, frame: Any, belief: np.ndarray | None) -> np.ndarray | None:
        from geoloss.geometry import yaw

        self._frames += 1
        if (self._frames - 1) % self.every:
            return None
        rgb = _rgb(frame)
        out = self.localizer.localize(rgb) if self.camera is None else self.localizer.localize(rgb, self.camera)
        if not out["success"]:
            return None
        return np.array([out["p"][0], out["p"][2], float(yaw(np.asarray(out["q"], float)))])


class CameraParticleFilter:
    """A camera's fixes (``fixes(frame, belief)`` → a floor pose, or None for none this frame:
    :class:`NetworkFixes`, :class:`RefinedFixes`, :class:`StructureFixes`) fused with the
    odometry by a :class:`VisualFixFilter` (its options: ``filter_options``); the localisers'
    interface. ``accepted_last``: whether the last frame gave a fix the filter accepted;
    ``localised``: a fix was accepted within the last ``recent`` frames (fixes that come only
    every few frames, :class:`RefinedFixes`' ``every``, leave frames without any) and the
    cloud's spread is under ``localised_m`` (what :func:`~geoloss.navigation.navigate.navigate`
    waits for before it drives, with ``localise_first``). Until the first fix the estimate is NaN.

    ``hypotheses`` > 1: in a place that repeats itself (a hallway of identical doors) a wrong fix
    is not an isolated outlier: the camera may be confidently wrong, one door period or the mirror
    image off, for several fixes in a row. Then a bank of up to ``hypotheses`` filters is kept:
    every fix is offered to each; a filter that accepts it scores one, and a fix none accepts
    starts a new filter around itself (the lowest scored is dropped beyond the cap); scores decay
    by ``decay`` a fix, so what the fixes have agreed on lately wins, and the estimate is the best
    scored filter's. The fixes must not depend on the belief (:class:`RefinedFixes`'
    ``from_belief=False``), or a wrong hypothesis confirms itself."""

    def __init__(self, fixes: Any, sigma_p: float, sigma_h: float, seed: int = 0,
                 localised_m: float = 0.3, name: str = "camera + odometry (particle filter)",
                 recent: int | None = None, hypotheses: int = 1, decay: float = 0.95,
                 **filter_options: Any) -> None:
        if int(hypotheses) < 1:
            raise ValueError(f"hypotheses must be a positive number of filters, got {hypotheses!r}")
        if not 0 < decay <= 1:
            raise ValueError(f"decay must lie in (0, 1], got {decay!r}")
        self.fixes, self.seed, self.localised_m, self.name = fixes, seed, localised_m, name
        self.hypotheses, self.decay = int(hypotheses), float(decay)
        # by default as many frames as the fixes' spacing: the last attempt decides
        self.recent = int(recent if recent is not None else getattr(fixes, "every", 1))
        self.options = {"sigma_p": sigma_p, "sigma_h": sigma_h, **filter_options}

    def reset(self, start: np.ndarray) -> None:  # the true start is not the camera's to know
        # the fixes' count starts again too: a drive must not depend on the drives before it
        # (the frames of the last one would set which of this one's frames are refined)
        if hasattr(self.fixes, "reset"):
            self.fixes.reset()
        self._bank: list[list[Any]] = [[VisualFixFilter(seed=self.seed, **self.options), 0.0]]  # [filter, score]
        self._started = 0
        self.last: np.ndarray | None = None
        self.accepted_last = False
        self._since_accepted = np.inf  # frames since the last accepted fix

    @property
    def filter(self) -> VisualFixFilter:
        """The best scored hypothesis' filter (the only one with ``hypotheses=1``)."""
        return self._bank[0][0]

    def update(self, odometry: np.ndarray, frame: Any, truth: np.ndarray) -> np.ndarray:
        odometry = np.asarray(odometry, float)
        if self.last is not None:
            motion = _decompose(self.last, odometry)
            for f, _ in self._bank:
                if f.initialised:
                    f.predict(*motion)
        self.last = odometry.copy()
        belief = self.filter.estimate() if self.filter.initialised else None
        fix = self.fixes(frame, belief)
        self.accepted_last = fix is not None and self._correct(np.asarray(fix, float))
        self._since_accepted = 0 if self.accepted_last else self._since_accepted + 1
        return self.filter.estimate() if self.filter.initialised else np.full(3, np.nan)

    def _correct(self, fix: np.ndarray) -> bool:
        """Offer ``fix`` to the bank; True if the best hypothesis after it took it."""
        if self.hypotheses == 1:
            return self.filter.correct(fix)
        took = []
        for entry in self._bank:
            entry[1] *= self.decay
            if entry[0].correct(fix):  # an uninitialised filter takes its first fix
                entry[1] += 1.0
                took.append(entry[0])
        if not took:  # a place no hypothesis holds: a new one around the fix
            self._started += 1
            new = VisualFixFilter(seed=self.seed + self._started, **self.options)
            new.correct(fix)
            self._bank.append([new, 1.0])
            took.append(new)
        self._bank.sort(key=lambda entry: -entry[1])  # stable: among equals the older first
        del self._bank[self.hypotheses:]
        return any(self.filter is f for f in took)

    @property
    def localised(self) -> bool:
        return bool(self._since_accepted < self.recent and self.filter.initialised
                    and self.filter.spread() < self.localised_m)


class NetworkParticleFilter(CameraParticleFilter):
    """:class:`CameraParticleFilter` of the network's pose at every frame (:class:`NetworkFixes`)."""

    def __init__(self, predictor: Any, sigma_p: float, sigma_h: float, seed: int = 0,
                 localised_m: float = 0.3, **filter_options: Any) -> None:
        super().__init__(NetworkFixes(predictor), sigma_p, sigma_h, seed, localised_m,
                         "network + odometry (particle filter)", **filter_options)
        self.predictor = predictor
