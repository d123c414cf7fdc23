"""The pose convention: round trips through every dataset convention, errors, alignment."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from geoloss import geometry as g

finite = st.floats(-50, 50, allow_nan=False, allow_infinity=False)
positions = arrays(np.float64, 3, elements=finite)
raw_quats = arrays(np.float64, 4, elements=st.floats(-1, 1, allow_nan=False)).filter(
    lambda v: np.linalg.norm(v) > 0.1
)


def same_rotation(q1, q2, tol=1e-7):
    return abs(abs(np.dot(g.normalize_quat(q1), g.normalize_quat(q2))) - 1) < tol


@given(positions, raw_quats)
def test_matrix_round_trip(p, q):
    p2, q2 = g.matrix_to_pose(g.pose_to_matrix(p, q))
    np.testing.assert_allclose(p2, p, atol=1e-9)
    assert same_rotation(q2, q)
    assert q2[0] >= 0


@given(positions, raw_quats)
def test_7scenes_round_trip(p, q):
    p2, q2 = g.from_7scenes(g.to_7scenes(p, q))
    np.testing.assert_allclose(p2, p, atol=1e-9)
    assert same_rotation(q2, q)


@given(positions, raw_quats)
def test_cambridge_round_trip_and_meaning(p, q):
    xyz, wpqr = g.to_cambridge(p, q)
    np.testing.assert_allclose(xyz, p)
    # W P Q R is world-to-camera: it is the transpose of our camera-to-world rotation
    np.testing.assert_allclose(g.quat_to_matrix(wpqr), g.quat_to_matrix(q).T, atol=1e-9)
    p2, q2 = g.from_cambridge(xyz, wpqr)
    np.testing.assert_allclose(p2, p, atol=1e-9)
    assert same_rotation(q2, q)


@given(positions, raw_quats)
def test_colmap_round_trip_and_meaning(p, q):
    qvec, tvec = g.to_colmap(p, q)
    # COLMAP: X_cam = R_w2c X + t, so the camera centre maps to the origin
    np.testing.assert_allclose(g.quat_to_matrix(qvec) @ p + tvec, 0, atol=1e-7)
    p2, q2 = g.from_colmap(qvec, tvec)
    np.testing.assert_allclose(p2, p, atol=1e-7)
    assert same_rotation(q2, q)


@given(positions, raw_quats)
def test_opengl_round_trip_and_forward_axis(p, q):
    T_gl = g.to_opengl(p, q)
    # the OpenGL camera looks along its -z axis: that must be our view direction
    np.testing.assert_allclose(-T_gl[:3, 2], g.view_direction(q), atol=1e-9)
    p2, q2 = g.from_opengl(T_gl)
    np.testing.assert_allclose(p2, p, atol=1e-9)
    assert same_rotation(q2, q)


@given(raw_quats, raw_quats)
def test_q_equiv_minus_q(q1, q2):
    assert g.rotation_error_deg(q1, -q1) == pytest.approx(0, abs=1e-5)
    e = g.rotation_error_deg(q1, q2)
    assert g.rotation_error_deg(-q1, q2) == pytest.approx(e, abs=1e-6)
    assert g.rotation_error_deg(q1, -q2) == pytest.approx(e, abs=1e-6)
    assert 0 <= e <= 180 + 1e-9
    np.testing.assert_allclose(g.quat_to_matrix(q1), g.quat_to_matrix(-q1), atol=1e-12)


def test_rotation_error_known_angle():
    q0 = np.array([1.0, 0, 0, 0])
    angle = np.radians(30)
    q30 = np.array([np.cos(angle / 2), 0, np.sin(angle / 2), 0])
    assert g.rotation_error_deg(q30, q0) == pytest.approx(30)
    # not normalised on input: still 30°
    assert g.rotation_error_deg(3 * q30, 0.5 * q0) == pytest.approx(30)


def test_position_error_batched():
    p_hat = np.array([[0, 0, 0], [1, 2, 2]], float)
    p = np.zeros((2, 3))
    np.testing.assert_allclose(g.position_error(p_hat, p), [0, 3])


def test_view_direction_and_yaw():
    identity = np.array([1.0, 0, 0, 0])
    np.testing.assert_allclose(g.view_direction(identity), [0, 0, 1])
    assert g.yaw(identity) == pytest.approx(0)
    # rotate 90° about world y (up): the camera now looks along +x
    q = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])
    np.testing.assert_allclose(g.view_direction(q), [1, 0, 0], atol=1e-12)
    assert g.yaw(q) == pytest.approx(np.pi / 2)


def test_world_to_camera_puts_point_ahead_on_z():
    q = np.array([np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0])  # looks along +x
    p = np.array([1.0, 1.5, 2.0])
    X = p + 3 * g.view_direction(q)
    np.testing.assert_allclose(g.world_to_camera(p, q, X[None]), [[0, 0, 3]], atol=1e-12)


def test_matrix_to_quat_rejects_non_rotations():
    with pytest.raises(ValueError, match="orthonormal"):
        g.matrix_to_quat(np.diag([1.0, 2.0, 1.0]))
    with pytest.raises(ValueError, match="orthonormal"):
        g.matrix_to_quat(np.diag([1.0, 1.0, -1.0]))  # a reflection
    with pytest.raises(ValueError, match="NaN"):
        g.matrix_to_quat(np.full((3, 3), np.nan))
    with pytest.raises(ValueError):
        g.normalize_quat(np.zeros(4))


@settings(max_examples=50)
@given(raw_quats, positions, st.floats(0.1, 10))
def test_umeyama_recovers_similarity(q, t, s):
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    R = g.quat_to_matrix(q)
    dst = s * src @ R.T + t
    sim = g.umeyama(src, dst)
    assert sim.s == pytest.approx(s, rel=1e-6)
    np.testing.assert_allclose(sim.R, R, atol=1e-6)
    np.testing.assert_allclose(sim.apply_points(src), dst, atol=1e-6)
    np.testing.assert_allclose(sim.inverse().apply_points(dst), src, atol=1e-6)


def test_umeyama_aligns_camera_poses():
    rng = np.random.default_rng(1)
    p = rng.normal(size=(10, 3))
    q = g.canonical_quat(rng.normal(size=(10, 4)))
    true = g.Sim3(2.0, g.quat_to_matrix([0.9, 0.1, 0.3, -0.2]), np.array([1.0, -2.0, 0.5]))
    p_world, q_world = true.apply_poses(p, q)
    est = g.umeyama(p, p_world)
    p2, q2 = est.apply_poses(p, q)
    np.testing.assert_allclose(p2, p_world, atol=1e-9)
    assert np.all(g.rotation_error_deg(q2, q_world) < 1e-5)


def test_umeyama_rejects_degenerate_input():
    line = np.outer(np.arange(5.0), [1, 0, 0])
    with pytest.raises(ValueError, match="collinear"):
        g.umeyama(line, line)
    with pytest.raises(ValueError):
        g.umeyama(np.zeros((2, 3)), np.zeros((2, 3)))


def test_rotation_error_is_exact_for_tiny_angles():
    assert g.rotation_error_deg([1.0, 0, 0, 0], [1.0, 0, 0, 0]) == 0.0
    tiny = np.radians(1e-7)
    q = np.array([np.cos(tiny / 2), np.sin(tiny / 2), 0, 0])
    assert g.rotation_error_deg(q, [1.0, 0, 0, 0]) == pytest.approx(1e-7, rel=1e-6)


def test_a_pycolmap_rigid3d_converts_like_colmap_qvec_tvec():
    """``from_rigid3d`` (what SfM models and PnP return) agrees with the text format's
    ``from_colmap``: the camera centre is ``-R^T t`` and the quaternion the inverse rotation."""
    pycolmap = pytest.importorskip("pycolmap")
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(5)
    for _ in range(5):
        R_w2c = Rotation.random(random_state=int(rng.integers(1000))).as_matrix()
        t = rng.normal(0, 2, 3)
        T = pycolmap.Rigid3d(np.c_[R_w2c, t])
        qvec, tvec = g.rigid3d_to_colmap(T)
        np.testing.assert_allclose(tvec, t, atol=1e-12)
        p, q = g.from_rigid3d(T)
        p2, q2 = g.from_colmap(qvec, tvec)
        np.testing.assert_allclose(p, -R_w2c.T @ t, atol=1e-9)
        np.testing.assert_allclose(p, p2, atol=1e-12)
        assert g.rotation_error_deg(q, q2) < 1e-6
        np.testing.assert_allclose(g.quat_to_matrix(q), R_w2c.T, atol=1e-9)


def test_look_at_and_yaw_pitch_are_level_cameras():
    p = np.array([1.0, 1.5, 2.0])
    q = g.look_at(p, p + [3.0, 0.0, 4.0])
    R = g.quat_to_matrix(q)
    np.testing.assert_allclose(R[:, 2], [0.6, 0.0, 0.8], atol=1e-12)  # forward: at the target
    assert abs(R[1, 0]) < 1e-12  # the x axis (right) is level: no roll
    q2 = g.yaw_pitch_quat(np.array(np.arctan2(3.0, 4.0)))
    assert g.rotation_error_deg(q, q2) < 1e-6
    np.testing.assert_allclose(g.yaw_matrix(np.pi / 2) @ [0, 0, 1.0], [1.0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(g.rotation_between(np.array([0, 0, 1.0]), np.array([0, 1.0, 0])) @ [0, 0, 1.0],
                               [0, 1.0, 0], atol=1e-12)
