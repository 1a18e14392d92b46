"""Pose helpers shared by every package: 4x4 homogeneous transforms ``T_a_b``.

Convention (see README, "Conventions"): ``T_a_b`` is a (4, 4) float64 array that maps points
expressed in frame ``b`` to frame ``a``: ``p_a = T_a_b @ p_b``. Adjacent letters cancel when
chaining, ``T_base_cam = T_base_flange @ T_flange_cam``. Lengths are metres, angles radians.
Quaternions are ordered ``x y z w`` (ROS, scipy). Rotation algebra is delegated to
:class:`scipy.spatial.transform.Rotation`; nothing here re-implements quaternion maths.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

__all__ = [
    "as_T",
    "as_Ts",
    "average_T",
    "compose",
    "inv_T",
    "look_at",
    "make_T",
    "pose_error",
    "pose_from_T_rotvec",
    "rotation_angle",
    "T_from_pose_rotvec",
    "T_from_translation_quat_xyzw",
    "T_from_translation_rotvec",
    "transform_points",
    "translation_quat_xyzw",
]

# How far a rotation block may drift from orthonormal before it is refused rather than used.
_ORTHONORMAL_TOL = 1e-6


def as_T(T: ArrayLike, name: str = "T") -> NDArray[np.float64]:
    """Return ``T`` as a float64 (4, 4) homogeneous transform, or raise ``ValueError``.

    Checks shape, finiteness, the last row ``[0, 0, 0, 1]`` and that the rotation block is a
    proper rotation (orthonormal, det +1).
    """
    A = np.asarray(T, dtype=np.float64)
    if A.shape != (4, 4):
        raise ValueError(f"expected (4, 4) homogeneous transform for {name}, got shape {A.shape}")
    _check_homogeneous(A[None], name)
    return A


def as_Ts(Ts: ArrayLike, name: str = "T") -> NDArray[np.float64]:
    """Return a stack of transforms as float64 (N, 4, 4), or raise ``ValueError``."""
    A = np.asarray(Ts, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (4, 4):
        raise ValueError(f"expected (N, 4, 4) stack of homogeneous transforms for {name}, got shape {A.shape}")
    _check_homogeneous(A, name)
    return A


def _check_homogeneous(A: NDArray[np.float64], name: str) -> None:
    if not np.all(np.isfinite(A)):
        raise ValueError(f"{name} contains NaN or inf")
    if not np.allclose(A[:, 3, :], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise ValueError(f"{name}: last row of a homogeneous transform must be [0, 0, 0, 1]")
    _check_rotation(A[:, :3, :3], f"{name} (rotation block)")


def _check_rotation(R: NDArray[np.float64], name: str) -> None:
    """``R`` (..., 3, 3) finite, orthonormal within :data:`_ORTHONORMAL_TOL` and det +1, else ``ValueError``."""
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} contains NaN or inf")
    err = float(np.abs(R @ np.swapaxes(R, -1, -2) - np.eye(3)).max()) if R.size else 0.0
    if err > _ORTHONORMAL_TOL or np.any(np.linalg.det(R) < 0):
        raise ValueError(
            f"{name}: not a proper rotation (|R R^T - I| = {err:.1e}, det {np.min(np.linalg.det(R)):+.3f}); "
            "re-orthonormalize it or check the units of the input"
        )


def make_T(R: ArrayLike, t: ArrayLike) -> NDArray[np.float64]:
    """Build ``T`` (4, 4) from a rotation matrix ``R`` (3, 3) and a translation ``t`` (3,) in metres.

    Raises ``ValueError`` naming ``R`` or ``t``: wrong shape, NaN or inf, or ``R`` not a proper rotation.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"expected R (3, 3) and t (3,), got {R.shape} and {t.shape}")
    _check_rotation(R, "R")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"t must be a finite translation (m), got {t.tolist()!r}")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def inv_T(T: ArrayLike, name: str = "T") -> NDArray[np.float64]:
    """Inverse of a rigid transform (4, 4) or a stack (N, 4, 4): ``T_b_a`` from ``T_a_b``.

    Raises ``ValueError`` naming ``name`` for another shape, NaN or inf, or a matrix that is not rigid (the
    transpose inverts only a rotation).
    """
    A = np.asarray(T, dtype=np.float64)
    if A.ndim < 2 or A.shape[-2:] != (4, 4):
        raise ValueError(f"expected (4, 4) or (N, 4, 4) homogeneous transform for {name}, got shape {A.shape}")
    _check_homogeneous(A.reshape(-1, 4, 4), name)
    R = A[..., :3, :3]
    t = A[..., :3, 3]
    out = np.zeros_like(A)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def compose(*Ts: ArrayLike) -> NDArray[np.float64]:
    """Chain transforms left to right: ``compose(T_a_b, T_b_c) == T_a_c``."""
    if not Ts:
        raise ValueError("compose() needs at least one transform")
    out = as_T(Ts[0])
    for T in Ts[1:]:
        out = out @ as_T(T)
    return out


def transform_points(T_a_b: ArrayLike, P_b: ArrayLike) -> NDArray[np.float64]:
    """Map points ``P_b`` (N, 3) or (3,) in frame b to frame a with ``T_a_b`` (4, 4).

    NaN points (unmatched stereo pixels) map to NaN; ``T_a_b`` must be rigid (:func:`as_T`, ``ValueError``).
    """
    T = as_T(T_a_b, "T_a_b")
    P = np.asarray(P_b, dtype=np.float64)
    if P.shape[-1] != 3:
        raise ValueError(f"expected points of shape (N, 3) or (3,), got {P.shape}")
    return P @ T[:3, :3].T + T[:3, 3]


def T_from_translation_quat_xyzw(t: ArrayLike, q_xyzw: ArrayLike) -> NDArray[np.float64]:
    """``T`` from a translation (3,) in metres and a unit quaternion ordered x y z w (4,)."""
    q = np.asarray(q_xyzw, dtype=np.float64)
    if q.shape != (4,):
        raise ValueError(f"expected quaternion (4,) ordered x y z w, got shape {q.shape}")
    n = np.linalg.norm(q)
    if not np.isfinite(n) or abs(n - 1.0) > 1e-3:
        raise ValueError(f"quaternion norm is {n:.6f}, expected 1 (is it ordered x y z w?)")
    return make_T(Rotation.from_quat(q).as_matrix(), t)


def translation_quat_xyzw(T: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Split ``T`` into translation (3,) m and quaternion (4,) x y z w with ``w >= 0``."""
    A = as_T(T)
    q = Rotation.from_matrix(A[:3, :3]).as_quat()
    if q[3] < 0:  # one canonical sign, so files written twice compare equal
        q = -q
    return A[:3, 3].copy(), q


def T_from_translation_rotvec(t: ArrayLike, rotvec: ArrayLike) -> NDArray[np.float64]:
    """``T`` from a translation (3,) m and a rotation vector (3,) rad (axis * angle)."""
    r = np.asarray(rotvec, dtype=np.float64)
    if r.shape != (3,) or not np.all(np.isfinite(r)):
        raise ValueError(f"rotvec must be a finite rotation vector (3,) in radians, got {r.tolist()!r}")
    return make_T(Rotation.from_rotvec(r).as_matrix(), t)


def T_from_pose_rotvec(pose: ArrayLike) -> NDArray[np.float64]:
    """``T`` from a 6-vector ``[x, y, z, rx, ry, rz]`` (m, rad), the Universal Robots pose format."""
    p = np.asarray(pose, dtype=np.float64)
    if p.shape != (6,):
        raise ValueError(f"expected pose [x, y, z, rx, ry, rz] of shape (6,), got {p.shape}")
    return T_from_translation_rotvec(p[:3], p[3:])


def pose_from_T_rotvec(T: ArrayLike) -> NDArray[np.float64]:
    """``[x, y, z, rx, ry, rz]`` (m, rad) from ``T`` (4, 4), the Universal Robots pose format."""
    A = as_T(T)
    return np.concatenate([A[:3, 3], Rotation.from_matrix(A[:3, :3]).as_rotvec()])


def rotation_angle(R_a: ArrayLike, R_b: ArrayLike | None = None) -> float:
    """Angle (rad) of the rotation ``R_a`` (3, 3), or of ``R_a^T R_b`` when ``R_b`` is given."""
    Ra = np.asarray(R_a, dtype=np.float64)
    if Ra.shape != (3, 3):
        raise ValueError(f"expected a rotation R_a of shape (3, 3), got {Ra.shape}")
    _check_rotation(Ra, "R_a")
    if R_b is not None:
        Rb = np.asarray(R_b, dtype=np.float64)
        if Rb.shape != (3, 3):
            raise ValueError(f"expected a rotation R_b of shape (3, 3), got {Rb.shape}")
        _check_rotation(Rb, "R_b")
    R = Ra if R_b is None else Ra.T @ Rb
    return float(Rotation.from_matrix(R).magnitude())


def pose_error(T_est: ArrayLike, T_true: ArrayLike) -> tuple[float, float]:
    """Translation error (m) and rotation error (rad) between two poses of the same frames."""
    A, B = as_T(T_est, "T_est"), as_T(T_true, "T_true")
    return float(np.linalg.norm(A[:3, 3] - B[:3, 3])), rotation_angle(A[:3, :3], B[:3, :3])


def average_T(Ts: ArrayLike) -> NDArray[np.float64]:
    """Mean of rigid transforms (N, 4, 4) on SE(3): chordal L2 rotation mean and mean translation.

    The rotation mean is scipy's ``Rotation.mean`` (the quaternion eigenvector method of
    Markley et al., 2007, "Averaging Quaternions"), which is the chordal L2 mean of SO(3).
    """
    A = as_Ts(Ts, "Ts")
    R = Rotation.from_matrix(A[:, :3, :3]).mean().as_matrix()
    return make_T(R, A[:, :3, 3].mean(axis=0))


def look_at(
    eye: ArrayLike, target: ArrayLike, up: ArrayLike = (0.0, 0.0, 1.0), roll: float = 0.0
) -> NDArray[np.float64]:
    """``T_world_cam`` (4, 4) of a camera at ``eye`` (3,) whose optical axis (z) points at ``target`` (3,), with
    the image's ``-y`` (up in the picture) towards ``up``, then rolled by ``roll`` rad about the optical axis.

    Camera axes are OpenCV's: x right, y down, z forward. Raises ``ValueError`` when ``eye == target`` or the
    viewing direction is parallel to ``up`` (pass another ``up``).
    """
    e = _finite3(eye, "eye")
    z = _finite3(target, "target") - e
    u = _finite3(up, "up")
    if not np.isfinite(roll):
        raise ValueError(f"roll must be a finite angle (rad), got {roll!r}")
    n = np.linalg.norm(z)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z /= n
    x = np.cross(z, u)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to 'up'; pass another up vector")
    x /= np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z]) @ Rotation.from_rotvec([0.0, 0.0, roll]).as_matrix()
    return make_T(R, e)


def _finite3(v: ArrayLike, name: str) -> NDArray[np.float64]:
    a = np.asarray(v, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector (m), got {np.asarray(v).tolist()!r}")
    return a
