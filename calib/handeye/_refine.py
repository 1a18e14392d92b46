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
from scipy.sparse import coo_matrix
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


def _exp_se3(p: NDArray[np.float64], L: float) -> NDArray[np.float64]:
    """Right perturbation ``T(p)`` from (rotvec, translation / L)."""
    return make_T(Rotation.from_rotvec(p[:3]).as_matrix(), p[3:6] * L)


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
) -> tuple[NDArray[np.float64], NDArray[np.float64], tuple[int, ...], NDArray[np.float64]]:
    """Robust bundle adjustment over corner reprojection errors.

    Corners of sample i are predicted as ``K inv(X) inv(A_i exp(d_i)) Y P_board``, where ``d_i`` (6,) is a
    small correction of the reported robot pose (repeatability) with a Gaussian prior of ``robot_sigma``
    (translation, input unit; default ``robot_sigma_rel`` x the data scale) and ``robot_sigma_rad``. Minimises
    ``sum rho((r_px / sigma_px)^2) + sum |d_i / sigma_robot|^2`` (maximum likelihood under pixel noise and
    robot noise). Without the robot term a 0.1 mm robot error is explained by tilting the camera (a lateral
    shift and a small rotation look alike in the image), which biases ``X``'s rotation. ``robot_noise``
    (translation in the input unit, rotation rad), when given, replaces the prior of ``opts``: the noise
    estimated from the session (:func:`calib.handeye._noise.estimate_noise`). ``pixel_px``, when given: the corner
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
    sig_prior = np.array([sig_r] * 3 + [sig_t / L] * 3)  # in parameter units (rad, L)
    model_robot = sig_r > 0 and sig_t > 0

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
        n_corner_rows = 2 * int(mask.sum())

        def fun(p: NDArray, Xb=Xb, Yb=Yb, db=db, mask=mask, keep=keep, sigma_px=sigma_px) -> NDArray[np.float64]:
            Xp, Yp = Xb @ _exp_se3(p[:6], L), Yb @ _exp_se3(p[6:12], L)
            if not model_robot:
                return ((project(predicted(Xp, Yp, None)) - uv_all)[mask] / sigma_px).ravel()
            dd = db + p[12:].reshape(n, 6)
            r = ((project(predicted(Xp, Yp, dd)) - uv_all)[mask] / sigma_px).ravel()
            return np.concatenate([r, (dd[keep] / sig_prior).ravel()])

        if model_robot:
            rows = np.repeat(np.flatnonzero(mask), 2)  # corner index of each residual row
            samp = sample_of[rows]
            r_idx = np.arange(n_corner_rows)
            kept = np.flatnonzero(keep)
            n_rows = n_corner_rows + 6 * len(kept)
            # corner rows depend on X, Y (12) and their sample's robot correction (6); prior rows on one each
            ri = [np.repeat(r_idx, 12), np.repeat(r_idx, 6), n_corner_rows + np.arange(6 * len(kept))]
            ci = [
                np.tile(np.arange(12), n_corner_rows),
                (12 + 6 * samp[:, None] + np.arange(6)).ravel(),
                (12 + 6 * kept[:, None] + np.arange(6)).ravel(),
            ]
            S = coo_matrix(
                (np.ones(sum(len(r) for r in ri), np.int8), (np.concatenate(ri), np.concatenate(ci))),
                shape=(n_rows, 12 + 6 * n),
            ).tocsr()
            # Linear loss here: with the robot corrections scipy's robust losses crawl (thousands of
            # iterations); robustness comes from dropping corners beyond corner_clip_sigma and outlier samples.
            x0 = np.zeros(12 + 6 * n)
            sol = least_squares(fun, x0, jac_sparsity=S, method="trf", x_scale="jac")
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
