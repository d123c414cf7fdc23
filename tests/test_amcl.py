"""geoloss.navigation.amcl: the simulated scan, the likelihood field, the KLD count, the motion
model, and AMCL itself — global localisation, the symmetric corridor, the kidnapped robot.

The filter runs use the simulated TurtleBot (:class:`Robot`, odometry noise 1 %) driven by pure
pursuit, a 360° scan of 60 beams (a 2-D lidar; the thesis' 58° camera is harder: see
``test_global_localisation_converges``) with 2 cm range noise, and AMCL's defaults but for
``max_particles`` (3000, for speed).
"""

import math

import numpy as np
import pytest

from geoloss.errors import DataError
from geoloss.navigation.amcl import AMCL, LikelihoodField, kld_sample_count, simulate_scan
from geoloss.navigation.floormap import FREE, OCCUPIED, UNKNOWN, FloorMap
from geoloss.navigation.robot import OdometryNoise, PathFollower, Robot, wrap

RES = 0.05
RING = np.linspace(-math.pi, math.pi, 60, endpoint=False)  # 60 beams over 360°
SMALL_DRIFT = OdometryNoise(0.01, 0.01, 0.01, 0.005)
TOLERANCE = math.radians(15)


def _box(cells, x0, x1, z0, z1):
    cells[round(z0 / RES):round(z1 / RES), round(x0 / RES):round(x1 / RES)] = OCCUPIED


def room():
    """A 4 × 3 m room, origin (0, 0), with one box."""
    cells = np.full((60, 80), FREE, np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = OCCUPIED
    _box(cells, 2.5, 3.0, 0.5, 1.0)
    return FloorMap(cells, RES, (0.0, 0.0))


def l_room():
    """An L-shaped room, 6 × 4 m less the 2 × 1.5 m corner at x > 4, z > 2.5, with four boxes
    at asymmetric places (no turn or mirror maps one onto another)."""
    cells = np.full((80, 120), FREE, np.uint8)
    cells[0, :] = cells[-1, :] = cells[:, 0] = cells[:, -1] = OCCUPIED
    _box(cells, 4.0, 6.0, 2.5, 4.0)
    _box(cells, 1.0, 1.4, 1.0, 1.3)
    _box(cells, 3.2, 3.6, 1.1, 1.4)
    _box(cells, 4.6, 5.0, 0.6, 0.9)
    _box(cells, 2.6, 3.0, 3.6, 4.0)  # against the upper wall
    return FloorMap(cells, RES, (0.0, 0.0))


#: a loop round the L-room's boxes (x, z), clear of them by > 0.25 m
LOOP = [(0.6, 0.5), (2.5, 0.5), (5.3, 1.5), (3.6, 2.0), (2.2, 3.4), (0.6, 2.6)]


def corridor():
    """A 20 × 2 m corridor centred on (0, 0) with door recesses 0.8 m deep in the upper wall,
    all of different widths (so no shift or local turn maps the corridor onto itself), and
    their images under the 180° turn about the centre in the lower wall."""
    depth = round(0.8 / RES)
    cells = np.full((2 * depth + 42, 402), OCCUPIED, np.uint8)
    cells[depth + 1:depth + 41, 1:-1] = FREE
    for a, b in [(1.2, 1.6), (4.6, 5.6), (8.6, 9.3), (12.2, 13.8), (16.4, 17.7)]:
        cells[depth + 41:2 * depth + 41, round(a / RES):round(b / RES)] = FREE
    cells[:depth + 1, :] = cells[::-1, ::-1][:depth + 1, :]
    h, w = cells.shape
    return FloorMap(cells, RES, (-w * RES / 2, -h * RES / 2))


def drive(floor, amcl, robot, path, updates, seed, angles=RING, laps=1):
    """Follow ``path`` (``laps`` times round) feeding AMCL the odometry and a noisy scan of the
    true pose every 0.1 s until it has updated ``updates`` times; the position (m) and heading
    (rad) errors of :meth:`AMCL.estimate` after each update."""
    rng = np.random.default_rng(seed)
    follower = PathFollower(np.array(list(path) * laps + [path[0], path[1]]))
    errors = []
    while len(errors) < updates:
        v, w = follower.command(robot.pose)
        robot.step(v, w, 0.1)
        scan = simulate_scan(floor, robot.pose, angles, noise_sd=0.02, rng=rng)
        if amcl.update(robot.odometry, scan, angles):
            e = amcl.estimate()
            errors.append((float(np.linalg.norm(e[:2] - robot.pose[:2])),
                           abs(float(wrap(e[2] - robot.pose[2])))))
        assert follower._index < len(follower._dense) - 20, "the path ran out"
    return np.array(errors)


def _good(errors):
    """Which updates' estimates lie within 0.3 m and 15° of the truth."""
    return (errors[:, 0] < 0.3) & (errors[:, 1] < TOLERANCE)


def _converged_at(errors):
    """The first update from which the estimate stays within 0.3 m and 15° (None: never)."""
    good = _good(errors)
    bad = np.nonzero(~good)[0]
    first = 0 if not len(bad) else int(bad[-1]) + 1
    return first if first < len(errors) else None


# --- the simulated scan and the likelihood field ------------------------------------------


def test_scan_hits_the_walls_at_their_distance():
    floor = room()
    # from (1, 1.5) heading +x: ahead (+x) the box is not in the way (it spans z 0.5-1),
    # the wall's face is at x = 3.95; behind at x = 0.05; +z (a = −90°) at z = 2.95
    angles = np.array([0.0, math.pi, -math.pi / 2, math.pi / 2])
    r = simulate_scan(floor, np.array([1.0, 1.5, math.pi / 2]), angles)
    assert r == pytest.approx([2.95, 0.95, 1.45, 1.45], abs=0.01)
    # the box: from (2.75, 2) heading −z, its top face at z = 1.0
    assert simulate_scan(floor, np.array([2.75, 2.0, math.pi]), [0.0])[0] == pytest.approx(1.0, abs=0.01)
    # out of range, and through unknown cells
    assert simulate_scan(floor, np.array([1.0, 1.5, math.pi / 2]), [0.0], max_range=2.0)[0] == np.inf
    open_floor = FloorMap(np.full((20, 20), UNKNOWN, np.uint8), RES)
    assert np.isinf(simulate_scan(open_floor, np.array([0.5, 0.5, 0.0]), RING)).all()
    noisy = simulate_scan(floor, np.array([1.0, 1.5, 0.3]), RING, noise_sd=0.05,
                          rng=np.random.default_rng(0))
    clean = simulate_scan(floor, np.array([1.0, 1.5, 0.3]), RING)
    assert 0.02 < np.std(noisy - clean) < 0.08


def test_likelihood_field_prefers_the_true_pose():
    floor = room()
    field = LikelihoodField(floor)
    truth = np.array([1.2, 1.8, 0.4])
    scan = simulate_scan(floor, truth, RING, noise_sd=0.02, rng=np.random.default_rng(1))
    others = np.array([truth + [0.2, 0, 0], truth + [0, -0.2, 0], truth + [0, 0, math.radians(8)],
                       [2.8, 1.2, -2.0]])
    ll = field.log_likelihood(np.vstack([truth, others]), scan, RING)
    assert (ll[0] - ll[1:] > 10).all()  # nats; measured 55–210 (≥ 43 over 20 noise draws)
    # max-range (inf, nan) beams are skipped; an end point off the map scores z_rand/max_range
    assert field.log_likelihood(truth[None], np.full(60, np.inf), RING)[0] == 0.0
    skipped = np.where(np.arange(60) % 2 == 0, np.nan, scan)
    assert field.log_likelihood(truth[None], skipped, RING)[0] == pytest.approx(
        field.log_likelihood(truth[None], scan[1::2], RING[1::2])[0])
    off = field.log_likelihood(np.array([[1.0, 1.5, 0.0]]), [7.0], [0.0])[0]
    assert off == pytest.approx(math.log(0.05 / 8.0))


# --- the KLD count and the motion model ---------------------------------------------------


def test_kld_count_grows_with_the_bins_and_stays_within_its_bounds():
    k = np.arange(1, 2000)
    n = kld_sample_count(k, 0.05, 0.99, 500, 5000)
    assert n[0] == 500 and n[-1] == 5000 and (np.diff(n) >= 0).all()
    assert ((n >= 500) & (n <= 5000)).all()
    assert n[199] > n[99] > n[49] > 500  # k = 50, 100, 200: growing within the bounds
    # the formula is Wilson–Hilferty's chi-square quantile: with z = 2.326 (δ = 0.01) it is
    # χ²(k−1; 0.99)/(2ε) (Fox 2003)
    from scipy.stats import chi2

    for kk in (10, 100, 500):
        exact = chi2.ppf(0.99, kk - 1) / (2 * 0.05)
        assert kld_sample_count(kk, 0.05, 2.326, 1, 10**6) == pytest.approx(exact, rel=0.01)


def test_the_filter_sizes_its_sample_by_the_occupied_bins():
    floor = l_room()
    sizes = []
    for spread in (0.01, 0.5, 1.5):  # m: one bin, some, most of the room
        amcl = AMCL(floor, min_particles=300, max_particles=3000, seed=0)
        amcl.initialise_gaussian([3.0, 1.5, 0.3], spread, spread / 2, n=3000)
        amcl.resample()
        sizes.append(amcl.n)
    assert sizes[0] == 300 and sizes[0] < sizes[1] < sizes[2] <= 3000


@pytest.mark.parametrize("change", [(0.0, 1.0, 0.0), (0.0, 0.0, math.pi / 2),
                                    (0.6, 0.8, 0.7), (0.0, -0.5, 0.3)],
                         ids=["forward", "turn", "combined", "backwards"])
def test_motion_without_noise_moves_each_particle_by_the_odometry_change(change):
    """``change`` is (right, forward, turn) in the robot's frame at the first odometry."""
    amcl = AMCL(room(), noise=OdometryNoise(0, 0, 0, 0), seed=0)
    start = np.array([[1.0, 1.0, 0.0], [2.0, 1.5, math.pi / 2], [0.5, 2.5, -2.5]])
    amcl.particles, amcl.weights = start.copy(), np.full(3, 1 / 3)
    odom_a = np.array([3.0, 0.5, 1.0])
    right, forward, turn = change
    ha = odom_a[2]
    # forward is (sin h, cos h); right of it, heading h + 90°, is (cos h, −sin h)
    odom_b = odom_a + [forward * math.sin(ha) + right * math.cos(ha),
                       forward * math.cos(ha) - right * math.sin(ha), turn]
    no_scan = np.full(60, np.inf)  # no valid beam: the motion model alone
    assert not amcl.update(odom_a, no_scan, RING)  # the first call records the odometry
    assert amcl.update(odom_b, no_scan, RING)
    h = start[:, 2]
    expected = np.column_stack([start[:, 0] + forward * np.sin(h) + right * np.cos(h),
                                start[:, 1] + forward * np.cos(h) - right * np.sin(h),
                                wrap(h + turn)])
    assert amcl.particles[:, :2] == pytest.approx(expected[:, :2], abs=1e-9)
    assert wrap(amcl.particles[:, 2] - expected[:, 2]) == pytest.approx(0, abs=1e-9)
    # heading 0 drives along +z, π/2 along +x
    if change == (0.0, 1.0, 0.0):
        assert amcl.particles[0] == pytest.approx([1.0, 2.0, 0.0])
        assert amcl.particles[1] == pytest.approx([3.0, 1.5, math.pi / 2])


def test_small_motions_do_not_update_the_filter():
    amcl = AMCL(room(), seed=0)
    amcl.initialise_gaussian([2.0, 1.5, 0.0], 0.1, 0.1, n=500)
    before = amcl.particles.copy()
    scan = simulate_scan(room(), np.array([2.0, 1.5, 0.0]), RING)
    assert not amcl.update([2.0, 1.5, 0.0], scan, RING)
    assert not amcl.update([2.0, 1.7, 0.1], scan, RING)  # 0.2 m, 0.1 rad: below both
    assert (amcl.particles == before).all()
    assert amcl.update([2.0, 1.5, 0.25], scan, RING)  # 0.25 rad since the last update


# --- clusters -------------------------------------------------------------------------------


def test_clusters_split_separate_groups_and_join_across_the_heading_wrap():
    amcl = AMCL(l_room(), seed=0)
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.normal(1.0, 0.05, 300), rng.normal(1.0, 0.05, 300),
                         wrap(math.pi + rng.normal(0, 0.05, 300))])  # straddles ±π
    b = np.column_stack([rng.normal(4.0, 0.05, 100), rng.normal(1.5, 0.05, 100),
                         rng.normal(0.5, 0.05, 100)])
    amcl.particles, amcl.weights = np.vstack([a, b]), np.full(400, 1 / 400)
    clusters = amcl.clusters()
    assert [c["size"] for c in clusters] == [300, 100]
    assert [c["weight"] for c in clusters] == pytest.approx([0.75, 0.25])
    assert abs(wrap(clusters[0]["pose"][2] - math.pi)) < 0.02
    assert amcl.estimate()[:2] == pytest.approx([1.0, 1.0], abs=0.02)
    assert amcl.spread() == pytest.approx(math.sqrt(0.75 * 0.25) * math.hypot(3.0, 0.5), rel=0.05)


# --- AMCL -------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1])
def test_global_localisation_converges(seed):
    """From particles all over the room, 40 updates (~10 m of the loop) localise the robot.

    Measured over 40 seeds: within 0.3 m / 15° for good from the 1st–10th update, 5.5–8 cm
    and 1–2° off at the end (the robot is turning there, and the estimate lags), spread
    ≤ 0.1 m. With the thesis' 58° camera instead (60 beams over 58°), 20 of 20 seeds too, but
    only from the 21st–23rd update on, 9–12 cm off at the end.
    """
    floor = l_room()
    amcl = AMCL(floor, max_particles=3000, seed=seed)
    amcl.initialise_uniform()
    assert amcl.spread() > 1.0
    robot = Robot(floor, (*LOOP[0], math.pi / 2), noise=SMALL_DRIFT, seed=seed)
    errors = drive(floor, amcl, robot, LOOP, 40, seed)
    at = _converged_at(errors)
    assert at is not None and at <= 20
    assert errors[-1, 0] < 0.15 and errors[-1, 1] < math.radians(5)
    assert amcl.spread() < 0.3 and amcl.n < 1000


def test_a_symmetric_corridor_leaves_the_ends_indistinguishable():
    """The thesis' "AMCL fails in symmetric hallways". The corridor maps onto itself under the
    180° turn about its centre, so every pose and its image see the same scan (checked exactly
    on the particles). From a uniform start, 5 m of driving mid-corridor localises the robot
    up to that turn — and which of the two the filter then believes is a coin toss.

    One run does not reliably keep both modes at ≥ 15 % each: resampling a finite set lets
    one of two equally likely modes die at random, so the claim is asserted across 12 runs.
    Measured (seeds 0–11; 0–23): the belief is on the truth or its image (> 60 % of the
    weight) in 11 (23), the true end carries more in 5 (10), the image in 6 (13), and two
    clusters > 2 m apart keep ≥ 15 % each in 5 (7). The one run elsewhere is 3.9 m off along
    the corridor: recesses seen by a few beams pin x only loosely.
    """
    floor = corridor()
    assert (floor.cells == floor.cells[::-1, ::-1]).all()
    located = truth_wins = image_wins = bimodal = 0
    for seed in range(12):
        amcl = AMCL(floor, max_particles=3000, seed=seed)
        amcl.initialise_uniform()
        robot = Robot(floor, (-8.0, 0.3, math.pi / 2), noise=SMALL_DRIFT, seed=seed)
        drive(floor, amcl, robot, [(-8.0, 0.3), (-1.0, 0.3)], 20, seed)
        truth, image = robot.pose[:2], -robot.pose[:2]
        clusters = amcl.clusters()
        at_truth = sum(c["weight"] for c in clusters if np.linalg.norm(c["pose"][:2] - truth) < 0.5)
        at_image = sum(c["weight"] for c in clusters if np.linalg.norm(c["pose"][:2] - image) < 0.5)
        if at_truth + at_image > 0.6:
            located += 1
            truth_wins += at_truth > at_image
            image_wins += at_image > at_truth
        two = [c for c in clusters if c["weight"] >= 0.15]
        bimodal += len(two) >= 2 and np.linalg.norm(two[0]["pose"][:2] - two[1]["pose"][:2]) > 2
        if seed == 0:  # the sensor model cannot tell a particle from its image
            scan = simulate_scan(floor, robot.pose, RING, noise_sd=0.02, rng=np.random.default_rng(0))
            p = amcl.particles
            image_p = np.column_stack([-p[:, 0], -p[:, 1], wrap(p[:, 2] + math.pi)])
            assert (amcl.likelihood.log_likelihood(p, scan, RING)
                    == amcl.likelihood.log_likelihood(image_p, scan, RING)).all()
    assert located >= 10, located
    assert truth_wins >= 3 and image_wins >= 3, (truth_wins, image_wins)
    assert bimodal >= 2, bimodal


def _kidnap(seed=3, **params):
    """Localise on the loop (30 updates), teleport the robot to the loop's corner farthest from
    it (the odometry knows nothing) and drive on from there: the errors of the next 40 updates."""
    floor = l_room()
    amcl = AMCL(floor, max_particles=3000, seed=seed, **params)
    amcl.initialise_uniform()
    robot = Robot(floor, (*LOOP[0], math.pi / 2), noise=SMALL_DRIFT, seed=seed)
    before = drive(floor, amcl, robot, LOOP, 30, seed, laps=3)
    assert _good(before[-5:]).all()
    far = int(np.argmax(np.linalg.norm(np.array(LOOP) - robot.pose[:2], axis=1)))
    rest = LOOP[far:] + LOOP[:far]
    robot.pose = np.array([*rest[0], math.atan2(rest[1][0] - rest[0][0], rest[1][1] - rest[0][1])])
    assert np.linalg.norm(amcl.estimate()[:2] - robot.pose[:2]) > 2.5
    return drive(floor, amcl, robot, rest, 40, seed + 1, laps=4)


def test_a_kidnapped_robot_is_found_again_with_augmented_mcl():
    """Random particles come once w_fast falls below w_slow. After only 30 updates Nav2's
    α_slow = 0.001 still leaves w_slow near the uniform start's average weight (~5 % of the
    converged one), so w_fast, losing 10 % an update, needs ~30 updates to get below it; and
    kidnapped to this corner the lost cloud meanwhile settles where the scan fits moderately,
    above w_slow, and is never flagged (measured with 0.001: no recovery within 150 updates,
    6 seeds of 6; kidnapped to the loop's (2.2, 3.4) instead, recovered after 47–52 updates,
    10 of 10). α_slow = 0.01 lets w_slow forget the start within the 30 updates, as 0.001
    does over a long run. Measured over 10 seeds: random particles from the 13th–14th update
    after the kidnapping, within 0.3 m / 15° for good from the 17th–24th, ≤ 7.5 cm off over
    the last 5.
    """
    errors = _kidnap(alpha_slow=0.01)
    at = _converged_at(errors)
    assert at is not None and at <= 32, at
    assert (errors[-5:, 0] < 0.15).all()


def test_without_augmented_mcl_the_kidnapped_robot_stays_lost():
    """Recovery off (α_slow = α_fast = 0). Measured over 10 seeds: not one of the 40 updates
    after the kidnapping within 0.3 m / 15°, ≥ 1.15 m off over the last 10 (and no recovery
    within 100)."""
    errors = _kidnap(alpha_slow=0.0, alpha_fast=0.0)
    assert not _good(errors).any()
    assert (errors[-10:, 0] > 0.5).all()


def test_the_same_seed_gives_the_same_particles():
    floor = l_room()

    def run(seed):
        amcl = AMCL(floor, max_particles=1000, seed=seed)
        amcl.initialise_uniform()
        robot = Robot(floor, (*LOOP[0], math.pi / 2), noise=SMALL_DRIFT, seed=0)
        drive(floor, amcl, robot, LOOP, 5, 0)
        return amcl.particles.copy(), amcl.weights.copy()

    (p1, w1), (p2, w2), (p3, _) = run(7), run(7), run(8)
    assert p1.shape == p2.shape and (p1 == p2).all() and (w1 == w2).all()
    assert p1.shape != p3.shape or not np.allclose(p1, p3)


def test_bad_use_is_refused():
    with pytest.raises(DataError, match="no free cell"):
        AMCL(FloorMap(np.full((5, 5), OCCUPIED, np.uint8), RES))
    with pytest.raises(DataError, match="min"):
        AMCL(room(), min_particles=600, max_particles=500)
    with pytest.raises(RuntimeError, match="initialise"):
        AMCL(room()).update([0, 0, 0], np.ones(4), RING[:4])
