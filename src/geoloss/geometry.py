"""The one pose convention of geoloss, conversions to and from the datasets', errors, alignment.

Convention (used by every module of the project):

* A pose is ``(p, q)``: ``p`` is the camera centre in world coordinates (metres), ``q`` the
  camera-to-world rotation as a unit quaternion ``(w, x, y, z)``, scalar first like the thesis'
  ``W P Q R`` and COLMAP. ``q`` and ``-q`` are the same rotation; :func:`canonical_quat`
  picks ``w >= 0``.
* Camera axes are OpenCV's: x right, y down, z forward (the camera looks along ``+z``).
  The thesis' OpenGL-style camera looks along ``-z`` with y up; see :func:`opengl_to_opencv`.
* The world is y-up: the ground is the x-z plane, so a robot's heading is its :func:`yaw`.

A world point ``X`` maps to camera coordinates by ``X_c = R^T (X - p)`` with ``R = R(q)``.

Everything accepts a single pose (``p`` of shape (3,), ``q`` of shape (4,)) or a batch
(``(N, 3)``, ``(N, 4)``); conversions go through :class:`scipy.spatial.transform.Rotation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = [
    "FLIP_YZ",
    "Sim3",
    "canonical_quat",
    "chordal_mean",
    "consensus_sim3",
    "from_rigid3d",
    "from_cambridge",
    "from_colmap",
    "from_opengl",
    "look_at",
    "from_7scenes",
    "matrix_to_pose",
    "matrix_to_quat",
    "normalize_quat",
    "opengl_to_opencv",
    "pose_to_matrix",
    "position_error",
    "quat_to_matrix",
    "rigid3d_to_colmap",
    "rotation_between",
    "rotation_error_deg",
    "sim3_from_poses",
    "to_cambridge",
    "to_colmap",
    "to_opengl",
    "to_7scenes",
    "umeyama",
    "view_direction",
    "world_to_camera",
    "yaw",
    "yaw_matrix",
    "yaw_pitch_quat",
]

#: Right-multiplying a camera-to-world rotation by this flips OpenCV <-> OpenGL camera axes.
FLIP_YZ = np.diag([1.0, -1.0, -1.0])

#: Largest deviation of ``R^T R`` from identity (and of ``det R`` from 1) accepted as a rotation.
ORTHONORMAL_TOL = 1e-3


def normalize_quat(q: np.ndarray) -> np.ndarray:
    """``q / ||q||`` along the last axis; raises ``ValueError`` for a zero or non-finite q."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(q)) or np.any(n < 1e-12):
        raise ValueError("quaternion is zero or not finite")
    return q / n


def canonical_quat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion with ``w >= 0`` (``q`` and ``-q`` are the same rotation)."""
    q = normalize_quat(q)
    return np.where(q[..., :1] < 0, -q, q)


def chordal_mean(q_N4: np.ndarray) -> np.ndarray:
    """The mean rotation of ``q_N4`` in the chordal sense, as a canonical unit quaternion:
    the top eigenvector of Σ q qᵀ (sign-invariant, q ≡ −q; weight a row by scaling it by √w)."""
    _, vectors = np.linalg.eigh(np.asarray(q_N4, np.float64).T @ np.asarray(q_N4, np.float64))
    return canonical_quat(vectors[:, -1])


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrix (3×3, or N×3×3) of a quaternion ``(w, x, y, z)``; normalises first."""
    return Rotation.from_quat(normalize_quat(q), scalar_first=True).as_matrix()


def matrix_to_quat(R: np.ndarray, check: bool = True) -> np.ndarray:
    """Quaternion ``(w, x, y, z)``, ``w >= 0``, of a rotation matrix.

    With ``check`` a matrix that is not orthonormal with ``det = +1`` (within
    :data:`ORTHONORMAL_TOL`) raises ``ValueError`` instead of being silently projected.
    """
    R = np.asarray(R, dtype=float)
    if check:
        if not np.all(np.isfinite(R)):
            raise ValueError("rotation matrix has NaN or inf entries")
        eye = np.eye(3)
        dev = np.abs(np.swapaxes(R, -1, -2) @ R - eye).max()
        det = np.linalg.det(R)
        if dev > ORTHONORMAL_TOL or np.any(np.abs(det - 1.0) > ORTHONORMAL_TOL):
            raise ValueError(
                f"rotation is not orthonormal (max |R^T R - I| = {dev:.2g}, det = {np.ravel(det)[0]:.4g})"
            )
    return canonical_quat(Rotation.from_matrix(R).as_quat(scalar_first=True))


def pose_to_matrix(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """4×4 camera-to-world matrix ``[[R(q), p], [0, 1]]`` (batched: N×4×4)."""
    p = np.asarray(p, dtype=float)
    T = np.zeros(p.shape[:-1] + (4, 4))
    T[..., :3, :3] = quat_to_matrix(q)
    T[..., :3, 3] = p
    T[..., 3, 3] = 1.0
    return T


def matrix_to_pose(T: np.ndarray, check: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """``(p, q)`` of a 4×4 camera-to-world matrix (OpenCV camera axes)."""
    T = np.asarray(T, dtype=float)
    if T.shape[-2:] != (4, 4):
        raise ValueError(f"expected a 4x4 matrix, got shape {T.shape}")
    if check and not np.all(np.isfinite(T)):
        raise ValueError("pose matrix has NaN or inf entries")
    if check and not np.allclose(T[..., 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-6):
        raise ValueError("last row of the pose matrix is not [0 0 0 1]")
    return T[..., :3, 3].copy(), matrix_to_quat(T[..., :3, :3], check=check)


def world_to_camera(p: np.ndarray, q: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Camera coordinates ``X_c = R^T (X - p)`` of world points ``X`` (M×3) for one pose."""
    R = quat_to_matrix(q)
    return (np.asarray(X, dtype=float) - np.asarray(p, dtype=float)) @ R


# --- datasets' conventions --------------------------------------------------------------------


def from_7scenes(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """7Scenes ``frame-XXXXXX.pose.txt``: a 4×4 camera-to-world matrix, OpenCV camera axes."""
    return matrix_to_pose(T)


def to_7scenes(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`from_7scenes`."""
    return pose_to_matrix(p, q)


def from_cambridge(xyz: np.ndarray, wpqr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cambridge Landmarks ``X Y Z W P Q R``: camera centre and *world-to-camera* quaternion.

    ``q = conj(wpqr)`` (the inverse rotation), normalised, ``w >= 0``.
    """
    wpqr = normalize_quat(wpqr)
    q = wpqr * np.array([1.0, -1.0, -1.0, -1.0])
    return np.asarray(xyz, dtype=float).copy(), canonical_quat(q)


def to_cambridge(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`from_cambridge`: ``(X Y Z, W P Q R)``."""
    wpqr = normalize_quat(q) * np.array([1.0, -1.0, -1.0, -1.0])
    return np.asarray(p, dtype=float).copy(), canonical_quat(wpqr)


def from_colmap(qvec: np.ndarray, tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP ``QW QX QY QZ TX TY TZ`` (world-to-camera): ``X_c = R_w2c X + t``.

    Camera centre ``p = -R_w2c^T t``; ``q = conj(qvec)``.
    """
    R_w2c = quat_to_matrix(qvec)
    t = np.asarray(tvec, dtype=float)
    p = -np.einsum("...ji,...j->...i", R_w2c, t)
    q = normalize_quat(qvec) * np.array([1.0, -1.0, -1.0, -1.0])
    return p, canonical_quat(q)


def to_colmap(p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inverse of :func:`from_colmap`: ``(qvec, tvec)`` world-to-camera, ``t = -R^T p``."""
    R_c2w = quat_to_matrix(q)
    p = np.asarray(p, dtype=float)
    tvec = -np.einsum("...ji,...j->...i", R_c2w, p)
    qvec = normalize_quat(q) * np.array([1.0, -1.0, -1.0, -1.0])
    return canonical_quat(qvec), tvec


def rigid3d_to_colmap(cam_from_world: Any) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP's ``(qvec, tvec)`` (world-to-camera, ``qvec = (w, x, y, z)``) of a pycolmap
    ``Rigid3d`` (whose ``rotation.quat`` is ``(x, y, z, w)``)."""
    xyzw = np.asarray(cam_from_world.rotation.quat, dtype=float)
    return np.r_[xyzw[3], xyzw[:3]], np.asarray(cam_from_world.translation, dtype=float).reshape(3)


def from_rigid3d(cam_from_world: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(p, q)`` of a pycolmap ``Rigid3d`` camera-from-world transform (an image's
    ``cam_from_world()``, an absolute-pose estimate)."""
    return from_colmap(*rigid3d_to_colmap(cam_from_world))


def opengl_to_opencv(R_gl: np.ndarray) -> np.ndarray:
    """Camera-to-world rotation of an OpenGL camera (x right, y up, looks along -z) → OpenCV."""
    return np.asarray(R_gl, dtype=float) @ FLIP_YZ


def from_opengl(T_gl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(p, q)`` of a 4×4 camera-to-world matrix whose camera looks along ``-z`` (the thesis)."""
    T = np.array(T_gl, dtype=float)
    T[..., :3, :3] = opengl_to_opencv(T[..., :3, :3])
    return matrix_to_pose(T)


def to_opengl(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Inverse of :func:`from_opengl`: 4×4 camera-to-world with an OpenGL camera."""
    T = pose_to_matrix(p, q)
    T[..., :3, :3] = T[..., :3, :3] @ FLIP_YZ
    return T


# --- errors and directions --------------------------------------------------------------------


def look_at(p: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera-to-world quaternion of a level (no roll) camera at ``p`` looking at ``target``.

    Columns of ``R``: right ``x = (-y_world) x z``, down ``y = z x x``, forward ``z``.
    """
    single = np.ndim(p) == 1 and np.ndim(target) == 1
    p, target = np.atleast_2d(p).astype(float), np.atleast_2d(target).astype(float)
    f = target - p
    f /= np.linalg.norm(f, axis=-1, keepdims=True)
    down = np.array([0.0, -1.0, 0.0])
    r = np.cross(down, f)
    r /= np.maximum(np.linalg.norm(r, axis=-1, keepdims=True), 1e-9)
    d = np.cross(f, r)
    q = matrix_to_quat(np.stack([r, d, f], axis=-1))
    return q[0] if single else q


def yaw_pitch_quat(yaw: np.ndarray, pitch: np.ndarray | float = 0.0) -> np.ndarray:
    """Quaternion of a level camera with heading ``yaw`` (0 looks along +z, +pi/2 along +x) and
    ``pitch`` (radians, positive looks up)."""
    yaw = np.asarray(yaw, float)
    pitch = np.broadcast_to(np.asarray(pitch, float), yaw.shape)
    f = np.stack([np.sin(yaw) * np.cos(pitch), np.sin(pitch), np.cos(yaw) * np.cos(pitch)], -1)
    return look_at(np.zeros_like(f), f)


def yaw_matrix(yaw: float) -> np.ndarray:
    """Rotation about world +y by ``yaw`` radians; yaw 0 keeps +z, yaw +pi/2 turns +z into +x."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation (3×3) taking the direction of ``a`` to that of ``b``."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-12:  # opposite: half a turn about any perpendicular axis
        axis = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    V = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + V + V @ V / (1 + c)


def position_error(p_hat: np.ndarray, p: np.ndarray) -> np.ndarray:
    """``||p_hat - p||`` in metres (along the last axis)."""
    return np.linalg.norm(np.asarray(p_hat, dtype=float) - np.asarray(p, dtype=float), axis=-1)


def rotation_error_deg(q_hat: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``2 arccos(|<q_hat, q>|)`` in degrees, both normalised first (so ``q ≡ -q``).

    Computed as ``4 atan2(||a - b||, ||a + b||)`` with ``b`` sign-aligned to ``a``: the same
    angle, but exact near 0 where ``arccos`` loses all precision (~1e-6° floor).
    """
    a, b = normalize_quat(q_hat), normalize_quat(q)
    sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    b = b * sign
    return np.degrees(4.0 * np.arctan2(np.linalg.norm(a - b, axis=-1), np.linalg.norm(a + b, axis=-1)))


def view_direction(q: np.ndarray) -> np.ndarray:
    """Unit viewing direction in world coordinates: ``R(q) [0 0 1]^T`` (OpenCV forward axis).

    This is the thesis' ``[R|t]^-1 [0 0 -1]^T`` of its OpenGL camera (eq. ``ztopose``).
    """
    return quat_to_matrix(q)[..., :, 2]


def yaw(q: np.ndarray) -> np.ndarray:
    """Heading in radians, ``atan2(v_x, v_z)`` of the view direction ``v`` on the x-z ground plane.

    0 looks along world ``+z``, ``+pi/2`` along ``+x``; result in ``(-pi, pi]``.
    """
    v = view_direction(q)
    return np.arctan2(v[..., 0], v[..., 2])


# --- alignment -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Sim3:
    """Similarity ``x -> s R x + t`` (scale ``s``, rotation ``R`` 3×3, translation ``t``)."""

    s: float
    R: np.ndarray
    t: np.ndarray

    def apply_points(self, X: np.ndarray) -> np.ndarray:
        """``s R X + t`` for points ``X`` (…×3)."""
        return self.s * np.asarray(X, dtype=float) @ self.R.T + self.t

    def apply_poses(self, p: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move camera poses with the world: ``p' = s R p + t``, ``R(q') = R R(q)``."""
        R_c2w = self.R @ quat_to_matrix(q)
        return self.apply_points(p), matrix_to_quat(R_c2w, check=False)

    def inverse(self) -> Sim3:
        """``x -> (1/s) R^T (x - t)``."""
        return Sim3(1.0 / self.s, self.R.T, -(self.R.T @ self.t) / self.s)


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> Sim3:
    """Least-squares similarity with ``dst ≈ s R src + t`` (Umeyama 1991).

    ``src``, ``dst``: N×3 corresponding points (e.g. SfM and ground-truth camera centres), N >= 3,
    not all collinear. ``with_scale=False`` fixes ``s = 1`` (a rigid alignment).
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"umeyama needs two N×3 arrays with N >= 3, got {src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum() / len(src)
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    if D[1] < 1e-12 * max(D[0], 1e-300):
        raise ValueError("umeyama: points are collinear or coincident, the rotation is undefined")
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / var_s) if with_scale else 1.0
    t = mu_d - s * R @ mu_s
    return Sim3(s, R, t)


def sim3_from_poses(p_src: np.ndarray, q_src: np.ndarray, p_dst: np.ndarray, q_dst: np.ndarray,
                    use_rotations: bool = True) -> Sim3:
    """Similarity with ``p_dst ≈ s R p_src + t`` and ``R(q_dst) ≈ R R(q_src)``.

    With ``use_rotations`` ``R`` is the chordal mean of ``R(q_dst_i) R(q_src_i)^T`` (well posed
    even for a short, nearly straight camera path), then ``s`` and ``t`` by least squares on the
    centres; otherwise Umeyama on the centres alone.
    """
    if not use_rotations:
        return umeyama(p_src, p_dst)
    M = np.einsum("nij,nkj->ik", quat_to_matrix(q_dst), quat_to_matrix(q_src))
    U, _, Vt = np.linalg.svd(M)
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    x = np.asarray(p_src, float) @ R.T
    y = np.asarray(p_dst, float)
    xc, yc = x - x.mean(0), y - y.mean(0)
    scale = float(np.sum(xc * yc) / max(np.sum(xc * xc), 1e-300))
    return Sim3(scale, R, y.mean(0) - scale * x.mean(0))


def consensus_sim3(p_src: np.ndarray, q_src: np.ndarray, p_dst: np.ndarray, q_dst: np.ndarray,
                   max_rotation_deg: float = 5.0, max_position_rel: float = 0.05,
                   n_rounds: int = 3) -> tuple[Sim3, np.ndarray]:
    """Sim(3) fitted to the largest group of cameras that agree, and that group (a mask).

    Each camera alone proposes the rotation ``R_i = R(q_dst_i) R(q_src_i)^T``; the proposal shared
    (within ``max_rotation_deg``) by the most cameras wins and :func:`sim3_from_poses` is fitted
    to them. Then ``n_rounds`` times: keep the cameras within ``max_position_rel`` × the extent
    of ``p_dst`` (90th-percentile spread) and ``max_rotation_deg`` after the fit, refit. Frames
    that SfM registered in a wrong place (flipped, or stitched at the wrong scale) then show up
    as large errors instead of dragging every other label off.
    """
    p_src, p_dst = np.asarray(p_src, float), np.asarray(p_dst, float)
    R_i = np.einsum("nij,nkj->nik", quat_to_matrix(q_dst), quat_to_matrix(q_src))
    n = len(R_i)
    cos_max = math.cos(math.radians(max_rotation_deg))
    candidates = np.arange(n) if n <= 400 else np.random.default_rng(0).choice(n, 400, replace=False)
    # angle(R_i, R_j) <= t  <=>  trace(R_i^T R_j) >= 1 + 2 cos t
    traces = np.einsum("cji,nji->cn", R_i[candidates], R_i)
    agree = traces >= 1 + 2 * cos_max
    mask = agree[int(np.argmax(agree.sum(1)))]
    if mask.sum() < 3:
        mask = np.ones(n, bool)
    lo, hi = np.percentile(p_dst, [5, 95], axis=0)
    tol = max_position_rel * max(float(np.linalg.norm(hi - lo)), 1e-9)
    sim = sim3_from_poses(p_src[mask], np.asarray(q_src)[mask], p_dst[mask], np.asarray(q_dst)[mask])
    for _ in range(n_rounds):
        p2, q2 = sim.apply_poses(p_src, q_src)
        ok = (np.linalg.norm(p2 - p_dst, axis=1) <= tol) & \
             (rotation_error_deg(q2, q_dst) <= max_rotation_deg)
        if ok.sum() < 3 or (ok == mask).all():
            break
        mask = ok
        sim = sim3_from_poses(p_src[mask], np.asarray(q_src)[mask], p_dst[mask], np.asarray(q_dst)[mask])
    return sim, mask
