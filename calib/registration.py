"""Stereo-to-base registration: where the fixed stereo camera is in the robot's base frame.

Route 1 (the paper's): a board seen at the same time by the eye-in-hand camera and by the stereo camera gives,
for each robot pose i,

    T_base_stereo_i = T_base_flange_i @ T_flange_cam @ T_cam_board_i @ inv(T_stereo_board_i)

and the estimates are averaged on SE(3) (``robots.frames.average_T``: chordal rotation mean, mean translation),
with the spread reported and outlying observations dropped.

Route 2 (``AX = ZB``): the board is carried by the gripper and only the stereo camera sees it; OpenCV's
``calibrateRobotWorldHandEye`` (Shah 2013 / Li et al. 2010) solves for ``T_base_stereo`` and ``T_flange_board``
together.

Both routes refuse a result whose samples disagree by more than :class:`calib.handeye.SpreadLimits` (RMS over
the kept samples of the deviation from the mean, route 1, or of the residuals, route 2) with
:class:`calib.handeye.UnusableCalibrationError`, which carries the figures and the result. Route 1 also refuses a
result whose predicted 1-sigma error (its covariance, :attr:`RegistrationResult.covariance`) exceeds
:class:`SigmaLimits`, with :class:`UncertainCalibrationError`; :func:`check_sigma` is the same test for any
camera placed in the base frame (the eye-to-hand ``T_base_cam`` too). The limits and both refusals live beside
each other in :mod:`calib.handeye._spread` (re-exported here, where they were).

The stereo frame is the LEFT camera (README, "Conventions"). Lengths in metres (any unit works for the solution:
translations are scaled to the data before OpenCV is called; the spread limits assume metres); reports in mm and
degrees.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation
from scipy.stats import norm
from scipy.stats import t as student_t

from calib.board import board_pose
from calib.camera import StereoCalibration
from calib.handeye import (
    Covariance,
    NoiseEstimate,
    SigmaLimits,
    SpreadLimits,
    UncertainCalibrationError,
    check_sigma,
    check_spread,
    session_refinement,
    session_uncertainty,
)
from robots.frames import as_T, as_Ts, average_T, inv_T, make_T

__all__ = [
    "AXZBResult",
    "RegistrationOptions",
    "RegistrationResult",
    "SigmaLimits",
    "UncertainCalibrationError",
    "check_sigma",
    "register_stereo",
    "register_stereo_axzb",
    "stereo_board_pose",
]


_CHECK = "the hand-eye result (T_flange_cam), the stereo calibration and the board size used"

_DEFAULT_SPREAD = SpreadLimits()


_DEFAULT_SIGMA = SigmaLimits()


@dataclass(frozen=True)
class RegistrationOptions:
    """Outlier rejection and refusal of :func:`register_stereo`.

    With 4 or more observations, drop those whose translation or rotation deviation from the mean exceeds
    ``reject_factor`` x the robust spread (1.4826 MAD), the spread floored at ``min_spread_m`` /
    ``min_spread_rad``; ``reject_outliers=False`` keeps them all. Then refuse the result when the kept
    samples' spread (:attr:`RegistrationResult.spread_mm`, :attr:`RegistrationResult.spread_deg`) exceeds
    ``spread`` (``SpreadLimits(refuse=False)`` returns it anyway, for diagnosis), or when its predicted 1 sigma
    (:attr:`RegistrationResult.covariance`) exceeds ``sigma``.
    """

    reject_outliers: bool = True
    reject_factor: float = 4.0  # robust sigmas: a 4-sigma rule
    min_spread_m: float = 2e-4  # m: the spread's floor, so near-noiseless data keeps its samples
    min_spread_rad: float = 2e-4  # rad: the same floor for rotations
    spread: SpreadLimits = _DEFAULT_SPREAD  # 5 mm / 0.5 deg RMS; issue default
    sigma: SigmaLimits = _DEFAULT_SIGMA  # 2 mm / 0.2 deg, largest axis's 1 sigma; ours (SigmaLimits)


@dataclass(frozen=True)
class RegistrationResult:
    """``T_base_stereo`` (4, 4); ``samples`` (N, 4, 4) the per-observation estimates; per-sample deviation from
    the mean ``dev_mm`` (N,) and ``dev_deg`` (N,); ``std_mm`` (3,) per axis and ``std_deg`` over the used
    samples; ``rejected`` sample indices."""

    T_base_stereo: NDArray[np.float64]
    samples: NDArray[np.float64]
    dev_mm: NDArray[np.float64]
    dev_deg: NDArray[np.float64]
    std_mm: NDArray[np.float64]
    std_deg: float
    rejected: tuple[int, ...]
    covariance: Covariance | None = None

    @property
    def used(self) -> tuple[int, ...]:
        return tuple(i for i in range(len(self.samples)) if i not in self.rejected)

    @property
    def spread_mm(self) -> float:
        """RMS of ``dev_mm`` over the used samples (mm): the translation figure the refusal judges."""
        return float(np.sqrt(np.mean(self.dev_mm[list(self.used)] ** 2)))

    @property
    def spread_deg(self) -> float:
        """RMS of ``dev_deg`` over the used samples (deg; equals ``std_deg``): the rotation figure judged."""
        return float(np.sqrt(np.mean(self.dev_deg[list(self.used)] ** 2)))


def _deviations(T_samples: NDArray[np.float64], T_mean: NDArray[np.float64]) -> tuple[NDArray, NDArray]:
    """Translation (N,) and rotation (N,) rad of each sample pose (N, 4, 4) from ``T_mean`` (4, 4)."""
    dt = np.linalg.norm(T_samples[:, :3, 3] - T_mean[:3, 3], axis=1)
    dr = Rotation.from_matrix(np.swapaxes(T_samples[:, :3, :3], 1, 2) @ T_mean[:3, :3]).magnitude()
    return dt, dr


def _mean_covariance(
    samples: NDArray[np.float64],
    T_mean: NDArray[np.float64],
    T_base_flange: NDArray[np.float64],
    T_base_cam: NDArray[np.float64],
    hand_eye: Covariance | None,
) -> Covariance | None:
    """Covariance (6, 6) of the SE(3) mean of ``samples`` (N, 4, 4) in :class:`calib.handeye.Covariance`'s terms
    (rotation vector of ``R_est R_true^T``, translation difference; base frame): their scatter / N, widened by
    ``(t_{0.975, N-1} / z_{0.975})^2`` (Student's t: the scatter is estimated from the same N samples, so that
    1.96 sigma is the t interval of their mean: x1.72 at N = 6, x1.14 at N = 20), plus ``hand_eye`` carried to each
    sample and averaged. A hand-eye error (rotation ``w``, translation ``d``, flange
    frame) turns sample i by ``R_bf w`` (``T_base_flange`` (N, 4, 4)) about the camera centre ``T_base_cam[i]``
    (N, 4, 4), so it moves its origin by ``(R_bf w) x p_i + R_bf d``, ``p_i`` the stereo origin seen from the camera
    centre."""
    n = len(samples)
    if n < 2:
        return None
    e = np.hstack(
        [Rotation.from_matrix(samples[:, :3, :3] @ T_mean[:3, :3].T).as_rotvec(), samples[:, :3, 3] - T_mean[:3, 3]]
    )
    widen = (student_t.ppf(0.975, n - 1) / norm.ppf(0.975)) ** 2
    cov = widen * np.cov(e, rowvar=False, ddof=1) / n
    if hand_eye is not None:
        p = samples[:, :3, 3] - T_base_cam[:, :3, 3]
        px = np.zeros((n, 3, 3))
        px[:, 0, 1], px[:, 0, 2], px[:, 1, 2] = -p[:, 2], p[:, 1], -p[:, 0]
        px = px - np.swapaxes(px, 1, 2)  # [p]_x
        R_bf = T_base_flange[:, :3, :3]
        M = np.zeros((n, 6, 6))
        M[:, :3, :3] = R_bf
        M[:, 3:, :3] = -px @ R_bf  # (R w) x p = -[p]_x R w
        M[:, 3:, 3:] = R_bf
        Mm = M.mean(axis=0)
        cov = cov + Mm @ hand_eye.cov @ Mm.T
    return Covariance(cov)


def register_stereo(
    T_base_flange: ArrayLike,
    T_flange_cam: ArrayLike,
    T_cam_board: ArrayLike,
    T_stereo_board: ArrayLike,
    options: RegistrationOptions | None = None,
    *,
    hand_eye_covariance: Covariance | None = None,
) -> RegistrationResult:
    """``T_base_stereo`` from N simultaneous observations of one board (the paper's registration).

    ``T_base_flange`` (N, 4, 4) robot poses, ``T_flange_cam`` (4, 4) hand-eye result, ``T_cam_board`` (N, 4, 4) board
    in the eye-in-hand camera, ``T_stereo_board`` (N, 4, 4) or (4, 4) board in the stereo (left) camera (one
    pose when the board and the rig did not move); ``options`` the outlier rejection and the spread limits;
    ``hand_eye_covariance``: ``T_flange_cam``'s (``HandEyeResult.covariance``), added to the result's.

    Raises
    ------
    UnusableCalibrationError
        (a ``ValueError``) The kept samples' spread exceeds ``options.spread`` (unless its ``refuse`` is False);
        it carries the figures and the result.
    UncertainCalibrationError
        (a ``ValueError``) The predicted 1 sigma exceeds ``options.sigma`` (unless its ``refuse`` is False).
    ValueError
        Mismatched or malformed inputs.
    """
    opts = options or RegistrationOptions()
    T_bf = as_Ts(T_base_flange, "T_base_flange")
    T_fc = as_T(T_flange_cam, "T_flange_cam")
    T_cb = as_Ts(T_cam_board, "T_cam_board")
    T_sb_in = np.asarray(T_stereo_board, dtype=np.float64)
    T_sb = (
        np.broadcast_to(as_T(T_sb_in, "T_stereo_board"), T_cb.shape)
        if T_sb_in.ndim == 2
        else as_Ts(T_sb_in, "T_stereo_board")
    )
    if not (len(T_bf) == len(T_cb) == len(T_sb)):
        raise ValueError(
            f"got {len(T_bf)} robot poses, {len(T_cb)} camera board poses and {len(T_sb)} stereo board poses"
        )
    if len(T_bf) < 1:
        raise ValueError("registration needs at least one observation (better 5-10 robot poses)")
    samples = (
        T_bf @ T_fc @ T_cb @ inv_T(T_sb)
    )  # T_base_stereo_i = T_base_flange T_flange_cam T_cam_board inv(T_stereo_board)
    used = np.arange(len(samples))
    T = average_T(samples)
    if opts.reject_outliers and len(samples) >= 4:
        for _ in range(3):
            dt, dr = _deviations(samples[used], T)
            st = max(1.4826 * float(np.median(dt)), opts.min_spread_m)
            sr = max(1.4826 * float(np.median(dr)), opts.min_spread_rad)
            keep = used[(dt <= opts.reject_factor * st) & (dr <= opts.reject_factor * sr)]
            if len(keep) == len(used) or len(keep) < max(2, len(samples) // 2):
                break
            used = keep
            T = average_T(samples[used])
    dt_all, dr_all = _deviations(samples, T)
    std_mm = samples[used, :3, 3].std(axis=0, ddof=1) * 1000.0 if len(used) > 1 else np.zeros(3)
    std_deg = float(np.degrees(np.sqrt(np.mean(dr_all[used] ** 2)))) if len(used) > 1 else 0.0
    rejected = tuple(int(i) for i in np.setdiff1d(np.arange(len(samples)), used))
    cov = _mean_covariance(samples[used], T, T_bf[used], (T_bf @ T_fc)[used], hand_eye_covariance)
    r = RegistrationResult(T, samples, dt_all * 1000.0, np.degrees(dr_all), std_mm, std_deg, rejected, cov)
    check_spread("registration (T_base_stereo)", r.spread_mm, r.spread_deg, len(used), opts.spread, r, _CHECK)
    check_sigma("registration (T_base_stereo)", cov, opts.sigma, r, _CHECK)
    return r


def stereo_board_pose(
    stereo: StereoCalibration,
    corners_left: ArrayLike,
    corners_right: ArrayLike | None,
    object_points: ArrayLike,
) -> tuple[NDArray[np.float64], float]:
    """Board pose ``T_stereo_board`` (4, 4) in the left camera from both images, and the RMS reprojection (px).

    Left-camera PnP, then a joint least-squares over the reprojection errors of both cameras through the
    calibrated ``T_right_left`` (the right camera adds the depth information a single view lacks).
    ``corners_right`` None uses the left view only. Corners (N, 2) px correspond row by row to
    ``object_points`` (N, 3).
    """
    P = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    cl = np.asarray(corners_left, dtype=np.float64).reshape(-1, 2)
    L, R = stereo.left, stereo.right
    T0 = board_pose(L, cl, P)
    rv, tv = cv2.Rodrigues(T0[:3, :3])[0], T0[:3, 3].reshape(3, 1)
    if corners_right is None:
        proj, _ = cv2.projectPoints(P, rv, tv, L.K, L.dist)
        rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - cl) ** 2, axis=1))))
        return make_T(cv2.Rodrigues(rv)[0], tv.reshape(3)), rms
    cr = np.asarray(corners_right, dtype=np.float64).reshape(-1, 2)
    if cr.shape != cl.shape:
        raise ValueError(f"left and right corners differ in shape: {cl.shape} vs {cr.shape}")
    Trl = np.asarray(stereo.T_right_left, dtype=np.float64)
    rv_rl = cv2.Rodrigues(Trl[:3, :3])[0].reshape(3)

    def fun(p: NDArray[np.float64]) -> NDArray[np.float64]:
        pl, _ = cv2.projectPoints(P, p[:3], p[3:], L.K, L.dist)
        # right camera: compose T_right_left @ T_left_board
        rr, tr = cv2.composeRT(p[:3], p[3:], rv_rl, Trl[:3, 3])[:2]
        pr, _ = cv2.projectPoints(P, rr, tr, R.K, R.dist)
        return np.concatenate([(pl.reshape(-1, 2) - cl).ravel(), (pr.reshape(-1, 2) - cr).ravel()])

    sol = least_squares(fun, np.concatenate([rv.ravel(), tv.ravel()]), method="lm")
    rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2) * 2))
    return make_T(cv2.Rodrigues(sol.x[:3])[0], sol.x[3:]), rms


@dataclass(frozen=True)
class AXZBResult:
    """Board carried by the gripper, seen by the stereo camera: ``T_base_stereo`` and ``T_flange_board`` (4, 4);
    per-sample residuals of ``T_base_flange_i T_flange_board = T_base_stereo T_stereo_board_i`` (mm, deg; every
    sample, the rejected ones too); the session's ``noise`` (robot and board-pose, 1 sigma per axis) and the
    ``covariance`` of ``T_base_stereo`` (base frame), both of the eye-to-hand pose model this problem is
    (:func:`calib.handeye.session_uncertainty`);
    ``refined``: OpenCV's solution was the start of the eye-to-hand refinement
    (:func:`calib.handeye.session_refinement`), which dropped the samples in ``rejected`` as blunders."""

    T_base_stereo: NDArray[np.float64]
    T_flange_board: NDArray[np.float64]
    residual_mm: NDArray[np.float64]
    residual_deg: NDArray[np.float64]
    method: str
    noise: NoiseEstimate | None = None
    covariance: Covariance | None = None
    refined: bool = False
    rejected: tuple[int, ...] = ()

    @property
    def used(self) -> tuple[int, ...]:
        """Indices of the samples the solution rests on (all but ``rejected``)."""
        return tuple(i for i in range(len(self.residual_mm)) if i not in self.rejected)

    @property
    def spread_mm(self) -> float:
        """RMS of ``residual_mm`` over the used samples (mm): the translation figure the refusal judges (a blunder
        the refinement dropped is reported in ``residual_mm``, not judged)."""
        return float(np.sqrt(np.mean(self.residual_mm[list(self.used)] ** 2)))

    @property
    def spread_deg(self) -> float:
        """RMS of ``residual_deg`` over the used samples (deg): the rotation figure the refusal judges."""
        return float(np.sqrt(np.mean(self.residual_deg[list(self.used)] ** 2)))


def register_stereo_axzb(
    T_base_flange: ArrayLike,
    T_stereo_board: ArrayLike,
    method: str = "shah",
    *,
    spread: SpreadLimits = _DEFAULT_SPREAD,
    sigma: SigmaLimits | None = None,
    refine: bool = True,
) -> AXZBResult:
    """``AX = ZB`` registration with OpenCV's ``calibrateRobotWorldHandEye`` (method "shah" or "li").

    OpenCV solves ``T_cam_world T_world_base = T_cam_gripper T_gripper_base`` for a camera on the gripper
    looking at a fixed calibration board (its "world"). With the board on the gripper and a fixed camera the
    roles swap: the board plays OpenCV's camera and the stereo rig its world, so ``world2cam =
    inv(T_stereo_board)`` and ``base2gripper = inv(T_base_flange)``; OpenCV's ``base2world`` is then
    ``T_stereo_base`` and ``gripper2cam`` is ``T_board_flange``. Translations are divided by the data scale
    first (Li's solver is not unit-free). ``T_base_flange``, ``T_stereo_board``: (N, 4, 4), N >= 3. The result
    carries the session's noise and the covariance of ``T_base_stereo`` (the eye-to-hand pose model:
    :func:`calib.handeye.session_uncertainty`). ``refine`` (default): OpenCV's solution starts the eye-to-hand
    refinement under the session's own noise (:func:`calib.handeye.session_refinement`), whose covariance describes
    its error; OpenCV's own (``refine=False``) is less precise than that covariance says (on 12 poses its error
    is 1.05-1.15x the refinement's and its 95 % ellipsoid held 77-83 % of sessions).

    Raises
    ------
    UnusableCalibrationError
        (a ``ValueError``) The residuals' RMS (:attr:`AXZBResult.spread_mm`, :attr:`AXZBResult.spread_deg`)
        exceeds ``spread`` (unless ``spread.refuse`` is False); it carries the figures and the result.
    UncertainCalibrationError
        (a ``ValueError``) With ``sigma`` given, the covariance's largest per-axis 1 sigma exceeds it.
    ValueError
        An unknown method, unpaired or too few poses, or OpenCV failed.
    """
    methods = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
    if method not in methods:
        raise ValueError(f"unknown AX=ZB method {method!r}; use 'shah' or 'li'")
    T_bf = as_Ts(T_base_flange, "T_base_flange")
    T_sb = as_Ts(T_stereo_board, "T_stereo_board")
    if len(T_bf) != len(T_sb) or len(T_bf) < 3:
        raise ValueError(f"need >= 3 paired robot and board poses (got {len(T_bf)} and {len(T_sb)}); use 10-20")
    s = float(np.median(np.linalg.norm(T_sb[:, :3, 3], axis=1))) or 1.0
    A = inv_T(T_sb)  # world2cam
    B = inv_T(T_bf)  # base2gripper
    try:
        R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
            list(A[:, :3, :3]),
            [t.reshape(3, 1) for t in A[:, :3, 3] / s],
            list(B[:, :3, :3]),
            [t.reshape(3, 1) for t in B[:, :3, 3] / s],
            method=methods[method],
        )
    except cv2.error as e:
        raise ValueError(f"calibrateRobotWorldHandEye ({method}) failed: {e.err}; check the poses") from None
    T_stereo_base = make_T(R_bw, np.asarray(t_bw).reshape(3) * s)
    T_board_flange = make_T(R_gc, np.asarray(t_gc).reshape(3) * s)  # OpenCV gripper2cam == our T_board_flange
    T_base_stereo, T_flange_board = inv_T(T_stereo_base), inv_T(T_board_flange)
    rejected: tuple[int, ...] = ()
    if refine:
        T_base_stereo, T_flange_board, rejected, noise, cov = session_refinement(
            T_base_stereo, T_flange_board, T_bf, T_sb, setup="eye-to-hand"
        )
    else:
        noise, cov = session_uncertainty(T_base_stereo, T_flange_board, T_bf, T_sb, setup="eye-to-hand")
    E = inv_T(T_base_stereo @ T_sb) @ T_bf @ T_flange_board
    r = AXZBResult(
        T_base_stereo,
        T_flange_board,
        np.linalg.norm(E[:, :3, 3], axis=1) * 1000.0,
        np.degrees(Rotation.from_matrix(E[:, :3, :3]).magnitude()),
        method,
        noise,
        cov,
        refine,
        rejected,
    )
    check_spread(
        f"AX=ZB registration ({method}, T_base_stereo)",
        r.spread_mm,
        r.spread_deg,
        len(r.used),
        spread,
        r,
        "that the board is rigid on the flange, the stereo calibration and the board size used",
    )
    if sigma is not None:
        check = "that the board is rigid on the flange, the stereo calibration and the board size used"
        check_sigma(f"AX=ZB registration ({method}, T_base_stereo)", cov, sigma, r, check)
    return r
