"""Closed forms of ``AX = XB``: our Tsai-Lenz, and every closed form run on unit-normalised data.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` = the hand-eye transform (``T_flange_cam``; ``T_base_cam`` for eye-to-hand).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from calib.handeye._motion import MotionCheckOptions, check_motions, motion_pairs, motion_quality
from calib.handeye._opencv import OPENCV_METHODS, opencv_hand_eye
from robots.frames import make_T

CLOSED_FORM_METHODS = ("tsai", *OPENCV_METHODS)

_DEFAULT_MOTION = MotionCheckOptions()  # frozen: a safe default argument

# OpenCV's Tsai keeps only motions with 0.3 <= 2 sin(theta/2) <= 1.7, i.e. 17.2 deg <= theta <= 116.4 deg:
# smaller ones carry little information and beyond ~120 deg the modified Rodrigues vector loses accuracy.
_TSAI_P_MIN = 0.3  # 2 sin(theta/2), unitless; OpenCV's
_TSAI_P_MAX = 1.7  # 2 sin(theta/2), unitless; OpenCV's


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """Cross-product matrices (K, 3, 3) of vectors (K, 3)."""
    z = np.zeros(len(v))
    return np.stack(
        [
            np.stack([z, -v[:, 2], v[:, 1]], axis=1),
            np.stack([v[:, 2], z, -v[:, 0]], axis=1),
            np.stack([-v[:, 1], v[:, 0], z], axis=1),
        ],
        axis=1,
    )


def tsai_lenz(
    T_base_flange: ArrayLike, T_cam_board: ArrayLike, *, motion: MotionCheckOptions | None = _DEFAULT_MOTION
) -> NDArray[np.float64]:
    """``T_flange_cam`` (4, 4) by Tsai & Lenz (1989), as formulated in OpenCV's ``calibrateHandEye`` (TSAI).

    ``T_base_flange`` (N, 4, 4) robot flange poses, ``T_cam_board`` (N, 4, 4) board poses in the camera; any
    length unit (the result is in the same unit). Uses every pair i < j whose rotations (robot and camera)
    have ``0.3 <= |P| <= 1.7`` for the modified Rodrigues vector ``P = 2 sin(theta/2) n`` (Eq. (9)), as
    OpenCV does. Rotation from Eq. (12) by linear least squares, rescaled by Eq. (14); translation from
    Eq. (15). On data that passes the checks the result equals ``cv2.calibrateHandEye`` (TSAI).

    ``motion``: the motion checks (:func:`calib.handeye.motion_quality`) run first; None skips them.

    Raises
    ------
    ValueError
        Fewer than 2 motions qualify; or a failed motion check, naming the problem: rotations all about one
        axis, too small, pure translations, inverted camera or robot poses, or robot and camera samples that do
        not pair up (e.g. shifted by one).
    """
    if motion is not None:
        check_motions(motion_quality(T_base_flange, T_cam_board, motion))
    return _tsai_lenz(T_base_flange, T_cam_board)


def _tsai_lenz(T_base_flange: ArrayLike, T_cam_board: ArrayLike) -> NDArray[np.float64]:
    """:func:`tsai_lenz` without the motion checks (the solvers here run them once per data set)."""
    A, B, _, _ = motion_pairs(T_base_flange, T_cam_board)
    # P = 2 sin(theta/2) n: twice the vector part of the unit quaternion with w >= 0.  # Eq. (9)
    Pg = 2.0 * Rotation.from_matrix(A[:, :3, :3]).as_quat(canonical=True)[:, :3]
    Pc = 2.0 * Rotation.from_matrix(B[:, :3, :3]).as_quat(canonical=True)[:, :3]
    ng, nc = np.linalg.norm(Pg, axis=1), np.linalg.norm(Pc, axis=1)
    keep = (ng >= _TSAI_P_MIN) & (nc >= _TSAI_P_MIN) & (ng <= _TSAI_P_MAX) & (nc <= _TSAI_P_MAX)
    if keep.sum() < 2:
        raise ValueError(
            f"only {int(keep.sum())} of {len(A)} motions rotate between 17 and 116 deg (Tsai-Lenz needs >= 2 with "
            "different axes); add poses that tilt the tool 20-60 deg about different axes"
        )
    Pg, Pc, A, B = Pg[keep], Pc[keep], A[keep], B[keep]
    # skew(Pg + Pc) P' = Pc - Pg, solved for P' in least squares.  # Eq. (12)
    Pp, *_ = np.linalg.lstsq(_skew(Pg + Pc).reshape(-1, 3), (Pc - Pg).reshape(-1), rcond=None)
    P = 2.0 * Pp / np.sqrt(1.0 + Pp @ Pp)  # Eq. (14)
    q = P / 2.0
    R = Rotation.from_quat([*q, np.sqrt(max(0.0, 1.0 - q @ q))]).as_matrix()  # w >= 0 by construction
    # (R_A - I) t = R t_B - t_A, all kept motions.  # Eq. (15)
    C = (A[:, :3, :3] - np.eye(3)).reshape(-1, 3)
    d = (B[:, :3, 3] @ R.T - A[:, :3, 3]).reshape(-1)
    t, *_ = np.linalg.lstsq(C, d, rcond=None)
    return make_T(R, t)


def data_scale(T_cam_board: NDArray[np.float64]) -> float:
    """A length that makes the problem unit-free: the median camera-board distance (falls back to 1)."""
    d = float(np.median(np.linalg.norm(T_cam_board[:, :3, 3], axis=1)))
    return d if np.isfinite(d) and d > 0 else 1.0


def _scaled(T: NDArray[np.float64], s: float) -> NDArray[np.float64]:
    out = T.copy()
    out[..., :3, 3] /= s
    return out


def closed_form(method: str, A: NDArray[np.float64], B: NDArray[np.float64]) -> NDArray[np.float64]:
    """Closed-form ``X`` (4, 4) by ``method`` (one of :data:`CLOSED_FORM_METHODS`), with translations divided by
    the data scale first (unit independence). Raises ``ValueError`` when the solver fails or returns NaN."""
    s = data_scale(B)
    As, Bs = _scaled(A, s), _scaled(B, s)
    X = _tsai_lenz(As, Bs) if method == "tsai" else opencv_hand_eye(method, As, Bs)
    if not np.all(np.isfinite(X)):
        raise ValueError(f"the {method} solver returned NaN on these poses; check the motions")
    X[:3, 3] *= s
    return X
