"""Predicted covariance of the hand-eye transform for views not taken yet (what a next pose would buy).

Convention: eye-in-hand, ``T_base_flange`` (N, 4, 4), ``T_cam_board`` (N, 4, 4), ``X`` = ``T_flange_cam``, ``Y`` =
``T_base_board``. A candidate flange pose ``T_base_flange_c`` would see the board at ``inv(X) inv(T_base_flange_c) Y``;
its information about (X, Y) follows from the noise the session showed (:mod:`calib.handeye._noise`): the robot's
estimated noise and the PnP covariance of the board's corners seen from there at the estimated pixel noise. The
information adds: ``Cov_c = inv(I_taken + I_c)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.handeye._closed_form import data_scale
from calib.handeye._noise import Covariance, NoiseOptions, covariance_of_X, linearise, pnp_cofactors, sample_information
from calib.handeye._result import HandEyeResult
from robots.camera import CameraIntrinsics
from robots.frames import as_Ts, inv_T


def predict_covariance(
    result: HandEyeResult,
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    candidates: ArrayLike,
    object_points: ArrayLike,
    intrinsics: CameraIntrinsics,
) -> tuple[Covariance, list[Covariance]]:
    """The covariance of ``T_flange_cam`` now, and with each candidate view added (one at a time).

    ``result``: a corner-based eye-in-hand result on ``T_base_flange`` / ``T_cam_board`` (N, 4, 4) (its samples
    not rejected are used); ``candidates`` (M, 4, 4) flange poses; ``object_points`` (K, 3) m, board frame, the
    corners a view would see; ``intrinsics`` the camera's. Raises ``ValueError`` when ``result`` has no pixel
    noise estimate (it needs corners).
    """
    if result.noise is None or not np.isfinite(result.noise.pixel_px):
        raise ValueError("predict_covariance needs a result calibrated with corners (its pixel noise estimate)")
    A = as_Ts(T_base_flange, "T_base_flange")
    B = as_Ts(T_cam_board, "T_cam_board")
    used = list(result.used)
    A, B = A[used], B[used]
    Ac = as_Ts(candidates, "candidates") if len(np.asarray(candidates)) else np.empty((0, 4, 4))
    P = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    X, Y, L = result.T_flange_cam, result.T_base_board, data_scale(B)
    floor = NoiseOptions().floor
    theta = np.array([max(result.noise.robot_rot_rad, floor) ** 2, max(result.noise.robot_trans / L, floor) ** 2])
    px = result.noise.pixel_px

    def info(Ai: NDArray[np.float64], Bi: NDArray[np.float64]) -> NDArray[np.float64]:
        cof = pnp_cofactors(Bi, [P] * len(Bi), intrinsics.K, L)
        return sample_information(linearise(X, Y, Ai, Bi, L), theta, cof, px)

    I0 = info(A, inv_T(X) @ inv_T(A) @ Y).sum(axis=0)  # the views taken, at their predicted (noise-free) poses
    now = covariance_of_X(X, np.linalg.inv(I0)[:6, :6], L)
    if not len(Ac):
        return now, []
    Ic = info(Ac, inv_T(X) @ inv_T(Ac) @ Y)
    return now, [covariance_of_X(X, np.linalg.inv(I0 + Ii)[:6, :6], L) for Ii in Ic]
