"""The particle filter that fuses a visual fix with the wheel odometry (issue 23): it must
reject an isolated wrong fix, converge from a wrong start when the fixes agree, and beat the
fixes themselves while the robot drives."""

from __future__ import annotations

import math

import numpy as np
import pytest

from geoloss.navigation.fusion import NetworkParticleFilter, VisualFixFilter
from geoloss.navigation.robot import _decompose, wrap


def _converged(pose, seed=0, **kw):
    f = VisualFixFilter(sigma_p=0.2, sigma_h=0.1, seed=seed, **kw)
    rng = np.random.default_rng(seed + 100)
    for _ in range(10):  # a standing robot, fixes with the fix's own error
        f.correct(pose + rng.normal(0, [0.2, 0.2, 0.1]))
    return f


def test_an_isolated_outlier_fix_is_rejected_and_moves_nothing():
    pose = np.array([1.0, 2.0, 0.3])
    f = _converged(pose)
    before = f.estimate()
    assert np.hypot(*(before[:2] - pose[:2])) < 0.15
    # 0.8 m and 34° off (4σ, 6σ): a plain Gaussian likelihood accepts it and pulls the estimate
    # 0.10 m towards it (measured with ε → 0); the outlier term keeps every particle's weight at
    # about ε·u, so the estimate stays put to well within the fix's σ
    assert not f.correct(pose + np.array([0.8, 0.0, 0.6]))
    after = f.estimate()
    assert np.hypot(*(after[:2] - before[:2])) < 0.02 and abs(wrap(after[2] - before[2])) < 0.02
    assert not f.correct(np.array([4.0, -1.0, 2.5]))  # 4.2 m and 126° off
    assert f.rejected == 2 and f.resets == 0
    assert f.correct(pose + np.array([0.1, -0.1, 0.05]))  # the next good fix is accepted again


def test_two_disagreeing_outliers_in_a_row_do_not_reset_the_cloud():
    pose = np.array([0.0, 0.0, 0.0])
    f = _converged(pose, reset_after=2)
    f.correct(np.array([3.0, 3.0, 1.0]))
    f.correct(np.array([-3.0, 2.0, -2.0]))  # rejected too, but 6 m from the previous one
    assert f.resets == 0 and np.hypot(*f.estimate()[:2]) < 0.15


def test_the_filter_converges_from_a_wrong_start_when_the_fixes_agree():
    truth = np.array([2.0, -1.0, 1.0])
    f = VisualFixFilter(sigma_p=0.2, sigma_h=0.1, seed=3)
    f.initialise(np.array([-2.0, 3.0, -2.0]), 0.1, 0.05)  # confidently 5.7 m and 172° wrong
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(15):
        f.correct(truth + rng.normal(0, [0.2, 0.2, 0.1]))
        errors.append(np.hypot(*(f.estimate()[:2] - truth[:2])))
    assert f.resets >= 1  # the consistent rejected fixes reset the cloud …
    assert errors[0] > 3 and max(errors[-5:]) < 0.25  # … and it ends where the fixes are
    assert abs(wrap(f.estimate()[2] - truth[2])) < 0.15


def test_fusing_beats_the_fixes_alone_along_a_drive():
    rng = np.random.default_rng(0)
    f = VisualFixFilter(sigma_p=0.3, sigma_h=0.2, seed=1)
    pose, odometry = np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 0.0])
    fix_err, fused_err = [], []
    for step in range(120):  # 0.05 m a step along a slow left curve
        new = np.array([pose[0] + 0.05 * math.sin(pose[2]), pose[1] + 0.05 * math.cos(pose[2]),
                        float(wrap(pose[2] + 0.01))])
        new_odometry = odometry + (new - pose) * (1 + rng.normal(0, 0.03))
        if f.initialised:
            f.predict(*_decompose(odometry, new_odometry))
        pose, odometry = new, new_odometry
        fix = pose + rng.normal(0, [0.3, 0.3, 0.2])
        if step % 10 == 5:
            fix = fix + np.array([3.0, -2.0, 2.0])  # one in ten is far off
        f.correct(fix)
        if step >= 20:
            fix_err.append(np.hypot(*(fix[:2] - pose[:2])))
            fused_err.append(np.hypot(*(f.estimate()[:2] - pose[:2])))
    assert np.median(fused_err) < 0.5 * np.median(fix_err)
    assert max(fused_err) < 0.4  # no outlier dragged it off


def test_the_localiser_interface_waits_for_the_camera_and_reports_acceptance():
    class Predictor:
        def __init__(self):
            self.poses = iter([np.array([1.0, 1.0, 0.0])] * 3 + [np.array([5.0, 5.0, 2.0])])

        def floor_poses(self, frames):
            return [next(self.poses)]

    class Frame:
        rgb = None

    loc = NetworkParticleFilter(Predictor(), 0.2, 0.1, seed=0)
    loc.reset(np.array([9.0, 9.0, 0.0]))  # the true start is ignored: the camera must find it
    for _ in range(3):
        estimate = loc.update(np.zeros(3), Frame(), None)
        assert loc.accepted_last
    assert np.hypot(estimate[0] - 1, estimate[1] - 1) < 0.2
    loc.update(np.zeros(3), Frame(), None)
    assert not loc.accepted_last


def test_bad_options_are_refused():
    with pytest.raises(ValueError, match="outlier must lie in"):
        VisualFixFilter(outlier=1.0)
    with pytest.raises(ValueError, match="must be > 0"):
        VisualFixFilter(sigma_p=0)


def _empty_room():
    """A walled 6 m × 6 m room's robot and planner maps (inflated by the Kobuki's radius, and
    by 0.1 m more)."""
    from geoloss.navigation.floormap import FREE, FloorMap
    from geoloss.navigation.robot import KOBUKI

    cells = np.full((120, 120), FREE, np.uint8)
    cells[[0, -1], :] = cells[:, [0, -1]] = 1
    floor = FloorMap(cells, 0.05, (0.0, 0.0))
    return floor.inflate(KOBUKI.radius), floor.inflate(KOBUKI.radius + 0.1)


class Blind:
    """A camera that sees nothing (the localisers below ignore the frame)."""

    def view(self, pose, previous=None):
        return None


def test_the_robot_turns_on_the_spot_until_its_localiser_is_localised():
    from geoloss.navigation.navigate import navigate

    robot_map, plan_map = _empty_room()

    class Slow:  # knows the truth, but says it is localised only from its 6th frame on
        name = "slow"

        def reset(self, start):
            self.frames = 0

        @property
        def localised(self):
            return self.frames >= 6

        def update(self, odometry, frame, truth):
            self.frames += 1
            return np.asarray(truth, float).copy()

    start, goal = np.array([1.5, 1.5, 0.0]), np.array([4.5, 4.5])
    waited = navigate(Slow(), Blind(), robot_map, plan_map, start, goal, localise_first=5.0)
    hurried = navigate(Slow(), Blind(), robot_map, plan_map, start, goal)
    assert waited.success and hurried.success
    # 5 more camera frames at 5 Hz = 1 s on the spot before it moved, then the same drive
    still = np.hypot(*(waited.truth[:, :2] - start[:2]).T) < 1e-9
    assert still[: int(np.argmin(still))].size >= 10 and waited.time_s > hurried.time_s
    assert abs(waited.truth[int(np.argmin(still)) - 1, 2] - start[2]) > 0.2  # it turned meanwhile


def test_refined_fixes_start_from_the_belief_and_count_only_accepted_refinements():
    from geoloss.geometry import yaw_pitch_quat
    from geoloss.navigation.fusion import CameraParticleFilter, RefinedFixes, StructureFixes

    truth = np.array([1.0, 2.0, 0.5])

    class Refiner:  # lands on the truth from within 1 m of it, else refuses (as a refiner
        def __init__(self):  # that fails from far off)
            self.starts = []

        def refine(self, image, p, q):
            self.starts.append(np.array([p[0], p[2]]))
            if np.hypot(p[0] - truth[0], p[2] - truth[1]) > 1.0:
                return {"accepted": False, "p": p, "q": q}
            return {"accepted": True, "p": np.array([truth[0], 0.45, truth[1]]),
                    "q": yaw_pitch_quat(np.asarray(truth[2]))}

    class Network:  # 0.6 m off: close enough for the refiner
        def floor_poses(self, frames):
            return [truth + np.array([0.6, 0.0, 0.4])]

    class Frame:
        rgb = None

    refiner = Refiner()
    fixes = RefinedFixes(refiner, Network())
    fix = fixes(Frame(), None)  # no belief yet: from the network's pose
    assert np.allclose(fix[:2], truth[:2]) and abs(wrap(fix[2] - truth[2])) < 1e-6
    assert np.allclose(refiner.starts[-1], (truth + [0.6, 0, 0])[:2])
    assert np.allclose(fixes(Frame(), truth + [0.1, 0.1, 0])[:2], truth[:2])
    assert np.allclose(refiner.starts[-1], (truth + [0.1, 0.1, 0])[:2])  # the belief goes first
    assert RefinedFixes(refiner)(Frame(), truth + [3.0, 0, 0]) is None  # refused, no network
    loc = CameraParticleFilter(RefinedFixes(refiner), 0.05, 0.05, name="refined")
    loc.reset(truth)
    assert np.isnan(loc.update(np.zeros(3), Frame(), None)).all()  # no belief, no network: no fix
    assert not loc.accepted_last

    class Structure:
        def __init__(self, ok):
            self.ok = ok

        def localize(self, image):
            return {"success": self.ok, "p": np.array([truth[0], 1.2, truth[1]]),
                    "q": yaw_pitch_quat(np.asarray(truth[2]))}

    assert np.allclose(StructureFixes(Structure(True))(Frame(), None)[:2], truth[:2])
    assert StructureFixes(Structure(False))(Frame(), None) is None


def test_a_localiser_without_a_belief_yet_is_waited_for_not_taken_as_arrived():
    """A camera localiser's estimate is NaN until its first fix: the robot turns on the spot
    meanwhile (``localise_first``), then drives; given no time to wait it stays put and fails
    (it cannot plan from nowhere) instead of counting a NaN distance as arrived."""
    from geoloss.navigation.navigate import navigate

    robot_map, plan_map = _empty_room()

    class LateFix:  # no belief for its first 4 frames, then the truth
        name = "late"

        def reset(self, start):
            self.frames = 0

        def update(self, odometry, frame, truth):
            self.frames += 1
            return np.full(3, np.nan) if self.frames <= 4 else np.asarray(truth, float).copy()

    start, goal = np.array([1.5, 1.5, 0.0]), np.array([4.5, 4.5])
    waited = navigate(LateFix(), Blind(), robot_map, plan_map, start, goal, localise_first=5.0)
    assert waited.success and waited.final_error_m < 0.3
    assert np.isfinite(waited.estimate_error_m)  # the steps without a belief are left out
    hurried = navigate(LateFix(), Blind(), robot_map, plan_map, start, goal)
    assert not hurried.success and hurried.driven_m == 0.0


def test_the_error_while_driving_is_measured_in_heading_as_in_position():
    from geoloss.navigation.navigate import episodes_table, heading_error_deg, navigate

    robot_map, plan_map = _empty_room()

    class Turned:  # the true position, the heading 5° off (wrapped through ±180° at the start)
        name = "turned"

        def reset(self, start):
            pass

        def update(self, odometry, frame, truth):
            return np.asarray(truth, float) + [0.0, 0.0, math.radians(5.0)]

    start, goal = np.array([1.5, 1.5, math.pi - 0.01]), np.array([4.5, 4.5])
    drive = navigate(Turned(), Blind(), robot_map, plan_map, start, goal)
    # between frames the belief moves with the noisy odometry: a drift of a fraction of a degree
    assert drive.estimate_heading_deg == pytest.approx(5.0, abs=1.0)
    assert drive.estimate_error_m < 0.05
    row = episodes_table([drive]).loc["turned"]
    assert row.estimate_heading_deg == pytest.approx(drive.estimate_heading_deg)
    # 179° and −179° are 2° apart, and a step without a belief has no error
    errors = heading_error_deg(np.array([[0, 0, math.radians(179)], [0, 0, 0]]),
                               np.array([[0, 0, math.radians(-179)], [np.nan] * 3]))
    assert errors[0] == pytest.approx(2.0) and np.isnan(errors[1])


def test_structure_and_refined_fixes_localise_only_every_nth_frame():
    from geoloss.geometry import yaw_pitch_quat
    from geoloss.navigation.fusion import RefinedFixes, StructureFixes
    from geoloss.scenes.cameras import get_camera

    class Structure:
        def __init__(self):
            self.cameras = []

        def localize(self, image, camera=None):
            self.cameras.append(camera)
            return {"success": True, "p": np.array([1.0, 0.45, 2.0]), "q": yaw_pitch_quat(np.asarray(0.5))}

    class Frame:
        rgb = None

    structure = Structure()
    kinect = get_camera("kinect_turtlebot").scaled(0.25)
    fixes = StructureFixes(structure, camera=kinect, every=3)
    got = [fixes(Frame(), None) is not None for _ in range(7)]
    assert got == [True, False, False, True, False, False, True]
    assert structure.cameras[0].width == kinect.width  # the query's own camera, not the model's

    class Refiner:
        def refine(self, image, p, q):
            return {"accepted": True, "p": p, "q": q}

    refined = RefinedFixes(Refiner(), every=2)
    belief = np.array([1.0, 2.0, 0.3])
    assert [refined(Frame(), belief) is not None for _ in range(4)] == [True, False, True, False]
    with pytest.raises(ValueError, match="every must be a positive number"):
        StructureFixes(structure, every=0)


def test_a_new_drive_refines_its_first_frame_whatever_the_drive_before_it_left():
    """Every drive of chapter 3.3 starts afresh (``reset``): a fix every 3rd frame counted on
    from the last drive would make which frames a drive refines depend on how long the drive
    before it was — the drives could then not be split over processes with the same episodes."""
    from geoloss.navigation.fusion import CameraParticleFilter, RefinedFixes, StructureFixes

    class Refiner:
        def refine(self, image, p, q):
            return {"accepted": True, "p": p, "q": q}

    class Frame:
        rgb = None

    class Predictor:
        def floor_poses(self, frames):
            return np.array([[1.0, 2.0, 0.3]])

    for fixes in (RefinedFixes(Refiner(), Predictor(), every=3),
                  StructureFixes(type("S", (), {"localize": lambda self, image: {
                      "success": True, "p": np.array([1.0, 0.45, 2.0]), "q": np.array([1.0, 0, 0, 0])}})(), every=3)):
        localiser = CameraParticleFilter(fixes, 0.1, 0.1)
        localiser.reset(np.zeros(3))
        for k in range(2):  # a drive of two frames: refined, not refined
            localiser.update(np.array([0.01 * k, 0.0, 0.0]), Frame(), np.zeros(3))
        localiser.reset(np.zeros(3))
        localiser.update(np.zeros(3), Frame(), np.zeros(3))
        assert localiser.accepted_last, type(fixes).__name__  # the new drive's first frame has its fix


def test_a_filter_fed_every_few_frames_is_localised_between_its_fixes():
    """With fixes on every 3rd frame, an accepted fix keeps the filter localised through the two
    frames without one (it would otherwise never say so, and a robot waiting for it would spin
    until its time ran out); a failed attempt ends it."""
    from geoloss.navigation.fusion import CameraParticleFilter

    truth = np.array([1.0, 2.0, 0.5])

    class EveryThird:
        every = 3

        def __init__(self):
            self.frames, self.fail = 0, False

        def __call__(self, frame, belief):
            self.frames += 1
            if (self.frames - 1) % 3 or self.fail:
                return None
            return truth.copy()

    fixes = EveryThird()
    loc = CameraParticleFilter(fixes, 0.05, 0.05, seed=0)
    loc.reset(truth)
    states = [loc.update(np.zeros(3), None, truth) is not None and loc.localised for _ in range(6)]
    assert states == [True] * 6
    fixes.fail = True  # frame 7 is an attempt, and it fails
    loc.update(np.zeros(3), None, truth)
    assert not loc.localised


def test_a_camera_localiser_runs_on_a_recording_open_loop():
    """``camera_trace`` (the hallway's camera column, beside ``amcl_trace``): a drive along a line
    whose odometry drifts, fixes from the frames every 4th frame (the true pose, one of them 3 m
    off): the localiser has no estimate before its first fix, then follows the truth to within a
    few cm at the end, the outlier rejected; ``amcl_summary`` reads its trace."""
    from geoloss.experiments.navigation import amcl_summary, camera_trace
    from geoloss.navigation.bags import DriveRecording
    from geoloss.navigation.fusion import CameraParticleFilter

    n = 60
    t = np.arange(n) / 3.0
    truth = np.stack([np.linspace(14.0, 30.0, n), np.full(n, 2.0), np.zeros(n)], axis=1)
    odometry = truth.copy()
    odometry[:, 0] = 14.0 + (truth[:, 0] - 14.0) * 1.05  # 5 % too long
    odometry[:, 2] = np.linspace(0.0, 0.1, n)  # and turning slowly
    images = [np.full((4, 4, 3), i, np.uint8) for i in range(n)]
    recording = DriveRecording(t, odometry, truth, t, images, None, {}, ground_truth_times_s=t)

    class FromTheFrame:
        every = 4

        def __call__(self, frame, belief):
            i = int(frame[0, 0, 0])
            if i % 4 != 2:
                return None
            fix = truth[i].copy()
            if i == 30:
                fix[1] += 3.0  # a wrong fix, the hallway's other end of a symmetry
            return fix

    trace = camera_trace(CameraParticleFilter(FromTheFrame(), 0.05, 0.03, seed=0), recording)
    assert list(trace.columns) == ["t", "accepted", "spread_m", "error_m", "yaw_error_deg"]
    assert trace.error_m.iloc[:2].isna().all() and trace.error_m.iloc[2:].notna().all()
    assert not trace.accepted.iloc[30] and trace.accepted.iloc[34]
    assert trace.error_m.iloc[-1] < 0.1 and trace.error_m.iloc[31:34].max() < 0.5
    summary = amcl_summary({"hallway": trace})
    assert summary.loc["hallway", "final_error_m"] == pytest.approx(trace.error_m.iloc[-1])
    assert "final_clusters" not in summary


def _hallway_drive(n: int = 96, speed: float = 0.5, fps: float = 3.0):
    """A straight hallway drive along x (true poses, exact odometry) at ``speed`` m/s."""
    x = 14.0 + speed * np.arange(n) / fps
    truth = np.stack([x, np.full(n, 4.5), np.full(n, math.pi / 2)], axis=1)
    return truth, truth.copy()


def test_a_streak_of_rejected_fixes_is_compared_after_the_odometry_moved_it():
    """Sensor resetting in a hallway driven at 0.5 m/s with a fix every 4th frame at 3 Hz:
    consecutive right fixes lie 0.67 m apart, beyond ``agree_m`` (0.5 m) unless the streak is
    moved by the odometry between them. A cloud started 4 m off (a wrong first fix, one door
    period away) must reset onto the agreeing fixes; comparing the raw fixes it never did."""
    truth, odometry = _hallway_drive()
    f = VisualFixFilter(sigma_p=0.1, sigma_h=0.1, seed=0)
    f.correct(truth[0] + [4.0, 0.0, 0.0])  # the wrong first fix
    for i in range(1, len(truth)):
        f.predict(*_decompose(odometry[i - 1], odometry[i]))
        if i % 4 == 0:
            f.correct(truth[i])
    assert f.resets >= 1
    assert math.dist(f.estimate()[:2], truth[-1][:2]) < 0.2


def _periodic_fixes(truth: np.ndarray, every: int = 4, seed: int = 0):
    """Fixes as refinement gives them in a hallway of identical doors (the West Wing's in
    chapter 0.4: about a third one door period off): right (σ 5 cm) two times in three,
    otherwise one door period (4 m) ahead — later behind —, and the very first fix is wrong;
    never three right ones in a row, which a single filter would need to reset."""
    rng = np.random.default_rng(seed)
    fixes, offset = {}, 4.0
    for k, i in enumerate(range(0, len(truth), every)):
        wrong = k % 3 == 0
        shift = [offset if wrong else 0.0, 0.0, 0.0]
        fixes[i] = truth[i] + shift + np.r_[rng.normal(0, 0.05, 2), 0.0]
        if k % 12 == 11:
            offset = -offset
    return fixes


def test_several_hypotheses_find_the_right_door_where_one_filter_keeps_the_wrong():
    """The hallway's repeating doors (issue 23's hallway drive): the first fix is one door
    period off and later wrong fixes come in bursts. One filter initialised on the wrong door
    takes the right fixes as outliers it would reset from only when three in a row agree —
    the wrong ones between confirm it — and a bank of hypotheses scores each place by
    the fixes that agree with it lately and ends on the right door. Both see the same fixes."""
    from geoloss.navigation.fusion import CameraParticleFilter

    truth, odometry = _hallway_drive()
    fixes = _periodic_fixes(truth)

    class Fixes:
        def __init__(self):
            self.i = -1

        def __call__(self, frame, belief):
            self.i += 1
            return fixes.get(self.i)

    ends = {}
    for hypotheses in (1, 4):
        loc = CameraParticleFilter(Fixes(), 0.1, 0.1, seed=0, hypotheses=hypotheses)
        loc.reset(np.full(3, np.nan))
        for i in range(len(truth)):
            est = loc.update(odometry[i], None, truth[i])
        ends[hypotheses] = math.dist(est[:2], truth[-1][:2])
        assert len(loc._bank) <= hypotheses
    assert ends[4] < 0.2, ends
    assert ends[1] > 3.0, ends  # the single filter is fooled on the same fixes


def test_refined_fixes_independent_of_the_belief_start_from_the_global_localiser():
    from geoloss.navigation.fusion import RefinedFixes

    class Refiner:
        def __init__(self):
            self.starts = []

        def refine(self, image, p, q):
            self.starts.append(np.array([p[0], p[2]]))
            return {"accepted": True, "p": p, "q": q}

    class Retrieval:
        def floor_poses(self, frames):
            assert isinstance(frames[0], np.ndarray)  # a recording's image, passed as it is
            return [np.array([5.0, 1.0, 0.0])]

    refiner = Refiner()
    fix = RefinedFixes(refiner, Retrieval(), from_belief=False)(np.zeros((4, 4, 3), np.uint8), np.array([9.0, 9.0, 0.0]))
    assert len(refiner.starts) == 1 and np.allclose(refiner.starts[0], [5.0, 1.0]) and np.allclose(fix[:2], [5.0, 1.0])
    with pytest.raises(ValueError, match="predictor"):
        RefinedFixes(refiner, None, from_belief=False)
