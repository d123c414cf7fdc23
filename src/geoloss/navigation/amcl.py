"""Adaptive Monte Carlo Localisation (AMCL) of the robot on a floor map, as ROS / Nav2's
``amcl`` does it (Thrun et al., *Probabilistic Robotics* 4.3, 5.4, 6.4, 8.3; Fox 2003).

* :func:`simulate_scan` — a 2-D laser scan ray-marched on the grid (the simulated sensor);
* :class:`LikelihoodField` — the likelihood-field sensor model (Table 6.3): each beam's end
  point scores by its distance to the nearest occupied cell;
* :class:`AMCL` — the particle filter: odometry motion model (Table 5.6), likelihood-field
  weights, KLD-adaptive low-variance resampling and augmented-MCL random particles (Table 8.3)
  that let it recover from a kidnapping; :meth:`AMCL.clusters` says when the belief is
  multi-modal (a symmetric hallway).

Conventions are :mod:`geoloss.navigation.robot`'s: a pose is ``(x, z, h)`` (m, m, rad), the
robot at heading h moves along ``(sin h, cos h)`` and a beam at angle ``a`` relative to the
heading points along ``(sin(h + a), cos(h + a))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.special import logsumexp

from geoloss.errors import DataError
from geoloss.navigation.floormap import FREE, OCCUPIED, FloorMap
from geoloss.navigation.robot import OdometryNoise, _decompose, wrap

__all__ = ["AMCL", "NAV2_NOISE", "LikelihoodField", "kld_sample_count", "simulate_scan"]

#: Nav2's default ``alpha1``–``alpha4`` (0.2 each). Nav2 reads them as variances
#: (σ = √(α1·rot² + α2·trans²)); here they are :class:`OdometryNoise`'s standard-deviation
#: form, which is about half as wide for the same numbers.
NAV2_NOISE = OdometryNoise(0.2, 0.2, 0.2, 0.2)


def simulate_scan(floor: FloorMap, pose: np.ndarray, angles: np.ndarray, max_range: float = 8.0,
                  noise_sd: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """The ranges (m) of beams cast from ``pose`` (x, z, h) at ``angles`` (rad, relative to
    the heading) to the first OCCUPIED cell; ``inf`` where none lies within ``max_range``
    (free, unknown and off-map cells let the beam through). Marched every half cell, then
    the hit refined by bisection to ~1/500 of a cell; ``noise_sd`` (m) adds Gaussian noise to
    the finite ranges (clipped at 0)."""
    angles = np.asarray(angles, dtype=float).reshape(-1)
    x, z, h = (float(v) for v in pose)
    d = np.stack([np.sin(h + angles), np.cos(h + angles)], axis=-1)  # M×2
    step = 0.5 * floor.resolution
    t = np.arange(0.0, max_range + step, step)  # K samples along every beam

    def occupied(r: np.ndarray) -> np.ndarray:  # r: M or M×K ranges → whether occupied
        pts = np.array([x, z]) + r[..., None] * (d if r.ndim == 1 else d[:, None, :])
        rc = floor.to_cell(pts)
        ok = floor.inside(rc)
        out = np.zeros(ok.shape, dtype=bool)
        out[ok] = floor.cells[rc[ok][:, 0], rc[ok][:, 1]] == OCCUPIED
        return out

    occ = occupied(np.broadcast_to(t, (len(angles), len(t))))
    hit = occ.any(axis=1)
    first = np.argmax(occ, axis=1)
    lo, hi = t[np.maximum(first - 1, 0)], t[first]
    for _ in range(9):  # lo is free, hi occupied: halve the bracket (half a cell / 2⁹)
        mid = 0.5 * (lo + hi)
        inside = occupied(mid)
        hi, lo = np.where(inside, mid, hi), np.where(inside, lo, mid)
    ranges = np.where(first == 0, 0.0, hi)
    ranges = np.where(hit & (ranges <= max_range), ranges, np.inf)
    if noise_sd > 0:
        rng = np.random.default_rng() if rng is None else rng
        finite = np.isfinite(ranges)
        ranges[finite] = np.maximum(ranges[finite] + rng.normal(0.0, noise_sd, finite.sum()), 0.0)
    return ranges


class LikelihoodField:
    """The likelihood-field model (Thrun et al. Table 6.3): a beam of range r at angle a from
    a particle (x, z, h) ends at ``(x + r·sin(h+a), z + r·cos(h+a))``; with ``dist`` the
    distance (m) from that end point's cell to the nearest OCCUPIED cell,
    ``p = z_hit·N(dist; 0, sigma_hit) + z_rand / max_range`` and the scan's log-likelihood is
    Σ log p over its finite beams below ``max_range`` (max-range readings are skipped, as
    Nav2's ``likelihood_field`` does). An end point off the map is infinitely far from any
    wall: ``p = z_rand / max_range``."""

    def __init__(self, floor: FloorMap, sigma_hit: float = 0.2, z_hit: float = 0.95,
                 z_rand: float = 0.05, max_range: float = 8.0):
        self.floor, self.sigma_hit, self.z_hit, self.z_rand = floor, sigma_hit, z_hit, z_rand
        self.max_range = max_range
        occupied = floor.cells == OCCUPIED
        if occupied.any():
            self.dist = ndimage.distance_transform_edt(~occupied) * floor.resolution
        else:  # no wall anywhere: every end point is as far as off the map
            self.dist = np.full(floor.shape, np.inf)
        gauss = np.exp(-0.5 * (self.dist / sigma_hit) ** 2) / (math.sqrt(2 * math.pi) * sigma_hit)
        # tabulated per cell: a scan's score is then one lookup per beam and particle
        self.log_p = np.log(z_hit * gauss + z_rand / max_range)
        self.log_p_off = math.log(z_rand / max_range)

    def valid(self, ranges: np.ndarray) -> np.ndarray:
        """The beams that count: finite, non-negative and below ``max_range``."""
        ranges = np.asarray(ranges, dtype=float)
        with np.errstate(invalid="ignore"):
            return np.isfinite(ranges) & (ranges >= 0) & (ranges < self.max_range)

    def log_likelihood(self, particles: np.ndarray, ranges: np.ndarray,
                       angles: np.ndarray) -> np.ndarray:
        """log p(scan | pose) (nats) for each of N particles (N×3: x, z, h) of a scan of M
        ``ranges`` (m) at ``angles`` (rad, relative to the heading): an N-vector."""
        particles = np.asarray(particles, dtype=float).reshape(-1, 3)
        ranges, angles = np.asarray(ranges, dtype=float), np.asarray(angles, dtype=float)
        ok = self.valid(ranges)
        r, a = ranges[ok], angles[ok]
        if not len(r):
            return np.zeros(len(particles))
        sh, ch = np.sin(particles[:, 2:3]), np.cos(particles[:, 2:3])
        sa, ca = np.sin(a), np.cos(a)
        # sin(h+a), cos(h+a) by the addition formulas: no N×M trigonometry
        ex = particles[:, 0:1] + r * (sh * ca + ch * sa)
        ez = particles[:, 1:2] + r * (ch * ca - sh * sa)
        res, (x0, z0) = self.floor.resolution, self.floor.origin
        col = np.floor((ex - x0) / res).astype(np.int64)
        row = np.floor((ez - z0) / res).astype(np.int64)
        rows, cols = self.floor.shape
        inside = (row >= 0) & (row < rows) & (col >= 0) & (col < cols)
        lp = np.full(ex.shape, self.log_p_off)
        lp[inside] = self.log_p[row[inside], col[inside]]
        return lp.sum(axis=1)


def kld_sample_count(k: np.ndarray | int, err: float = 0.05, z: float = 0.99,
                     n_min: int = 500, n_max: int = 5000) -> np.ndarray | int:
    """Fox's (2003) KLD bound: the particles needed so that, with ``k`` occupied histogram
    bins, the sample's KL divergence from the true posterior stays below ``err`` with the
    normal quantile ``z``: ``n = (k−1)/(2ε)·(1 − 2/(9(k−1)) + √(2/(9(k−1)))·z)³``, clamped to
    ``[n_min, n_max]`` (``k ≤ 1``: ``n_min``). Like Nav2 (``pf_pop_z``), ``z`` is the quantile
    itself (its default 0.99 is z, not 1 − δ)."""
    kk = np.asarray(k, dtype=float)
    km1 = np.maximum(kk - 1.0, 1.0)
    b = 2.0 / (9.0 * km1)
    n = np.ceil(km1 / (2.0 * err) * (1.0 - b + np.sqrt(b) * z) ** 3)
    n = np.clip(np.where(kk <= 1, n_min, n), n_min, n_max).astype(int)
    return int(n) if np.ndim(k) == 0 else n


def _ema_log(log_old: float | None, log_new: float, alpha: float) -> float:
    """log((1−α)·w_old + α·w_new) from logs: the weights themselves under- or overflow."""
    if log_old is None:  # Nav2: an average of 0 starts at the first value
        return log_new
    if alpha <= 0:
        return log_old
    if alpha >= 1:
        return log_new
    return float(np.logaddexp(math.log1p(-alpha) + log_old, math.log(alpha) + log_new))


def _circular_mean(h: np.ndarray, w: np.ndarray) -> float:
    return math.atan2(float(w @ np.sin(h)), float(w @ np.cos(h)))


@dataclass(eq=False)  # arrays and a map: compare filters by identity
class AMCL:
    """The particle filter; parameters default to Nav2's (``nav2_amcl``) where it has them:

    ``min_particles``/``max_particles`` bound the KLD-adaptive count, ``kld_err``/``kld_z`` its
    bound (:func:`kld_sample_count`), on bins of ``bin_xy`` (m) × ``bin_xy`` × ``bin_theta``
    (rad); ``alpha_slow``/``alpha_fast`` are the augmented-MCL averages' rates (both 0: no
    random particles, no recovery; Nav2 ships 0, its docs suggest these); an update needs the
    odometry to have moved ``update_min_d`` (m) or turned ``update_min_a`` (rad) since the
    last; ``resample_interval`` updates between resamplings; ``max_beams`` beams of each scan
    are used, evenly spaced; ``noise`` is the motion model's (:data:`NAV2_NOISE`);
    ``sigma_hit``, ``z_hit``, ``z_rand``, ``max_range`` the sensor model's
    (:class:`LikelihoodField`); ``seed`` the one generator's.

    ``beam_weight`` (not Nav2's) tempers the sensor model: a particle's weight is
    ``p(scan | pose) ** beam_weight``, so each beam counts as that fraction of an independent
    one (0.03: 60 beams weigh like 2). The product of independent beams is far too confident —
    neighbouring beams' errors are correlated — and with it the first update from a uniform
    start puts all the weight on the few particles that happen to fit best, now and then a
    wrong place that augmented MCL does not notice (its average weight never drops). Nav2
    avoids it with an ad-hoc ``1 + Σ p³`` in place of the product. Measured on a 6 × 4 m room
    from a uniform start, 3000 particles, 360° scans of 60 beams: 0.03 localised 40 runs of
    40 within 10 updates (5.5–8 cm off at the end, in a turn), 0.1: 20 of 20 (2–4 cm; one
    took 26 updates), 1 (the plain product): 16 of 20 (≤ 2 cm; the others 1.5–3.5 m off).

    State: ``particles`` (N×3 poses), ``weights`` (N, summing to 1), :attr:`n`.
    """

    floor: FloorMap
    min_particles: int = 500
    max_particles: int = 5000
    kld_err: float = 0.05
    kld_z: float = 0.99
    bin_xy: float = 0.5
    bin_theta: float = math.radians(10.0)
    alpha_slow: float = 0.001
    alpha_fast: float = 0.1
    update_min_d: float = 0.25
    update_min_a: float = 0.2
    resample_interval: int = 1
    max_beams: int = 60
    noise: OdometryNoise = NAV2_NOISE
    sigma_hit: float = 0.2
    z_hit: float = 0.95
    z_rand: float = 0.05
    max_range: float = 8.0
    beam_weight: float = 0.03
    seed: int = 0
    particles: np.ndarray = field(init=False, repr=False)
    weights: np.ndarray = field(init=False, repr=False)
    likelihood: LikelihoodField = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not 0 < self.min_particles <= self.max_particles:
            raise DataError(f"particles: need 0 < min ({self.min_particles}) ≤ max ({self.max_particles})")
        self.rng = np.random.default_rng(self.seed)
        self.likelihood = LikelihoodField(self.floor, self.sigma_hit, self.z_hit, self.z_rand,
                                          self.max_range)
        self._free = np.argwhere(self.floor.cells == FREE)
        if not len(self._free):
            raise DataError("the floor map has no free cell to localise on")
        self._theta_bins = int(math.ceil(2 * math.pi / self.bin_theta - 1e-9))
        self.particles, self.weights = np.zeros((0, 3)), np.zeros(0)
        self._reset()

    @property
    def n(self) -> int:
        """The number of particles."""
        return len(self.particles)

    def _reset(self) -> None:
        # a new belief: the next update only records the odometry (the given pose is *now*)
        self._last_odom: np.ndarray | None = None
        self._log_w_slow: float | None = None
        self._log_w_fast: float | None = None
        self._updates = 0
        self.last_w_diff = 0.0  # the random-particle probability of the last resampling

    def _set(self, particles: np.ndarray) -> None:
        self.particles = particles
        self.weights = np.full(len(particles), 1.0 / len(particles))

    def uniform_poses(self, n: int) -> np.ndarray:
        """``n`` poses uniform over the free cells (uniform within a cell) and in heading."""
        rc = self._free[self.rng.integers(len(self._free), size=n)] + self.rng.random((n, 2))
        res, (x0, z0) = self.floor.resolution, self.floor.origin
        return np.stack([x0 + rc[:, 1] * res, z0 + rc[:, 0] * res,
                         self.rng.uniform(-math.pi, math.pi, n)], axis=-1)

    def initialise_uniform(self, n: int | None = None) -> None:
        """Global localisation: ``n`` (default ``max_particles``, as Nav2) particles uniform
        over the free space."""
        self._set(self.uniform_poses(self.max_particles if n is None else int(n)))
        self._reset()

    def initialise_gaussian(self, pose: np.ndarray, sd_xy: float, sd_theta: float,
                            n: int | None = None) -> None:
        """A known start: ``n`` (default ``max_particles``) particles about ``pose`` (x, z, h)
        with standard deviations ``sd_xy`` (m, each axis) and ``sd_theta`` (rad)."""
        n = self.max_particles if n is None else int(n)
        p = np.asarray(pose, dtype=float) + self.rng.normal(size=(n, 3)) * [sd_xy, sd_xy, sd_theta]
        p[:, 2] = wrap(p[:, 2])
        self._set(p)
        self._reset()

    def motion(self, rot1: float, trans: float, rot2: float) -> None:
        """Sample the odometry motion model (Table 5.6) for every particle: the odometry's
        rotate ``rot1`` – translate ``trans`` (m; negative: backwards) – rotate ``rot2`` (rad),
        each perturbed with σ_rot = α1·|rot| + α2·|trans|, σ_trans = α3·|trans| + α4·(|rot1| +
        |rot2|) (:class:`OdometryNoise`'s form, the simulated robot's)."""
        a, n = self.noise, self.n
        t = abs(trans)
        r1 = rot1 + self.rng.normal(0.0, a.alpha1 * abs(rot1) + a.alpha2 * t, n)
        tr = trans + self.rng.normal(0.0, a.alpha3 * t + a.alpha4 * (abs(rot1) + abs(rot2)), n)
        r2 = rot2 + self.rng.normal(0.0, a.alpha1 * abs(rot2) + a.alpha2 * t, n)
        h = self.particles[:, 2] + r1
        self.particles[:, 0] += tr * np.sin(h)
        self.particles[:, 1] += tr * np.cos(h)
        self.particles[:, 2] = wrap(h + r2)

    def update(self, odometry: np.ndarray, ranges: np.ndarray, angles: np.ndarray) -> bool:
        """One AMCL step with the odometry's pose (x, z, h) and a scan (``ranges`` m at
        ``angles`` rad from the heading). The first call only records the odometry; later
        ones do nothing (False) until it has moved ``update_min_d`` or turned
        ``update_min_a`` since the last update. Then: motion model, likelihood-field weights
        (``max_beams`` evenly spaced beams), w_slow/w_fast from the average unnormalised
        weight, and every ``resample_interval`` updates a KLD-sized low-variance resampling
        with random particles (:meth:`resample`). True when the filter was updated."""
        if not self.n:
            raise RuntimeError("AMCL: initialise the particles first (initialise_uniform / _gaussian)")
        odom = np.asarray(odometry, dtype=float).reshape(3)
        if self._last_odom is None:
            self._last_odom = odom.copy()
            return False
        rot1, trans, rot2 = _decompose(self._last_odom, odom)
        turned = abs(float(wrap(odom[2] - self._last_odom[2])))
        if abs(trans) < self.update_min_d and turned < self.update_min_a:
            return False
        self._last_odom = odom.copy()
        self.motion(rot1, trans, rot2)
        ranges, angles = np.asarray(ranges, dtype=float), np.asarray(angles, dtype=float)
        if len(ranges) > self.max_beams:  # Nav2: every (M−1)/(max_beams−1)-th beam
            keep = np.unique(np.round(np.linspace(0, len(ranges) - 1, self.max_beams)).astype(int))
            ranges, angles = ranges[keep], angles[keep]
        if not self.likelihood.valid(ranges).any():
            return True  # nothing measured: the motion model's prediction is all there is
        log_p = self.likelihood.log_likelihood(self.particles, ranges, angles)
        log_w = np.log(self.weights) + self.beam_weight * log_p
        # log Σ w_prior·p: the average weight of Table 8.3 (after resampling w_prior = 1/N)
        log_avg = float(logsumexp(log_w))
        self.weights = np.exp(log_w - log_avg)
        self.weights /= self.weights.sum()
        self._log_w_slow = _ema_log(self._log_w_slow, log_avg, self.alpha_slow)
        self._log_w_fast = _ema_log(self._log_w_fast, log_avg, self.alpha_fast)
        self._updates += 1
        if self._updates % max(int(self.resample_interval), 1) == 0:
            self.resample()
        return True

    @property
    def w_diff(self) -> float:
        """The probability of a random particle: max(0, 1 − w_fast / w_slow)."""
        if self._log_w_slow is None or self._log_w_fast is None:
            return 0.0
        return max(0.0, 1.0 - math.exp(min(self._log_w_fast - self._log_w_slow, 0.0)))

    def _bins(self, poses: np.ndarray) -> np.ndarray:
        """Integer histogram bins (N×3: x, z, heading) of bin_xy × bin_xy × bin_theta."""
        xz = np.floor(poses[:, :2] / self.bin_xy).astype(np.int64)
        th = np.floor((wrap(poses[:, 2]) + math.pi) / self.bin_theta).astype(np.int64)
        return np.column_stack([xz, th % self._theta_bins])

    def _keys(self, bins: np.ndarray) -> np.ndarray:
        span = bins[:, :2].max(0) - bins[:, :2].min(0) + 1
        xz = bins[:, :2] - bins[:, :2].min(0)
        return (xz[:, 0] * span[1] + xz[:, 1]) * self._theta_bins + bins[:, 2]

    def _systematic(self, n: int) -> np.ndarray:
        """Low-variance resampling (Table 4.4): n indices, one comb of spacing 1/n."""
        if n <= 0:
            return np.zeros(0, dtype=int)
        cum = np.cumsum(self.weights)
        cum[-1] = 1.0  # round-off must not leave the last comb tooth unmatched
        u = (self.rng.random() + np.arange(n)) / n
        return np.minimum(np.searchsorted(cum, u, side="right"), self.n - 1)

    def resample(self) -> None:
        """KLD-adaptive resampling with augmented-MCL random particles.

        Fox's count is decided as he draws: up to ``max_particles`` draws (each, with
        probability :attr:`w_diff`, a random free pose, else a particle by weight), stopping at
        the first count j with j ≥ :func:`kld_sample_count` (bins occupied by the first j) —
        random particles occupy bins too, so a lost filter grows. The kept draws' particles
        are then replaced by one low-variance resample of the same number (less variance than
        the independent draws). Unlike Nav2, w_slow and w_fast are not reset after random
        particles were added (Table 8.3 does not): a reset makes w_fast start again from
        w_slow's level, so a few random particles come per bad update instead of more and
        more; in a kidnapping trial it left 1 run in 4 lost after 120 updates, while without
        it all 6 were found within 8 updates of the first random particles."""
        w_diff, big = self.w_diff, self.max_particles
        is_random = self.rng.random(big) < w_diff
        draws = self.particles[self.rng.choice(self.n, size=big, p=self.weights)]
        draws[is_random] = self.uniform_poses(int(is_random.sum()))
        first = np.unique(self._keys(self._bins(draws)), return_index=True)[1]
        new_bin = np.zeros(big, dtype=int)
        new_bin[first] = 1
        k = np.cumsum(new_bin)  # bins occupied by the first j draws
        j = np.arange(1, big + 1)
        need = kld_sample_count(k, self.kld_err, self.kld_z, self.min_particles, big)
        done = np.nonzero((j >= need) & (j >= self.min_particles))[0]
        n = int(done[0]) + 1 if len(done) else big
        randoms = draws[:n][is_random[:n]]
        kept = self.particles[self._systematic(n - len(randoms))]
        self._set(np.concatenate([kept, randoms]))
        self.last_w_diff = w_diff

    def _labels(self) -> np.ndarray:
        """Each particle's cluster: connected occupied histogram bins (26-neighbours, the
        heading wrapping round), as Nav2's ``pf_cluster_stats`` does on its k-d tree."""
        bins = self._bins(self.particles)
        xz = bins[:, :2] - bins[:, :2].min(0)
        t = self._theta_bins
        grid = np.zeros((*(xz.max(0) + 1), t + 1), dtype=bool)
        grid[xz[:, 0], xz[:, 1], bins[:, 2]] = True
        grid[..., t] = grid[..., 0]  # heading bin 0 again after the last: the wrap-round
        lab, count = ndimage.label(grid, structure=np.ones((3, 3, 3)))
        a, b = lab[..., 0].ravel(), lab[..., t].ravel()
        edge = a > 0  # the copy's label and bin 0's are one component
        graph = coo_matrix((np.ones(int(edge.sum())), (a[edge], b[edge])), shape=(count + 1,) * 2)
        component = connected_components(graph, directed=False)[1]
        return component[lab[xz[:, 0], xz[:, 1], bins[:, 2]]]

    def clusters(self, min_weight: float = 0.05) -> list[dict]:
        """The belief's clusters with a total weight ≥ ``min_weight``, heaviest first: dicts of
        ``weight``, ``pose`` (weighted mean x, z and circular-mean heading), ``size``
        (particles) and ``spread`` (m, weighted RMS distance from the mean position)."""
        if not self.n:
            return []
        labels = self._labels()
        out = []
        for label in np.unique(labels):
            sel = labels == label
            w = self.weights[sel]
            total = float(w.sum())
            if total < min_weight or total <= 0:
                continue
            p, w = self.particles[sel], w / total
            mean = w @ p[:, :2]
            out.append({"weight": total, "size": int(sel.sum()),
                        "pose": np.array([mean[0], mean[1], _circular_mean(p[:, 2], w)]),
                        "spread": float(np.sqrt(w @ ((p[:, :2] - mean) ** 2).sum(1)))})
        return sorted(out, key=lambda c: -c["weight"])

    def estimate(self) -> np.ndarray:
        """The pose estimate (x, z, h): the weighted mean of the heaviest cluster."""
        if not self.n:
            raise RuntimeError("AMCL: no particles to estimate from")
        return self.clusters(min_weight=0.0)[0]["pose"]

    def spread(self) -> float:
        """The particle spread (m): weighted RMS distance of all particles from their
        weighted mean position, √(Σ wᵢ·‖pᵢ − p̄‖²)."""
        mean = self.weights @ self.particles[:, :2]
        return float(np.sqrt(self.weights @ ((self.particles[:, :2] - mean) ** 2).sum(1)))
