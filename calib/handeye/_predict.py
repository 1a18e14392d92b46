"""Predicted covariance of the hand-eye transform for views not taken yet (what a next pose would buy).

Convention: eye-in-hand, ``T_base_flange`` (N, 4, 4), ``T_cam_board`` (N, 4, 4), ``X`` = ``T_flange_cam``, ``Y`` =
``T_base_board``. A candidate flange pose ``T_base_flange_c`` would see the board at ``inv(X) inv(T_base_flange_c) Y``;
its information about (X, Y) follows from the noise the session showed (:mod:`calib.handeye._noise`): the robot's
estimated noise and the PnP covariance of the board's corners seen from there at the estimated pixel noise. The
information adds: ``Cov_c = inv(I_taken + I_c)``. The robot's noise is the session's model: Cartesian, the same at
every view, or, for a session solved with the joints whose estimate chose the joint model, ``s_q^2 J_c J_c^T`` at
each view's joints plus the isotropic translation and the bundle adjustment's floor (the refinement's weights,
:func:`calib.handeye._noise.robot_covariances`), so a candidate whose wrist levers the error onto the camera is
priced as the refinement will weight it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

from calib.handeye._calibrate import arm_jacobians, joint_prior_covariances
from calib.handeye._closed_form import data_scale
from calib.handeye._noise import (
    Covariance,
    NoiseOptions,
    covariance_of_X,
    linearise,
    pnp_cofactors,
    sample_information,
)
from calib.handeye._refine import RefineOptions
from calib.handeye._result import HandEyeResult
from robots.camera import CameraIntrinsics
from robots.frames import as_Ts, inv_T

if TYPE_CHECKING:
    from robots.kinematics import ArmModel


def predict_covariance(
    result: HandEyeResult,
    T_base_flange: ArrayLike,
    T_cam_board: ArrayLike,
    candidates: ArrayLike,
    object_points: ArrayLike,
    intrinsics: CameraIntrinsics,
    *,
    joints: ArrayLike | None = None,
    candidate_joints: ArrayLike | None = None,
    arm: ArmModel | None = None,
) -> tuple[Covariance, list[Covariance]]:
    """The covariance of ``T_flange_cam`` now, and with each candidate view added (one at a time).

    ``result``: a corner-based eye-in-hand result on ``T_base_flange`` / ``T_cam_board`` (N, 4, 4) (its samples
    not rejected are used); ``candidates`` (M, 4, 4) flange poses; ``object_points`` (K, 3) m, board frame, the
    corners a view would see; ``intrinsics`` the camera's. ``joints`` (N, nq) rad, ``candidate_joints`` (M, nq) rad
    and ``arm``: the joints of the views and of the candidates (planned by IK) and the arm's model, as given to
    :func:`calib.handeye.calibrate_hand_eye`; when ``result``'s noise is the joint model each view's robot
    covariance is then the joints' (module docstring), else (and without them) the session's Cartesian noise.

    Raises ``ValueError`` when ``result`` has no pixel noise estimate (it needs corners), for joints without their
    arm (or the reverse), of the wrong shape or whose FK misses the poses, and for ``joints`` without
    ``candidate_joints`` when there are candidates.
    """
    if result.noise is None or not np.isfinite(result.noise.pixel_px):
        raise ValueError("predict_covariance needs a result calibrated with corners (its pixel noise estimate)")
    A = as_Ts(T_base_flange, "T_base_flange")
    B = as_Ts(T_cam_board, "T_cam_board")
    used = list(result.used)
    Ac = as_Ts(candidates, "candidates") if len(np.asarray(candidates)) else np.empty((0, 4, 4))
    P = np.asarray(object_points, dtype=np.float64).reshape(-1, 3)
    X, Y, L = result.T_flange_cam, result.T_base_board, data_scale(B[used])
    noise = (result.noise.robot_trans, result.noise.robot_rot_rad, result.noise.pixel_px)
    S0 = Sc = None
    if result.noise.robot_model == "joint" and (joints is not None or arm is not None):
        if len(Ac) and candidate_joints is None:
            raise ValueError("predict_covariance: with joints, candidate_joints (M, nq) rad, one row per candidate")
        n = result.noise
        S0 = joint_view_covariances(A, joints, arm, n.robot_joint_rad, n.robot_free_trans, L)[used]
        if len(Ac):
            Sc = joint_view_covariances(Ac, candidate_joints, arm, n.robot_joint_rad, n.robot_free_trans, L)
    A, B = A[used], B[used]
    I0 = view_information(X, Y, A, P, intrinsics, *noise, L, robot_cov=S0).sum(axis=0)  # the views taken, noise-free
    now = covariance_of_X(X, np.linalg.inv(I0)[:6, :6], L)
    if not len(Ac):
        return now, []
    Ic = view_information(X, Y, Ac, P, intrinsics, *noise, L, robot_cov=Sc)
    return now, [covariance_of_X(X, np.linalg.inv(I0 + Ii)[:6, :6], L) for Ii in Ic]


def joint_view_covariances(
    T_base_flange: NDArray[np.float64],
    joints: ArrayLike | None,
    arm: ArmModel | None,
    joint_sigma_rad: float,
    trans_sigma: float,
    L: float,
) -> NDArray[np.float64]:
    """(M, 6, 6) each view's robot covariance under the joint model, as the refinement weights it: ``s_q^2 J_i J_i^T``
    of the flange error per joint at the view's ``joints`` (M, nq) rad through ``arm``, plus ``trans_sigma`` (length
    unit of the poses) of isotropic translation and the bundle adjustment's floor (``view_information``'s
    ``robot_cov``: rotation rad, translation / ``L``, flange frame). Raises ``ValueError`` as
    :func:`calib.handeye.calibrate_hand_eye` does for joints: one of joints / arm alone, a wrong shape, or FK that
    misses ``T_base_flange`` (M, 4, 4)."""
    Jq = arm_jacobians(joints, arm, T_base_flange, L)
    if Jq is None:
        raise ValueError("joint_view_covariances needs the joints (M, nq) rad and the arm's model")
    theta = np.array([joint_sigma_rad**2, (trans_sigma / L) ** 2])
    return joint_prior_covariances(theta, Jq, RefineOptions(), L)


def view_information(
    T_flange_cam: NDArray[np.float64],
    T_base_board: NDArray[np.float64],
    T_base_flange: NDArray[np.float64],
    object_points: NDArray[np.float64],
    intrinsics: CameraIntrinsics,
    robot_trans: float,
    robot_rot_rad: float,
    pixel_px: float,
    L: float | None = None,
    *,
    robot_cov: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """(M, 12, 12) Fisher information about the ``(T_flange_cam, T_base_board)`` perturbations (units of
    :mod:`calib.handeye._noise`, data scale ``L``) of a view from each flange pose ``T_base_flange`` (M, 4, 4),
    taken at its noise-free board pose ``inv(X) inv(T_base_flange) Y``: the robot noise ``robot_trans`` (length
    unit of the poses) / ``robot_rot_rad`` and the PnP covariance of ``object_points`` (K, 3) at ``pixel_px``;
    ``L`` None: the data scale of these views; ``robot_cov`` (M, 6, 6): each view's robot covariance instead
    (rotation rad, translation / ``L``, flange frame; :func:`joint_view_covariances`). Information adds over views;
    its inverse is the covariance the noise-weighted estimator reaches (:func:`calib.handeye.covariance_of_X` turns
    its X block into mm and deg)."""
    B = inv_T(T_flange_cam) @ inv_T(T_base_flange) @ T_base_board
    L = data_scale(B) if L is None else L
    floor = NoiseOptions().floor  # a zero noise would make the information infinite
    theta = np.array([max(robot_rot_rad, floor) ** 2, max(robot_trans / L, floor) ** 2])
    cof = pnp_cofactors(B, [object_points] * len(B), intrinsics.K, L)
    lin = linearise(T_flange_cam, T_base_board, T_base_flange, B, L)
    return sample_information(lin, theta, cof, pixel_px, robot_cov)
