"""Refinement of a closed-form hand-eye solution: robust least squares over the board poses, then a bundle
adjustment over the corner pixels that also corrects the reported robot poses under a repeatability prior.

Convention: ``A`` = the robot poses (``T_base_flange`` (N, 4, 4), inverted for eye-to-hand), ``B`` =
``T_cam_board`` (N, 4, 4), ``X`` the hand-eye transform, ``Y`` the fixed board, ``A_i X B_i = Y``; ``L`` the
data scale (median camera-board distance, input length unit) that makes the parameters unit-free.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from robots.camera import CameraIntrinsics
from robots.frames import inv_T, make_T


@dataclass(frozen=True)
class RefineOptions:
    """Tunables of the "refined" method.

    Start: the closed form of ``init_methods`` with the smallest median residual. Pose refinement: scipy
    ``least_squares`` with the robust ``loss`` and ``f_scale`` (pose residuals are divided by their robust
    spread, so ``f_scale`` is in noise sigmas); samples beyond the chi-square ``outlier_quantile`` (6 dof) are
    rejected and the problem re-solved (``outlier_quantile=1.0`` keeps every sample). Corner bundle
    adjustment: the reported robot poses get corrections under a Gaussian prior of ``robot_sigma``
    (translation, the input's length unit; None = ``robot_sigma_rel`` x the median camera-board distance,
    which keeps the result unit-free) and ``robot_sigma_rad`` (0 treats the robot as exact); samples whose
    reprojection RMS exceeds ``outlier_px_factor`` x the median (and ``outlier_px_min``) are rejected and
    corners beyond ``corner_clip_sigma`` x the robust pixel spread dropped (inf keeps them all).
    ``noise_from_data``: the robot prior is the session's estimated noise instead (the fixed prior is then
    only the fallback).
    """

    # the closed forms tried as the start; tuned on: the synthetic eye-in-hand sets (calib.synthetic)
    init_methods: tuple[str, ...] = ("tsai", "park", "horaud", "andreff")
    loss: str = "soft_l1"  # scipy least_squares loss of the pose refinement; tuned on: the synthetic eye-in-hand sets
    f_scale: float = 2.0  # noise sigmas; tuned on: the synthetic eye-in-hand sets
    robot_sigma: float | None = None  # input length unit (m for metre data); None: robot_sigma_rel x data scale
    # fraction of the data scale (0.1 mm at 0.4 m); tuned on: the lab cell's 0.1 mm robot repeatability
    robot_sigma_rel: float = 2.5e-4
    robot_sigma_rad: float = 2e-4  # rad; tuned on: the lab-cell hand-eye sessions (0.1 mm robot repeatability)
    outlier_quantile: float = 0.999  # chi-square quantile, 6 dof; tuned on: the synthetic eye-in-hand sets
    outlier_px_factor: float = 3.0  # x the median per-sample reprojection RMS; tuned on: the synthetic eye-in-hand sets
    outlier_px_min: float = 1.0  # px; tuned on: the synthetic eye-in-hand sets
    corner_clip_sigma: float = 4.0  # robust pixel sigmas; tuned on: the lab-cell hand-eye sessions
    # True: the bundle adjustment's robot prior is the robot noise estimated from the session itself
    # (calib.handeye._noise), not robot_sigma / robot_sigma_rad; a real arm's error is not the lab cell's 0.1 mm
    noise_from_data: bool = True


def prior_floor(opts: RefineOptions, L: float) -> tuple[float, float]:
    """(translation in ``L``'s unit, rotation rad): the least the data-driven robot prior (``noise_from_data``) may
    be per axis, 1e-3 of the fixed prior at data scale ``L`` (a zero estimate would make the robot exact)."""
    return 1e-3 * opts.robot_sigma_rel * L, 1e-3 * opts.robot_sigma_rad


def _exp_se3(p: NDArray[np.float64], L: float) -> NDArray[np.float64]:
    """Right perturbation ``T(p)`` from (rotvec, translation / L)."""
    return make_T(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:6] * L)


def _skew(v: NDArray[np.float64]) -> NDArray[np.float64]:
    """``[v]x`` (..., 3, 3) of vectors ``v`` (..., 3): ``[v]x w = v x w``."""
    S = np.zeros((*v.shape[:-1], 3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


def _right_jacobian(w: NDArray[np.float64]) -> NDArray[np.float64]:
    """The right Jacobian of SO(3) (..., 3, 3) at rotation vectors ``w`` (..., 3):
    ``R(w + dw) = R(w) exp([J_r(w) dw]x)`` to first order; ``J_r = I - (1 - cos t)/t^2 W + (t - sin t)/t^3 W^2``,
    ``W = [w]x``, ``t = |w|`` (the series' first terms below 1e-4 rad, where the closed form loses digits)."""
    t = np.linalg.norm(w, axis=-1)[..., None, None]
    W = _skew(w)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    a = np.where(small, 0.5 - t**2 / 24.0, (1.0 - np.cos(ts)) / ts**2)
    b = np.where(small, 1.0 / 6.0 - t**2 / 120.0, (ts - np.sin(ts)) / ts**3)
    return np.eye(3) - a * W + b * (W @ W)


def _pose_residual_vec(
    X: NDArray[np.float64], Y: NDArray[np.float64], A: NDArray[np.float64], B: NDArray[np.float64]
) -> NDArray[np.float64]:
    """(N, 6): predicted minus measured board pose in the camera: [t (3) ; rotvec(R_pred R_meas^T) (3)]."""
    P = inv_T(X) @ inv_T(A) @ Y  # predicted T_cam_board
    dt = P[:, :3, 3] - B[:, :3, 3]
    dr = Rotation.from_matrix(P[:, :3, :3] @ np.swapaxes(B[:, :3, :3], 1, 2)).as_rotvec()
    return np.hstack([dt, dr])


def _robust_sigma(r: NDArray[np.float64], floor: NDArray[np.float64]) -> NDArray[np.float64]:
    mad = 1.4826 * np.median(np.abs(r - np.median(r, axis=0)), axis=0)
    return np.maximum(mad, floor)


def refine_pose(
    X0: NDArray[np.float64],
    Y0: NDArray[np.float64],
    A: NDArray[np.float64],
    B: NDArray[np.float64],
    L: float,
    opts: RefineOptions,
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, ...]]:
    """Robust least squares over the board poses: minimise ``sum rho(|r_i / sigma|^2)`` with r_i from
    :func:`_pose_residual_vec` and sigma the per-component robust spread of the current residuals."""
    floor = np.array([1e-7 * L] * 3 + [1e-7] * 3)
    idx = np.arange(len(A))
    X, Y = X0, Y0
    rejected: tuple[int, ...] = ()
    for round_ in range(3):
        sigma = _robust_sigma(_pose_residual_vec(X, Y, A[idx], B[idx]), floor)
        Xb, Yb, Ai, Bi = X, Y, A[idx], B[idx]

        def fun(p: NDArray[np.float64], Xb=Xb, Yb=Yb, Ai=Ai, Bi=Bi, sigma=sigma) -> NDArray[np.float64]:
            return (_pose_residual_vec(Xb @ _exp_se3(p[:6], L), Yb @ _exp_se3(p[6:], L), Ai, Bi) / sigma).ravel()

        sol = least_squares(fun, np.zeros(12), loss=opts.loss, f_scale=opts.f_scale, method="trf", x_scale=1.0)
        X, Y = Xb @ _exp_se3(sol.x[:6], L), Yb @ _exp_se3(sol.x[6:], L)
        if round_ == 2:
            break
        r = _pose_residual_vec(X, Y, A, B)
        sigma = _robust_sigma(r[idx], floor)
        d2 = np.sum((r / sigma) ** 2, axis=1)
        bad = np.flatnonzero(d2 > chi2.ppf(opts.outlier_quantile, 6))
        if len(A) - len(bad) < 3:
            break
        new_idx = np.setdiff1d(np.arange(len(A)), bad)
        if np.array_equal(new_idx, idx):
            break
        idx = new_idx
        rejected = tuple(int(b) for b in bad)
    return X, Y, rejected


def _corner_jacobian(
    Xb: NDArray[np.float64],
    Yb: NDArray[np.float64],
    Ainv: NDArray[np.float64],
    db: NDArray[np.float64],
    P_all: NDArray[np.float64],
    sample_of: NDArray[np.int64],
    mask: NDArray[np.bool_],
    keep: NDArray[np.bool_],
    K: NDArray[np.float64],
    L: float,
    sigma_px: float,
    Wp: NDArray[np.float64],
):
    """The analytic Jacobian (sparse CSR) of the bundle adjustment's residuals (:func:`refine_corners`) in its
    parameters ``p`` = [X (rotvec, t / L) (6), Y (6), robot corrections (N, 6)]: a function of ``p``.

    A corner ``P`` (board) of sample i lands at ``P_cam = R_x^T (inv(Xb) D_i^T (Ainv_i Yb (R_y P + t_y L)
    - t_i L) - t_x L)`` with ``R_x = R(w_x)``, ``D_i = R(w_i)`` (the correction's rotation, ``(w_i, t_i)`` =
    ``db_i + p_i``); the rotations' derivatives by the right Jacobian (``d(R(w) v) = -R(w) [v]x J_r(w) dw``),
    the pixels' by the pinhole's (skew kept); the prior rows ``Wp_i p_i`` (``Wp`` (N, 6, 6): each correction's
    whitening, the inverse Cholesky factor of its covariance). Its columns equal central differences to ~1e-8
    (tests).
    """
    n = len(Ainv)
    rows_c = np.flatnonzero(mask)  # the kept corners, in residual order (two rows each: u, v)
    samp = sample_of[rows_c]
    P = P_all[rows_c]
    kept = np.flatnonzero(keep)
    n_c = len(rows_c)
    R_Xb, t_Xb = Xb[:3, :3], Xb[:3, 3]
    R_Yb, t_Yb = Yb[:3, :3], Yb[:3, 3]
    fx, s_, fy = K[0, 0], K[0, 1], K[1, 1]
    # sparsity: corner rows on X, Y (12) and their sample's correction (6); prior rows on one parameter each
    samp2 = np.repeat(samp, 2)
    ci = np.concatenate(
        [
            np.column_stack([np.tile(np.arange(12), (2 * n_c, 1)), 12 + 6 * samp2[:, None] + np.arange(6)]).ravel(),
            np.broadcast_to((12 + 6 * kept[:, None] + np.arange(6))[:, None, :], (len(kept), 6, 6)).ravel(),
        ]
    )
    prior_vals = Wp[kept].ravel()  # six entries per prior row: the whitening of that sample's correction
    shape = (2 * n_c + 6 * len(kept), 12 + 6 * n)
    # the entries above are already in CSR order (rows ascending, columns ascending within a row): no sort per call
    indptr = np.concatenate([np.arange(0, 18 * 2 * n_c + 1, 18), 18 * 2 * n_c + 6 * np.arange(1, 6 * len(kept) + 1)])

    def jac(p: NDArray[np.float64]) -> csr_matrix:
        wx, tx, wy, ty = p[0:3], p[3:6], p[6:9], p[9:12]
        dd = db + p[12:].reshape(n, 6)
        Rx, Ry = Rotation.from_rotvec(wx).as_matrix(), Rotation.from_rotvec(wy).as_matrix()
        Rd = Rotation.from_rotvec(dd[:, :3]).as_matrix()  # (N, 3, 3)
        q = P @ Ry.T  # R_y P
        pb = (q + ty * L) @ R_Yb.T + t_Yb  # in base
        RA = Ainv[samp, :3, :3]
        pa = np.einsum("kij,kj->ki", RA, pb) + Ainv[samp, :3, 3]
        u = pa - dd[samp, 3:] * L
        RdT = np.swapaxes(Rd, 1, 2)[samp]
        pd = np.einsum("kij,kj->ki", RdT, u)
        w = (pd - t_Xb) @ R_Xb - tx * L  # inv(Xb) pd - t_x L
        M = Rx.T @ R_Xb.T  # d P_cam / d pd
        pc = w @ Rx  # R_x^T w
        z = pc[:, 2]
        Jp = np.zeros((n_c, 2, 3))  # d(u, v) / d P_cam, divided by the pixel sigma
        Jp[:, 0, 0], Jp[:, 0, 1], Jp[:, 0, 2] = fx / z, s_ / z, -(fx * pc[:, 0] + s_ * pc[:, 1]) / z**2
        Jp[:, 1, 1], Jp[:, 1, 2] = fy / z, -fy * pc[:, 1] / z**2
        Jp /= sigma_px
        # d P_cam / d params (n_c, 3, 18): [w_x, t_x, w_y, t_y, w_i, t_i]
        G = np.empty((n_c, 3, 18))
        G[:, :, 0:3] = Rx.T @ _skew(w) @ _right_jacobian(-wx)  # R(-w) = R(w)^T
        G[:, :, 3:6] = -L * Rx.T
        MD = np.einsum("ij,kjl->kil", M, RdT)  # d P_cam / d pa
        MDA = MD @ RA @ R_Yb  # d P_cam / d (R_y P + t_y L)
        G[:, :, 6:9] = -MDA @ (Ry @ _skew(P) @ _right_jacobian(wy))
        G[:, :, 9:12] = L * MDA
        G[:, :, 12:15] = np.einsum("ij,kjl->kil", M, RdT @ _skew(u) @ _right_jacobian(-dd[samp, :3]))
        G[:, :, 15:18] = -L * MD
        vals = np.concatenate([(Jp @ G).ravel(), prior_vals])
        return csr_matrix((vals, ci, indptr), shape=shape)

    return jac


def undistort_to_pixels(uv: NDArray[np.float64], intr: CameraIntrinsics) -> NDArray[np.float64]:
    """Distortion-free pixel coordinates (N, 2) of detected corners, so refinement can use a pinhole model."""
    if not np.any(intr.dist):
        return uv
    und = cv2.undistortPoints(
        uv.reshape(-1, 1, 2).astype(np.float64),
        intr.K,
        intr.dist,
        R=None,
        P=intr.K,
        criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-10),
    )
    return und.reshape(-1, 2)


def refine_corners(
    X0: NDArray[np.float64],
    Y0: NDArray[np.float64],
    A: NDArray[np.float64],
    corners: list[NDArray[np.float64]],
    objects: list[NDArray[np.float64]],
    intr: CameraIntrinsics,
    L: float,
    opts: RefineOptions,
    robot_noise: tuple[float, float] | None = None,
    pixel_px: float | None = None,
    robot_cov: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, ...], NDArray[np.float64]]:
    """Robust bundle adjustment over corner reprojection errors.

    Corners of sample i are predicted as ``K inv(X) inv(A_i exp(d_i)) Y P_board``, where ``d_i`` (6,) is a
    small correction of the reported robot pose (repeatability) with a Gaussian prior of ``robot_sigma``
    (translation, input unit; default ``robot_sigma_rel`` x the data scale) and ``robot_sigma_rad``. Minimises
    ``sum rho((r_px / sigma_px)^2) + sum |d_i / sigma_robot|^2`` (maximum likelihood under pixel noise and
    robot noise). Without the robot term a 0.1 mm robot error is explained by tilting the camera (a lateral
    shift and a small rotation look alike in the image), which biases ``X``'s rotation. ``robot_noise``
    (translation in the input unit, rotation rad), when given, replaces the prior of ``opts``: the noise
    estimated from the session (:func:`calib.handeye._noise.estimate_noise`); ``robot_cov`` (N, 6, 6), when given,
    replaces both: each view's own covariance of ``d_i`` (rotation rad, translation / L; the joint model's
    ``s_q^2 J_i J_i^T`` plus its translation, :func:`calib.handeye._noise.robot_covariances`), the prior then
    ``|C_i^-1 d_i|^2`` with ``C_i`` its Cholesky factor. ``pixel_px``, when given: the corner
    noise (px, from each view's own PnP residuals, :func:`calib.handeye._noise.pixel_sigma`) that weights the
    corner rows against the robot prior; None estimates it from the current reprojection residuals each round.
    Returns X, Y, rejected samples, per-sample RMS (px).
    """
    K = intr.K
    n = len(A)
    uv = [undistort_to_pixels(c, intr) for c in corners]
    sample_of = np.concatenate([np.full(len(c), k) for k, c in enumerate(corners)])
    P_all = np.concatenate(objects)
    uv_all = np.concatenate(uv)
    Ainv = inv_T(A)
    sig_t = opts.robot_sigma if opts.robot_sigma is not None else opts.robot_sigma_rel * L
    sig_r = opts.robot_sigma_rad
    if robot_noise is not None:
        sig_t, sig_r = robot_noise
    if robot_cov is not None:
        Wp = np.linalg.inv(np.linalg.cholesky(robot_cov))  # (N, 6, 6) whitening of each correction: C_i^-1
        model_robot = True
    else:
        Wp = np.zeros((n, 6, 6))  # in parameter units (rad, L)
        model_robot = sig_r > 0 and sig_t > 0
        if model_robot:
            Wp[:] = np.diag(1.0 / np.array([sig_r] * 3 + [sig_t / L] * 3))

    def predicted(X: NDArray, Y: NDArray, d: NDArray | None) -> NDArray[np.float64]:
        """T_cam_board (N, 4, 4) for X, Y and robot corrections d (N, 6)."""
        if d is None:
            return inv_T(X) @ Ainv @ Y
        dT = np.zeros((n, 4, 4))
        dT[:, :3, :3] = Rotation.from_rotvec(-d[:, :3]).as_matrix()
        dT[:, :3, 3] = -np.einsum("nij,nj->ni", dT[:, :3, :3], d[:, 3:] * L)
        dT[:, 3, 3] = 1.0
        return inv_T(X) @ dT @ Ainv @ Y  # inv(A_i exp(d_i)) = exp(d_i)^-1 inv(A_i)

    def project(T: NDArray) -> NDArray[np.float64]:
        Tk = T[sample_of]
        Pc = np.einsum("kij,kj->ki", Tk[:, :3, :3], P_all) + Tk[:, :3, 3]
        z = np.where(np.abs(Pc[:, 2]) < 1e-12, 1e-12, Pc[:, 2])
        x, y = Pc[:, 0] / z, Pc[:, 1] / z
        return np.column_stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]])

    def per_sample_rms(T: NDArray) -> NDArray[np.float64]:
        e2 = np.sum((project(T) - uv_all) ** 2, axis=1)
        return np.sqrt(np.bincount(sample_of, e2, minlength=n) / np.bincount(sample_of, minlength=n))

    X, Y = X0, Y0
    d = np.zeros((n, 6))
    keep = np.ones(n, bool)
    corner_ok = np.ones(len(uv_all), bool)
    for round_ in range(4):
        mask = keep[sample_of] & corner_ok
        r0 = (project(predicted(X, Y, d if model_robot else None)) - uv_all)[mask].ravel()
        # The residuals at the start of a round hold the robot's error not yet corrected (1.5 px for 1 mm at 0.4 m
        # in the first round): a sigma taken from them under-weights the corners against the robot prior, and the
        # rounds stop as soon as no sample changes. The PnP residuals of each view do not see the robot.
        sigma_px = pixel_px if pixel_px is not None and np.isfinite(pixel_px) else float("nan")
        if not np.isfinite(sigma_px):
            sigma_px = 1.4826 * float(np.median(np.abs(r0)))
        sigma_px = max(sigma_px, 1e-3)
        Xb, Yb, db = X, Y, d.copy()

        def fun(p: NDArray, Xb=Xb, Yb=Yb, db=db, mask=mask, keep=keep, sigma_px=sigma_px) -> NDArray[np.float64]:
            Xp, Yp = Xb @ _exp_se3(p[:6], L), Yb @ _exp_se3(p[6:12], L)
            if not model_robot:
                return ((project(predicted(Xp, Yp, None)) - uv_all)[mask] / sigma_px).ravel()
            dd = db + p[12:].reshape(n, 6)
            r = ((project(predicted(Xp, Yp, dd)) - uv_all)[mask] / sigma_px).ravel()
            return np.concatenate([r, np.einsum("nij,nj->ni", Wp[keep], dd[keep]).ravel()])

        if model_robot:
            jac = _corner_jacobian(Xb, Yb, Ainv, db, P_all, sample_of, mask, keep, K, L, sigma_px, Wp)
            # Linear loss here: with the robot corrections scipy's robust losses crawl (thousands of
            # iterations); robustness comes from dropping corners beyond corner_clip_sigma and outlier samples.
            x0 = np.zeros(12 + 6 * n)
            sol = least_squares(fun, x0, jac=jac, method="trf", x_scale="jac", tr_solver="lsmr")
            d = db + sol.x[12:].reshape(n, 6)
        else:
            sol = least_squares(fun, np.zeros(12), loss=opts.loss, f_scale=opts.f_scale, method="trf")
        X, Y = Xb @ _exp_se3(sol.x[:6], L), Yb @ _exp_se3(sol.x[6:12], L)
        if round_ == 3:
            break
        rms = per_sample_rms(predicted(X, Y, None))
        thresh = max(opts.outlier_px_factor * float(np.median(rms[keep])), opts.outlier_px_min)
        new_keep = rms <= thresh
        e = np.linalg.norm(project(predicted(X, Y, d if model_robot else None)) - uv_all, axis=1)
        sig = 1.4826 * float(np.median(e[mask])) / 1.1774  # median of a 2-D Gaussian norm is 1.1774 sigma
        new_ok = e <= opts.corner_clip_sigma * max(sig, 1e-3)
        if new_keep.sum() < 3:
            break
        if np.array_equal(new_keep, keep) and np.array_equal(new_ok, corner_ok):
            break
        keep, corner_ok = new_keep, new_ok
    return X, Y, tuple(int(k) for k in np.flatnonzero(~keep)), per_sample_rms(predicted(X, Y, None))


def reprojection_rms(
    X: NDArray, Y: NDArray, A: NDArray, corner_data: tuple[list[NDArray], list[NDArray]], intr: CameraIntrinsics
) -> NDArray[np.float64]:
    out = np.empty(len(A))
    T = inv_T(X) @ inv_T(A) @ Y
    for k, (c, p) in enumerate(zip(*corner_data, strict=True)):
        rv = cv2.Rodrigues(T[k, :3, :3])[0]
        proj, _ = cv2.projectPoints(p, rv, T[k, :3, 3].copy(), intr.K, intr.dist)
        out[k] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - c) ** 2, axis=1))))
    return out
